"""The named structures the numba kernels share with :class:`escort_sim.env.EscortEnv`.

``EnvState`` is the simulation state of B envs, ``StepOutputs`` the per-step results the
step kernel writes, ``Schedule`` the episode bookkeeping (which episode each env runs, which
are idle, the team to spawn). All three are ``NamedTuple``s of arrays (and, for ``Schedule``,
a few scalars): numba passes them to kernels as typed tuples and compiles attribute access to
a field load, so kernels read ``S.escort_pos`` instead of a position in a tuple. The arrays
are owned by the env; kernels write into them in place.

Shapes (batch first): B envs, E = escorts.max_count slots, N obstacles, H = lidar.history,
R = lidar.n_beams, C = 3 R.

numba caveat (0.68.1, measured): a write through a NamedTuple attribute *directly inside a
``prange`` body* (``S.step[b] += 1``) is silently dropped. Kernels therefore do all per-env
work in serial helpers that the ``prange`` loop only calls (tests/test_kernels.py compares
the parallel kernels with their serial Python body field by field, which catches a dropped
write). Adding a field: add it here, allocate it in :func:`new_state`, document it below.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class EnvState(NamedTuple):
    """Simulation state of B envs (float32 unless noted). ``env.state`` is this object: read
    it, copy what you keep; tests and tools may write positions between steps."""

    payload_pos: np.ndarray
    """(B, 2) payload centre."""
    payload_start: np.ndarray
    """(B, 2) where the payload started this episode."""
    payload_dir: np.ndarray
    """(B, 2) unit direction to the goal."""
    payload_radius: np.ndarray
    """(B,) current radius (changes with payload.transform)."""
    goal: np.ndarray
    """(B, 2) goal position."""
    escort_pos: np.ndarray
    """(B, E, 2)."""
    escort_vel: np.ndarray
    """(B, E, 2) velocity applied in the last period (0 for inactive slots)."""
    active: np.ndarray
    """(B, E) bool: slot holds an escort."""
    obstacle_pos: np.ndarray
    """(B, N, 2)."""
    obstacle_vel: np.ndarray
    """(B, N, 2)."""
    obstacle_dir: np.ndarray
    """(B, N, 2) desired direction, unit."""
    obstacle_v0: np.ndarray
    """(B, N) desired speed."""
    step: np.ndarray
    """(B,) int32 control periods since the episode started."""
    breach_steps: np.ndarray
    """(B,) int32 periods with an obstacle centre inside the cordon."""
    outcome: np.ndarray
    """(B,) int8 :class:`escort_sim.metrics.Outcome` of the last period."""
    episode_return: np.ndarray
    """(B,) team return so far."""
    rng: np.ndarray
    """(B,) uint64 per-env splitmix64 state (:mod:`escort_sim.rng`)."""
    obs: np.ndarray
    """(B, E, H, C) observation history, oldest first; zeros for inactive slots."""
    scans: np.ndarray
    """(B, E, 3, R) last LiDAR ranges in metres (+inf = no return); +inf for inactive slots."""
    fresh: np.ndarray
    """(B, E) bool: slot joined since its last scan (its whole history is filled from it)."""
    payload_vel: np.ndarray
    """(B, 2) with ``payload.control = "policy"``: the payload's commanded velocity (written by
    ``EscortEnv.step``), norm clipped to ``payload.speed`` by the kernel = the velocity of the
    last period; 0 at a reset. Unused (0) when the payload drives its straight line."""
    payload_obs: np.ndarray
    """(B, H, C) the payload's own observation history (``payload.control = "policy"``)."""
    payload_scans: np.ndarray
    """(B, 3, R) its last ranges: escorts / goal beacon / obstacles (+inf where unused)."""
    payload_fresh: np.ndarray
    """(B,) bool: its history is filled from the next scan (episode start)."""


