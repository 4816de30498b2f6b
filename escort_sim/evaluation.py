"""Run a controller for a fixed set of episodes, vectorised, without selection bias.

Episode ``j`` (0 <= j < episodes) is seeded from ``(seed, j)`` alone and always runs to its
end, whatever the number of parallel envs: the result depends only on (config, controller,
episodes, seed, hooks).

Hooks (:class:`StepHook`) let an experiment act on the env between steps or read what each
step returned without a second evaluation loop: :mod:`escort_sim.eval_hooks` has a team
schedule (escorts leave/join at fixed steps) and a per-step reward trace.
"""

from __future__ import annotations

import sys
from typing import Callable, Protocol, Sequence

import numpy as np

from .config import SimConfig
from .env import EscortEnv
from .metrics import EpisodeRecord

Controller = Callable[[np.ndarray, EscortEnv], np.ndarray]


class StepHook(Protocol):
    """Called by :func:`run_episodes` around every ``env.step``.

    ``before_step(env)`` runs before the controller sees the observation (it may change the
    team with ``env.add_escort`` / ``env.remove_escort``); ``after_step(env, reward, info)``
    gets the step's (B,) reward and info dict. A hook must not step or reset the env.
    """

    def before_step(self, env: EscortEnv) -> None: ...

    def after_step(self, env: EscortEnv, reward: np.ndarray, info: dict) -> None: ...


def run_episodes(cfg: SimConfig, controller: Controller, episodes: int, seed: int, *,
                 num_envs: int | None = None, progress: bool | None = None,
                 desc: str = "episodes", hooks: Sequence[StepHook] = (),
                 on_episodes: Callable[[int], None] | None = None) -> list[EpisodeRecord]:
    """Run ``episodes`` episodes and return their records sorted by episode id.

    ``on_episodes(n)`` (optional) is told how many episodes finished after each step that
    finished some (an outer progress bar); ``progress`` draws this call's own bar.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    B = min(episodes, num_envs or 256)
    env = EscortEnv(cfg, B, seed, num_episodes=episodes)
    obs = env.reset()
    records: list[EpisodeRecord] = []
    bar = None
    if progress is None:
        progress = sys.stderr.isatty()
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=episodes, desc=desc, unit="ep", file=sys.stderr)
    try:
        while len(records) < episodes:
            for h in hooks:
                h.before_step(env)
            actions = controller(obs, env)
            obs, reward, _, _, info = env.step(actions)
            for h in hooks:
                h.after_step(env, reward, info)
            if info["episodes"]:
                records.extend(info["episodes"])
                if on_episodes is not None:
                    on_episodes(len(info["episodes"]))
                if bar is not None:
                    bar.update(len(info["episodes"]))
                    ok = sum(r.success for r in records)
                    bar.set_postfix(success=f"{ok / len(records):.2f}")
    finally:
        if bar is not None:
            bar.close()
    records.sort(key=lambda r: r.episode_id)
    return records
