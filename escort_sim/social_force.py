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
  are found with a cell grid (3x3 neighbouring cells of side >= cutoff, with wrap), so the cost
  is linear in N at fixed density. The grid is a counting sort of the obstacles by cell
  (:class:`ForceGrid`): the three cells of a neighbouring column are one contiguous run, each
  obstacle's ellipse step is computed once per call, the candidates within the cutoff are
  gathered without branches before their forces are summed, and each source (escort, payload)
  visits only its own 3x3 cells. The summation order is fixed -- per obstacle: the sources in
  slot order, then the other obstacles with cells in 3x3 order and descending index within a
  cell -- so results are reproducible to the bit.
* :func:`obstacle_accel_reference` -- plain float64 numpy, all pairs, written for clarity; the
  tests compare the kernel against it.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba as nb
import numpy as np

from escort_sim.geometry import min_image, min_image_delta, wrap_coord

EPS_DIST = 1e-9
"""Distances (|r|, |r - s|, b) below this many metres count as coincident: zero force."""

MAX_CELLS = 64
"""Upper bound on cells per side of the grid (bounds the scratch size for tiny cutoffs)."""


# --------------------------------------------------------------------------- grid helpers

@nb.njit(cache=True)
def grid_dims(world_size, cutoff):
    """Cells per side of the obstacle grid: ``max(1, floor(world_size / cutoff))``, capped at
    :data:`MAX_CELLS`, so that every cell is ``world_size / n_cells >= cutoff`` wide.

    The caller allocates the kernel's scratch once from it (:func:`new_force_grid`).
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


class ForceGrid(NamedTuple):
    """Scratch of :func:`obstacle_accel_into` for N obstacles in an n x n grid (overwritten by
    every call; one per concurrently running call). Build it with :func:`new_force_grid`."""

    cell_start: np.ndarray
    """(n*n + 1,) int32: obstacles of cell c are at sorted positions cell_start[c]:cell_start[c+1]."""
    cell_fill: np.ndarray
    """(n*n,) int32 fill pointers of the counting sort."""
    cell_x: np.ndarray
    """(N,) int32 column of each obstacle."""
    cell_y: np.ndarray
    """(N,) int32 row of each obstacle."""
    rank: np.ndarray
    """(N,) int32 sorted position of each obstacle."""
    order: np.ndarray
    """(N,) int32 obstacle at each sorted position (the inverse of rank)."""
    pts: np.ndarray
    """(N, 4) float64 per sorted position: x, y and the ellipse step s = dt_e |w| e."""
    near: np.ndarray
    """(N, 3) float64 candidates of one obstacle within the cutoff: r (2) and sorted position."""
    src_acc: np.ndarray
    """(N, 2) float64 repulsion of each obstacle from the sources (escorts, payload)."""


@nb.njit(cache=True)
def new_force_grid(n_obstacles, n_cells):
    """Scratch for :func:`obstacle_accel_into` with up to ``n_obstacles`` obstacles in a grid of
    ``n_cells = grid_dims(world_size, cutoff)`` cells per side (callable from kernels)."""
    m = max(n_obstacles, 1)
    return ForceGrid(np.empty(n_cells * n_cells + 1, np.int32), np.empty(n_cells * n_cells, np.int32),
                     np.empty(m, np.int32), np.empty(m, np.int32), np.empty(m, np.int32), np.empty(m, np.int32),
                     np.empty((m, 4), np.float64), np.empty((m, 3), np.float64), np.empty((m, 2), np.float64))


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
def _ellipse_coef(n1, n2, sx, sy, V0, sigma):
    """|f| / |g| for g = r/|r| + (r - s)/|r - s| (n1 = |r|, n2 = |r - s|):
    (V0 / sigma) exp(-b / sigma) (n1 + n2) / (4 b); 0 when b is degenerate (< EPS_DIST)."""
    q = n1 + n2
    b2 = q * q - (sx * sx + sy * sy)
    if b2 <= 0.0:
        return 0.0
    b = 0.5 * math.sqrt(b2)
    if b < EPS_DIST:
        return 0.0
    return (V0 / sigma) * math.exp(-b / sigma) * q / (4.0 * b)


@nb.njit(cache=True, inline="always")
def _focal_distances(rx, ry, sx, sy):
    """(|r|, |r - s|, r - s) of one source: the distances to the ellipse's two foci."""
    dx = rx - sx
    dy = ry - sy
    return math.sqrt(rx * rx + ry * ry), math.sqrt(dx * dx + dy * dy), dx, dy


