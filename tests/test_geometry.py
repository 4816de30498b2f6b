"""Torus helpers: the fast wrap is bit-equal to Python's ``%``; nearest image and distance."""

from __future__ import annotations

import numba as nb
import numpy as np
import pytest

from escort_sim.geometry import (
    dist2,
    min_image,
    min_image_delta,
    wrap_coord,
    wrap_positions,
)


@nb.njit
def _wrap_by_mod(x, size):
    """The plain definition wrap_coord replaces: Python's % and the float32 edge fix."""
    y = x % size
    if y >= size:
        y = 0.0 * size
    return y


@nb.njit
def _wrap_all(xs, size, out):
    for i in range(xs.shape[0]):
        out[i] = wrap_coord(xs[i], size)


@nb.njit
def _ref_all(xs, size, out):
    for i in range(xs.shape[0]):
        out[i] = _wrap_by_mod(xs[i], size)


def _edge_values(size: float) -> np.ndarray:
    base = [0.0, -0.0, size, -size, 2 * size, -2 * size, 3 * size, 0.5 * size, -0.5 * size, 1e-300, -1e-300,
            -1e-20, -1e-8, 1e-8, np.inf, -np.inf, np.nan, 1e30, -1e30]
    vals = []
    for v in base:
        vals.append(v)
        if np.isfinite(v):
            vals += [np.nextafter(v, np.inf), np.nextafter(v, -np.inf)]
    return np.array(vals, np.float64)


@pytest.mark.parametrize("size", [50.0, 1.0, 37.3, 1e-3])
def test_wrap_coord_is_bit_equal_to_python_mod(size):
    rng = np.random.default_rng(0)
    xs = np.concatenate([_edge_values(size), rng.uniform(-3 * size, 3 * size, 20000),
                         rng.uniform(-1e-6, 1e-6, 2000) * size,
                         (rng.uniform(0, 1, 2000) * size).astype(np.float32).astype(np.float64)])
    fast = np.empty_like(xs)
    ref = np.empty_like(xs)
    _wrap_all(xs, size, fast)
    _ref_all(xs, size, ref)
    nan = np.isnan(ref)
    assert np.array_equal(np.isnan(fast), nan)
    assert np.array_equal(fast[~nan].view(np.int64), ref[~nan].view(np.int64))  # bit-equal, signed zeros too
    finite = np.isfinite(xs)
    assert ((fast[finite] >= 0) & (fast[finite] < size)).all()
    # float32 inputs (positions are stored as float32) promote the same way
    xs32 = xs[finite].astype(np.float32)
    fast32 = np.empty(xs32.shape, np.float64)
    ref32 = np.empty(xs32.shape, np.float64)
    _wrap_all(xs32, size, fast32)
    _ref_all(xs32, size, ref32)
    assert np.array_equal(fast32.view(np.int64), ref32.view(np.int64))


@nb.njit
def _dist2_by_min_image(ax, ay, bx, by, size):
    dx = min_image(ax - bx, size)
    dy = min_image(ay - by, size)
    return dx * dx + dy * dy


@nb.njit
def _both_dist2(a, b, size, out):
    for i in range(a.shape[0]):
        out[i, 0] = dist2(a[i, 0], a[i, 1], b[i, 0], b[i, 1], size)
        out[i, 1] = _dist2_by_min_image(a[i, 0], a[i, 1], b[i, 0], b[i, 1], size)


@pytest.mark.parametrize("size", [50.0, 37.3, 1.0])
def test_dist2_is_bit_equal_to_the_min_image_form(size):
    rng = np.random.default_rng(2)
    a = np.concatenate([rng.uniform(0, size, (20000, 2)), rng.uniform(-0.5 * size, size, (5000, 2)),
                        np.array([[0.0, 0.0], [size, size], [0.5 * size, 0.0], [0.0, 0.5 * size]])])
    b = np.concatenate([rng.uniform(0, size, (20000, 2)), rng.uniform(0, size, (5000, 2)),
                        np.array([[0.5 * size, 0.5 * size], [0.0, 0.0], [0.0, 0.5 * size], [0.5 * size, size]])])
    for cast in (np.float64, np.float32):
        out = np.empty((len(a), 2))
        _both_dist2(a.astype(cast), b.astype(cast), size, out)
        assert np.array_equal(out[:, 0].view(np.int64), out[:, 1].view(np.int64))


def test_min_image_and_dist2_agree_with_the_vectorised_twin():
    rng = np.random.default_rng(1)
    a = rng.uniform(0, 50, (500, 2))
    b = rng.uniform(0, 50, (500, 2))
    d = min_image_delta(a - b, 50.0)
    assert (np.abs(d) <= 25.0).all()
    for i in range(500):
        dx = min_image(a[i, 0] - b[i, 0], 50.0)
        dy = min_image(a[i, 1] - b[i, 1], 50.0)
        assert dx == pytest.approx(d[i, 0], abs=1e-12) and dy == pytest.approx(d[i, 1], abs=1e-12)
        assert dist2(a[i, 0], a[i, 1], b[i, 0], b[i, 1], 50.0) == pytest.approx((d[i] ** 2).sum(), rel=1e-12)
    w = wrap_positions(np.array([-1e-9, 50.0, 75.0, -25.0]), 50.0)
    assert ((w >= 0) & (w < 50.0)).all() and w.dtype == np.float32
