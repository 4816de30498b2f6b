"""The social force's cell grid: which obstacle pairs lie within the cutoff, in a fixed order.

The torus of side ``world_size`` is cut into n x n cells of side ``world_size / n >= cutoff``
(:func:`grid_dims`), so every obstacle within the cutoff of obstacle i lies in i's 3x3 cells.
The grid is a counting sort of the obstacles by cell (:func:`sort_into_cells`): the three cells
of a neighbouring column are one contiguous run of sorted positions, each obstacle's ellipse
step is computed once per call, and :func:`gather_grid` lists i's candidates within the cutoff
without branches, in the order that fixes the force sums (columns cx-1, cx, cx+1, rows cy-1 to
cy+1, descending index within a cell). :class:`ForceGrid` is all the scratch of
:func:`escort_sim.social_force.obstacle_accel_into`, the batch of pairs included; the forces
themselves are in :mod:`escort_sim.social_force`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba as nb
import numpy as np

MAX_CELLS = 64
"""Upper bound on cells per side of the grid (bounds the scratch size for tiny cutoffs)."""

# Rows of ForceGrid.pairs: one candidate pair (obstacle i, neighbour p) per column.
PAIR_RX, PAIR_RY = 0, 1  # r = x_i - x_p (nearest image)
PAIR_SX, PAIR_SY = 2, 3  # the neighbour's ellipse step s
PAIR_EX, PAIR_EY = 4, 5  # obstacle i's desired direction e
PAIR_GX, PAIR_GY = 6, 7  # g = r/|r| + (r - s)/|r - s|
PAIR_Q, PAIR_B2 = 8, 9  # |r| + |r - s| and (|r| + |r - s|)^2 - |s|^2 (= 4 b^2)
PAIR_KEEP = 10  # 1.0 if the pair may have a non-zero weighted force, else 0.0
PAIR_ROWS = 11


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
    pairs: np.ndarray
    """(PAIR_ROWS, 2N) float64 candidate pairs of a batch of obstacles, one row per quantity
    (``PAIR_RX`` ...): see ``escort_sim.social_force._batch_pair_geometry``."""
    pair_owner: np.ndarray
    """(2N,) int32 obstacle i of each pair in ``pairs``."""
    kept: np.ndarray
    """(2N,) int32 columns of the batch's kept pairs."""
    obs_acc: np.ndarray
    """(N, 2) float64 repulsion of each obstacle from the other obstacles."""


@nb.njit(cache=True)
def new_force_grid(n_obstacles, n_cells):
    """Scratch for :func:`obstacle_accel_into` with up to ``n_obstacles`` obstacles in a grid of
    ``n_cells = grid_dims(world_size, cutoff)`` cells per side (callable from kernels)."""
    m = max(n_obstacles, 1)
    return ForceGrid(np.empty(n_cells * n_cells + 1, np.int32), np.empty(n_cells * n_cells, np.int32),
                     np.empty(m, np.int32), np.empty(m, np.int32), np.empty(m, np.int32), np.empty(m, np.int32),
                     np.empty((m, 4), np.float64), np.empty((m, 3), np.float64), np.empty((m, 2), np.float64),
                     np.empty((PAIR_ROWS, 2 * m), np.float64), np.empty(2 * m, np.int32), np.empty(2 * m, np.int32),
                     np.empty((m, 2), np.float64))


@nb.njit(cache=True, inline="always")
def cell_index(x, cell_w, n):
    c = int(math.floor(x / cell_w))
    if c < 0:
        c = 0
    elif c >= n:
        c = n - 1
    return c


@nb.njit(cache=True, inline="always")
def wrap_run(c, n, world_size):
    """Neighbouring cell index c in [-1, n] wrapped into [0, n), and the image shift of its
    obstacles seen from the centre cell (0.0, or +-world_size when c wrapped)."""
    if c < 0:
        return c + n, -world_size
    if c >= n:
        return c - n, world_size
    return c, 0.0


@nb.njit(cache=True)
def sort_into_cells(pos, vel, e_des, dt_e, cell_w, n, grid):
    """Counting sort of the obstacles by cell c = cx * n + cy, descending index within a cell;
    fills grid.pts (position and ellipse step, float64) in that order."""
    start, fill, cell_x, cell_y, rank, pts = (grid.cell_start, grid.cell_fill, grid.cell_x, grid.cell_y,
                                              grid.rank, grid.pts)
    n_obs = pos.shape[0]
    for c in range(n * n + 1):
        start[c] = 0
    for j in range(n_obs):
        cx = cell_index(np.float64(pos[j, 0]), cell_w, n)
        cy = cell_index(np.float64(pos[j, 1]), cell_w, n)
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
def gather_near(lo, hi, skip, xi, yi, offx, offy, pts, cut2, near, m):
    """Append the sorted positions lo..hi-1 (but ``skip``) closer than the cutoff to near[m:]
    with r = x_i - x_p - off, where ``off`` (0 or +-world_size per axis) is the image shift of
    the neighbouring cell run (see :func:`gather_grid`); branch-free (the count advances by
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
def gather_grid(i, xi, yi, n, cut2, world_size, grid):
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
        cx, offx = wrap_run(grid.cell_x[i] + ox, n, world_size)
        row = cx * n
        if cy >= 1 and cy + 1 < n:
            m = gather_near(start[row + cy - 1], start[row + cy + 2], me, xi, yi, offx, 0.0, pts, cut2, near, m)
        else:
            for oy in range(-1, 2):
                c, offy = wrap_run(cy + oy, n, world_size)
                m = gather_near(start[row + c], start[row + c + 1], me, xi, yi, offx, offy, pts, cut2, near, m)
    return m