@nb.njit(cache=True, inline="always")
def _pair_force(rx, ry, sx, sy, V0, sigma):
    """f = -grad_r V(b(r, s)) for one source (float64 scalars); zero when degenerate."""
    n1, n2, dx, dy = _focal_distances(rx, ry, sx, sy)
    if n1 < EPS_DIST or n2 < EPS_DIST:
        return 0.0, 0.0
    coef = _ellipse_coef(n1, n2, sx, sy, V0, sigma)
    if coef == 0.0:
        return 0.0, 0.0
    return coef * (rx / n1 + dx / n2), coef * (ry / n1 + dy / n2)


@nb.njit(cache=True, inline="always")
def _view_weight(ex, ey, fx, fy, cos_phi, out_weight):
    """HM95 vision weight: 1 if the direction towards the source (-f) lies in the cone."""
    if cos_phi <= -1.0:  # a 360 degree cone sees everything (avoid rounding at e = f/|f|)
        return 1.0
    a = -(ex * fx + ey * fy)
    if cos_phi <= 0.0 and a >= 0.0:  # the test below holds: |f| cos_phi <= 0 <= a (saves the sqrt)
        return 1.0
    fn = math.sqrt(fx * fx + fy * fy)
    if a >= fn * cos_phi:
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


@nb.njit(cache=True, inline="always")
def _wrap_run(c, n, world_size):
    """Neighbouring cell index c in [-1, n] wrapped into [0, n), and the image shift of its
    obstacles seen from the centre cell (0.0, or +-world_size when c wrapped)."""
    if c < 0:
        return c + n, -world_size
    if c >= n:
        return c - n, world_size
    return c, 0.0


@nb.njit(cache=True)
def _sort_into_cells(pos, vel, e_des, dt_e, cell_w, n, grid):
    """Counting sort of the obstacles by cell c = cx * n + cy, descending index within a cell;
    fills grid.pts (position and ellipse step, float64) in that order."""
    start, fill, cell_x, cell_y, rank, pts = (grid.cell_start, grid.cell_fill, grid.cell_x, grid.cell_y,
                                              grid.rank, grid.pts)
    n_obs = pos.shape[0]
    for c in range(n * n + 1):
        start[c] = 0
    for j in range(n_obs):
        cx = _cell_index(np.float64(pos[j, 0]), cell_w, n)
        cy = _cell_index(np.float64(pos[j, 1]), cell_w, n)
        cell_x[j] = cx
        cell_y[j] = cy
        start[cx * n + cy + 1] += 1
    for c in range(n * n):
        start[c + 1] += start[c]
        fill[c] = start[c]
    for j in range(n_obs - 1, -1, -1):
        c = cell_x[j] * n + cell_y[j]
        p = fill[c]
        fill[c] = p + 1
        rank[j] = p
        grid.order[p] = j
        wx = np.float64(vel[j, 0])
        wy = np.float64(vel[j, 1])
        step = dt_e * math.sqrt(wx * wx + wy * wy)  # an obstacle's step: its speed along its desired direction
        pts[p, 0] = np.float64(pos[j, 0])
        pts[p, 1] = np.float64(pos[j, 1])
        pts[p, 2] = step * np.float64(e_des[j, 0])
        pts[p, 3] = step * np.float64(e_des[j, 1])


