"""EscortEnv: the thin stateful shell around the pure kernels.

It owns the state arrays (:class:`escort_sim.state.EnvState`, also ``env.state``), the
per-episode seeding, auto-reset bookkeeping (:class:`~escort_sim.state.Schedule`) and input
validation; all physics, sensing and resets happen in :mod:`escort_sim.kernels` in one numba
call per step. Shapes (batch first, float32): B envs, E = escorts.max_count slots,
N obstacles, H history, R beams, C = 3 R.

Returned arrays (obs, reward, flags, info arrays) are views of internal buffers that the next
``step``/``reset`` overwrites: copy what you keep.
"""

from __future__ import annotations

from typing import Sequence

import numba as nb
import numpy as np

from . import kernels
from .config import SimConfig
from .metrics import EpisodeRecord, Outcome
from .state import EnvState, Schedule, new_outputs, new_state

PARALLEL_MIN_ENVS = 8
"""From this many envs ``step`` runs the ``prange`` kernel even on one numba thread; below it, on
one thread, and for one env always, the serial twin (the same results to the bit). The parallel
launch costs ~10 us a call, most of a B = 1 step, but numba compiles a ``prange`` body into
faster code than the serial loop even with the same error model: at B = 64 on one thread 13.4
against 15.9 us per env-step at 10 obstacles, 36.4 against 38.4 at 50 (``bench/step_profile.py``;
docs/performance.md)."""

__all__ = ["EnvState", "EscortEnv"]


