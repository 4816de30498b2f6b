"""One :class:`EscortEnv` world without auto-reset, as the single-world adapters use it."""

from __future__ import annotations

import numpy as np

from escort_sim.config import SimConfig
from escort_sim.env import EscortEnv
from escort_rl.spaces import check_seed


class EpisodeSequence:
    """Episodes ``(seed, 0), (seed, 1), ...`` of one world, the same episodes ``escort-eval
    --seed seed`` runs: ``reset(seed)`` starts over at episode 0 of that seed, ``reset()``
    starts the next episode (the first call: episode 0 of the constructor's seed)."""

    def __init__(self, cfg: SimConfig, seed: int = 0) -> None:
        self.cfg = cfg
        self.seed = check_seed(seed)
        self.env: EscortEnv | None = None
        self.running = False

    def reset(self, seed: int | None = None) -> np.ndarray:
        """Start an episode; returns the world's observation (E, H, C) (a view)."""
        if seed is not None or self.env is None:
            self.seed = check_seed(self.seed if seed is None else seed)
            self.env = EscortEnv(self.cfg, 1, self.seed, auto_reset=False)
            obs = self.env.reset()
        else:
            self.env.start_next_episode(0)
            obs = self.env.obs
        self.running = True
        return obs[0]

    def step(self, actions: np.ndarray):
        """actions (E, 2); the engine's step outputs for world 0. Ends ``running`` when done."""
        if not self.running:
            raise RuntimeError("the episode has ended (or never started): call reset() first")
        obs, reward, terminated, truncated, info = self.env.step(actions[None])
        if info["done"][0]:
            self.running = False
        return obs, reward, terminated, truncated, info

    @property
    def episode_id(self) -> int:
        return int(self.env.episode_ids[0])
