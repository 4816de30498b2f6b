"""EscortEnv: the thin stateful shell around the pure kernels.

It owns the state arrays, the per-episode seeding, auto-reset bookkeeping and input
validation; all physics, sensing and resets happen in :mod:`escort_sim.kernels` in one numba
call per step. Shapes (batch first, float32): B envs, E = escorts.max_count slots,
N obstacles, H history, R beams, C = 3 R.

Returned arrays (obs, reward, flags, info arrays) are views of internal buffers that the next
``step``/``reset`` overwrites: copy what you keep.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from . import kernels
from .config import SimConfig
from .metrics import EpisodeRecord, Outcome


@dataclass(frozen=True)
class EnvState:
    """Views of the simulation state (do not write through them)."""

    payload_pos: np.ndarray  # (B, 2)
    payload_start: np.ndarray  # (B, 2)
    payload_dir: np.ndarray  # (B, 2) unit
    payload_radius: np.ndarray  # (B,)
    goal: np.ndarray  # (B, 2)
    escort_pos: np.ndarray  # (B, E, 2)
    escort_vel: np.ndarray  # (B, E, 2)
    active: np.ndarray  # (B, E) bool
    obstacle_pos: np.ndarray  # (B, N, 2)
    obstacle_vel: np.ndarray  # (B, N, 2)
    obstacle_dir: np.ndarray  # (B, N, 2) desired direction, unit
    obstacle_v0: np.ndarray  # (B, N) desired speed
    step: np.ndarray  # (B,) int32
    breach_steps: np.ndarray  # (B,) int32
    outcome: np.ndarray  # (B,) int8 (escort_sim.metrics.Outcome)
    episode_return: np.ndarray  # (B,) float32
    # the payload's velocity needs the config's speed: EscortEnv.payload_vel


class EscortEnv:
    """B parallel Payload Protection Task environments (see docs/architecture.md)."""

    def __init__(self, cfg: SimConfig, num_envs: int, seed: int = 0, *, auto_reset: bool = True,
                 num_episodes: int | None = None, spawn_escorts: bool = True) -> None:
        if not isinstance(cfg, SimConfig):
            raise TypeError(f"cfg must be a SimConfig, got {type(cfg).__name__}")
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        if num_episodes is not None and int(num_episodes) < 0:
            raise ValueError(f"num_episodes must be >= 0 or None, got {num_episodes}")
        if not 0 <= int(seed) < 2**63:
            raise ValueError(f"seed must be in [0, 2**63), got {seed}")
        self.cfg = cfg
        self.num_envs = B = int(num_envs)
        self.seed = int(seed)
        self.auto_reset = bool(auto_reset)
        self.num_episodes = None if num_episodes is None else int(num_episodes)
        self.spawn_escorts = bool(spawn_escorts)
        self.params = kernels.params_from_config(cfg)
        E, N = cfg.escorts.max_count, cfg.obstacles.count
        H, R = cfg.lidar.history, cfg.lidar.n_beams
        self.max_escorts, self.num_obstacles, self.obs_shape = E, N, (H, 3 * R)
        f32 = np.float32
        self._S = (
            np.zeros((B, 2), f32), np.zeros((B, 2), f32), np.zeros((B, 2), f32), np.zeros(B, f32),
            np.zeros((B, 2), f32), np.zeros((B, E, 2), f32), np.zeros((B, E, 2), f32),
            np.zeros((B, E), np.bool_), np.zeros((B, N, 2), f32), np.zeros((B, N, 2), f32),
            np.zeros((B, N, 2), f32), np.zeros((B, N), f32), np.zeros(B, np.int32),
            np.zeros(B, np.int32), np.zeros(B, np.int8), np.zeros(B, f32), np.zeros(B, np.uint64),
            np.zeros((B, E, H, 3 * R), f32), np.full((B, E, 3, R), np.inf, f32),
            np.zeros((B, E), np.bool_),
        )
        S = self._S
        self.state = EnvState(S[0], S[1], S[2], S[3], S[4], S[5], S[6], S[7], S[8], S[9], S[10],
                              S[11], S[12], S[13], S[14], S[15])
        self.obs, self.scans, self.active = S[17], S[18], S[7]
        self.episode_ids = np.arange(B, dtype=np.int64)
        self.idle = np.zeros(B, np.bool_)
        self._team = np.zeros((B, E), np.bool_)
        if self.spawn_escorts:
            self._team[:, : cfg.escorts.count] = True
        # step outputs
        self._reward = np.zeros(B, f32)
        self._terminated = np.zeros(B, np.bool_)
        self._truncated = np.zeros(B, np.bool_)
        self._done = np.zeros(B, np.bool_)
        self._final_obs = np.zeros((B, E, H, 3 * R), f32)
        self._final_active = np.zeros((B, E), np.bool_)
        self._left = np.zeros((B, E), np.bool_)
        self._ep_outcome = np.zeros(B, np.int8)
        self._ep_length = np.zeros(B, np.int32)
        self._ep_breach = np.zeros(B, np.int32)
        self._ep_return = np.zeros(B, f32)
        self._ep_escorts = np.zeros(B, np.int32)
        self.rejected_actions = 0
        """Count of escort actions that were non-finite and replaced by zero."""
        self._needs_reset = True

    # ------------------------------------------------------------------ lifecycle
    def reset(self) -> np.ndarray:
        """Start episodes 0..B-1 (env b runs episodes b, b+B, ...); returns obs (B, E, H, C)."""
        B = self.num_envs
        self.episode_ids[:] = np.arange(B)
        self.idle[:] = False
        if self.num_episodes is not None:
            self.idle[:] = self.episode_ids >= self.num_episodes
        kernels.reset_kernel(~self.idle, self._team, np.uint64(self.seed), self.episode_ids,
                             self._S, self.params)
        self._needs_reset = False
        return self.obs

    def reset_with_team(self, slots: Sequence[int], env_index: int = 0) -> np.ndarray:
        """Restart the current episode of one env, spawning exactly ``slots`` in slot order
        from the episode RNG (the ROS simulator uses this to match the vectorised env)."""
        b = self._check_env(env_index)
        team = np.zeros_like(self._team)
        for slot in slots:
            team[b, self._check_slot(slot)] = True
        mask = np.zeros(self.num_envs, np.bool_)
        mask[b] = True
        self.idle[b] = False
        kernels.reset_kernel(mask, team, np.uint64(self.seed), self.episode_ids, self._S, self.params)
        self._needs_reset = False
        return self.obs

    def start_next_episode(self, env_index: int = 0) -> bool:
        """With ``auto_reset=False``: start env b's next episode (id + B) once the caller has
        read the final state of the one that ended. The team is the config's (``spawn_escorts``)
        or the slots active now. Returns False if ``num_episodes`` is exhausted (env stays idle)."""
        b = self._check_env(env_index)
        nxt = int(self.episode_ids[b]) + self.num_envs
        if self.num_episodes is not None and nxt >= self.num_episodes:
            self.idle[b] = True
            return False
        self.episode_ids[b] = nxt
        team = self._team.copy() if self.spawn_escorts else self.active.copy()
        mask = np.zeros(self.num_envs, np.bool_)
        mask[b] = True
        self.idle[b] = False
        kernels.reset_kernel(mask, team, np.uint64(self.seed), self.episode_ids, self._S, self.params)
        return True

    def step(self, actions: np.ndarray):
        """Advance every non-idle env one control period.

        actions: (B, E, 2) world-frame velocities in m/s (norm clipped to escorts.max_speed;
        non-finite entries become 0 and are counted in ``rejected_actions``).
        Returns (obs, reward, terminated, truncated, info) — see docs/architecture.md.
        """
        if self._needs_reset:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(actions)
        expect = (self.num_envs, self.max_escorts, 2)
        if a.shape != expect:
            raise ValueError(f"actions must have shape (B, E, 2) = {expect}, got {a.shape}")
        a = np.ascontiguousarray(a, dtype=np.float32)
        bad = ~np.isfinite(a).all(axis=-1)
        if bad.any():
            bad &= self.active
            self.rejected_actions += int(bad.sum())
            a = a.copy()
            a[~np.isfinite(a)] = 0.0
            a[bad] = 0.0
        prev_ids = self.episode_ids.copy()
        kernels.step_kernel(
            a, ~self.idle, self.auto_reset, np.uint64(self.seed), self.episode_ids,
            -1 if self.num_episodes is None else self.num_episodes, self._team, not self.spawn_escorts,
            self._S, self.params, self._reward, self._terminated, self._truncated, self._done,
            self.idle, self._final_obs, self._final_active, self._left, self._ep_outcome,
            self._ep_length, self._ep_breach, self._ep_return, self._ep_escorts)
        episodes = []
        for b in np.flatnonzero(self._done):
            code = Outcome(int(self._ep_outcome[b]))
            episodes.append(EpisodeRecord(
                episode_id=int(prev_ids[b]), success=code is Outcome.GOAL, outcome=code.label,
                length=int(self._ep_length[b]),
                breach_time=100.0 * int(self._ep_breach[b]) / int(self._ep_length[b]),
                return_=float(self._ep_return[b]), n_escorts=int(self._ep_escorts[b])))
        if not self.auto_reset and self._done.any():
            self.idle |= self._done
        info = {
            "done": self._done, "final_obs": self._final_obs, "final_active": self._final_active,
            "left": self._left, "episodes": episodes, "episode_ids": prev_ids,
        }
        return self.obs, self._reward, self._terminated, self._truncated, info

    # ------------------------------------------------------------------ team changes
    def add_escort(self, env_index: int, slot: int) -> bool:
        """Spawn escort ``slot`` mid-episode (2.5-3.5 m from the payload, overlap-free).
        Returns False if the slot is already active."""
        b, k = self._check_env(env_index), self._check_slot(slot)
        if self.active[b, k]:
            return False
        S, P = self._S, self.params
        kernels.spawn_escort(b, k, S[0], S[5], S[6], S[7], S[8], S[16], P)
        S[19][b, k] = True
        kernels.sense_one(b, k, S, P)
        return True

    def remove_escort(self, env_index: int, slot: int) -> bool:
        """Remove escort ``slot``; returns False if it was not active."""
        b, k = self._check_env(env_index), self._check_slot(slot)
        if not self.active[b, k]:
            return False
        kernels.clear_slot(b, k, self._S)
        return True

    # ------------------------------------------------------------------ helpers
    @property
    def payload_vel(self) -> np.ndarray:
        """(B, 2) payload velocity (constant along its line until it arrives)."""
        moving = (self.state.step < self.cfg.steps_to_goal)[:, None]
        return np.where(moving, self.state.payload_dir * np.float32(self.cfg.payload.speed), 0.0).astype(np.float32)

    def _check_env(self, b: int) -> int:
        if not 0 <= int(b) < self.num_envs:
            raise IndexError(f"env_index {b} out of range [0, {self.num_envs})")
        return int(b)

    def _check_slot(self, k: int) -> int:
        if not 0 <= int(k) < self.max_escorts:
            raise IndexError(f"escort slot {k} out of range [0, escorts.max_count={self.max_escorts})")
        return int(k)
