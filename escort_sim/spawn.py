"""Episode starts and escort spawning (numba, serial per env; called by the kernels).

An episode's initial state depends only on ``(seed, episode id)``: :func:`reset_one` seeds env
b's RNG from them, then draws the payload and goal, the obstacles (rejection sampling: at
least ``spawn_min_payload`` from the payload, no overlap), and the team (:func:`spawn_escort`:
uniform over the 2.5-3.5 m annulus around the payload, overlap-free), in that order.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from .geometry import dist2, wrap_coord
from .metrics import Outcome
from .physics import payload_radius_at
from .rng import _GOLDEN, _M2, _mix, normal, uniform

SPAWN_TRIES = 2000
"""Candidate spots per escort spawn (obstacles get 100x as many)."""


@nb.njit(cache=True, inline="always")
def episode_seed(seed, episode):
    """numba twin of ``escort_sim.rng.episode_state`` (tested equal)."""
    z = _mix(np.uint64(seed) * _GOLDEN + np.uint64(0x632BE59BD9B4E019))
    return _mix(z ^ (np.uint64(episode) * _M2 + _GOLDEN))


@nb.njit(cache=True)
def _escort_spot_free(b, slot, x, y, S, P):
    """True if an escort at (x, y) overlaps no other active escort and no obstacle."""
    escort_pos, active, obstacle_pos = S.escort_pos, S.active, S.obstacle_pos
    de = 2.0 * P.escort_radius
    for k in range(escort_pos.shape[1]):
        if k != slot and active[b, k] and dist2(x, y, escort_pos[b, k, 0], escort_pos[b, k, 1], P.world) < de * de:
            return False
    do = P.escort_radius + P.obstacle_radius
    for j in range(obstacle_pos.shape[1]):
        if dist2(x, y, obstacle_pos[b, j, 0], obstacle_pos[b, j, 1], P.world) < do * do:
            return False
    return True


@nb.njit(cache=True)
def _place_escort(b, slot, x, y, S):
    S.escort_pos[b, slot, 0] = x
    S.escort_pos[b, slot, 1] = y
    S.escort_vel[b, slot, 0] = 0.0
    S.escort_vel[b, slot, 1] = 0.0
    S.active[b, slot] = True


@nb.njit(cache=True)
def spawn_escort(b, slot, S, P):
    """Place escort ``slot`` of env ``b`` 2.5-3.5 m from the payload (uniform over the annulus),
    overlap-free with escorts and obstacles; marks it active (draws from env b's RNG). Returns
    False only if no free spot was found (then it is placed at the best of the tried spots and
    still activated)."""
    escort_pos, active, obstacle_pos, rng = S.escort_pos, S.active, S.obstacle_pos, S.rng
    r1, r2 = P.spawn_min, P.spawn_max
    best_x, best_y, best_clear = 0.0, 0.0, -1.0
    for _ in range(SPAWN_TRIES):
        rad = math.sqrt(r1 * r1 + (r2 * r2 - r1 * r1) * uniform(rng, b))
        ang = 2.0 * math.pi * uniform(rng, b)
        x = wrap_coord(S.payload_pos[b, 0] + rad * math.cos(ang), P.world)
        y = wrap_coord(S.payload_pos[b, 1] + rad * math.sin(ang), P.world)
        if _escort_spot_free(b, slot, x, y, S, P):
            _place_escort(b, slot, x, y, S)
            return True
        # keep the least-bad spot in case the annulus is crowded
        clear = 1e9
        for k in range(escort_pos.shape[1]):
            if k != slot and active[b, k]:
                clear = min(clear, dist2(x, y, escort_pos[b, k, 0], escort_pos[b, k, 1], P.world))
        for j in range(obstacle_pos.shape[1]):
            clear = min(clear, dist2(x, y, obstacle_pos[b, j, 0], obstacle_pos[b, j, 1], P.world))
        if clear > best_clear:
            best_clear, best_x, best_y = clear, x, y
    _place_escort(b, slot, best_x, best_y, S)
    return False


@nb.njit(cache=True)
def clear_slot(b, k, S):
    """Deactivate slot k of env b and blank its velocity, scans and observation history."""
    S.active[b, k] = False
    S.escort_vel[b, k, 0] = 0.0
    S.escort_vel[b, k, 1] = 0.0
    S.obs[b, k, :, :] = 0.0
    S.scans[b, k, :, :] = np.inf


@nb.njit(cache=True)
def reset_one(b, team, seed, episode_id, S, P):
    """Start episode ``episode_id`` in env b (state only; the caller senses afterwards).
    ``team[b]`` (E,) marks the slots to spawn (ignored when P.team_min > 0: then slots 0..K-1
    with K drawn uniformly)."""
    payload_pos, obstacle_pos, obstacle_vel = S.payload_pos, S.obstacle_pos, S.obstacle_vel
    obstacle_dir, obstacle_v0, rng = S.obstacle_dir, S.obstacle_v0, S.rng
    E = S.escort_pos.shape[1]
    N = obstacle_pos.shape[1]
    rng[b] = episode_seed(seed, episode_id)
    # payload and goal (exactly goal_distance away in a uniform direction)
    px = P.world * uniform(rng, b)
    py = P.world * uniform(rng, b)
    ang = 2.0 * math.pi * uniform(rng, b)
    payload_pos[b, 0] = px
    payload_pos[b, 1] = py
    S.payload_start[b, 0] = px
    S.payload_start[b, 1] = py
    S.payload_dir[b, 0] = math.cos(ang)
    S.payload_dir[b, 1] = math.sin(ang)
    S.payload_radius[b] = payload_radius_at(0.0, P)
    S.goal[b, 0] = wrap_coord(px + P.goal_distance * math.cos(ang), P.world)
    S.goal[b, 1] = wrap_coord(py + P.goal_distance * math.sin(ang), P.world)
    # obstacles: uniform, >= spawn_min_payload from the payload centre, no mutual overlap
    dmin_p = P.spawn_min_payload
    dmin_o = 2.0 * P.obstacle_radius
    for j in range(N):
        x = 0.0
        y = 0.0
        for _ in range(100 * SPAWN_TRIES):
            x = P.world * uniform(rng, b)
            y = P.world * uniform(rng, b)
            if dist2(x, y, px, py, P.world) < dmin_p * dmin_p:
                continue
            ok = True
            for i in range(j):
                if dist2(x, y, obstacle_pos[b, i, 0], obstacle_pos[b, i, 1], P.world) < dmin_o * dmin_o:
                    ok = False
                    break
            if ok:
                break
        obstacle_pos[b, j, 0] = x
        obstacle_pos[b, j, 1] = y
        a = 2.0 * math.pi * uniform(rng, b)
        obstacle_dir[b, j, 0] = math.cos(a)
        obstacle_dir[b, j, 1] = math.sin(a)
        v0 = P.v0_mean
        if P.v0_std > 0.0:
            v0 = min(max(P.v0_mean + P.v0_std * normal(rng, b), 0.0), P.obstacle_max_speed)
        obstacle_v0[b, j] = v0
        # start at the desired velocity so the crowd is in its steady regime from step 0
        obstacle_vel[b, j, 0] = v0 * obstacle_dir[b, j, 0]
        obstacle_vel[b, j, 1] = v0 * obstacle_dir[b, j, 1]
    # escorts
    for k in range(E):
        if S.active[b, k]:
            clear_slot(b, k, S)
    if P.team_min > 0:
        n = P.team_min + int(uniform(rng, b) * (P.team_count - P.team_min + 1))
        n = min(n, P.team_count)
        for k in range(E):
            if k < n:
                spawn_escort(b, k, S, P)
    else:
        for k in range(E):
            if team[b, k]:
                spawn_escort(b, k, S, P)
    for k in range(E):
        S.fresh[b, k] = S.active[b, k]
    S.payload_vel[b, 0] = 0.0
    S.payload_vel[b, 1] = 0.0
    S.payload_fresh[b] = True
    S.step[b] = 0
    S.breach_steps[b] = 0
    S.outcome[b] = Outcome.RUNNING
    S.episode_return[b] = 0.0
