"""Obstacle crowd model: the Helbing & Molnar (1995) social force, as the paper states it.

For every obstacle alpha (world frame, torus of side ``world_size``)::

    dw_alpha/dt = (v0_alpha e_alpha - w_alpha) / tau                    driving term F0
                + sum_beta  w(e_alpha, f) f(r_alpha,beta,  s_beta)      other obstacles
                + sum_gamma w(e_alpha, f) f(r_alpha,gamma, s_gamma)     sources (escorts, payload)

    r = nearest_image(x_alpha - x_beta),   counted only if |r| < cutoff
    b = 0.5 sqrt((|r| + |r - s|)^2 - |s|^2)          semi-minor axis of the ellipse
    V(b) = V0 exp(-b / sigma)
    f = -grad_r V(b) = (V0 / sigma) exp(-b / sigma) (|r| + |r - s|) / (4 b) (r/|r| + (r - s)/|r - s|)
    w = 1 if e_alpha . (-f) >= |f| cos(phi) else out_weight               vision cone, 2 phi = 200 deg

with ``s = |w_beta| dt_e e_beta`` for an obstacle source (its speed along its desired direction)
and ``s = dt_e v`` for an escort/payload source of velocity ``v``. Fluctuation and integration
belong to the caller (``escort_sim.kernels``). Equations, values and sources: docs/model.md,
section "Social force".

Degenerate geometry: the gradient of b is singular at the two foci (r = 0 and r = s) and
undefined on the segment between them (b = 0). A pair with |r|, |r - s| or b below
``EPS_DIST`` (1 nm) contributes zero force; nothing returns NaN or inf for finite input.

Two implementations:

* :func:`obstacle_accel_into` -- numba kernel, float32 in/out, float64 arithmetic inside,
  sequential (the env step kernel calls it inside its own ``prange`` over envs). Obstacle pairs
  are found with a linked-list cell grid (3x3 neighbouring cells with wrap), so the cost is
  linear in N at fixed density.
* :func:`obstacle_accel_reference` -- plain float64 numpy, all pairs, written for clarity; the
  tests compare the kernel against it.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from escort_sim.geometry import min_image, min_image_delta

EPS_DIST = 1e-9
"""Distances (|r|, |r - s|, b) below this many metres count as coincident: zero force."""

MAX_CELLS = 64
"""Upper bound on cells per side of the grid (bounds the scratch size for tiny cutoffs)."""


# --------------------------------------------------------------------------- grid helpers

@nb.njit(cache=True)
def grid_dims(world_size, cutoff):
    """Cells per side of the obstacle grid: ``max(1, floor(world_size / cutoff))``, capped at
    :data:`MAX_CELLS`, so that every cell is ``world_size / n_cells >= cutoff`` wide.

    The caller allocates the kernel's scratch once from it:
    ``cell_head = np.empty(n_cells * n_cells, np.int32)``, ``cell_next = np.empty(N, np.int32)``.
    """
    if not (cutoff > 0.0) or not (world_size > 0.0):
        return 1
    ratio = world_size / cutoff
    if ratio >= MAX_CELLS:
        n = MAX_CELLS
    else:
        n = int(math.floor(ratio))
    # floating rounding must never make a cell narrower than the cutoff
    while n > 1 and world_size / n < cutoff:
        n -= 1
    if n < 1:
        n = 1
    return n


def params_from_config(cfg, world_size: float) -> tuple:
    """Scalar kernel arguments from an :class:`~escort_sim.config.ObstacleConfig`, in kernel
    order: ``(tau, V0, sigma, dt_e, cutoff, cos_phi, out_weight, world_size)``."""
    return (
        float(cfg.relaxation_time),
        float(cfg.potential_strength),
        float(cfg.potential_range),
        float(cfg.ellipse_step_time),
        float(cfg.cutoff),
        math.cos(math.radians(float(cfg.vision_angle_deg) / 2.0)),
        float(cfg.out_of_view_weight),
        float(world_size),
    )


# --------------------------------------------------------------------------- numba kernel

@nb.njit(cache=True, inline="always")
def _pair_force(rx, ry, sx, sy, V0, sigma):
    """f = -grad_r V(b(r, s)) for one source (float64 scalars); zero when degenerate."""
    n1 = math.sqrt(rx * rx + ry * ry)
    dx = rx - sx
    dy = ry - sy
    n2 = math.sqrt(dx * dx + dy * dy)
    if n1 < EPS_DIST or n2 < EPS_DIST:
        return 0.0, 0.0
    q = n1 + n2
    b2 = q * q - (sx * sx + sy * sy)
    if b2 <= 0.0:
        return 0.0, 0.0
    b = 0.5 * math.sqrt(b2)
    if b < EPS_DIST:
        return 0.0, 0.0
    coef = (V0 / sigma) * math.exp(-b / sigma) * q / (4.0 * b)
    return coef * (rx / n1 + dx / n2), coef * (ry / n1 + dy / n2)


@nb.njit(cache=True, inline="always")
def _view_weight(ex, ey, fx, fy, cos_phi, out_weight):
    """HM95 vision weight: 1 if the direction towards the source (-f) lies in the cone."""
    if cos_phi <= -1.0:  # a 360 degree cone sees everything (avoid rounding at e = f/|f|)
        return 1.0
    fn = math.sqrt(fx * fx + fy * fy)
    if -(ex * fx + ey * fy) >= fn * cos_phi:
        return 1.0
    return out_weight


@nb.njit(cache=True, inline="always")
def _cell_index(x, cell_w, n):
    c = int(math.floor(x / cell_w))
    if c < 0:
        c = 0
    elif c >= n:
        c = n - 1
    return c


@nb.njit(cache=True, inline="always")
def _obstacle_repulsion(xi, yi, ex, ey, j, pos, vel, e_des, V0, sigma, dt_e, cut2, cos_phi, out_weight,
                        world_size):
    """Weighted force on an obstacle at (xi, yi) looking along (ex, ey) from obstacle j
    (its ellipse step is its current speed along its desired direction); 0 beyond the cutoff."""
    rx = min_image(xi - np.float64(pos[j, 0]), world_size)
    ry = min_image(yi - np.float64(pos[j, 1]), world_size)
    if rx * rx + ry * ry >= cut2:
        return 0.0, 0.0
    wx = np.float64(vel[j, 0])
    wy = np.float64(vel[j, 1])
    step = dt_e * math.sqrt(wx * wx + wy * wy)
    fx, fy = _pair_force(rx, ry, step * np.float64(e_des[j, 0]), step * np.float64(e_des[j, 1]), V0, sigma)
    wgt = _view_weight(ex, ey, fx, fy, cos_phi, out_weight)
    return wgt * fx, wgt * fy


@nb.njit(cache=True)
def obstacle_accel_into(pos, vel, e_des, v_des, src_pos, src_vel, src_valid,
                        tau, V0, sigma, dt_e, cutoff, cos_phi, out_weight, world_size,
                        cell_head, cell_next, out):
    """dw/dt (without fluctuation) of N obstacles into ``out`` (N, 2) float32.

    pos, vel, e_des: (N, 2) float32 obstacle positions (in [0, world_size)), velocities w and
    unit desired directions e; v_des: (N,) desired speeds v0. src_pos, src_vel: (M, 2) float32
    escort/payload positions and velocities, src_valid: (M,) bool (invalid slots are ignored).
    Scalars in :func:`params_from_config` order. cell_head: int32 scratch of at least
    ``grid_dims(world_size, cutoff) ** 2`` entries, cell_next: int32 scratch of at least N
    (overwritten; one pair per concurrently running call). With smaller scratch, or fewer than
    3 cells per side, obstacle pairs are summed over all pairs instead (same result, O(N^2)).

    Sequential on purpose: the caller runs it inside its own ``prange`` over envs.
    """
    n_obs = pos.shape[0]
    n_src = src_pos.shape[0]
    cut2 = cutoff * cutoff
    inv_tau = 1.0 / tau

    # driving term
    for i in range(n_obs):
        v0 = np.float64(v_des[i])
        out[i, 0] = (v0 * np.float64(e_des[i, 0]) - np.float64(vel[i, 0])) * inv_tau
        out[i, 1] = (v0 * np.float64(e_des[i, 1]) - np.float64(vel[i, 1])) * inv_tau
    if not (cutoff > 0.0) or n_obs == 0:
        return

    for i in range(n_obs):
        xi = np.float64(pos[i, 0])
        yi = np.float64(pos[i, 1])
        ex = np.float64(e_des[i, 0])
        ey = np.float64(e_des[i, 1])
        ax = 0.0
        ay = 0.0
        for k in range(n_src):
            if not src_valid[k]:
                continue
            rx = min_image(xi - np.float64(src_pos[k, 0]), world_size)
            ry = min_image(yi - np.float64(src_pos[k, 1]), world_size)
            if rx * rx + ry * ry >= cut2:
                continue
            sx = dt_e * np.float64(src_vel[k, 0])
            sy = dt_e * np.float64(src_vel[k, 1])
            fx, fy = _pair_force(rx, ry, sx, sy, V0, sigma)
            wgt = _view_weight(ex, ey, fx, fy, cos_phi, out_weight)
            ax += wgt * fx
            ay += wgt * fy
        out[i, 0] += ax
        out[i, 1] += ay

    if n_obs < 2:
        return

    n = grid_dims(world_size, cutoff)
    use_grid = n >= 3 and cell_head.shape[0] >= n * n and cell_next.shape[0] >= n_obs

    if not use_grid:
        for i in range(n_obs):
            xi = np.float64(pos[i, 0])
            yi = np.float64(pos[i, 1])
            ex = np.float64(e_des[i, 0])
            ey = np.float64(e_des[i, 1])
            ax = 0.0
            ay = 0.0
            for j in range(n_obs):
                if j == i:
                    continue
                fx, fy = _obstacle_repulsion(xi, yi, ex, ey, j, pos, vel, e_des, V0, sigma, dt_e, cut2,
                                             cos_phi, out_weight, world_size)
                ax += fx
                ay += fy
            out[i, 0] += ax
            out[i, 1] += ay
        return

    # linked-list cell grid: cell_head[c] = first obstacle in cell c, cell_next[j] = next one
    cell_w = world_size / n
    for c in range(n * n):
        cell_head[c] = -1
    for j in range(n_obs):
        cx = _cell_index(np.float64(pos[j, 0]), cell_w, n)
        cy = _cell_index(np.float64(pos[j, 1]), cell_w, n)
        c = cx * n + cy
        cell_next[j] = cell_head[c]
        cell_head[c] = j

    for i in range(n_obs):
        xi = np.float64(pos[i, 0])
        yi = np.float64(pos[i, 1])
        ex = np.float64(e_des[i, 0])
        ey = np.float64(e_des[i, 1])
        cx = _cell_index(xi, cell_w, n)
        cy = _cell_index(yi, cell_w, n)
        ax = 0.0
        ay = 0.0
        for ox in range(-1, 2):
            gx = (cx + ox + n) % n
            for oy in range(-1, 2):
                gy = (cy + oy + n) % n
                j = cell_head[gx * n + gy]
                while j >= 0:
                    if j != i:
                        fx, fy = _obstacle_repulsion(xi, yi, ex, ey, j, pos, vel, e_des, V0, sigma, dt_e,
                                                     cut2, cos_phi, out_weight, world_size)
                        ax += fx
                        ay += fy
                    j = cell_next[j]
        out[i, 0] += ax
        out[i, 1] += ay


# --------------------------------------------------------------------------- float64 reference

def _reference_pair_forces(r: np.ndarray, s: np.ndarray, V0: float, sigma: float) -> np.ndarray:
    """f = -grad_r V0 exp(-b / sigma) for arrays of relative positions r and steps s (..., 2)."""
    n1 = np.linalg.norm(r, axis=-1)
    r_minus_s = r - s
    n2 = np.linalg.norm(r_minus_s, axis=-1)
    q = n1 + n2
    b = 0.5 * np.sqrt(np.maximum(q * q - np.sum(s * s, axis=-1), 0.0))
    ok = (n1 >= EPS_DIST) & (n2 >= EPS_DIST) & (b >= EPS_DIST)
    # replace degenerate entries by harmless values, then zero them
    n1s, n2s, bs = np.where(ok, n1, 1.0), np.where(ok, n2, 1.0), np.where(ok, b, 1.0)
    grad_b = (q / (4.0 * bs))[..., None] * (r / n1s[..., None] + r_minus_s / n2s[..., None])
    f = (V0 / sigma) * np.exp(-bs / sigma)[..., None] * grad_b
    return np.where(ok[..., None], f, 0.0)


def _reference_view_weight(e: np.ndarray, f: np.ndarray, cos_phi: float, out_weight: float) -> np.ndarray:
    if cos_phi <= -1.0:
        return np.ones(f.shape[:-1])
    towards_source = -f
    in_view = np.sum(e * towards_source, axis=-1) >= np.linalg.norm(f, axis=-1) * cos_phi
    return np.where(in_view, 1.0, out_weight)


def obstacle_accel_reference(pos, vel, e_des, v_des, src_pos, src_vel, src_valid, *,
                             tau, V0, sigma, dt_e, cutoff, vision_angle_deg, out_weight,
                             world_size) -> np.ndarray:
    """dw/dt (N, 2) float64 of every obstacle: the same model as :func:`obstacle_accel_into`,
    evaluated over all pairs with numpy (no grid)."""
    pos = np.asarray(pos, np.float64).reshape(-1, 2)
    vel = np.asarray(vel, np.float64).reshape(-1, 2)
    e_des = np.asarray(e_des, np.float64).reshape(-1, 2)
    v_des = np.asarray(v_des, np.float64).reshape(-1)
    src_pos = np.asarray(src_pos, np.float64).reshape(-1, 2)
    src_vel = np.asarray(src_vel, np.float64).reshape(-1, 2)
    src_valid = np.asarray(src_valid, bool).reshape(-1)
    cos_phi = math.cos(math.radians(vision_angle_deg / 2.0))

    # driving term F0 = (v0 e - w) / tau
    acc = (v_des[:, None] * e_des - vel) / tau
    if cutoff <= 0:
        return acc

    def repulsion(r: np.ndarray, s: np.ndarray, counted: np.ndarray) -> np.ndarray:
        # r, s: (N, K, 2) relative positions and ellipse steps of K sources of each obstacle
        counted = counted & (np.linalg.norm(r, axis=-1) < cutoff)
        f = _reference_pair_forces(r, s, V0, sigma)
        wgt = _reference_view_weight(e_des[:, None, :], f, cos_phi, out_weight)
        return np.sum(np.where(counted[..., None], wgt[..., None] * f, 0.0), axis=1)

    # escorts / payload: s = dt_e * v (zero for a resting source)
    r_src = min_image_delta(pos[:, None, :] - src_pos[None, :, :], world_size)
    s_src = np.broadcast_to(dt_e * src_vel[None, :, :], r_src.shape)
    acc += repulsion(r_src, s_src, np.broadcast_to(src_valid[None, :], r_src.shape[:2]))

    # other obstacles: s = |w_beta| dt_e e_beta (current speed along the desired direction)
    n = pos.shape[0]
    r_obs = min_image_delta(pos[:, None, :] - pos[None, :, :], world_size)
    step_obs = (dt_e * np.linalg.norm(vel, axis=-1))[:, None] * e_des      # (N, 2), s of beta
    s_obs = np.broadcast_to(step_obs[None, :, :], r_obs.shape)              # [alpha, beta]
    acc += repulsion(r_obs, s_obs, ~np.eye(n, dtype=bool))
    return acc
