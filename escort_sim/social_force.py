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
  are found with a cell grid (3x3 neighbouring cells of side >= cutoff, with wrap;
  :mod:`escort_sim.force_grid`), so the cost is linear in N at fixed density; each source
  (escort, payload) visits only its own 3x3 cells. The obstacle pairs of many obstacles are
  evaluated as one batch: their geometry (two focal distances, g, the cheap cone test) in a
  loop without data-dependent branches, which the compiler runs on SIMD lanes (IEEE sqrt and
  division: the same bits), then the exp and the exact cone test for the pairs that may be in
  view. The summation order is fixed -- per obstacle: the sources in slot order, then the
  other obstacles with cells in 3x3 order and descending index within a cell -- so results
  are reproducible to the bit.
* :func:`obstacle_accel_reference` -- plain float64 numpy, all pairs, written for clarity; the
  tests compare the kernel against it.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from escort_sim.force_grid import (
    PAIR_B2,
    PAIR_EX,
    PAIR_EY,
    PAIR_GX,
    PAIR_GY,
    PAIR_KEEP,
    PAIR_Q,
    PAIR_ROWS,
    PAIR_RX,
    PAIR_RY,
    PAIR_SX,
    PAIR_SY,
    cell_index,
    gather_grid,
    grid_dims,
    sort_into_cells,
    wrap_run,
)
from escort_sim.geometry import min_image, min_image_delta, wrap_coord

EPS_DIST = 1e-9
"""Distances (|r|, |r - s|, b) below this many metres count as coincident: zero force."""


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
    return _coef_from_q_b2(q, q * q - (sx * sx + sy * sy), V0, sigma)


@nb.njit(cache=True, inline="always")
def _coef_from_q_b2(q, b2, V0, sigma):
    """:func:`_ellipse_coef` from q = |r| + |r - s| and b2 = q^2 - |s|^2 (= 4 b^2)."""
    if b2 <= 0.0:
        return 0.0
    b = 0.5 * math.sqrt(b2)
    if b < EPS_DIST:
        return 0.0
    return (V0 / sigma) * math.exp(-b / sigma) * q / (4.0 * b)


@nb.njit(cache=True, inline="always")
def _weighted_force(coef, gx, gy, ex, ey, cos_phi, out_weight):
    """``_view_weight(e, f) * f`` for f = coef * g (0 when coef is 0)."""
    if coef == 0.0:
        return 0.0, 0.0
    fx = coef * gx
    fy = coef * gy
    wgt = _view_weight(ex, ey, fx, fy, cos_phi, out_weight)
    return wgt * fx, wgt * fy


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
    source only visits the obstacles of its 3x3 cells (grid sorted by :func:`sort_into_cells`)."""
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
        cx = cell_index(wrap_coord(skx, world_size), cell_w, n)
        cy = cell_index(wrap_coord(sky, world_size), cell_w, n)
        for r in range(runs):
            if runs == 9:
                c = wrap_run(cx + r // 3 - 1, n, 0.0)[0] * n + wrap_run(cy + r % 3 - 1, n, 0.0)[0]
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
    return _weighted_force(_ellipse_coef(n1, n2, sx, sy, V0, sigma), gx, gy, ex, ey, cos_phi, out_weight)


@nb.njit(cache=True)
def _batch_pair_geometry(count, pairs, cos_phi, out_weight):
    """The branch-free part of :func:`_weighted_pair_force` for pairs[:, :count] (rows
    ``PAIR_RX`` .. ``PAIR_EY`` filled): g, |r| + |r - s|, 4 b^2 and the keep flag (0.0 for a
    degenerate pair, |r| or |r - s| < EPS_DIST, and for a pair that the cheap cone test on g puts
    out of view by more than rounding when ``out_weight == 0``). The same float64 operations as
    the scalar function, with no data-dependent branch: the loop runs several pairs at once (SIMD
    lanes, no mispredicted branches), and each lane's results are the same to the bit."""
    # the cheap test is off (never true) unless out-of-view sources count for nothing
    thr = (cos_phi - _VIEW_MARGIN) if (out_weight == 0.0 and cos_phi > -1.0) else -math.inf
    for q in range(count):  # 2-D indexing, not row views: a view costs a reference count per call
        x = pairs[PAIR_RX, q]
        y = pairs[PAIR_RY, q]
        sx = pairs[PAIR_SX, q]
        sy = pairs[PAIR_SY, q]
        dx = x - sx
        dy = y - sy
        n1 = math.sqrt(x * x + y * y)
        n2 = math.sqrt(dx * dx + dy * dy)
        ok = (n1 >= EPS_DIST) & (n2 >= EPS_DIST)
        d1 = n1 if ok else 1.0  # degenerate lanes divide by 1 (their results are dropped)
        d2 = n2 if ok else 1.0
        gx = x / d1 + dx / d2
        gy = y / d1 + dy / d2
        a = -(pairs[PAIR_EX, q] * gx + pairs[PAIR_EY, q] * gy)
        out_of_view = a < thr * math.sqrt(gx * gx + gy * gy)
        qq = n1 + n2
        pairs[PAIR_GX, q] = gx
        pairs[PAIR_GY, q] = gy
        pairs[PAIR_Q, q] = qq
        pairs[PAIR_B2, q] = qq * qq - (sx * sx + sy * sy)
        pairs[PAIR_KEEP, q] = 1.0 if (ok & (not out_of_view)) else 0.0


@nb.njit(cache=True, inline="always")
def _kept_pair_force(q, pairs, V0, sigma, cos_phi, out_weight):
    """:func:`_weighted_pair_force` of a kept pair q from its batch geometry, the same to the bit."""
    coef = _coef_from_q_b2(pairs[PAIR_Q, q], pairs[PAIR_B2, q], V0, sigma)
    return _weighted_force(coef, pairs[PAIR_GX, q], pairs[PAIR_GY, q], pairs[PAIR_EX, q], pairs[PAIR_EY, q],
                           cos_phi, out_weight)


