"""Colored exploration noise (escort_agent.noise) and its use in PPO's rollouts."""

from __future__ import annotations

import math

import pytest
import torch

from escort_agent import train
from escort_agent.model import gaussian_log_prob
from escort_agent.noise import NoiseStreams, powerlaw_noise
from escort_agent.rollout import SampleBehaviour


def _lag_corr(y: torch.Tensor, k: int) -> float:
    """Autocorrelation at lag k of (T, rows) sequences, pooled over rows."""
    y = y.double()
    return float((y[:-k] * y[k:]).mean() / (y * y).mean())


@pytest.mark.parametrize("length", [500, 501])
@pytest.mark.parametrize("beta", [0.0, 0.5, 1.0, 2.0])
def test_every_sample_is_standard_normal(beta, length):
    """Unit variance at every step across realisations (first, middle and last step), zero mean:
    the marginal that PPO's stored log-prob assumes. 20,000 rows: the sample variance's standard
    error is 0.01."""
    y = powerlaw_noise(torch.Generator().manual_seed(3), 20_000, length, beta)
    assert y.shape == (length, 20_000) and y.dtype == torch.float32
    for t in (0, length // 2, length - 1):
        assert abs(float(y[t].var()) - 1.0) < 0.05, (beta, t)
        assert abs(float(y[t].mean())) < 0.05
    assert abs(float(y.var()) - 1.0) < 0.02


def test_correlation_grows_with_beta():
    """White noise is uncorrelated; pink and red are increasingly correlated in time. Lag-1 values
    at 500 steps, measured once: 0.00, 0.35, 0.75, 0.99."""
    gen = torch.Generator().manual_seed(0)
    lag1 = {b: _lag_corr(powerlaw_noise(gen, 2_000, 500, b), 1) for b in (0.0, 0.5, 1.0, 2.0)}
    assert abs(lag1[0.0]) < 0.02
    assert 0.25 < lag1[0.5] < 0.45
    assert 0.65 < lag1[1.0] < 0.85
    assert lag1[2.0] > 0.95
    white = powerlaw_noise(gen, 2_000, 500, 0.0)
    assert abs(_lag_corr(white, 25)) < 0.02


def test_same_generator_same_noise_and_bad_arguments():
    a = powerlaw_noise(torch.Generator().manual_seed(7), 4, 64, 1.0)
    b = powerlaw_noise(torch.Generator().manual_seed(7), 4, 64, 1.0)
    assert torch.equal(a, b)
    for length, beta, match in [(1, 1.0, "length must be >= 2"), (64, -0.1, "beta must be in"),
                                (64, 2.5, "beta must be in"), (64, math.nan, "beta must be in")]:
        with pytest.raises(ValueError, match=match):
            powerlaw_noise(torch.Generator(), 2, length, beta)
        with pytest.raises(ValueError, match=match):
            NoiseStreams(2, 2, beta, length, torch.Generator())


def test_streams_step_through_chunks():
    """Each next() is one time step of every (row, component) stream; after ``length`` steps a
    fresh chunk is drawn from the same generator."""
    gen = torch.Generator().manual_seed(11)
    s = NoiseStreams(3, 2, 1.0, 4, gen)
    steps = torch.stack([s.next() for _ in range(8)])  # (8, 3, 2): two chunks
    ref_gen = torch.Generator().manual_seed(11)
    first = powerlaw_noise(ref_gen, 6, 4, 1.0)  # (4, 6): rows x components flattened
    second = powerlaw_noise(ref_gen, 6, 4, 1.0)
    assert torch.equal(steps[:4].reshape(4, 6), first)
    assert torch.equal(steps[4:].reshape(4, 6), second)


class _Fixed(torch.nn.Module):
    """A model whose mean is its input's first two features, log-std -1, value 0."""

    def forward_prepared(self, x, extra):
        return x[:, :2], torch.full((2,), -1.0), torch.zeros(x.shape[0])


def test_sample_behaviour_uses_the_stream_for_active_rows():
    """a = mean + std * eps with eps the stream's step at the active rows, the stored log-prob is
    N(a; mean, std)'s, and the stream advances for inactive rows too."""
    x = torch.tensor([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]])
    idx = torch.tensor([0, 2])
    noise = NoiseStreams(3, 2, 1.0, 16, torch.Generator().manual_seed(1))
    ref = NoiseStreams(3, 2, 1.0, 16, torch.Generator().manual_seed(1))
    beh = SampleBehaviour(_Fixed(), torch.Generator(), bf16=False, to_real=lambda v: v, noise=noise)
    for _ in range(3):
        d = beh(x, idx, None)
        eps = ref.next()
        std = math.exp(-1.0)
        expected = x[idx] + std * eps[idx]
        assert torch.allclose(d.executed[idx], expected) and torch.equal(d.executed[1], torch.zeros(2))
        assert torch.allclose(d.logp[idx], gaussian_log_prob(expected, x[idx], torch.full((2,), -1.0)))
    # white noise (no stream) draws from the behaviour's generator, as before
    white = SampleBehaviour(_Fixed(), torch.Generator().manual_seed(5), bf16=False, to_real=lambda v: v)
    d = white(x, idx, None)
    eps = torch.randn((2, 2), generator=torch.Generator().manual_seed(5))
    assert torch.allclose(d.executed[idx], x[idx] + math.exp(-1.0) * eps)


def test_noise_beta_is_checked_and_a_colored_run_trains(tmp_path, capsys):
    assert train.main(["--out", str(tmp_path / "bad"), "--set", "train.noise_beta=3"]) == 2
    assert "train.noise_beta=3.0 is invalid: expected in [0, 2.0] (0 = white noise)" in capsys.readouterr().err
    out = tmp_path / "run"
    argv = ["--escorts", "2", "--obstacles", "3", "--total-steps", "256", "--out", str(out), "--no-progress",
            "--set", "train.num_envs=4", "--set", "train.rollout_steps=16", "--set", "train.eval_episodes=1",
            "--set", "train.eval_every=0", "--set", "train.teacher=", "--set", "train.noise_beta=1",
            "--set", "train.bf16=false", "--set", "train.threads=1"]
    assert train.main(argv) == 0
    assert (out / "policy.pt").is_file()


def test_ray_workers_explore_with_the_configured_noise():
    """A Ray actor's state (built here without Ray) rolls out with colored streams when
    train.noise_beta > 0, one per row of its env block, and with white noise by default."""
    import dataclasses

    from escort_agent.model import build_model
    from escort_agent.ray_rollouts import RolloutWorker
    from escort_sim.config import SimConfig, to_dict

    sim = SimConfig().replace(**{"escorts.count": 2, "escorts.max_count": 2, "obstacles.count": 3,
                                 "episode.max_steps": 20})
    model = build_model("compact", sim)
    for beta in (0.0, 1.0):
        tc = train.TrainConfig(num_envs=4, rollout_steps=8, bf16=False, teacher="", noise_beta=beta)
        w = RolloutWorker(to_dict(sim), dataclasses.asdict(tc), model.arch, dict(model.kwargs), 7, 0, 3, 4)
        noise = w.rollouts.noise
        if beta == 0.0:
            assert noise is None
        else:
            assert (noise.n, noise.dims, noise.beta, noise.length) == (3 * 2, 2, 1.0, 20)
