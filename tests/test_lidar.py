"""escort_sim.lidar: the numba kernel against the float64 brute-force oracle, hand-computed
cases, a hypothesis property test and input validation.

Scenes are built in float32 (what the env stores) and the oracle gets the same float32 values,
so kernel and oracle see identical geometry; they may differ only in rounding.
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from escort_sim import lidar
from escort_sim.lidar import scan, scan_into, scan_reference

W = 50.0
TOL = 1e-4
NO_JIT = os.environ.get("NUMBA_DISABLE_JIT", "0") not in ("", "0")
# the pure-Python kernel is slow: fewer random scenes without the JIT
N_SCENES = 30 if NO_JIT else 40


def assert_scans_match(got, ref, max_range, tol=TOL):
    """Max abs error <= tol and the same +inf pattern, except that a beam whose finite reading
    lies within tol of max_range may be +inf in the other scan (a hit at the range limit)."""
    got = np.asarray(got)
    ref = np.asarray(ref)
    assert got.dtype == np.float32 and ref.dtype == np.float32
    assert got.shape == ref.shape
    assert not np.isnan(got).any() and not np.isnan(ref).any()
    assert not np.isneginf(got).any()
    gi, ri = np.isinf(got), np.isinf(ref)
    flip = gi != ri
    if flip.any():
        finite_side = np.where(gi, ref, got)[flip].astype(np.float64)
        bad = np.flatnonzero(flip)[finite_side < max_range - tol]
        assert bad.size == 0, (f"inf pattern differs at beams {bad[:10].tolist()}: "
                               f"kernel {got[bad[:10]].tolist()} vs reference {ref[bad[:10]].tolist()}")
    both = ~gi & ~ri
    if both.any():
        err = np.abs(got[both].astype(np.float64) - ref[both].astype(np.float64))
        worst = int(np.argmax(err))
        assert err[worst] <= tol, (f"max abs error {err[worst]:.3g} m at beam "
                                   f"{int(np.flatnonzero(both)[worst])}")


def _wrap32(xy):
    out = np.mod(np.asarray(xy, np.float64), W).astype(np.float32)
    out[out >= np.float32(W)] = 0.0
    return out


def _beam_dir(i, n):
    th = -math.pi + i * 2.0 * math.pi / n
    return np.array([math.cos(th), math.sin(th)])


def make_scene(kind: str, rng: np.random.Generator, n_beams: int, max_range: float):
    """(origin (2,), centers (M, 2), radii (M,)) float32 for one scene of the given kind."""
    if kind == "edges":  # origin near an edge or a corner: many discs seen through the wrap
        o = rng.uniform(-2.5, 2.5, 2) % W
        if rng.random() < 0.5:
            o[rng.integers(2)] = rng.uniform(0, W)
    else:
        o = rng.uniform(0, W, 2)
    parts, radii = [], []
    if kind in ("uniform", "edges"):
        m = int(rng.integers(10, 31))
        parts.append(o + rng.uniform(-12, 12, (m, 2)))
        radii.append(rng.uniform(0.2, 1.6, m))
    elif kind == "overlap":  # clusters of mutually overlapping discs
        for _ in range(int(rng.integers(2, 6))):
            centre = o + rng.uniform(-7, 7, 2)
            k = int(rng.integers(2, 6))
            r = rng.uniform(0.4, 1.5, k)
            parts.append(centre + rng.uniform(-0.8, 0.8, (k, 2)))
            radii.append(r)
    elif kind == "inside":  # the origin inside one disc, which sits anywhere in the list
        m = int(rng.integers(1, 15))
        c = o + rng.uniform(-10, 10, (m, 2))
        r = rng.uniform(0.3, 1.5, m)
        j = int(rng.integers(m))
        ang = rng.uniform(-math.pi, math.pi)
        c[j] = o + 0.9 * r[j] * rng.random() * np.array([math.cos(ang), math.sin(ang)])
        parts.append(c)
        radii.append(r)
    elif kind == "near_surface":  # origin just outside a disc: its span is nearly half the circle
        r = rng.uniform(0.3, 2.0)
        ang = rng.uniform(-math.pi, math.pi)
        gap = 10.0 ** rng.uniform(-4, -1)
        parts.append((o + (r + gap) * np.array([math.cos(ang), math.sin(ang)]))[None])
        radii.append([r])
        m = int(rng.integers(0, 10))
        parts.append(o + rng.uniform(-10, 10, (m, 2)))
        radii.append(rng.uniform(0.2, 1.5, m))
    elif kind == "tangent":  # beams grazing discs (tangent up to float32 rounding)
        m = int(rng.integers(3, 12))
        for _ in range(m):
            i = int(rng.integers(n_beams))
            u = _beam_dir(i, n_beams)
            perp = np.array([-u[1], u[0]]) * rng.choice([-1.0, 1.0])
            r = rng.uniform(0.2, 1.5)
            t = rng.uniform(0.5, max_range + 1.0)
            parts.append((o + t * u + r * (1.0 + rng.uniform(-1e-6, 1e-6)) * perp)[None])
            radii.append([r])
    elif kind == "beyond":  # nearest boundary point around and beyond max_range
        m = int(rng.integers(5, 25))
        r = rng.uniform(0.2, 1.5, m)
        dist = r + max_range + rng.uniform(-0.3, 1.5, m)
        ang = rng.uniform(-math.pi, math.pi, m)
        parts.append(o + dist[:, None] * np.stack([np.cos(ang), np.sin(ang)], 1))
        radii.append(r)
    elif kind == "seam":  # bearings around +-pi: the angular interval crosses the beam seam
        m = int(rng.integers(1, 10))
        r = rng.uniform(0.2, 1.5, m)
        dist = r + rng.uniform(0.05, max_range, m)
        ang = math.pi + rng.choice([0.0, 1e-7, -1e-7, 0.01, -0.01, 0.2, -0.2], m)
        parts.append(o + dist[:, None] * np.stack([np.cos(ang), np.sin(ang)], 1))
        radii.append(r)
    elif kind == "empty":
        pass
    else:  # pragma: no cover
        raise ValueError(kind)
    centers = np.concatenate(parts) if parts else np.zeros((0, 2))
    rad = np.concatenate([np.asarray(r, np.float64) for r in radii]) if radii else np.zeros(0)
    o32, c32, r32 = _wrap32(o), _wrap32(centers), rad.astype(np.float32)
    if kind != "inside":  # random discs that happen to cover the origin would blank the scan
        d = c32.astype(np.float64) - o32.astype(np.float64)
        d -= W * np.round(d / W)
        keep = np.sum(d * d, axis=1) - r32.astype(np.float64) ** 2 > 0.0
        c32, r32 = c32[keep], r32[keep]
    return o32, c32, r32


KINDS = ["uniform", "edges", "overlap", "inside", "near_surface", "tangent", "beyond", "seam", "empty"]


# --------------------------------------------------------------------------- kernel vs oracle

@pytest.mark.parametrize("kind", KINDS)
def test_kernel_matches_reference_random_scenes(kind):
    rng = np.random.default_rng([7, KINDS.index(kind)])
    n_inside = 0
    for s in range(N_SCENES):
        n_beams = 512 if s % 4 else int(rng.choice([1, 2, 3, 5, 8, 90, 360, 1024]))
        max_range = 8.0 if s % 3 else float(rng.uniform(1.0, 12.0))
        o, c, r = make_scene(kind, rng, n_beams, max_range)
        kw = dict(n_beams=n_beams, max_range=max_range, world_size=W)
        got = scan(o, c, r, **kw)
        ref = scan_reference(o.astype(np.float64), c.astype(np.float64), r.astype(np.float64), **kw)
        assert_scans_match(got, ref, max_range)
        n_inside += bool(np.all(ref == 0.0))
    if kind == "inside":
        assert n_inside == N_SCENES
    elif kind != "empty":
        assert n_inside == 0


def test_kernel_computes_in_float64():
    """float64 arithmetic inside makes the kernel bit-identical to the oracle on almost every
    beam (float32 arithmetic, e.g. numba's float(float32) -> float32, would not be)."""
    rng = np.random.default_rng(21)
    same = total = 0
    for _ in range(N_SCENES):
        o = rng.uniform(0, W, 2)
        ang = rng.uniform(-math.pi, math.pi, 30)
        dist = rng.uniform(1.0, 9.0, 30)
        c = _wrap32(o + dist[:, None] * np.stack([np.cos(ang), np.sin(ang)], 1))
        o = _wrap32(o)
        r = np.full(30, 0.5, np.float32)
        got = np.empty(512, np.float32)  # float32 origin scalars, as the env kernel passes them
        scan_into(o[0], o[1], c, r, np.ones(30, np.bool_), 512, np.float32(8.0), np.float32(W), got)
        ref = scan_reference(o, c, r)
        assert_scans_match(got, ref, 8.0)
        fin = np.isfinite(ref) & (ref > 0)
        same += int(np.sum(got[fin] == ref[fin]))
        total += int(fin.sum())
    assert total > 1000 and same >= 0.99 * total, f"{same} of {total} beams bit-identical"


def test_kernel_valid_mask_matches_reference_on_valid_subset():
    rng = np.random.default_rng(11)
    out = np.empty(512, np.float32)
    for _ in range(N_SCENES):
        o, c, r = make_scene("uniform", rng, 512, 8.0)
        valid = rng.random(c.shape[0]) < 0.6
        out[:] = np.nan  # overwritten entirely
        scan_into(o[0], o[1], c, r, valid, 512, 8.0, W, out)
        ref = scan_reference(o, c[valid], r[valid], n_beams=512, max_range=8.0, world_size=W)
        assert_scans_match(out, ref, 8.0)


def test_self_exclusion_disc_at_origin_marked_invalid():
    rng = np.random.default_rng(3)
    o = np.array([0.2, 49.9], np.float32)  # near a corner
    others = _wrap32(o + rng.uniform(-6, 6, (6, 2)))
    c = np.concatenate([others[:3], o[None], others[3:]]).astype(np.float32)
    r = np.full(c.shape[0], 0.5, np.float32)
    valid = np.ones(c.shape[0], np.bool_)
    out = np.empty(256, np.float32)
    scan_into(o[0], o[1], c, r, valid, 256, 8.0, W, out)
    assert np.all(out == 0.0)  # own body seen: the origin is inside it
    valid[3] = False
    scan_into(o[0], o[1], c, r, valid, 256, 8.0, W, out)
    assert not np.any(out == 0.0)
    ref = scan_reference(o, np.delete(c, 3, axis=0), 0.5, n_beams=256, max_range=8.0, world_size=W)
    assert_scans_match(out, ref, 8.0)
    valid[:] = False  # nothing valid: no return anywhere
    scan_into(o[0], o[1], c, r, valid, 256, 8.0, W, out)
    assert np.all(np.isposinf(out))


def test_kernel_rejects_short_output_buffer():
    c = np.zeros((1, 2), np.float32)
    with pytest.raises(ValueError):
        scan_into(10.0, 10.0, c, np.ones(1, np.float32), np.ones(1, np.bool_), 64, 8.0, W,
                  np.empty(32, np.float32))


def test_scan_runs_the_kernel(monkeypatch):
    calls = []
    real = lidar.scan_into

    def spy(*args):
        calls.append(args[5])
        return real(*args)

    monkeypatch.setattr(lidar, "scan_into", spy)
    out = lidar.scan([1.0, 2.0], [[4.0, 2.0]], 1.0, n_beams=64)
    assert calls == [64] and out[32] == pytest.approx(2.0)


# --------------------------------------------------------------------------- hand-computed cases

@pytest.mark.parametrize("fn", [scan, scan_reference])
def test_disc_straight_ahead_along_plus_x(fn):
    out = fn([10.0, 20.0], [[15.0, 20.0]], 1.0, n_beams=512, max_range=8.0, world_size=W)
    assert out.dtype == np.float32 and out.shape == (512,)
    assert out[256] == 4.0  # beam 256 points at angle 0 (+x)
    assert np.isposinf(out[0])  # beam 0 points at -pi, away from the disc
    half = math.asin(1.0 / 5.0)
    th = -math.pi + np.arange(512) * 2 * math.pi / 512
    seen = np.abs(th) < half - 1e-3
    unseen = np.abs(th) > half + 1e-3
    assert np.all(np.isfinite(out[seen])) and np.all(np.isposinf(out[unseen]))
    assert np.all(out[seen] >= 4.0) and np.all(out[seen] <= math.sqrt(24.0) + 1e-5)


@pytest.mark.parametrize("fn", [scan, scan_reference])
def test_disc_seen_through_the_wrap(fn):
    # origin at x = 49, disc at x = 4 (5 m away through the x = 50 seam)
    out = fn([49.0, 0.5], [[4.0, 0.5]], 1.0, n_beams=512, max_range=8.0, world_size=W)
    assert out[256] == 4.0 and np.isposinf(out[0])
    # and the other way round: beam 0 points at -pi (-x)
    out = fn([4.0, 0.5], [[49.0, 0.5]], 1.0, n_beams=512, max_range=8.0, world_size=W)
    assert out[0] == pytest.approx(4.0, abs=1e-6) and np.isposinf(out[256])


@pytest.mark.parametrize("fn", [scan, scan_reference])
def test_hit_exactly_at_max_range_counts(fn):
    out = fn([10.0, 10.0], [[19.0, 10.0]], 1.0, n_beams=512, max_range=8.0, world_size=W)
    assert out[256] == 8.0
    out = fn([10.0, 10.0], [[19.5, 10.0]], 1.0, n_beams=512, max_range=8.0, world_size=W)
    assert np.all(np.isposinf(out))


@pytest.mark.parametrize("fn", [scan, scan_reference])
def test_origin_inside_or_on_a_disc_reads_zero(fn):
    out = fn([10.0, 10.0], [[30.0, 30.0], [10.5, 10.2]], [1.0, 1.0], n_beams=128)
    assert out.dtype == np.float32 and np.all(out == 0.0)
    out = fn([10.0, 10.0], [[30.0, 30.0], [11.0, 10.0]], 1.0, n_beams=128)  # on the boundary
    assert np.all(out == 0.0)


@pytest.mark.parametrize("fn", [scan, scan_reference])
def test_no_discs(fn):
    for centers in (np.zeros((0, 2)), [], np.zeros((0, 2), np.float32)):
        out = fn([3.0, 4.0], centers, 0.5, n_beams=64)
        assert out.dtype == np.float32 and out.shape == (64,) and np.all(np.isposinf(out))
    out = fn([3.0, 4.0], np.zeros((0, 2)), np.zeros(0), n_beams=64)
    assert np.all(np.isposinf(out))


def test_scalar_and_array_radii_agree_and_coordinates_wrap():
    rng = np.random.default_rng(5)
    o = np.array([1.0, 48.5])
    c = o + rng.uniform(-7, 7, (12, 2))  # unwrapped: some outside [0, 50)
    a = scan(o, c, 0.5)
    b = scan(o, c, np.full(12, 0.5))
    d = scan(o + [W, -W], np.mod(c, W), 0.5)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a, d)
    assert_scans_match(a, scan_reference(o, c, 0.5), 8.0)


