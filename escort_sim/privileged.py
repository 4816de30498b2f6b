"""Privileged global state for a centralised critic (training only; the actor never sees it).

MAPPO-style: during training the critic of escort ``i`` may see the whole world, all relative
to the payload. The deployed actor stays LiDAR-only, so nothing here reaches the exported
policy or the ROS nodes. Numpy only (the core imports no torch).

Layout of one row (``feature_dim(cfg)`` floats, ``F``), float32, for escort slot ``i`` of env ``b``:

``[0:8]``  task: payload velocity (2) / payload.speed, goal minus payload (2) / goal_distance,
           goal distance / goal_distance (1), fraction of the time limit left (1), payload radius /
           cordon radius (1), team size / max_count (1)
``[8:12]`` self: position minus payload (2) / lidar.max_range, velocity (2) / escorts.max_speed
then ``E - 1`` other slots (in slot order, skipping ``i``): mask, relative position (2) / max_range,
           velocity (2) / max_speed -- zeros with mask 0 for empty slots
then ``K = obstacle_slots(cfg)`` obstacles nearest the payload, nearest first: mask, position minus
           payload (2) / cordon radius, velocity (2) / obstacles.max_speed -- padded with zeros
           (mask 0) when the world has fewer than K obstacles.

Positions are nearest-image differences on the torus. Rows of inactive slots are all zero.
"""

from __future__ import annotations

import numpy as np

from .config import SimConfig
from .geometry import min_image_delta

TASK_DIM = 8
SELF_DIM = 4
PER_ESCORT = 5
PER_OBSTACLE = 5
MAX_OBSTACLE_SLOTS = 32
"""The critic sees at most this many obstacles (the nearest to the payload)."""


def obstacle_slots(cfg: SimConfig) -> int:
    """``K``: obstacle rows in the features (fixed, so one critic fits every density)."""
    return MAX_OBSTACLE_SLOTS


def feature_dim(cfg: SimConfig) -> int:
    """``F``: the length of one escort's privileged feature row."""
    return TASK_DIM + SELF_DIM + PER_ESCORT * (cfg.escorts.max_count - 1) + PER_OBSTACLE * obstacle_slots(cfg)


def global_state(env, out: np.ndarray | None = None) -> np.ndarray:
    """``(B, E, F)`` privileged features of every escort slot of ``env`` (an ``EscortEnv``).

    Reads ``env.state`` (payload, escorts, obstacles, step) and ``env.payload_vel``; writes into
    ``out`` if given (shape ``(B, E, F)``, float32).
    """
    cfg: SimConfig = env.cfg
    s = env.state
    B, E = s.active.shape
    K = obstacle_slots(cfg)
    F = feature_dim(cfg)
    if out is None:
        out = np.zeros((B, E, F), np.float32)
    elif out.shape != (B, E, F):
        raise ValueError(f"out must have shape {(B, E, F)}, got {out.shape}")
    size = cfg.world.size
    rng = np.float32(cfg.lidar.max_range)
    vmax = np.float32(cfg.escorts.max_speed)
    cordon = np.float32(cfg.reward.cordon_radius)
    gd = np.float32(cfg.payload.goal_distance)
    active = s.active.astype(np.float32)  # (B, E)

    task = np.empty((B, TASK_DIM), np.float32)
    task[:, 0:2] = env.payload_vel / np.float32(max(cfg.payload.speed, 1e-6))
    to_goal = min_image_delta(s.goal - s.payload_pos, size).astype(np.float32)
    task[:, 2:4] = to_goal / gd
    task[:, 4] = np.linalg.norm(to_goal, axis=-1) / gd
    task[:, 5] = 1.0 - s.step.astype(np.float32) / np.float32(cfg.episode.max_steps)
    task[:, 6] = s.payload_radius / cordon
    task[:, 7] = active.sum(1) / np.float32(E)

    rel = min_image_delta(s.escort_pos - s.payload_pos[:, None, :], size).astype(np.float32) / rng  # (B,E,2)
    vel = s.escort_vel / vmax
    per = np.concatenate([active[..., None], rel, vel], -1) * active[..., None]  # (B, E, 5)

    col = 0
    out[:, :, col:col + TASK_DIM] = task[:, None, :]
    col += TASK_DIM
    out[:, :, col:col + 2] = rel
    out[:, :, col + 2:col + 4] = vel
    col += SELF_DIM
    if E > 1:
        # others of slot i: slots 0..E-1 without i, in order
        others = np.array([[j for j in range(E) if j != i] for i in range(E)], np.intp)  # (E, E-1)
        out[:, :, col:col + PER_ESCORT * (E - 1)] = per[:, others, :].reshape(B, E, PER_ESCORT * (E - 1))
        col += PER_ESCORT * (E - 1)
    obs_feat = np.zeros((B, K, PER_OBSTACLE), np.float32)
    n = min(K, s.obstacle_pos.shape[1])
    if n:
        orel = min_image_delta(s.obstacle_pos - s.payload_pos[:, None, :], size).astype(np.float32)  # (B,N,2)
        d2 = np.einsum("bni,bni->bn", orel, orel)
        near = np.argsort(d2, axis=1, kind="stable")[:, :n]  # (B, n) nearest first
        take = np.take_along_axis
        obs_feat[:, :n, 0] = 1.0
        obs_feat[:, :n, 1:3] = take(orel, near[..., None], axis=1) / cordon
        obs_feat[:, :n, 3:5] = take(s.obstacle_vel, near[..., None], axis=1) / np.float32(cfg.obstacles.max_speed)
    out[:, :, col:col + PER_OBSTACLE * K] = obs_feat.reshape(B, 1, PER_OBSTACLE * K)
    col += PER_OBSTACLE * K
    assert col == F
    out *= active[..., None]
    return out
