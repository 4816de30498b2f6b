"""Rollout collection for shared-parameter PPO: a named buffer and one collect function.

Every escort *slot* is one row: with ``B`` envs and ``E`` slots a rollout of ``T`` steps fills
``(T, N)`` tensors, ``N = B * E`` (layout and flag semantics: :mod:`escort_agent.ppo`). Who
chooses the actions is a :class:`Behaviour` -- the stochastic policy (PPO) or DAgger's teacher /
student mix -- so PPO and distillation share this one loop.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, fields
from typing import Callable, Optional, Protocol

import numpy as np
import torch
from torch import Tensor

from escort_sim.metrics import EpisodeRecord

from .model import clip_norm, gaussian_log_prob
from .noise import NoiseStreams
from .ppo import RunningNorm, compute_gae, episode_flags, next_values_from


@dataclass
class RolloutBuffer:
    """One rollout, ``(T, N, ...)`` tensors (float32 unless noted)."""

    inputs: Tensor       # (T, N, *input_shape) the network's prepared input of o_t (model.prepare)
    actions: Tensor      # (T, N, 2) stored action: the sample (PPO) or the teacher's label (DAgger)
    logp: Tensor         # (T, N) log-prob of the stored sample (PPO only)
    values: Tensor       # (T, N) V(o_t) in return units
    final_values: Tensor  # (T, N) V(final obs) where the row was truncated (time limit, escort left)
    rewards: Tensor      # (T, N) team reward
    valid: Tensor        # (T, N) bool
    dones: Tensor        # (T, N) bool, terminated (no bootstrap)
    truncs: Tensor       # (T, N) bool, truncated or left (bootstrap from final_values)
    extra: Optional[Tensor] = None  # (T, N, F) privileged critic features (centralised critic)
    labels: Optional[Tensor] = None  # (T, N, 2) a teacher's action at o_t (kickstarting PPO)

    @classmethod
    def allocate(cls, T: int, N: int, input_shape: tuple[int, ...], extra_dim: int = 0,
                 labels: bool = False) -> "RolloutBuffer":
        z = torch.zeros
        return cls(inputs=z((T, N) + tuple(input_shape)), actions=z((T, N, 2)), logp=z((T, N)),
                   values=z((T, N)), final_values=z((T, N)), rewards=z((T, N)),
                   valid=z((T, N), dtype=torch.bool), dones=z((T, N), dtype=torch.bool),
                   truncs=z((T, N), dtype=torch.bool),
                   extra=z((T, N, extra_dim)) if extra_dim else None,
                   labels=z((T, N, 2)) if labels else None)

    @property
    def steps(self) -> int:
        return self.inputs.shape[0]


@dataclass(frozen=True)
class Decision:
    """A behaviour's output for all ``N`` rows (inactive rows: zeros)."""

    executed: Tensor  # (N, 2) what the env runs
    stored: Tensor    # (N, 2) what the buffer keeps
    logp: Tensor      # (N,)
    value: Tensor     # (N,) return units
    label: Optional[Tensor] = None  # (N, 2) a teacher's action at the state (kickstarting), or None


class Behaviour(Protocol):
    def __call__(self, x: Tensor, idx: Tensor, extra: Optional[Tensor]) -> Decision:
        """``x (N, *input_shape)`` prepared inputs, ``idx`` the active rows, ``extra (N, F)`` or None."""


ValueFn = Callable[[Tensor, Optional[Tensor]], Tensor]
"""``(x (M, *input_shape), extra (M, F) | None) -> V (M,)`` in return units."""
PrepareFn = Callable[[Tensor], Tensor]
"""``obs (M, H, C) -> x (M, *input_shape)`` (``model.prepare``)."""
FeatureFn = Callable[[object], np.ndarray]
"""``env -> (B, E, F)`` privileged features (``escort_sim.privileged.global_state``)."""


