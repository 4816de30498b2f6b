"""Torus geometry: wrapping and nearest periodic image, the one definition of each.

Scalar functions are numba-compiled (callable from kernels; plain Python with
NUMBA_DISABLE_JIT=1); ``wrap_positions`` and ``min_image_delta`` are their numpy twins for
arrays (tests, references, tools).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np


@nb.njit(cache=True, inline="always")
def wrap_coord(x, size):
    """Map a coordinate into [0, size); robust to float32 rounding at the upper edge.

    Equal to Python's ``x % size`` (then the edge fix) for every x, but one period either side
    of the world, where every kernel's coordinates are, costs an add instead of an ``fmod``:
    there ``fmod`` is exact (x, x - size by Sterbenz's lemma) and Python's sign rule adds size
    to a negative remainder, exactly the branches below; ``+ 0.0`` maps -0.0 to +0.0 as ``%``
    does. Tested bit-equal to ``%`` (tests/test_geometry.py)."""
    if 0.0 <= x < size:
        y = x + 0.0
    elif size <= x < 2.0 * size:
        y = x - size
    elif -size <= x < 0.0:
        y = x + size
    else:
        y = x % size
    if y >= size:  # x % size can round up to size for tiny negative x in float32
        y = 0.0 * size
    return y


@nb.njit(cache=True, inline="always")
def min_image(d, size):
    """Nearest-image component of a difference d (result in [-size/2, size/2])."""
    half = 0.5 * size
    if d > half:
        d -= size
    elif d < -half:
        d += size
    # a second correction covers |d| up to 1.5 * size (differences of unwrapped inputs)
    if d > half:
        d -= size
    elif d < -half:
        d += size
    return d


@nb.njit(cache=True, inline="always")
def dist2(ax, ay, bx, by, size):
    """Squared nearest-image distance between points (ax, ay) and (bx, by): bit-equal to
    ``min_image(ax - bx)**2 + min_image(ay - by)**2`` for differences up to 1.5 size (the range
    min_image handles), as min(|d|, size - |d|) has the same magnitude as min_image(d) (IEEE
    a - b == -(b - a)); written without the sign branches, which mispredict for points spread
    over the torus (tested bit-equal)."""
    dx = abs(ax - bx)
    dy = abs(ay - by)
    dx = min(dx, size - dx)
    dy = min(dy, size - dy)
    return dx * dx + dy * dy


@nb.njit(cache=True, inline="always")
def clip_speed(vx, vy, vmax):
    """(vx, vy) with its norm clipped to vmax, direction kept (compute in float64 so squaring a
    huge float32 component cannot overflow)."""
    sp = math.sqrt(vx * vx + vy * vy)
    if sp > vmax:
        return vx * (vmax / sp), vy * (vmax / sp)
    return vx, vy


def wrap_positions(xy: np.ndarray, size: float) -> np.ndarray:
    """Vectorised wrap for arrays (any shape), float32 result in [0, size)."""
    out = np.mod(np.asarray(xy, np.float32), np.float32(size))
    out[out >= size] = 0.0
    return out


def min_image_delta(d: np.ndarray, size: float) -> np.ndarray:
    """Vectorised nearest-image difference (any shape): the numpy twin of :func:`min_image`
    (they differ only at exactly +-size/2, where both images are equally near)."""
    d = np.asarray(d)
    return d - size * np.round(d / size)
