"""``EscortTeamEnv``: one world as a ``gymnasium.Env``, the whole team as one agent.

Observation ``Box(0, 1, (E, H, 3 R))`` (every slot's observation; zeros for empty slots),
action ``Box(-v, v, (E, 2))`` (rows of empty slots are ignored), reward: the team reward,
``info["active"]`` (E,) bool. For centralised controllers and single-agent libraries (SB3);
multi-agent training wants :class:`escort_rl.vector.EscortVectorEnv` or
:class:`escort_rl.parallel.EscortParallelEnv`. Passes ``gymnasium.utils.env_checker.check_env``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from escort_sim.config import SimConfig
from escort_rl.spaces import action_space, check_config, episode_info, make_config, observation_space
from escort_rl.world import EpisodeSequence


class EscortTeamEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, cfg: SimConfig | None = None, seed: int = 0) -> None:
        self.cfg = check_config(cfg if cfg is not None else make_config())
        E = self.cfg.escorts.max_count
        one_obs, one_act = observation_space(self.cfg), action_space(self.cfg)
        self.observation_space = spaces.Box(0.0, 1.0, (E, *one_obs.shape), np.float32)
        self.action_space = spaces.Box(float(one_act.low[0]), float(one_act.high[0]), (E, 2), np.float32)
        self.render_mode = None
        self.world = EpisodeSequence(self.cfg, seed)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        obs = self.world.reset(seed)
        env = self.world.env
        return obs.copy(), {"active": env.active[0].copy(), "episode_id": self.world.episode_id}

    def step(self, action):
        a = np.asarray(action, dtype=np.float32)
        if a.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {a.shape}")
        obs, reward, terminated, truncated, info = self.world.step(a)
        out = {"active": self.world.env.active[0].copy(), "left": info["left"][0].copy(),
               "episode_id": self.world.episode_id}
        if info["episodes"]:
            out["episode"] = episode_info(info["episodes"][0])
        return obs[0].copy(), float(reward[0]), bool(terminated[0]), bool(truncated[0]), out