@nb.njit(cache=True)
def _flush_pairs(count, pairs, pair_owner, kept, acc, V0, sigma, cos_phi, out_weight):
    """acc[pair_owner[q]] += the weighted force of pair q, for the pairs q < count in order.

    Only the kept pairs (:func:`_batch_pair_geometry`) are visited: the others' forces are 0.0
    (or -0.0), and adding a zero to a sum that started at 0.0 changes none of its bits (such a
    sum is never -0.0), so each obstacle's sum is the one over all its candidates in their
    order, the same to the bit. Takes the grid's arrays, not the grid: a call passes fewer words."""
    _batch_pair_geometry(count, pairs, cos_phi, out_weight)
    n_kept = 0
    for q in range(count):  # branch-free compaction of the kept pairs, in order
        kept[n_kept] = q
        n_kept += pairs[PAIR_KEEP, q] != 0.0
    for k in range(n_kept):
        q = kept[k]
        fx, fy = _kept_pair_force(q, pairs, V0, sigma, cos_phi, out_weight)
        i = pair_owner[q]
        acc[i, 0] += fx
        acc[i, 1] += fy


_MIN_BATCH = 16
"""Below this many pairs the last batch is summed pair by pair (:func:`_weighted_pair_force`,
the same bits): the batched loops' set-up and the call cost more than they save there."""


@nb.njit(cache=True, inline="always")
def _obstacle_forces_grid(pos, e_des, V0, sigma, cos_phi, out_weight, world_size, n, cut2, grid, out):
    """Add the obstacle-obstacle forces to out (N, 2): each obstacle's candidates within the
    cutoff (:func:`gather_grid`, in the documented order) are appended to a batch of pairs,
    which is evaluated (:func:`_flush_pairs`) whenever the next obstacle's might not fit and at
    the end; each obstacle's sum starts at 0.0 and is added to out[i] once (as every sum was)."""
    n_obs = pos.shape[0]
    pairs, near, pts, owner, acc = grid.pairs, grid.near, grid.pts, grid.pair_owner, grid.obs_acc
    cap = pairs.shape[1]
    count = 0
    for i in range(n_obs):
        acc[i, 0] = 0.0
        acc[i, 1] = 0.0
    for i in range(n_obs):
        m = gather_grid(i, np.float64(pos[i, 0]), np.float64(pos[i, 1]), n, cut2, world_size, grid)
        if count + m > cap:
            _flush_pairs(count, pairs, owner, grid.kept, acc, V0, sigma, cos_phi, out_weight)
            count = 0
        ex = np.float64(e_des[i, 0])
        ey = np.float64(e_des[i, 1])
        for c in range(m):
            p = int(near[c, 2])
            pairs[PAIR_RX, count] = near[c, 0]
            pairs[PAIR_RY, count] = near[c, 1]
            pairs[PAIR_SX, count] = pts[p, 2]
            pairs[PAIR_SY, count] = pts[p, 3]
            pairs[PAIR_EX, count] = ex
            pairs[PAIR_EY, count] = ey
            owner[count] = i
            count += 1
    if count >= _MIN_BATCH:
        _flush_pairs(count, pairs, owner, grid.kept, acc, V0, sigma, cos_phi, out_weight)
    else:  # a few pairs (sparse crowds): the batch's set-up costs more than it saves
        for q in range(count):
            fx, fy = _weighted_pair_force(pairs[PAIR_RX, q], pairs[PAIR_RY, q], pairs[PAIR_SX, q], pairs[PAIR_SY, q],
                                          V0, sigma, pairs[PAIR_EX, q], pairs[PAIR_EY, q], cos_phi, out_weight)
            i = owner[q]
            acc[i, 0] += fx
            acc[i, 1] += fy
    for i in range(n_obs):
        out[i, 0] += acc[i, 0]
        out[i, 1] += acc[i, 1]


@nb.njit(cache=True)
def obstacle_accel_into(pos, vel, e_des, v_des, src_pos, src_vel, src_valid,
                        tau, V0, sigma, dt_e, cutoff, cos_phi, out_weight, world_size,
                        grid, out):
    """dw/dt (without fluctuation) of N obstacles into ``out`` (N, 2) float32.

    pos, vel, e_des: (N, 2) float32 obstacle positions (in [0, world_size)), velocities w and
    unit desired directions e; v_des: (N,) desired speeds v0. src_pos, src_vel: (M, 2) float32
    escort/payload positions and velocities, src_valid: (M,) bool (invalid slots are ignored).
    Scalars in :func:`params_from_config` order. grid: a :class:`~escort_sim.force_grid.ForceGrid`
    for at least N obstacles and this world and cutoff (``force_grid.new_force_grid``;
    overwritten, one per concurrently running call). With a smaller grid, or fewer than 3
    cells per side, obstacle pairs are summed over all pairs instead (the same forces up to
    rounding, O(N^2)).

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
                        grid.pts.shape[0], grid.near.shape[0], grid.src_acc.shape[0], grid.obs_acc.shape[0]) >= n_obs
                and grid.pairs.shape[0] == PAIR_ROWS
                and min(grid.pairs.shape[1], grid.pair_owner.shape[0], grid.kept.shape[0]) >= n_obs)

    # sources (escorts, payload): per obstacle, summed in source order, added before the others
    if use_grid:
        sort_into_cells(pos, vel, e_des, dt_e, world_size / n, n, grid)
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

    _obstacle_forces_grid(pos, e_des, V0, sigma, cos_phi, out_weight, world_size, n, cut2, grid, out)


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
