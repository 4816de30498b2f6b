"""LiDAR scans and observation histories of the escorts of one env (numba, serial).

Each active escort gets three scans (other active escorts / payload / obstacles, ranges in
metres, :func:`escort_sim.lidar.scan_into`) into ``S.scans[b, k]`` and the normalised triple
as the newest row of ``S.obs[b, k]`` (the numba twin of :mod:`escort_sim.observation`).

When the payload drives itself (``payload.control = "policy"``) it scans too, from its centre,
into ``S.payload_scans[b]`` / ``S.payload_obs[b]``: the escorts, a *goal beacon* -- a disc of
radius ``payload.beacon_radius`` centred ``min(d, max_range - beacon_radius)`` toward the goal
(:func:`beacon_position`) -- and the obstacles (docs/model.md).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from .geometry import min_image, wrap_coord
from .lidar import scan_into


@nb.njit(cache=True)
def scan_scratch(S, P):
    """Per-env scratch for :func:`scan_escort`: masks and radii of the three channels."""
    E = S.escort_pos.shape[1]
    N = S.obstacle_pos.shape[1]
    return (np.empty(E, np.bool_), np.full(E, P.escort_radius, np.float32), np.empty(1, np.float32),
            np.ones(1, np.bool_), np.full(N, P.obstacle_radius, np.float32), np.ones(N, np.bool_))


@nb.njit(cache=True)
def scan_escort(b, k, S, P, valid_e, radii_e, radii_p, valid_p, radii_o, valid_o):
    """LiDAR triple of escort k of env b into ``S.scans[b, k]`` (ranges in metres)."""
    escort_pos, active, scans = S.escort_pos, S.active, S.scans
    ox = escort_pos[b, k, 0]
    oy = escort_pos[b, k, 1]
    for i in range(escort_pos.shape[1]):
        valid_e[i] = active[b, i] and i != k
    scan_into(ox, oy, escort_pos[b], radii_e, valid_e, P.n_beams, P.max_range, P.world, scans[b, k, 0])
    radii_p[0] = S.payload_radius[b]
    scan_into(ox, oy, S.payload_pos[b:b + 1], radii_p, valid_p, P.n_beams, P.max_range, P.world, scans[b, k, 1])
    scan_into(ox, oy, S.obstacle_pos[b], radii_o, valid_o, P.n_beams, P.max_range, P.world, scans[b, k, 2])


@nb.njit(cache=True)
def observe_escort(b, k, S, P):
    """Normalise scans[b, k] into the newest history row of obs[b, k] (all rows if fresh);
    the numba twin of ``escort_sim.observation`` (tested equal)."""
    push_observation(S.obs[b, k], S.scans[b, k], S.fresh[b, k], P)
    S.fresh[b, k] = False


@nb.njit(cache=True)
def push_observation(o, sc3, fresh, P):
    """Ranges ``sc3 (3, R)`` -> the newest row of the history ``o (H, C)`` (every row if
    ``fresh``). Rows are copied with plain element loops over row views (numba's slice
    assignment was 2-3x slower here)."""
    H = o.shape[0]
    C = o.shape[1]
    R = P.n_beams
    inv = np.float32(1.0 / P.max_range)
    if not fresh:
        for h in range(H - 1):
            src = o[h + 1]
            dst = o[h]
            for i in range(C):
                dst[i] = src[i]
    row = o[H - 1]
    for c in range(3):
        sc = sc3[c]
        for i in range(R):
            v = sc[i] * inv
            v = np.float32(1.0) if not (v <= 1.0) else v  # inf, NaN or beyond range
            v = np.float32(0.0) if v < 0.0 else v
            row[c * R + i] = v
    if fresh:
        for h in range(H - 1):
            dst = o[h]
            for i in range(C):
                dst[i] = row[i]


@nb.njit(cache=True, inline="always")
def beacon_position(px, py, gx, gy, P):
    """Centre of the goal beacon seen from the payload at (px, py): toward the goal, at the
    goal's distance but at most ``max_range - beacon_radius`` (so it is always in view)."""
    dx = min_image(gx - px, P.world)
    dy = min_image(gy - py, P.world)
    d = math.sqrt(dx * dx + dy * dy)
    lim = P.max_range - P.beacon_radius
    if d > lim:
        dx *= lim / d
        dy *= lim / d
    return wrap_coord(px + dx, P.world), wrap_coord(py + dy, P.world)


@nb.njit(cache=True)
def sense_payload(b, S, P):
    """The payload's own scans (escorts / goal beacon / obstacles) and observation history."""
    E = S.escort_pos.shape[1]
    N = S.obstacle_pos.shape[1]
    ox, oy = S.payload_pos[b, 0], S.payload_pos[b, 1]
    valid_e = np.empty(E, np.bool_)
    for i in range(E):
        valid_e[i] = S.active[b, i]
    sc = S.payload_scans[b]
    scan_into(ox, oy, S.escort_pos[b], np.full(E, P.escort_radius, np.float32), valid_e, P.n_beams, P.max_range,
              P.world, sc[0])
    beacon = np.empty((1, 2), np.float32)
    beacon[0, 0], beacon[0, 1] = beacon_position(ox, oy, S.goal[b, 0], S.goal[b, 1], P)
    scan_into(ox, oy, beacon, np.full(1, P.beacon_radius, np.float32), np.ones(1, np.bool_), P.n_beams,
              P.max_range, P.world, sc[1])
    scan_into(ox, oy, S.obstacle_pos[b], np.full(N, P.obstacle_radius, np.float32), np.ones(N, np.bool_),
              P.n_beams, P.max_range, P.world, sc[2])
    push_observation(S.payload_obs[b], sc, S.payload_fresh[b], P)
    S.payload_fresh[b] = False


@nb.njit(cache=True)
def sense_env(b, S, P):
    """Scans and observations of every active escort of env b (inactive slots are cleared
    when they become inactive, not here), and of the payload when it drives itself."""
    active = S.active
    valid_e, radii_e, radii_p, valid_p, radii_o, valid_o = scan_scratch(S, P)
    for k in range(active.shape[1]):
        if active[b, k]:
            scan_escort(b, k, S, P, valid_e, radii_e, radii_p, valid_p, radii_o, valid_o)
            observe_escort(b, k, S, P)
    if P.payload_policy:
        sense_payload(b, S, P)


@nb.njit(cache=True)
def sense_one(b, k, S, P):
    """Scan and observe one escort (after it joined between steps); others see it next step."""
    valid_e, radii_e, radii_p, valid_p, radii_o, valid_o = scan_scratch(S, P)
    scan_escort(b, k, S, P, valid_e, radii_e, radii_p, valid_p, radii_o, valid_o)
    observe_escort(b, k, S, P)