class EscortEnv:
    """B parallel Payload Protection Task environments (see docs/architecture.md)."""

    def __init__(self, cfg: SimConfig, num_envs: int, seed: int = 0, *, auto_reset: bool = True,
                 num_episodes: int | None = None, spawn_escorts: bool = True, first_episode: int = 0,
                 episode_stride: int | None = None) -> None:
        """``first_episode``/``episode_stride``: this env is one block of a larger run (a Ray
        rollout worker): env b runs episodes ``first_episode + b + k * episode_stride`` (stride
        default B), so blocks of a B'-env run with ``episode_stride=B'`` run its episodes."""
        if not isinstance(cfg, SimConfig):
            raise TypeError(f"cfg must be a SimConfig, got {type(cfg).__name__}")
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        if num_episodes is not None and int(num_episodes) < 0:
            raise ValueError(f"num_episodes must be >= 0 or None, got {num_episodes}")
        if not 0 <= int(seed) < 2**63:
            raise ValueError(f"seed must be in [0, 2**63), got {seed}")
        if int(first_episode) < 0:
            raise ValueError(f"first_episode must be >= 0, got {first_episode}")
        stride = int(num_envs) if episode_stride is None else int(episode_stride)
        if stride < int(num_envs):
            raise ValueError(f"episode_stride must be >= num_envs={num_envs} (else two envs would run the same "
                             f"episode), got {episode_stride}")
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
        self.state: EnvState = new_state(B, E, N, H, R)
        """The simulation state (the kernels' own arrays: copy what you keep)."""
        self.payload_agent = cfg.payload.control == "policy"
        """The payload drives itself and is the env's one agent (docs/model.md)."""
        self.num_agents = 1 if self.payload_agent else E
        """Agents per env, the second axis of ``obs``, ``active`` and the actions: the escort
        slots, or 1 (the payload) with ``payload.control = "policy"``."""
        if self.payload_agent:
            S = self.state
            self.obs, self.scans = S.payload_obs[:, None], S.payload_scans[:, None]
            self.active = np.ones((B, 1), np.bool_)
            self._escort_actions = np.zeros((B, E, 2), np.float32)
        else:
            self.obs, self.scans, self.active = self.state.obs, self.state.scans, self.state.active
        self.first_episode, self.episode_stride = int(first_episode), stride
        self.episode_ids = self.first_episode + np.arange(B, dtype=np.int64)
        self.idle = np.zeros(B, np.bool_)
        team = np.zeros((B, E), np.bool_)
        if self.spawn_escorts:
            team[:, : cfg.escorts.count] = True
        self._sched = Schedule(seed=np.uint64(self.seed),
                               num_episodes=-1 if self.num_episodes is None else self.num_episodes,
                               auto_reset=self.auto_reset, respawn_team=not self.spawn_escorts,
                               episode_ids=self.episode_ids, idle=self.idle, team=team, episode_stride=stride)
        self._out = new_outputs(B, E, H, R)
        self.rejected_actions = 0
        """Count of escort actions that were non-finite and replaced by zero."""
        self._needs_reset = True

    # ------------------------------------------------------------------ lifecycle
    def reset(self) -> np.ndarray:
        """Start episodes f..f+B-1 (env b runs episodes f+b, f+b+S, ...; f = first_episode, S =
        episode_stride, default 0 and B); returns obs (B, E, H, C)."""
        B = self.num_envs
        self.episode_ids[:] = self.first_episode + np.arange(B)
        self.idle[:] = False
        if self.num_episodes is not None:
            self.idle[:] = self.episode_ids >= self.num_episodes
        kernels.reset_kernel(~self.idle, self.state, self.params, self._sched)
        self._needs_reset = False
        return self.obs

    def reset_with_team(self, slots: Sequence[int], env_index: int = 0) -> np.ndarray:
        """Restart the current episode of one env, spawning exactly ``slots`` in slot order
        from the episode RNG (the ROS simulator uses this to match the vectorised env)."""
        b = self._check_env(env_index)
        team = np.zeros_like(self._sched.team)
        for slot in slots:
            team[b, self._check_slot(slot)] = True
        mask = np.zeros(self.num_envs, np.bool_)
        mask[b] = True
        self.idle[b] = False
        kernels.reset_kernel(mask, self.state, self.params, self._sched._replace(team=team))
        self._needs_reset = False
        return self.obs

    def start_next_episode(self, env_index: int = 0) -> bool:
        """With ``auto_reset=False``: start env b's next episode (id + episode_stride) once the caller has
        read the final state of the one that ended. The team is the config's (``spawn_escorts``)
        or the slots active now. Returns False if ``num_episodes`` is exhausted (env stays idle)."""
        b = self._check_env(env_index)
        nxt = int(self.episode_ids[b]) + self.episode_stride
        if self.num_episodes is not None and nxt >= self.num_episodes:
            self.idle[b] = True
            return False
        self.episode_ids[b] = nxt
        team = self._sched.team.copy() if self.spawn_escorts else self.active.copy()
        mask = np.zeros(self.num_envs, np.bool_)
        mask[b] = True
        self.idle[b] = False
        kernels.reset_kernel(mask, self.state, self.params, self._sched._replace(team=team))
        return True

    def step(self, actions: np.ndarray):
        """Advance every non-idle env one control period.

        actions: (B, A, 2) world-frame velocities in m/s of the ``A = num_agents`` agents (norm
        clipped to escorts.max_speed, or payload.speed for the payload agent; non-finite entries
        become 0 and are counted in ``rejected_actions``).
        Returns (obs, reward, terminated, truncated, info) — see docs/architecture.md.
        """
        if self._needs_reset:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(actions)
        expect = (self.num_envs, self.num_agents, 2)
        if a.shape != expect:
            raise ValueError(f"actions must have shape (B, {'1' if self.payload_agent else 'E'}, 2) = {expect}, "
                             f"got {a.shape}")
        a = np.ascontiguousarray(a, dtype=np.float32)
        bad = ~np.isfinite(a).all(axis=-1)
        if bad.any():
            bad &= self.active
            self.rejected_actions += int(bad.sum())
            a = a.copy()
            a[~np.isfinite(a)] = 0.0
            a[bad] = 0.0
        if self.payload_agent:  # the command goes into the state; escort slots are empty
            self.state.payload_vel[:] = a[:, 0]
            a = self._escort_actions
        prev_ids = self.episode_ids.copy()
        serial = self.num_envs == 1 or (self.num_envs < PARALLEL_MIN_ENVS and nb.get_num_threads() == 1)
        kernel = kernels.step_kernel_serial if serial else kernels.step_kernel
        kernel(a, self.state, self.params, self._sched, self._out)
        out = self._out
        episodes = []
        for b in np.flatnonzero(out.done):
            code = Outcome(int(out.ep_outcome[b]))
            episodes.append(EpisodeRecord(
                episode_id=int(prev_ids[b]), success=code is Outcome.GOAL, outcome=code.label,
                length=int(out.ep_length[b]),
                breach_time=100.0 * int(out.ep_breach[b]) / int(out.ep_length[b]),
                return_=float(out.ep_return[b]), n_escorts=int(out.ep_escorts[b])))
        if not self.auto_reset and out.done.any():
            self.idle |= out.done
        info = {
            "done": out.done, "final_obs": out.final_obs, "final_active": out.final_active,
            "left": out.left, "episodes": episodes, "episode_ids": prev_ids,
        }
        if self.payload_agent:
            info.update(final_obs=out.final_payload_obs[:, None], final_active=self.active,
                        left=np.zeros((self.num_envs, 1), np.bool_))
        return self.obs, out.reward, out.terminated, out.truncated, info

    # ------------------------------------------------------------------ team changes
    def add_escort(self, env_index: int, slot: int) -> bool:
        """Spawn escort ``slot`` mid-episode (2.5-3.5 m from the payload, overlap-free).
        Returns False if the slot is already active."""
        if self.payload_agent:
            raise RuntimeError("payload.control='policy': the payload is the only agent, escorts cannot join")
        b, k = self._check_env(env_index), self._check_slot(slot)
        if self.active[b, k]:
            return False
        kernels.spawn_escort(b, k, self.state, self.params)
        self.state.fresh[b, k] = True
        kernels.sense_one(b, k, self.state, self.params)
        return True

    def remove_escort(self, env_index: int, slot: int) -> bool:
        """Remove escort ``slot``; returns False if it was not active."""
        b, k = self._check_env(env_index), self._check_slot(slot)
        if not self.active[b, k]:
            return False
        kernels.clear_slot(b, k, self.state)
        return True

    # ------------------------------------------------------------------ helpers
    @property
    def payload_vel(self) -> np.ndarray:
        """(B, 2) payload velocity (constant along its line until it arrives; the last period's
        when it drives itself)."""
        if self.payload_agent:
            return self.state.payload_vel.copy()
        moving = (self.state.step < self.cfg.steps_to_goal)[:, None]
        return np.where(moving, self.state.payload_dir * np.float32(self.cfg.payload.speed), 0.0).astype(np.float32)

    def payload_vel_of(self, b: int) -> np.ndarray:
        """(2,) env ``b``'s payload velocity: ``payload_vel[b]`` without computing every env's
        (the simulator node publishes env 0's every step)."""
        st = self.state
        if self.payload_agent:
            return st.payload_vel[b].copy()
        if st.step[b] < self.cfg.steps_to_goal:
            return st.payload_dir[b] * np.float32(self.cfg.payload.speed)
        return np.zeros(2, np.float32)

    def _check_env(self, b: int) -> int:
        if not 0 <= int(b) < self.num_envs:
            raise IndexError(f"env_index {b} out of range [0, {self.num_envs})")
        return int(b)

    def _check_slot(self, k: int) -> int:
        if not 0 <= int(k) < self.max_escorts:
            raise IndexError(f"escort slot {k} out of range [0, escorts.max_count={self.max_escorts})")
        return int(k)