@dataclass(frozen=True)
class Advantages:
    advantages: Tensor  # (T, N)
    returns: Tensor     # (T, N) advantages + values


class Collector:
    """Owns the env's current observation between rollouts; ``collect`` fills a buffer.

    ``features`` (optional) computes the privileged critic input from the env before each step;
    at a truncation the final row's features are those of the step before (the env has already
    reset or cleared the slot), a close stand-in for the final state.
    """

    def __init__(self, env, prepare: PrepareFn, features: Optional[FeatureFn] = None) -> None:
        self.env = env
        self.prepare = prepare
        self.features = features
        self.obs_np = env.reset()
        B, E = env.num_envs, env.num_agents  # escort slots, or 1 when the payload is the agent
        self.B, self.E, self.N = B, E, B * E
        self.obs_shape = tuple(env.obs_shape)
        self.timing = {"env_s": 0.0, "policy_s": 0.0}
        """Seconds spent in ``env.step`` and in the behaviour during the last ``collect``."""

    def _extra(self) -> Optional[Tensor]:
        if self.features is None:
            return None
        return torch.from_numpy(self.features(self.env).reshape(self.N, -1))

    def collect(self, buf: RolloutBuffer, behaviour: Behaviour, value_fn: ValueFn
                ) -> tuple[int, list[EpisodeRecord], Tensor]:
        """Run ``buf.steps`` env steps. Returns ``(samples, finished episodes, V(last obs) (N,))``."""
        env, N = self.env, self.N
        episodes: list[EpisodeRecord] = []
        samples = 0
        x_t = self.prepare(torch.from_numpy(self.obs_np.reshape((N,) + self.obs_shape)))
        extra_t = self._extra()
        t_env = t_pol = 0.0
        for t in range(buf.steps):
            active = env.active.copy()
            buf.inputs[t].copy_(x_t)
            if buf.extra is not None:
                buf.extra[t].copy_(extra_t)
            idx = torch.from_numpy(active.reshape(N)).nonzero().squeeze(-1)
            c0 = time.perf_counter()
            d = behaviour(buf.inputs[t], idx, None if buf.extra is None else buf.extra[t])
            buf.actions[t], buf.logp[t], buf.values[t] = d.stored, d.logp, d.value
            if buf.labels is not None:
                buf.labels[t] = d.label
            c1 = time.perf_counter()
            self.obs_np, rew, term, trunc, info = env.step(d.executed.numpy().reshape(self.B, self.E, 2))
            c2 = time.perf_counter()
            t_pol += c1 - c0
            t_env += c2 - c1
            # an escort that left mid-episode (active -> inactive, env not done) is a truncation
            valid, dones, truncs = episode_flags(active, env.active, term, trunc, info["done"])
            buf.valid[t] = torch.from_numpy(valid.reshape(N))
            buf.dones[t] = torch.from_numpy(dones.reshape(N))
            buf.truncs[t] = torch.from_numpy(truncs.reshape(N))
            buf.rewards[t] = torch.from_numpy(np.repeat(rew, self.E).astype(np.float32))
            buf.final_values[t].zero_()
            boot = buf.truncs[t]
            if bool(boot.any()):
                bidx = boot.nonzero().squeeze(-1)
                final = torch.from_numpy(info["final_obs"].reshape((N,) + self.obs_shape)[bidx.numpy()])
                fextra = None if buf.extra is None else buf.extra[t][bidx]
                buf.final_values[t, bidx] = value_fn(self.prepare(final), fextra)
            samples += int(valid.sum())
            episodes.extend(info["episodes"])
            x_t = self.prepare(torch.from_numpy(self.obs_np.reshape((N,) + self.obs_shape)))
            extra_t = self._extra()
        self.timing = {"env_s": t_env, "policy_s": t_pol}
        last_idx = torch.from_numpy(env.active.reshape(N).copy()).nonzero().squeeze(-1)
        last_v = torch.zeros(N)
        if last_idx.numel():
            last_v[last_idx] = value_fn(x_t[last_idx], None if extra_t is None else extra_t[last_idx])
        return samples, episodes, last_v