@nb.njit(cache=True, inline="always")
def _gather_near(lo, hi, skip, xi, yi, offx, offy, pts, cut2, near, m):
    """Append the sorted positions lo..hi-1 (but ``skip``) closer than the cutoff to near[m:]
    with r = x_i - x_p - off, where ``off`` (0 or +-world_size per axis) is the image shift of
    the neighbouring cell run (see :func:`_gather_grid`); branch-free (the count advances by
    the test)."""
    for p in range(lo, hi):
        rx = (xi - pts[p, 0]) - offx
        ry = (yi - pts[p, 1]) - offy
        near[m, 0] = rx
        near[m, 1] = ry
        near[m, 2] = p
        m += (rx * rx + ry * ry < cut2) & (p != skip)
    return m


@nb.njit(cache=True, inline="always")
def _source_forces_one(xi, yi, ex, ey, src_pos, src_vel, src_valid, V0, sigma, dt_e, cut2, cos_phi, out_weight,
                       world_size):
    """Weighted repulsion on one obstacle from every valid source, summed in source order."""
    ax = 0.0
    ay = 0.0
    for k in range(src_pos.shape[0]):
        if not src_valid[k]:
            continue
        rx = min_image(xi - np.float64(src_pos[k, 0]), world_size)
        ry = min_image(yi - np.float64(src_pos[k, 1]), world_size)
        if rx * rx + ry * ry >= cut2:
            continue
        fx, fy = _pair_force(rx, ry, dt_e * np.float64(src_vel[k, 0]), dt_e * np.float64(src_vel[k, 1]), V0, sigma)
        wgt = _view_weight(ex, ey, fx, fy, cos_phi, out_weight)
        ax += wgt * fx
        ay += wgt * fy
    return ax, ay


_CELL_EDGE_TOL = 1e-9
"""A source this close (in cells) to a cell boundary is checked against every obstacle: there
the rounding of x / cell_width could put a neighbour within the cutoff two cells away."""


