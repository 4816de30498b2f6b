"""Rollouts in Ray actors, for training on more than one core or machine (``escort-train --ray``).

The learner stays local: each update it broadcasts the network's weights (one ``ray.put``), every
:class:`RolloutWorker` actor runs :class:`~escort_agent.rollout.LocalRollouts` on its own
:class:`~escort_sim.env.EscortEnv` of ``num_envs / workers`` envs, and the learner writes the
returned rows into its buffer in env order. Worker ``w`` owns the global envs
``[w * Bw, (w + 1) * Bw)`` and env ``g`` runs episodes ``g, g + B, g + 2B, ...`` (B = num_envs),
exactly the episodes of a single-process run: the same seed gives the same episodes whatever the
number of workers (episodes are seeded by (seed, index)). Action noise comes from a generator per
worker, so sampled trajectories do differ with the worker count.

Ray's own cluster is used, not a hand-made one: ``address="local"`` starts a Ray instance on this
machine (``ray.init(num_cpus=...)``); ``"auto"`` or ``"HOST:PORT"`` joins one started with
``ray start --head`` (other machines: ``ray start --address HOST:PORT``). docs/training.md has a
multi-node walk-through.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import fields
from typing import Any, Optional

import torch

from escort_sim.config import ConfigError, SimConfig, from_dict, to_dict
from escort_sim.metrics import EpisodeRecord

from .ppo import RunningNorm
from .rollout import LocalRollouts, RolloutBuffer
from .train_config import TrainConfig


def worker_envs(num_envs: int, workers: int) -> list[tuple[int, int]]:
    """``[(first_env, count), ...]``: ``num_envs`` split into ``workers`` contiguous blocks."""
    if not 1 <= workers <= num_envs:
        raise ConfigError(f"train.ray_workers={workers} is invalid: expected 1 .. train.num_envs={num_envs}")
    base, extra = divmod(num_envs, workers)
    out, first = [], 0
    for w in range(workers):
        n = base + (1 if w < extra else 0)
        out.append((first, n))
        first += n
    return out


class RolloutWorker:
    """One Ray actor's state: an env block, a CPU copy of the network, a rollout buffer."""

    def __init__(self, sim: dict, tc: dict, arch: str, model_kwargs: dict, env_seed: int, first_env: int,
                 count: int, total_envs: int) -> None:
        from escort_sim.env import EscortEnv

        from .model import build_model
        from .threads import set_threads

        set_threads(1)
        self.sim = from_dict(sim, SimConfig)
        self.tc = from_dict(tc, TrainConfig)
        self.model = build_model(arch, **model_kwargs)
        self.ret_norm = RunningNorm() if self.tc.norm_value else None
        env = EscortEnv(self.sim, count, seed=env_seed, first_episode=first_env, episode_stride=total_envs)
        self.gen = torch.Generator().manual_seed(self.tc.seed * 1_000_003 + first_env)
        self.rollouts = LocalRollouts(env, self.model, teacher=self.tc.teacher, central_critic=self.tc.central_critic,
                                      gen=self.gen, bf16=self.tc.bf16, ret_norm=self.ret_norm,
                                      noise_beta=self.tc.noise_beta)
        extra_dim = self.model.critic_extra_dim
        self.buf = RolloutBuffer.allocate(self.tc.rollout_steps, self.rollouts.N, self.model.input_shape, extra_dim)

    def collect(self, weights: dict, ret_norm: Optional[dict], phase: str, beta: float) -> dict[str, Any]:
        self.model.load_state_dict(weights)
        if self.ret_norm is not None and ret_norm is not None:
            self.ret_norm.load_state_dict(ret_norm)
        samples, episodes, last_v = self.rollouts.collect(self.buf, phase, beta)
        arrays = {f.name: getattr(self.buf, f.name).numpy() for f in fields(self.buf)
                  if getattr(self.buf, f.name) is not None}
        return {"arrays": arrays, "samples": samples, "episodes": [dataclasses.asdict(e) for e in episodes],
                "last_v": last_v.numpy(), "timing": dict(self.rollouts.timing), "pid": os.getpid()}


class RayRollouts:
    """:class:`~escort_agent.rollout.LocalRollouts`' interface with the envs in Ray actors."""

    def __init__(self, sim: SimConfig, tc: TrainConfig, model, env_seed: int, ret_norm: Optional[RunningNorm],
                 *, address: str = "local") -> None:
        try:
            import ray
        except ImportError as exc:  # pragma: no cover - ray is pinned in requirements.txt
            raise ConfigError(f"--ray needs the ray package ({exc})") from None
        self.ray = ray
        self.model, self.ret_norm = model, ret_norm
        blocks = worker_envs(tc.num_envs, tc.ray_workers)
        self._owns_ray = not ray.is_initialized()
        if self._owns_ray:
            kw = dict(include_dashboard=False, log_to_driver=False, configure_logging=False)
            if address == "local":
                ray.init(num_cpus=tc.ray_workers, **kw)
            else:
                ray.init(address=address, **kw)
        actor_cls = ray.remote(num_cpus=1)(RolloutWorker)
        self.E = sim.escorts.max_count
        self.blocks = blocks
        self.workers = [actor_cls.remote(to_dict(sim), dataclasses.asdict(tc), model.arch, dict(model.kwargs),
                                         env_seed, first, n, tc.num_envs) for first, n in blocks]
        self.N = tc.num_envs * self.E
        self.timing = {"env_s": 0.0, "policy_s": 0.0}

    def collect(self, buf: RolloutBuffer, phase: str, beta: float) -> tuple[int, list[EpisodeRecord], torch.Tensor]:
        ray = self.ray
        weights = ray.put({k: v.detach().clone() for k, v in self.model.state_dict().items()})
        norm = None if self.ret_norm is None else self.ret_norm.state_dict()
        results = ray.get([w.collect.remote(weights, norm, phase, beta) for w in self.workers])
        samples, episodes = 0, []
        last_v = torch.zeros(self.N)
        env_s = pol_s = 0.0
        for (first, n), res in zip(self.blocks, results):
            rows = slice(first * self.E, (first + n) * self.E)
            for name, arr in res["arrays"].items():
                getattr(buf, name).numpy()[:, rows] = arr   # one copy, into the buffer's memory
            last_v.numpy()[rows] = res["last_v"]
            samples += res["samples"]
            episodes.extend(EpisodeRecord(**e) for e in res["episodes"])
            env_s = max(env_s, res["timing"]["env_s"])
            pol_s = max(pol_s, res["timing"]["policy_s"])
        episodes.sort(key=lambda r: r.episode_id)
        self.timing = {"env_s": env_s, "policy_s": pol_s}
        return samples, episodes, last_v

    def close(self) -> None:
        for w in self.workers:
            self.ray.kill(w)
        self.workers = []
        if self._owns_ray and self.ray.is_initialized():
            self.ray.shutdown()