def test_overlapping_discs_nearest_boundary_wins():
    # two overlapping discs on the +x axis: the nearer boundary (x = 13) is the reading
    out = scan([10.0, 10.0], [[14.0, 10.0], [15.5, 10.0]], [1.0, 2.0], n_beams=512)
    assert out[256] == 3.0
    out = scan([10.0, 10.0], [[14.0, 10.0], [15.5, 10.0]], [1.0, 2.5], n_beams=512)
    assert out[256] == 3.0  # 15.5 - 2.5 = 13: both crossings at 3 m


# --------------------------------------------------------------------------- property test

@st.composite
def legal_scenes(draw):
    n_beams = draw(st.integers(1, 96))
    max_range = draw(st.floats(0.1, 12.0))
    m = draw(st.integers(0, 8))
    radii = [draw(st.floats(0.01, 3.0)) for _ in range(m)]
    world = draw(st.floats(2.0 * (max_range + max(radii, default=0.0)) + 0.1, 200.0))
    coord = st.floats(-2.0 * world, 2.0 * world, allow_nan=False, allow_infinity=False)
    origin = [draw(coord), draw(coord)]
    near = st.floats(-max_range - 3.0, max_range + 3.0)
    centers = [[origin[0] + draw(near), origin[1] + draw(near)] if draw(st.booleans())
               else [draw(coord), draw(coord)] for _ in range(m)]
    return origin, np.array(centers, np.float64).reshape(m, 2), radii, n_beams, max_range, world


