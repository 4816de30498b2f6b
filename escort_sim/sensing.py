"""LiDAR scans and observation histories of the escorts of one env (numba, serial).

Each active escort gets three scans (other active escorts / payload / obstacles, ranges in
metres, :func:`escort_sim.lidar.scan_into`) into ``S.scans[b, k]`` and the normalised triple
as the newest row of ``S.obs[b, k]`` (the numba twin of :mod:`escort_sim.observation`).
"""

from __future__ import annotations

import numba as nb
import numpy as np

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
    the numba twin of ``escort_sim.observation`` (tested equal). Rows are copied with plain
    element loops over row views (numba's slice assignment was 2-3x slower here)."""
    obs, scans, fresh = S.obs, S.scans, S.fresh
    H = obs.shape[2]
    C = obs.shape[3]
    R = P.n_beams
    inv = np.float32(1.0 / P.max_range)
    o = obs[b, k]
    if not fresh[b, k]:
        for h in range(H - 1):
            src = o[h + 1]
            dst = o[h]
            for i in range(C):
                dst[i] = src[i]
    row = o[H - 1]
    for c in range(3):
        sc = scans[b, k, c]
        for i in range(R):
            v = sc[i] * inv
            v = np.float32(1.0) if not (v <= 1.0) else v  # inf, NaN or beyond range
            v = np.float32(0.0) if v < 0.0 else v
            row[c * R + i] = v
    if fresh[b, k]:
        for h in range(H - 1):
            dst = o[h]
            for i in range(C):
                dst[i] = row[i]
        fresh[b, k] = False


@nb.njit(cache=True)
def sense_env(b, S, P):
    """Scans and observations of every active escort of env b (inactive slots are cleared
    when they become inactive, not here)."""
    active = S.active
    valid_e, radii_e, radii_p, valid_p, radii_o, valid_o = scan_scratch(S, P)
    for k in range(active.shape[1]):
        if active[b, k]:
            scan_escort(b, k, S, P, valid_e, radii_e, radii_p, valid_p, radii_o, valid_o)
            observe_escort(b, k, S, P)


@nb.njit(cache=True)
def sense_one(b, k, S, P):
    """Scan and observe one escort (after it joined between steps); others see it next step."""
    valid_e, radii_e, radii_p, valid_p, radii_o, valid_o = scan_scratch(S, P)
    scan_escort(b, k, S, P, valid_e, radii_e, radii_p, valid_p, radii_o, valid_o)
    observe_escort(b, k, S, P)