def advantages(buf: RolloutBuffer, last_values: Tensor, gamma: float, lam: float) -> Advantages:
    """GAE over the buffer: ``next_values`` from the next row, ``V(last obs)`` at the end,
    ``V(final obs)`` where truncated (:func:`escort_agent.ppo.next_values_from`)."""
    nv = next_values_from(buf.values, last_values, boot_mask=buf.truncs, boot_values=buf.final_values)
    adv, ret = compute_gae(buf.rewards, buf.values, nv, buf.dones, buf.truncs, gamma, lam, valid=buf.valid)
    return Advantages(adv, ret)


def flat(buf: RolloutBuffer) -> dict[str, Optional[Tensor]]:
    """The buffer's tensors with ``(T, N)`` merged into one sample axis."""
    T, N = buf.inputs.shape[:2]
    out: dict[str, Optional[Tensor]] = {}
    for f in fields(buf):
        v = getattr(buf, f.name)
        out[f.name] = None if v is None else v.reshape((T * N,) + tuple(v.shape[2:]))
    return out


# --------------------------------------------------------------------------- behaviours

class SampleBehaviour:
    """PPO's behaviour: ``a = mean + std * eps`` (unclipped; the env clips the norm), fp32 log-prob
    of ``N(mean, std)``. ``eps`` is white, ``N(0, 1)`` drawn from ``gen`` for the active rows, or
    the next step of ``noise`` (colored streams for all ``N`` rows, :mod:`escort_agent.noise`).
    With a ``teacher`` (kickstarting) also its action at the state as ``label``."""

    def __init__(self, model, gen: torch.Generator, bf16: bool, to_real: Callable[[Tensor], Tensor],
                 teacher=None, collector: Optional["Collector"] = None,
                 noise: Optional[NoiseStreams] = None) -> None:
        self.model, self.gen, self.bf16, self.to_real = model, gen, bf16, to_real
        self.teacher, self.collector, self.noise = teacher, collector, noise

    def __call__(self, x: Tensor, idx: Tensor, extra: Optional[Tensor]) -> Decision:
        N = x.shape[0]
        act, logp, val = torch.zeros((N, 2)), torch.zeros(N), torch.zeros(N)
        eps = None if self.noise is None else self.noise.next()  # every row's stream advances every step
        if idx.numel():
            with torch.no_grad():
                with _autocast(self.bf16):
                    mean, log_std, v = self.model.forward_prepared(x[idx], None if extra is None else extra[idx])
                mean = mean.float()
                if eps is None:
                    eps_idx = torch.randn(mean.shape, generator=self.gen)
                else:
                    eps_idx = eps[idx]
                a = mean + torch.exp(log_std) * eps_idx
                act[idx], logp[idx] = a, gaussian_log_prob(a, mean, log_std)
                val[idx] = self.to_real(v.float())
        label = None
        if self.teacher is not None:
            label = torch.from_numpy(self.teacher(self.collector.obs_np, self.collector.env).reshape(N, 2))
        return Decision(executed=act, stored=act, logp=logp, value=val, label=label)


class DaggerBehaviour:
    """DAgger: execute the teacher's action with probability ``beta``, else the student's mean;
    the stored label is always the teacher's action at the visited state."""

    def __init__(self, model, teacher, collector: Collector, beta: float, gen: torch.Generator, bf16: bool,
                 to_real: Callable[[Tensor], Tensor]) -> None:
        self.model, self.teacher, self.collector = model, teacher, collector
        self.beta, self.gen, self.bf16, self.to_real = beta, gen, bf16, to_real

    def __call__(self, x: Tensor, idx: Tensor, extra: Optional[Tensor]) -> Decision:
        N = x.shape[0]
        label = torch.from_numpy(self.teacher(self.collector.obs_np, self.collector.env).reshape(N, 2))
        student, val = torch.zeros((N, 2)), torch.zeros(N)
        if idx.numel():
            with torch.no_grad():
                with _autocast(self.bf16):
                    mean, _, v = self.model.forward_prepared(x[idx], None if extra is None else extra[idx])
                student[idx] = clip_norm(mean.float(), self.model.max_speed)
                val[idx] = self.to_real(v.float())
        use_teacher = (torch.rand(N, generator=self.gen) < self.beta)[:, None]
        return Decision(executed=torch.where(use_teacher, label, student), stored=label,
                        logp=torch.zeros(N), value=val)