class StepOutputs(NamedTuple):
    """What one call of the step kernel reports, per env (written every call)."""

    reward: np.ndarray
    """(B,) float32 team reward of this period (0 for idle envs)."""
    terminated: np.ndarray
    """(B,) bool: goal or collision."""
    truncated: np.ndarray
    """(B,) bool: time limit."""
    done: np.ndarray
    """(B,) bool: the episode ended this period (terminated or truncated)."""
    final_obs: np.ndarray
    """(B, E, H, C) float32 last observation of envs that finished and of escorts that left
    (valid where ``done`` or ``left``; other entries keep stale values)."""
    final_active: np.ndarray
    """(B, E) bool: slots active at the end of an episode that finished (valid where done)."""
    left: np.ndarray
    """(B, E) bool: escort left the team this period (churn)."""
    ep_outcome: np.ndarray
    """(B,) int8 outcome of the finished episode (valid where done)."""
    ep_length: np.ndarray
    """(B,) int32 its length in periods."""
    ep_breach: np.ndarray
    """(B,) int32 its periods with a cordon breach."""
    ep_return: np.ndarray
    """(B,) float32 its team return."""
    ep_escorts: np.ndarray
    """(B,) int32 escorts active at its end."""
    final_payload_obs: np.ndarray
    """(B, H, C) float32 the payload's last observation of envs that finished (payload agent)."""


class Schedule(NamedTuple):
    """Episode bookkeeping: env b runs episodes f + b, f + b + S, f + b + 2S, ... seeded from
    (seed, id), with f = ``EscortEnv(first_episode=)`` (0) and S = ``episode_stride`` (B)."""

    seed: np.uint64
    """Base seed of the run."""
    num_episodes: int
    """Episodes in the run (-1 = unlimited); an env whose next id reaches it goes idle."""
    auto_reset: bool
    """A finished env starts its next episode inside the step call."""
    respawn_team: bool
    """At an auto-reset, respawn the slots active at the end (else ``team``)."""
    episode_ids: np.ndarray
    """(B,) int64 episode each env is running."""
    idle: np.ndarray
    """(B,) bool: env does not step (no episodes left, or waiting for the caller)."""
    team: np.ndarray
    """(B, E) bool: slots spawned at a reset (unless escorts.count_min > 0 draws the size)."""
    episode_stride: int
    """Added to an env's episode id when it starts its next episode (B unless the env is one
    block of a larger run, e.g. a Ray rollout worker)."""


def new_state(B: int, E: int, N: int, H: int, R: int) -> EnvState:
    """Zeroed state (scans +inf) for B envs; a reset kernel fills it."""
    f32 = np.float32
    return EnvState(
        payload_pos=np.zeros((B, 2), f32), payload_start=np.zeros((B, 2), f32),
        payload_dir=np.zeros((B, 2), f32), payload_radius=np.zeros(B, f32), goal=np.zeros((B, 2), f32),
        escort_pos=np.zeros((B, E, 2), f32), escort_vel=np.zeros((B, E, 2), f32),
        active=np.zeros((B, E), np.bool_),
        obstacle_pos=np.zeros((B, N, 2), f32), obstacle_vel=np.zeros((B, N, 2), f32),
        obstacle_dir=np.zeros((B, N, 2), f32), obstacle_v0=np.zeros((B, N), f32),
        step=np.zeros(B, np.int32), breach_steps=np.zeros(B, np.int32), outcome=np.zeros(B, np.int8),
        episode_return=np.zeros(B, f32), rng=np.zeros(B, np.uint64),
        obs=np.zeros((B, E, H, 3 * R), f32), scans=np.full((B, E, 3, R), np.inf, f32),
        fresh=np.zeros((B, E), np.bool_), payload_vel=np.zeros((B, 2), f32),
        payload_obs=np.zeros((B, H, 3 * R), f32), payload_scans=np.full((B, 3, R), np.inf, f32),
        payload_fresh=np.zeros(B, np.bool_),
    )


def new_outputs(B: int, E: int, H: int, R: int) -> StepOutputs:
    f32 = np.float32
    return StepOutputs(
        reward=np.zeros(B, f32), terminated=np.zeros(B, np.bool_), truncated=np.zeros(B, np.bool_),
        done=np.zeros(B, np.bool_), final_obs=np.zeros((B, E, H, 3 * R), f32),
        final_active=np.zeros((B, E), np.bool_), left=np.zeros((B, E), np.bool_),
        ep_outcome=np.zeros(B, np.int8), ep_length=np.zeros(B, np.int32), ep_breach=np.zeros(B, np.int32),
        ep_return=np.zeros(B, f32), ep_escorts=np.zeros(B, np.int32),
        final_payload_obs=np.zeros((B, H, 3 * R), f32),
    )
