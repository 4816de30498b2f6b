"""Run a controller for a fixed set of episodes, vectorised, without selection bias.

Episode ``j`` (0 <= j < episodes) is seeded from ``(seed, j)`` alone and always runs to its
end, whatever the number of parallel envs: the result depends only on (config, controller,
episodes, seed).
"""

from __future__ import annotations

import sys
from typing import Callable

import numpy as np

from .config import SimConfig
from .env import EscortEnv
from .metrics import EpisodeRecord

Controller = Callable[[np.ndarray, EscortEnv], np.ndarray]


def run_episodes(cfg: SimConfig, controller: Controller, episodes: int, seed: int, *,
                 num_envs: int | None = None, progress: bool | None = None,
                 desc: str = "episodes") -> list[EpisodeRecord]:
    """Run ``episodes`` episodes and return their records sorted by episode id."""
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
            actions = controller(obs, env)
            obs, _, _, _, info = env.step(actions)
            if info["episodes"]:
                records.extend(info["episodes"])
                if bar is not None:
                    bar.update(len(info["episodes"]))
                    ok = sum(r.success for r in records)
                    bar.set_postfix(success=f"{ok / len(records):.2f}")
    finally:
        if bar is not None:
            bar.close()
    records.sort(key=lambda r: r.episode_id)
    return records