def make_teacher(name: str):
    """The privileged controller that DAgger distils (``train.teacher``), or None."""
    if not name:
        return None
    from escort_sim.baselines import GoalSeeker, Interceptor, StaticFormation

    return {"interceptor": Interceptor, "static": StaticFormation, "goal": GoalSeeker}[name]()


def _autocast(enabled: bool):
    return torch.autocast("cpu", dtype=torch.bfloat16, enabled=enabled)


class LocalRollouts:
    """Rollouts in this process: an env, the learner's own model, a behaviour per phase.

    ``collect(buf, phase, beta)`` -> ``(samples, episodes, V(last obs))``; ``timing`` is the
    last collect's env/inference split. :class:`escort_agent.ray_rollouts.RayRollouts` has the
    same interface with the envs in Ray actors.
    """

    def __init__(self, env, model, *, teacher: str, central_critic: bool, gen: torch.Generator, bf16: bool,
                 ret_norm: Optional[RunningNorm], kickstart: str = "", noise_beta: float = 0.0) -> None:
        from escort_sim.privileged import global_state

        self.model, self.gen, self.bf16, self.ret_norm = model, gen, bf16, ret_norm
        self.teacher = make_teacher(teacher)
        self.kickstart = make_teacher(kickstart)
        self._features = global_state if central_critic else None
        self.collector = Collector(env, model.prepare, features=self._features)
        self.N = self.collector.N
        # colored exploration noise: one stream per row and action component, chunks of one
        # episode's length, kept across collects (and curriculum stages)
        self.noise = (NoiseStreams(self.N, 2, noise_beta, max(2, env.cfg.episode.max_steps), gen)
                      if noise_beta > 0 else None)

    def set_env(self, env) -> None:
        """Roll out in ``env`` from the next collect on (a curriculum stage): episodes running in
        the previous env are dropped unfinished; the slot count must stay the same."""
        collector = Collector(env, self.model.prepare, features=self._features)
        if collector.N != self.N:
            raise ValueError(f"set_env: the new env has {collector.N} agent slots, the rollouts {self.N}")
        self.collector = collector

    @property
    def timing(self) -> dict:
        return self.collector.timing

    def to_real(self, v: Tensor) -> Tensor:
        """Critic output -> return units (identity unless the critic learns normalised returns)."""
        return v if self.ret_norm is None else self.ret_norm.denormalize(v)

    def value(self, x: Tensor, extra: Optional[Tensor]) -> Tensor:
        with torch.no_grad(), _autocast(self.bf16):
            return self.to_real(self.model.value_prepared(x, extra).float())

    def collect(self, buf: RolloutBuffer, phase: str, beta: float) -> tuple[int, list[EpisodeRecord], Tensor]:
        if phase == "distill":
            if self.teacher is None:
                raise ValueError("the distill phase needs a teacher (train.teacher)")
            behaviour: Behaviour = DaggerBehaviour(self.model, self.teacher, self.collector, beta, self.gen,
                                                   self.bf16, self.to_real)
        else:
            behaviour = SampleBehaviour(self.model, self.gen, self.bf16, self.to_real,
                                        teacher=self.kickstart if buf.labels is not None else None,
                                        collector=self.collector, noise=self.noise)
        return self.collector.collect(buf, behaviour, self.value)

    def close(self) -> None:
        pass
