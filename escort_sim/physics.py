"""One control period of motion for one env, collisions and the cordon term (numba, serial).

Per period: escort velocities = actions (norm clipped), payload velocity = speed * direction
(or, with ``payload.control = "policy"``, its own command ``S.payload_vel``, norm clipped to
``payload.speed``); then ``substeps`` sub-steps of length h: social-force acceleration of the
obstacles (+ white-noise fluctuation, Euler-Maruyama), speed cap, positions advance, the
payload's position is exact in time on its line (or integrated, ``x += h v``, when it drives
itself) and its radius follows the optional transform; collisions are checked after every
sub-step and the first one ends the period.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba as nb
import numpy as np

from .geometry import clip_speed, dist2, wrap_coord
from .metrics import Outcome
from .rng import normal
from .force_grid import ForceGrid, new_force_grid
from .social_force import obstacle_accel_into


class PhysicsScratch(NamedTuple):
    """Scratch of :func:`physics_period` (overwritten by every call: one serves the envs that one
    thread steps in turn, :data:`escort_sim.kernels.ENVS_PER_SCRATCH`)."""

    acc: np.ndarray
    """(N, 2) float32 obstacle accelerations of the current sub-step."""
    src_pos: np.ndarray
    """(E + 1, 2) float32 repulsion sources: the escort slots, then the payload."""
    src_vel: np.ndarray
    """(E + 1, 2) float32 their velocities."""
    src_valid: np.ndarray
    """(E + 1,) bool: active escorts (+ the payload when it exerts a social force)."""
    grid: ForceGrid
    """The social force's cell grid."""


@nb.njit(cache=True)
def new_physics_scratch(E, N, P):
    return PhysicsScratch(np.zeros((N, 2), np.float32), np.zeros((E + 1, 2), np.float32),
                          np.zeros((E + 1, 2), np.float32), np.zeros(E + 1, np.bool_), new_force_grid(N, P.n_cells))


@nb.njit(cache=True, inline="always")
def payload_radius_at(t, P):
    """Radius at time t: constant, or a triangle wave radius <-> max with ramps of 1/f seconds."""
    if not P.transform:
        return P.payload_radius
    x = (t * P.transform_freq) % 2.0
    frac = x if x <= 1.0 else 2.0 - x
    return P.payload_radius + (P.transform_max_radius - P.payload_radius) * frac


@nb.njit(cache=True)
def collision(b, S, P, pr):
    """First collision kind (an :class:`Outcome`) in env b with payload radius pr; payload-obstacle
    is checked first, then payload-escort, then escort-obstacle; RUNNING if none."""
    payload_pos, escort_pos, active, obstacle_pos = S.payload_pos, S.escort_pos, S.active, S.obstacle_pos
    px, py = payload_pos[b, 0], payload_pos[b, 1]
    N = obstacle_pos.shape[1]
    E = escort_pos.shape[1]
    d = pr + P.obstacle_radius
    for j in range(N):
        if dist2(px, py, obstacle_pos[b, j, 0], obstacle_pos[b, j, 1], P.world) < d * d:
            return Outcome.PAYLOAD_OBSTACLE
    d = pr + P.escort_radius
    for k in range(E):
        if active[b, k] and dist2(px, py, escort_pos[b, k, 0], escort_pos[b, k, 1], P.world) < d * d:
            return Outcome.PAYLOAD_ESCORT
    d = P.escort_radius + P.obstacle_radius
    for k in range(E):
        if active[b, k]:
            ex, ey = escort_pos[b, k, 0], escort_pos[b, k, 1]
            for j in range(N):
                if dist2(ex, ey, obstacle_pos[b, j, 0], obstacle_pos[b, j, 1], P.world) < d * d:
                    return Outcome.ESCORT_OBSTACLE
    return Outcome.RUNNING