@nb.njit(cache=True)
def _source_forces_grid(pos, e_des, src_pos, src_vel, src_valid, V0, sigma, dt_e, cut2, cos_phi, out_weight,
                        world_size, n, grid):
    """grid.src_acc[i] = the repulsion on obstacle i from the valid sources, the same sums as
    :func:`_source_forces_one` (each obstacle gets its terms in source order from 0.0), but each
    source only visits the obstacles of its 3x3 cells (grid sorted by :func:`_sort_into_cells`)."""
    n_obs = pos.shape[0]
    acc, start, order, pts = grid.src_acc, grid.cell_start, grid.order, grid.pts
    for i in range(n_obs):
        acc[i, 0] = 0.0
        acc[i, 1] = 0.0
    cell_w = world_size / n
    for k in range(src_pos.shape[0]):
        if not src_valid[k]:
            continue
        skx = np.float64(src_pos[k, 0])
        sky = np.float64(src_pos[k, 1])
        sx = dt_e * np.float64(src_vel[k, 0])
        sy = dt_e * np.float64(src_vel[k, 1])
        ux = wrap_coord(skx, world_size) / cell_w
        uy = wrap_coord(sky, world_size) / cell_w
        fx_ = ux - math.floor(ux)
        fy_ = uy - math.floor(uy)
        if min(fx_, 1.0 - fx_, fy_, 1.0 - fy_) < _CELL_EDGE_TOL:
            lo_p, hi_p, runs = 0, n_obs, 1  # next to a boundary: every obstacle
        else:
            lo_p, hi_p, runs = 0, 0, 9
        cx = _cell_index(wrap_coord(skx, world_size), cell_w, n)
        cy = _cell_index(wrap_coord(sky, world_size), cell_w, n)
        for r in range(runs):
            if runs == 9:
                c = _wrap_run(cx + r // 3 - 1, n, 0.0)[0] * n + _wrap_run(cy + r % 3 - 1, n, 0.0)[0]
                lo_p = start[c]
                hi_p = start[c + 1]
            for p in range(lo_p, hi_p):
                rx = min_image(pts[p, 0] - skx, world_size)
                ry = min_image(pts[p, 1] - sky, world_size)
                if rx * rx + ry * ry >= cut2:
                    continue
                i = order[p]
                fx, fy = _pair_force(rx, ry, sx, sy, V0, sigma)
                wgt = _view_weight(np.float64(e_des[i, 0]), np.float64(e_des[i, 1]), fx, fy, cos_phi, out_weight)
                acc[i, 0] += wgt * fx
                acc[i, 1] += wgt * fy


@nb.njit(cache=True, inline="always")
def _gather_grid(i, xi, yi, n, cut2, world_size, grid):
    """Candidates of obstacle i within the cutoff from the sorted grid, in the fixed order:
    columns cx-1, cx, cx+1, each from row cy-1 to cy+1 (one contiguous run of sorted positions
    unless the column wraps in y), descending index within a cell. Fills grid.near[:m] (r, row of
    grid.pts = sorted position); returns m.

    The nearest image comes from the cell adjacency instead of a per-pair ``min_image``: an
    obstacle in a wrapped neighbour run is shifted by the world size (``x_i - x_p - off``, the
    same operations as ``min_image``'s one correction). With cells of width w >= cutoff and n >= 3
    cells per side this is the nearest image of every pair within the cutoff (a different
    image is at least (n - 1) w >= 2 cutoff away in that axis), so the accepted candidates and
    their r are the same to the bit as with ``min_image``."""
    start, pts, near = grid.cell_start, grid.pts, grid.near
    cy = grid.cell_y[i]
    me = grid.rank[i]
    m = 0
    for ox in range(-1, 2):
        cx, offx = _wrap_run(grid.cell_x[i] + ox, n, world_size)
        row = cx * n
        if cy >= 1 and cy + 1 < n:
            m = _gather_near(start[row + cy - 1], start[row + cy + 2], me, xi, yi, offx, 0.0, pts, cut2, near, m)
        else:
            for oy in range(-1, 2):
                c, offy = _wrap_run(cy + oy, n, world_size)
                m = _gather_near(start[row + c], start[row + c + 1], me, xi, yi, offx, offy, pts, cut2, near, m)
    return m


_VIEW_MARGIN = 1e-9
"""Relative margin of the cheap out-of-view test in :func:`_weighted_pair_force` (the exact
test differs from it by a few ulps of rounding, ~1e-15)."""


@nb.njit(cache=True, inline="always")
def _weighted_pair_force(rx, ry, sx, sy, V0, sigma, ex, ey, cos_phi, out_weight):
    """``_view_weight(e, f) * f`` with ``f = _pair_force(r, s)``, the same to the bit, cheaper
    for a source that is clearly out of view when out-of-view sources count for nothing
    (``out_weight == 0``, the default): f = coef * g with coef > 0 and
    g = r/|r| + (r - s)/|r - s|, so the cone test on g decides the one on f except within
    rounding of the cone's edge; such a pair is skipped before the semi-minor axis, its exp and
    two divisions, and every pair near the edge gets the exact test on f."""
    n1, n2, dx, dy = _focal_distances(rx, ry, sx, sy)
    if n1 < EPS_DIST or n2 < EPS_DIST:
        return 0.0, 0.0
    gx = rx / n1 + dx / n2
    gy = ry / n1 + dy / n2
    if out_weight == 0.0 and cos_phi > -1.0:
        a = -(ex * gx + ey * gy)
        if a < (cos_phi - _VIEW_MARGIN) * math.sqrt(gx * gx + gy * gy):
            return 0.0, 0.0  # out of view by more than rounding: weight 0
    coef = _ellipse_coef(n1, n2, sx, sy, V0, sigma)
    if coef == 0.0:
        return 0.0, 0.0
    fx = coef * gx
    fy = coef * gy
    wgt = _view_weight(ex, ey, fx, fy, cos_phi, out_weight)
    return wgt * fx, wgt * fy


@nb.njit(cache=True, inline="always")
def _near_forces(m, near, pts, ex, ey, V0, sigma, cos_phi, out_weight):
    """Sum of the weighted forces of the m candidates in grid.near, in their order."""
    ax = 0.0
    ay = 0.0
    for q in range(m):
        p = int(near[q, 2])
        fx, fy = _weighted_pair_force(near[q, 0], near[q, 1], pts[p, 2], pts[p, 3], V0, sigma, ex, ey, cos_phi,
                                      out_weight)
        ax += fx
        ay += fy
    return ax, ay


@nb.njit(cache=True)
def obstacle_accel_into(pos, vel, e_des, v_des, src_pos, src_vel, src_valid,
                        tau, V0, sigma, dt_e, cutoff, cos_phi, out_weight, world_size,
                        grid, out):
    """dw/dt (without fluctuation) of N obstacles into ``out`` (N, 2) float32.

    pos, vel, e_des: (N, 2) float32 obstacle positions (in [0, world_size)), velocities w and
    unit desired directions e; v_des: (N,) desired speeds v0. src_pos, src_vel: (M, 2) float32
    escort/payload positions and velocities, src_valid: (M,) bool (invalid slots are ignored).
    Scalars in :func:`params_from_config` order. grid: a :class:`ForceGrid` for at least N
    obstacles and this world and cutoff (:func:`new_force_grid`; overwritten, one per
    concurrently running call). With a smaller grid, or fewer than 3 cells per side, obstacle
    pairs are summed over all pairs instead (the same forces up to rounding, O(N^2)).

    Sequential on purpose: the caller runs it inside its own ``prange`` over envs.
    """
    n_obs = pos.shape[0]
    cut2 = cutoff * cutoff
    inv_tau = 1.0 / tau

    # driving term
    for i in range(n_obs):
        v0 = np.float64(v_des[i])
        out[i, 0] = (v0 * np.float64(e_des[i, 0]) - np.float64(vel[i, 0])) * inv_tau
        out[i, 1] = (v0 * np.float64(e_des[i, 1]) - np.float64(vel[i, 1])) * inv_tau
    if not (cutoff > 0.0) or n_obs == 0:
        return

    n = grid_dims(world_size, cutoff)
    use_grid = (n >= 3 and grid.cell_start.shape[0] >= n * n + 1 and grid.cell_fill.shape[0] >= n * n
                and min(grid.cell_x.shape[0], grid.cell_y.shape[0], grid.rank.shape[0], grid.order.shape[0],
                        grid.pts.shape[0], grid.near.shape[0], grid.src_acc.shape[0]) >= n_obs)

    # sources (escorts, payload): per obstacle, summed in source order, added before the others
    if use_grid:
        _sort_into_cells(pos, vel, e_des, dt_e, world_size / n, n, grid)
        _source_forces_grid(pos, e_des, src_pos, src_vel, src_valid, V0, sigma, dt_e, cut2, cos_phi, out_weight,
                            world_size, n, grid)
        for i in range(n_obs):
            out[i, 0] += grid.src_acc[i, 0]
            out[i, 1] += grid.src_acc[i, 1]
    else:
        for i in range(n_obs):
            ax, ay = _source_forces_one(np.float64(pos[i, 0]), np.float64(pos[i, 1]), np.float64(e_des[i, 0]),
                                        np.float64(e_des[i, 1]), src_pos, src_vel, src_valid, V0, sigma, dt_e,
                                        cut2, cos_phi, out_weight, world_size)
            out[i, 0] += ax
            out[i, 1] += ay

    if n_obs < 2:
        return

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

    for i in range(n_obs):
        m = _gather_grid(i, np.float64(pos[i, 0]), np.float64(pos[i, 1]), n, cut2, world_size, grid)
        ax, ay = _near_forces(m, grid.near, grid.pts, np.float64(e_des[i, 0]), np.float64(e_des[i, 1]), V0, sigma,
                              cos_phi, out_weight)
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
