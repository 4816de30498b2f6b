"""Temporally correlated exploration noise for PPO's rollouts: power-law ("colored") Gaussian streams.

PPO samples ``a_t = mean(o_t) + std * eps_t``. With white noise (``beta = 0``, the paper's PPO and
this project's default) ``eps_t`` is independent at every control period, so at ``world.dt = 0.2 s``
an escort's exploration averages out within a second and rarely carries it the metres that an
interception needs. Colored noise keeps each ``eps`` component standard normal at every step (so
the stored log-prob ``N(a; mean, std)`` is the marginal of what was executed) but correlates it in
time with a power spectrum ``S(f) ~ 1 / f^beta``: ``beta = 1`` is pink noise, ``beta = 2`` red
(Brownian-like). Hollenstein et al., "Colored Noise in PPO: Improved Exploration and Performance
through Correlated Action Sampling" (AAAI 2024) measured it for PPO; Eberhard et al. (ICLR 2023)
for off-policy methods. Only the rollout's exploration changes: the loss, the exported policy (its
deterministic mean) and the evaluation are the same. Measured on this task (docs/training.md, "Why
PPO from scratch stalls"): at ``beta = 1`` PPO from scratch did worse than with white noise (0.0%
against 3.0% held-out after an hour), so the default stays 0.

Generation: Timmer & Koenig (1995), as in the ``colorednoise`` package's ``powerlaw_psd_gaussian``:
random Fourier coefficients scaled by ``f^(-beta/2)`` (the lowest frequency ``1 / L`` also
standing in for ``f = 0``), one inverse real FFT per chunk of ``L`` steps, divided by the
exact standard deviation of that sum so every sample is ``N(0, 1)`` across realisations (the
package leaves the ``f = 0`` term out of its normalisation, which inflates the variance for
``beta > 0``: by 31% at ``beta = 2`` and 500 steps). Chunks are
independent; the stream moves to a fresh chunk every ``L`` steps. All randomness comes from the
caller's ``torch.Generator``.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from .train_config import MAX_NOISE_BETA


def check_noise(length: int, beta: float) -> None:
    """ValueError naming the bad argument unless ``length >= 2`` and ``0 <= beta <= MAX_NOISE_BETA``."""
    if length < 2:
        raise ValueError(f"length must be >= 2, got {length}")
    if not 0.0 <= beta <= MAX_NOISE_BETA:  # also refuses nan
        raise ValueError(f"beta must be in [0, {MAX_NOISE_BETA}], got {beta}")


def powerlaw_noise(gen: torch.Generator, rows: int, length: int, beta: float) -> Tensor:
    """``(length, rows)`` float32: ``rows`` independent power-law Gaussian sequences of ``length``
    steps with spectrum ``1 / f^beta``, each sample ``N(0, 1)``."""
    check_noise(length, beta)
    f = torch.fft.rfftfreq(length, dtype=torch.float64)
    f[0] = 1.0 / length
    scale = f ** (-beta / 2.0)
    # Var(y_n) = sum_k weight_k scale_k^2 / L^2 with the coefficients drawn below: 2 for the real
    # f = 0 term (its variance doubled), 4 for each complex one (it enters twice), 2 for the real
    # Nyquist term of an even length
    weight = torch.full_like(scale, 4.0)
    weight[0] = 2.0
    if length % 2 == 0:
        weight[-1] = 2.0
    sigma = math.sqrt(float((weight * scale ** 2).sum())) / length
    re = torch.randn((rows, f.shape[0]), generator=gen, dtype=torch.float64) * scale
    im = torch.randn((rows, f.shape[0]), generator=gen, dtype=torch.float64) * scale
    im[:, 0] = 0.0  # the f = 0 coefficient is real
    re[:, 0] *= math.sqrt(2.0)
    if length % 2 == 0:  # so is the Nyquist coefficient
        im[:, -1] = 0.0
        re[:, -1] *= math.sqrt(2.0)
    y = torch.fft.irfft(torch.complex(re, im), n=length) / sigma
    return y.t().contiguous().to(torch.float32)


class NoiseStreams:
    """``next()`` -> ``(N, D)`` float32 standard-normal noise, one correlated stream per entry
    (a rollout row's action component), advancing one step per call; a fresh chunk of ``length``
    steps is drawn from ``gen`` whenever the current one is used up."""

    def __init__(self, n: int, dims: int, beta: float, length: int, gen: torch.Generator) -> None:
        self.n, self.dims, self.beta, self.length, self.gen = n, dims, float(beta), int(length), gen
        check_noise(self.length, self.beta)
        self._chunk = torch.zeros((0, n * dims))
        self._t = 0

    def next(self) -> Tensor:
        if self._t >= self._chunk.shape[0]:
            self._chunk = powerlaw_noise(self.gen, self.n * self.dims, self.length, self.beta)
            self._t = 0
        out = self._chunk[self._t].reshape(self.n, self.dims)
        self._t += 1
        return out
