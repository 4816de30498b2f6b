"""The two gradient phases of ``escort-train``, one function each, over a collected rollout.

:func:`distill_update`  DAgger: regress the actor's mean onto the teacher's labels and the critic
                        onto the returns of the executed behaviour.
:func:`ppo_update`      PPO's clipped objective (:func:`escort_agent.ppo.ppo_loss`), optionally
                        critic-only (``pg_coef = 0``: the warm-up with the actor frozen), with a
                        KL penalty toward a frozen reference policy (the distilled clone) and with
                        a kickstart term toward a teacher's actions at the visited states.

Both take a :class:`Batch` (the valid samples of a rollout, flat) and return mean statistics.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from typing import Iterator, Optional

import torch
import torch.nn.functional as F
from torch import Tensor

from .model import gaussian_entropy, gaussian_log_prob
from .ppo import gaussian_kl, ppo_loss


@dataclass(frozen=True)
class Batch:
    """The valid samples of one rollout, ``M`` rows (value targets already normalised if the
    critic learns normalised returns)."""

    inputs: Tensor         # (M, *input_shape) prepared network inputs
    actions: Tensor        # (M, 2)
    logp: Tensor           # (M,)
    advantages: Tensor     # (M,)
    value_targets: Tensor  # (M,)
    old_values: Tensor     # (M,) the critic's outputs at collection, same units as value_targets
    extra: Optional[Tensor] = None     # (M, F) privileged critic features
    ref_mean: Optional[Tensor] = None  # (M, 2) the reference policy's mean (KL penalty)
    teacher_actions: Optional[Tensor] = None  # (M, 2) a teacher's labels (kickstart term)

    def __len__(self) -> int:
        return self.inputs.shape[0]

    def rows(self, i: Tensor) -> "Batch":
        return Batch(*(None if v is None else v[i] for v in (
            self.inputs, self.actions, self.logp, self.advantages, self.value_targets, self.old_values,
            self.extra, self.ref_mean, self.teacher_actions)))


@dataclass(frozen=True)
class PPOCoefs:
    """What this update optimises (the loop's schedules set them)."""

    clip: float = 0.2
    vf: float = 0.5
    ent: float = 0.0
    pg: float = 1.0
    """0 = critic-only update (actor frozen)."""
    ref_kl: float = 0.0
    """Weight of ``mean KL(pi || pi_ref)``; needs ``Batch.ref_mean`` and ``ref_log_std``."""
    kick: float = 0.0
    """Weight of the kickstart term, the mean squared error between the actor's mean and
    ``Batch.teacher_actions`` (DAgger's ``bc_loss``), in (m/s)^2."""
    clip_vloss: bool = True
    target_kl: float = 0.0
    """Stop the epochs once a minibatch's approx KL exceeds this (0 = never)."""
    max_grad_norm: float = 0.5


def minibatches(n: int, size: int, epochs: int, gen: torch.Generator) -> Iterator[tuple[int, Tensor]]:
    """``(epoch, indices)`` over ``epochs`` shuffles of ``range(n)`` in chunks of ``size``."""
    size = max(1, min(size, n))
    for epoch in range(epochs):
        perm = torch.randperm(n, generator=gen)
        for s in range(0, n, size):
            yield epoch, perm[s:s + size]


def _step(opt: torch.optim.Optimizer, params: list[Tensor], loss: Tensor, max_grad_norm: float) -> float:
    opt.zero_grad(set_to_none=True)
    loss.backward()
    norm = torch.nn.utils.clip_grad_norm_(params, max_grad_norm)
    opt.step()
    return float(norm)


def _mean_stats(acc: dict[str, float], n: int) -> dict[str, float]:
    return {k: v / max(1, n) for k, v in acc.items()}


def ppo_update(model, opt: torch.optim.Optimizer, batch: Batch, coefs: PPOCoefs, *, epochs: int,
               minibatch_size: int, gen: torch.Generator, bf16: bool = False,
               ref_log_std: Optional[Tensor] = None) -> dict[str, float]:
    """PPO epochs over ``batch``. Stats: ppo_loss's (loss, pg_loss, v_loss, entropy, approx_kl,
    clipfrac, ...), ``ref_kl`` (mean KL to the reference, when used), ``grad_norm``, ``epochs``."""
    params = [p for p in model.parameters() if p.requires_grad]
    acc: dict[str, float] = {}
    n_mb, last_epoch = 0, 0
    use_ref = coefs.ref_kl > 0 and batch.ref_mean is not None
    if coefs.ref_kl > 0 and (batch.ref_mean is None or ref_log_std is None):
        raise ValueError("ref_kl > 0 needs batch.ref_mean and ref_log_std")
    if coefs.kick > 0 and batch.teacher_actions is None:
        raise ValueError("kick > 0 needs batch.teacher_actions")
    for epoch, i in minibatches(len(batch), minibatch_size, epochs, gen):
        mb = batch.rows(i)
        with _autocast(bf16):
            mean, log_std, value = model.forward_prepared(mb.inputs, mb.extra)
        mean, value = mean.float(), value.float()
        newlogp = gaussian_log_prob(mb.actions, mean, log_std)  # fp32, like the rollout's
        entropy = gaussian_entropy(log_std).expand(mean.shape[0])
        loss, st = ppo_loss(newlogp, mb.logp, mb.advantages, value, mb.old_values, mb.value_targets, entropy,
                            clip_coef=coefs.clip, vf_coef=coefs.vf, ent_coef=coefs.ent,
                            clip_vloss=coefs.clip_vloss, pg_coef=coefs.pg)
        if use_ref:
            kl = gaussian_kl(mean, log_std, mb.ref_mean, ref_log_std).mean()
            loss = loss + coefs.pg * coefs.ref_kl * kl
            st["ref_kl"] = float(kl.detach())
        if coefs.kick > 0:
            bc = F.mse_loss(mean, mb.teacher_actions)
            loss = loss + coefs.pg * coefs.kick * bc
            st["kick_bc"] = float(bc.detach())
        st["grad_norm"] = _step(opt, params, loss, coefs.max_grad_norm)
        for k, v in st.items():
            acc[k] = acc.get(k, 0.0) + float(v)
        n_mb += 1
        last_epoch = epoch
        if coefs.pg > 0 and coefs.target_kl and st["approx_kl"] > coefs.target_kl:
            break
    out = _mean_stats(acc, n_mb)
    out["epochs"] = float(last_epoch + 1)
    return out


def distill_update(model, opt: torch.optim.Optimizer, batch: Batch, *, vf_coef: float, epochs: int,
                   minibatch_size: int, gen: torch.Generator, bf16: bool = False,
                   max_grad_norm: float = 0.5) -> dict[str, float]:
    """Behaviour cloning of ``batch.actions`` (the teacher's labels) + value regression.
    Stats: ``bc_loss`` (mean squared action error, (m/s)^2), ``v_loss``, ``grad_norm``."""
    params = [p for p in model.parameters() if p.requires_grad]
    acc: dict[str, float] = {}
    n_mb = 0
    for _epoch, i in minibatches(len(batch), minibatch_size, epochs, gen):
        mb = batch.rows(i)
        with _autocast(bf16):
            mean, _, value = model.forward_prepared(mb.inputs, mb.extra)
        bc = F.mse_loss(mean.float(), mb.actions)
        v_loss = 0.5 * F.mse_loss(value.float(), mb.value_targets)
        st = {"bc_loss": float(bc.detach()), "v_loss": float(v_loss.detach())}
        st["grad_norm"] = _step(opt, params, bc + vf_coef * v_loss, max_grad_norm)
        for k, v in st.items():
            acc[k] = acc.get(k, 0.0) + v
        n_mb += 1
    return _mean_stats(acc, n_mb)


def _autocast(enabled: bool):
    return torch.autocast("cpu", dtype=torch.bfloat16) if enabled else contextlib.nullcontext()