@settings(max_examples=200, deadline=None)
@given(legal_scenes())
def test_hypothesis_output_is_finite_or_inf_in_range(scene):
    origin, centers, radii, n_beams, max_range, world = scene
    out = scan(origin, centers, np.array(radii, np.float64), n_beams=n_beams, max_range=max_range,
               world_size=world)
    assert out.dtype == np.float32 and out.shape == (n_beams,)
    assert not np.isnan(out).any()
    finite = np.isfinite(out)
    assert np.all(np.isposinf(out[~finite]))
    assert np.all((out[finite] >= 0.0) & (out[finite] <= np.float32(max_range)))


# --------------------------------------------------------------------------- validation

GOOD = dict(origin_xy=[1.0, 2.0], centers_xy=[[3.0, 4.0]], radii=0.5)


@pytest.mark.parametrize("fn", [scan, scan_reference])
@pytest.mark.parametrize("change, match", [
    (dict(origin_xy=[1.0, 2.0, 3.0]), r"origin_xy must have shape \(2,\)"),
    (dict(origin_xy=[[1.0, 2.0]]), r"origin_xy must have shape \(2,\)"),
    (dict(origin_xy=[np.nan, 2.0]), "origin_xy must be finite"),
    (dict(origin_xy=["a", "b"]), "numeric"),
    (dict(centers_xy=[[1.0, 2.0, 3.0]]), r"centers_xy must have shape \(M, 2\)"),
    (dict(centers_xy=[1.0, 2.0]), r"centers_xy must have shape \(M, 2\)"),
    (dict(centers_xy=[[3.0, np.inf]]), "centers_xy must be finite; row 0"),
    (dict(radii=[0.5, 0.5]), r"radii must be a scalar or have shape \(1,\)"),
    (dict(radii=0.0), "radii must be finite and > 0"),
    (dict(radii=-1.0), "radii must be finite and > 0"),
    (dict(radii=np.nan), "radii must be finite and > 0"),
    (dict(n_beams=0), "n_beams=0 is invalid"),
    (dict(n_beams=8.0), "n_beams=8.0 is invalid"),
    (dict(n_beams=True), "n_beams=True is invalid"),
    (dict(max_range=0.0), "max_range=0.0 is invalid"),
    (dict(max_range=float("nan")), "max_range=nan is invalid"),
    (dict(world_size=-50.0), "world_size=-50.0 is invalid"),
    (dict(world_size=16.0), "must be < world_size/2"),
    (dict(radii=17.0), "must be < world_size/2"),
])
def test_invalid_inputs_raise_clear_errors(fn, change, match):
    args = {**GOOD, **change}
    kw = {k: args.pop(k) for k in ("n_beams", "max_range", "world_size") if k in args}
    with pytest.raises(ValueError, match=match):
        fn(args["origin_xy"], args["centers_xy"], args["radii"], **kw)