@nb.njit(cache=True)
def physics_period(b, actions, S, P, scratch):
    """Advance env b by one control period; returns the collision :class:`Outcome` (RUNNING if
    none). actions (B, E, 2) float32; scratch a :class:`PhysicsScratch` (:func:`new_physics_scratch`)."""
    acc, src_pos, src_vel, src_valid = scratch.acc, scratch.src_pos, scratch.src_vel, scratch.src_valid
    payload_pos, payload_dir = S.payload_pos, S.payload_dir
    escort_pos, escort_vel, active = S.escort_pos, S.escort_vel, S.active
    obstacle_pos, obstacle_vel, rng = S.obstacle_pos, S.obstacle_vel, S.rng
    E = escort_pos.shape[1]
    N = obstacle_pos.shape[1]
    h = P.dt / P.substeps
    sqrt_h = math.sqrt(h)
    vmax_e = P.escort_max_speed
    for k in range(E):
        if active[b, k]:
            vx = np.float64(actions[b, k, 0])  # float64: see clip_speed
            vy = np.float64(actions[b, k, 1])
            vx, vy = clip_speed(vx, vy, vmax_e)
            escort_vel[b, k, 0] = vx
            escort_vel[b, k, 1] = vy
        else:
            escort_vel[b, k, 0] = 0.0
            escort_vel[b, k, 1] = 0.0
    if P.payload_policy:
        pvx, pvy = clip_speed(np.float64(S.payload_vel[b, 0]), np.float64(S.payload_vel[b, 1]), P.payload_speed)
        S.payload_vel[b, 0] = pvx
        S.payload_vel[b, 1] = pvy
    else:
        pvx = P.payload_speed * payload_dir[b, 0]
        pvy = P.payload_speed * payload_dir[b, 1]
    # repulsion sources: escorts (+ payload when it exerts a social force)
    for k in range(E):
        src_valid[k] = active[b, k]
        src_vel[k, 0] = escort_vel[b, k, 0]
        src_vel[k, 1] = escort_vel[b, k, 1]
    src_valid[E] = P.payload_force
    src_vel[E, 0] = pvx
    src_vel[E, 1] = pvy
    for s in range(P.substeps):
        for k in range(E):
            src_pos[k, 0] = escort_pos[b, k, 0]
            src_pos[k, 1] = escort_pos[b, k, 1]
        src_pos[E, 0] = payload_pos[b, 0]
        src_pos[E, 1] = payload_pos[b, 1]
        if N > 0:
            obstacle_accel_into(obstacle_pos[b], obstacle_vel[b], S.obstacle_dir[b], S.obstacle_v0[b],
                                src_pos, src_vel, src_valid, P.tau, P.V0, P.sigma, P.dt_e, P.cutoff,
                                P.cos_phi, P.out_weight, P.world, scratch.grid, acc)
        for j in range(N):
            wx = obstacle_vel[b, j, 0] + h * acc[j, 0]
            wy = obstacle_vel[b, j, 1] + h * acc[j, 1]
            if P.fluct_std > 0.0:  # Euler-Maruyama: std of the velocity kick is sigma sqrt(h)
                wx += P.fluct_std * sqrt_h * normal(rng, b)
                wy += P.fluct_std * sqrt_h * normal(rng, b)
            wx, wy = clip_speed(wx, wy, P.obstacle_max_speed)
            obstacle_vel[b, j, 0] = wx
            obstacle_vel[b, j, 1] = wy
            obstacle_pos[b, j, 0] = wrap_coord(obstacle_pos[b, j, 0] + h * wx, P.world)
            obstacle_pos[b, j, 1] = wrap_coord(obstacle_pos[b, j, 1] + h * wy, P.world)
        for k in range(E):
            if active[b, k]:
                escort_pos[b, k, 0] = wrap_coord(escort_pos[b, k, 0] + h * escort_vel[b, k, 0], P.world)
                escort_pos[b, k, 1] = wrap_coord(escort_pos[b, k, 1] + h * escort_vel[b, k, 1], P.world)
        t = (S.step[b] * P.substeps + s + 1) * h
        if P.payload_policy:
            payload_pos[b, 0] = wrap_coord(payload_pos[b, 0] + h * pvx, P.world)
            payload_pos[b, 1] = wrap_coord(payload_pos[b, 1] + h * pvy, P.world)
        else:  # the payload's position is exact in time (no drift): start + speed * t * dir
            dist = min(P.payload_speed * t, P.goal_distance)
            payload_pos[b, 0] = wrap_coord(S.payload_start[b, 0] + dist * payload_dir[b, 0], P.world)
            payload_pos[b, 1] = wrap_coord(S.payload_start[b, 1] + dist * payload_dir[b, 1], P.world)
        S.payload_radius[b] = payload_radius_at(t, P)
        c = collision(b, S, P, S.payload_radius[b])
        if c != Outcome.RUNNING:
            return c
    return Outcome.RUNNING


@nb.njit(cache=True)
def goal_distance_now(b, S, P):
    """Distance from the payload centre to the goal (nearest image)."""
    return math.sqrt(dist2(S.payload_pos[b, 0], S.payload_pos[b, 1], S.goal[b, 0], S.goal[b, 1], P.world))


@nb.njit(cache=True)
def cordon_penalty(b, S, P):
    """(sum over obstacles with d < S of (1 - d / S), any obstacle inside) for env b."""
    payload_pos, obstacle_pos = S.payload_pos, S.obstacle_pos
    px, py = payload_pos[b, 0], payload_pos[b, 1]
    R = P.cordon_radius
    total = 0.0
    inside = False
    for j in range(obstacle_pos.shape[1]):
        d2 = dist2(px, py, obstacle_pos[b, j, 0], obstacle_pos[b, j, 1], P.world)
        if d2 < R * R:
            total += 1.0 - math.sqrt(d2) / R
            inside = True
    return total, inside
