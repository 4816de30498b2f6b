"""``EscortVectorEnv``: a Gymnasium ``VectorEnv`` over one batched :class:`EscortEnv`.

Sub-environment ``i = b * E + k`` is escort slot ``k`` of world ``b`` (``B`` worlds,
``E = escorts.max_count`` slots, ``num_envs = B * E``): the layout of shared-parameter
multi-agent PPO, where every escort's transition is one sample. Each step is one numba call for
all worlds; the adapter only reshapes (views) and repeats the team flags over the slots.

Per sub-environment, each step:

* observation ``(H, 3 R)`` float32 in [0, 1] (zeros while the slot holds no escort);
* reward: the team reward of its world (the paper rewards every escort with the same global
  reward), 0 while the slot is empty;
* terminated: the world's episode ended by goal or collision; truncated: by the time limit,
  or this escort left the team (``escorts.churn_prob``);
* autoreset: ``AutoresetMode.SAME_STEP``, as in the engine: a finished world returns its next
  episode's first observation; the last one is ``infos["final_obs"][i]`` (an object array,
  None elsewhere) where ``infos["_final_obs"][i]``, exactly as Gymnasium's own vector envs do;
* ``infos["active"]`` (num_envs,) bool: the slot held an escort during the step (mask the
  samples of empty slots out of the loss); ``infos["episode"]``: a dict of per-sub-environment
  arrays (``r`` team return, ``l`` length, ``success``, ``breach_time``) where
  ``infos["_episode"]``, for worlds whose episode ended this step.

Determinism: episode ``j`` of seed ``s`` is seeded by ``(s, j)`` alone, as in :class:`EscortEnv`
(world ``b`` runs episodes ``b, b + B, ...``): ``reset(seed=s)`` restarts from episode 0.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from escort_sim.config import SimConfig
from escort_sim.env import EscortEnv
from escort_rl.spaces import action_space, check_config, check_seed, make_config, observation_space


class EscortVectorEnv(VectorEnv):
    """``num_worlds`` batched worlds x ``escorts.max_count`` slots = ``num_envs`` sub-environments."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(self, cfg: SimConfig | None = None, num_worlds: int = 64, seed: int = 0, *,
                 copy: bool = True) -> None:
        self.cfg = check_config(cfg if cfg is not None else make_config())
        if isinstance(num_worlds, bool) or int(num_worlds) < 1:
            raise ValueError(f"num_worlds must be an integer >= 1, got {num_worlds!r}")
        self.num_worlds = int(num_worlds)
        self.max_escorts = E = self.cfg.escorts.max_count
        self.num_envs = self.num_worlds * E
        self.copy = bool(copy)
        self.single_observation_space = observation_space(self.cfg)
        self.single_action_space = action_space(self.cfg)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.render_mode = None
        self._seed = check_seed(seed)
        self.env = EscortEnv(self.cfg, self.num_worlds, self._seed)

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start episodes ``0 .. B-1`` (of ``seed``, or the last seed given)."""
        if seed is not None:
            if isinstance(seed, (list, tuple, np.ndarray)):
                raise ValueError("EscortVectorEnv takes one integer seed (episode j is seeded by (seed, j)), "
                                 f"not a list of {len(seed)} seeds")
            self._seed = check_seed(seed)
            self.env = EscortEnv(self.cfg, self.num_worlds, self._seed)
            self._np_random, self._np_random_seed = np.random.default_rng(self._seed), self._seed
            self.action_space.seed(self._seed)
        obs = self.env.reset()
        return self._flat_obs(obs), {"active": self.env.active.reshape(-1).copy()}

    def step(self, actions):
        """actions: (num_envs, 2) float32 velocities in m/s (rows of empty slots are ignored)."""
        a = np.asarray(actions, dtype=np.float32)
        if a.shape != (self.num_envs, 2):
            raise ValueError(f"actions must have shape (num_envs, 2) = ({self.num_envs}, 2), got {a.shape}")
        B, E = self.num_worlds, self.max_escorts
        was_active = self.env.active.copy()  # who acted this step (churn may change it)
        obs, reward, terminated, truncated, info = self.env.step(a.reshape(B, E, 2))
        done, left = info["done"], info["left"]
        acted = (was_active | left).reshape(-1)
        rew = np.where(acted, np.repeat(reward, E), np.float32(0)).astype(np.float32)
        term = np.repeat(terminated, E) & acted
        trunc = (np.repeat(truncated, E) | left.reshape(-1)) & acted
        infos: dict[str, Any] = {"active": acted}
        ended = (np.repeat(done, E) & acted) | left.reshape(-1)
        if ended.any():
            flat_final = info["final_obs"].reshape(self.num_envs, *obs.shape[2:])
            final = np.full(self.num_envs, None, dtype=object)  # Gymnasium's layout: None where not ended
            for i in np.flatnonzero(ended):
                final[i] = flat_final[i].copy()
            infos["final_obs"], infos["_final_obs"] = final, ended
        if info["episodes"]:
            infos.update(self._episode_infos(info["episodes"], info["episode_ids"], done))
        return self._flat_obs(obs), rew, term, trunc, infos

    def close_extras(self, **kwargs: Any) -> None:
        pass

    # ------------------------------------------------------------------ helpers
    def _flat_obs(self, obs: np.ndarray) -> np.ndarray:
        flat = obs.reshape(self.num_envs, *obs.shape[2:])  # (B, E, H, C) -> (B*E, H, C), a view
        return flat.copy() if self.copy else flat

    def _episode_infos(self, records, episode_ids, done) -> dict[str, Any]:
        E = self.max_escorts
        r = np.zeros(self.num_envs, np.float32)
        length = np.zeros(self.num_envs, np.int32)
        success = np.zeros(self.num_envs, bool)
        breach = np.zeros(self.num_envs, np.float32)
        mask = np.zeros(self.num_envs, bool)
        world_of = {int(episode_ids[b]): b for b in np.flatnonzero(done)}
        for rec in records:
            b = world_of[rec.episode_id]
            sl = slice(b * E, (b + 1) * E)
            r[sl], length[sl], success[sl], breach[sl], mask[sl] = \
                rec.return_, rec.length, rec.success, rec.breach_time, True
        return {"episode": {"r": r, "l": length, "success": success, "breach_time": breach,
                            "_r": mask, "_l": mask, "_success": mask, "_breach_time": mask},
                "_episode": mask}
