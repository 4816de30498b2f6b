"""Obstacle social force (HM95 as stated in the paper): hand-computed two-body cases, the
numerical gradient of V(b), kernel vs all-pairs reference on random crowds, and robustness.

Expected numbers in the two-body tests are written from the formulas by hand:
V(b) = V0 exp(-b / sigma), b = 0.5 sqrt((|r| + |r - s|)^2 - |s|^2), f = -grad_r V.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from escort_sim.config import ObstacleConfig
from escort_sim.force_grid import (
    PAIR_EX,
    PAIR_EY,
    PAIR_ROWS,
    PAIR_RX,
    PAIR_RY,
    PAIR_SX,
    PAIR_SY,
    cell_index,
    gather_grid,
    grid_dims,
    new_force_grid,
    sort_into_cells,
)
from escort_sim.geometry import min_image
from escort_sim.social_force import (
    _flush_pairs,
    _obstacle_repulsion,
    _pair_force,
    _source_forces_grid,
    _source_forces_one,
    _view_weight,
    _weighted_pair_force,
    obstacle_accel_into,
    obstacle_accel_reference,
    params_from_config,
)

V0, SIGMA, TAU, DT_E, CUTOFF, WORLD = 7.8, 0.3, 0.7, 0.4, 5.0, 50.0
K = V0 / SIGMA  # 26 m/s^2: the force scale V0 / sigma


def _arr(x, shape_tail=(2,), dtype=np.float32):
    return np.asarray(x, dtype).reshape((-1,) + shape_tail)


def run_both(pos, vel, e_des, v_des, src_pos=(), src_vel=(), src_valid=(), *, tau=TAU, v0=V0,
             sigma=SIGMA, dt_e=DT_E, cutoff=CUTOFF, vision_angle_deg=200.0, out_weight=0.0,
             world_size=WORLD, scratch_cells=None):
    """(kernel result float32, reference result float64) for the same inputs."""
    pos, vel, e_des = _arr(pos), _arr(vel), _arr(e_des)
    v_des = np.asarray(v_des, np.float32).reshape(-1)
    src_pos, src_vel = _arr(src_pos), _arr(src_vel)
    src_valid = np.asarray(src_valid, bool).reshape(-1)
    n = pos.shape[0]
    n_cells = grid_dims(world_size, cutoff) if scratch_cells is None else scratch_cells
    grid = new_force_grid(n, n_cells)
    out = np.full((n, 2), np.nan, np.float32)
    cos_phi = math.cos(math.radians(vision_angle_deg / 2.0))
    obstacle_accel_into(pos, vel, e_des, v_des, src_pos, src_vel, src_valid, tau, v0, sigma, dt_e,
                        cutoff, cos_phi, out_weight, world_size, grid, out)
    ref = obstacle_accel_reference(pos, vel, e_des, v_des, src_pos, src_vel, src_valid, tau=tau,
                                   V0=v0, sigma=sigma, dt_e=dt_e, cutoff=cutoff,
                                   vision_angle_deg=vision_angle_deg, out_weight=out_weight,
                                   world_size=world_size)
    return out, ref


def assert_both(result, expected, rtol=1e-5, atol=1e-6):
    out, ref = result
    np.testing.assert_allclose(ref, expected, rtol=rtol, atol=atol)
    np.testing.assert_allclose(out, expected, rtol=rtol, atol=atol)


# ----------------------------------------------------------------------------- helpers / config

def test_params_from_config_order_and_values():
    p = params_from_config(ObstacleConfig(), 50.0)
    # sigma = 1.0 m is the project default (docs/model.md, "Range sigma"); the rest is the paper / HM95
    assert p == pytest.approx((0.7, 7.8, 1.0, 0.4, 5.0, math.cos(math.radians(100.0)), 0.0, 50.0))
    assert all(isinstance(x, float) for x in p)


@pytest.mark.parametrize("world,cutoff,expected", [
    (50.0, 5.0, 10), (50.0, 4.9, 10), (50.0, 5.1, 9), (50.0, 25.0, 2), (12.0, 5.0, 2),
    (15.0, 5.0, 3), (4.0, 5.0, 1), (50.0, 0.0, 1), (50.0, 0.01, 64),
])
def test_grid_dims(world, cutoff, expected):
    n = grid_dims(world, cutoff)
    assert n == expected
    if cutoff > 0 and n > 1:
        assert world / n >= cutoff


# ----------------------------------------------------------------------------- two-body cases

def test_driving_term_alone():
    # F0 = (v0 e - w) / tau with v0 = 0.77, e = (0.6, 0.8), w = (0.1, -0.2)
    expected = [[(0.77 * 0.6 - 0.1) / 0.7, (0.77 * 0.8 + 0.2) / 0.7]]
    assert_both(run_both([[10.0, 10.0]], [[0.1, -0.2]], [[0.6, 0.8]], [0.77]), expected)


def test_head_on_resting_source():
    # source 1 m straight ahead, at rest: s = 0 so b = |r| = 1 and f = K exp(-1/sigma) away (-x)
    mag = 26.0 * math.exp(-1.0 / 0.3)  # = 0.927524 m/s^2
    assert mag == pytest.approx(0.9275238, rel=1e-6)
    res = run_both([[10.0, 10.0]], [[0.0, 0.0]], [[1.0, 0.0]], [0.0],
                   [[11.0, 10.0]], [[0.0, 0.0]], [True])
    assert_both(res, [[-mag, 0.0]])


def test_source_at_the_side_is_inside_the_200_degree_cone():
    # 90 degrees off the desired direction: cos 90 = 0 >= cos 100, so fully felt; pushes -y
    mag = 26.0 * math.exp(-1.0 / 0.3)
    res = run_both([[10.0, 10.0]], [[0.0, 0.0]], [[1.0, 0.0]], [0.0],
                   [[10.0, 11.0]], [[0.0, 0.0]], [True])
    assert_both(res, [[0.0, -mag]])


@pytest.mark.parametrize("weight", [0.0, 0.5])
def test_source_behind_is_outside_the_cone(weight):
    # behind (180 degrees off e): outside the 200 degree cone -> weight * force, pushing +x
    mag = 26.0 * math.exp(-1.0 / 0.3)
    res = run_both([[10.0, 10.0]], [[0.0, 0.0]], [[1.0, 0.0]], [0.0],
                   [[9.0, 10.0]], [[0.0, 0.0]], [True], out_weight=weight)
    assert_both(res, [[weight * mag, 0.0]])


def test_full_circle_cone_sees_behind():
    mag = 26.0 * math.exp(-1.0 / 0.3)
    res = run_both([[10.0, 10.0]], [[0.0, 0.0]], [[1.0, 0.0]], [0.0],
                   [[9.0, 10.0]], [[0.0, 0.0]], [True], vision_angle_deg=360.0)
    assert_both(res, [[mag, 0.0]])


@pytest.mark.parametrize("dist,felt", [(5.5, False), (5.0, False), (4.9, True)])
def test_cutoff(dist, felt):
    # only sources strictly closer than 5 m count; at 4.9 m the force is K exp(-4.9 / sigma)
    mag = 26.0 * math.exp(-4.9 / 0.3) if felt else 0.0
    res = run_both([[10.0, 10.0]], [[0.0, 0.0]], [[1.0, 0.0]], [0.0],
                   [[10.0 + dist, 10.0]], [[0.0, 0.0]], [True])
    assert_both(res, [[-mag, 0.0]], rtol=1e-5, atol=1e-12)


def test_invalid_source_is_ignored():
    res = run_both([[10.0, 10.0]], [[0.0, 0.0]], [[1.0, 0.0]], [0.0],
                   [[11.0, 10.0]], [[0.0, 0.0]], [False])
    assert_both(res, [[0.0, 0.0]])


def test_source_across_the_wrap():
    # obstacle at x = 0.5, source at x = 49.5 in a 50 m world: 1 m apart through the edge.
    # The obstacle faces -x (towards the source): pushed +x with K exp(-1/sigma)
    mag = 26.0 * math.exp(-1.0 / 0.3)
    res = run_both([[0.5, 20.0]], [[0.0, 0.0]], [[-1.0, 0.0]], [0.0],
                   [[49.5, 20.0]], [[0.0, 0.0]], [True])
    assert_both(res, [[mag, 0.0]])


def test_two_obstacles_across_the_wrap():
    # x = 0.5 faces -x, x = 49.5 faces +x: they face each other through the edge, both at rest
    mag = 26.0 * math.exp(-1.0 / 0.3)
    res = run_both([[0.5, 20.0], [49.5, 20.0]], [[0.0, 0.0], [0.0, 0.0]],
                   [[-1.0, 0.0], [1.0, 0.0]], [0.0, 0.0])
    assert_both(res, [[mag, 0.0], [-mag, 0.0]])


def test_moving_source_ahead_hand_computed():
    # escort 1 m ahead (+x) moving away at 1 m/s: s = 0.4 * (1, 0), r = (-1, 0).
    # |r| = 1, |r - s| = 1.4, b = 0.5 sqrt(2.4^2 - 0.4^2) = sqrt(1.4);
    # grad b = 2.4 / (4 b) * ((-1, 0) + (-1, 0)) = -(2.4 / (2 sqrt 1.4), 0)
    b = math.sqrt(1.4)
    mag = 26.0 * math.exp(-b / 0.3) * 2.4 / (2.0 * b)
    res = run_both([[10.0, 10.0]], [[0.0, 0.0]], [[1.0, 0.0]], [0.0],
                   [[11.0, 10.0]], [[1.0, 0.0]], [True])
    assert_both(res, [[-mag, 0.0]])


def test_obstacle_source_uses_speed_along_desired_direction():
    # beta at x = 11 moves sideways w = (0, 1) but desires +x: s = |w| dt e = (0.4, 0), so alpha
    # (at rest, facing +x) feels the same force as from the moving escort above.
    # beta: alpha is behind it (outside its cone) -> only its driving term (0 * e - w) / tau.
    b = math.sqrt(1.4)
    mag = 26.0 * math.exp(-b / 0.3) * 2.4 / (2.0 * b)
    res = run_both([[10.0, 10.0], [11.0, 10.0]], [[0.0, 0.0], [0.0, 1.0]],
                   [[1.0, 0.0], [1.0, 0.0]], [0.0, 0.0])
    assert_both(res, [[-mag, 0.0], [0.0, -1.0 / 0.7]])


def _potential(r, s):
    """V(b(r, s)) written out independently of the module."""
    n1 = math.hypot(r[0], r[1])
    n2 = math.hypot(r[0] - s[0], r[1] - s[1])
    b = 0.5 * math.sqrt((n1 + n2) ** 2 - (s[0] ** 2 + s[1] ** 2))
    return V0 * math.exp(-b / SIGMA)


@pytest.mark.parametrize("r,vel", [
    ((-0.7, 0.4), (1.2, -0.3)),
    ((0.3, -1.1), (0.0, 2.0)),
    ((-2.0, -1.5), (-0.8, 0.9)),
    ((0.9, 0.05), (1.0, 0.0)),
])
def test_moving_source_matches_numerical_gradient(r, vel):
    # f = -grad_r V(b) by central differences; the obstacle's cone covers everything (360 deg)
    s = (DT_E * vel[0], DT_E * vel[1])
    h = 1e-6
    src = (20.0, 20.0)
    # the kernel takes float32 positions: differentiate at the r that float32 can represent
    alpha = np.float32([src[0] + r[0], src[1] + r[1]])
    r32 = (float(alpha[0]) - src[0], float(alpha[1]) - src[1])
    f_num = [-(_potential((r32[0] + h, r32[1]), s) - _potential((r32[0] - h, r32[1]), s)) / (2 * h),
             -(_potential((r32[0], r32[1] + h), s) - _potential((r32[0], r32[1] - h), s)) / (2 * h)]
    vel32 = np.float32(vel)
    s32 = (DT_E * float(vel32[0]), DT_E * float(vel32[1]))
    assert s32 == pytest.approx(s, abs=1e-6)
    res = run_both([alpha], [[0.0, 0.0]], [[1.0, 0.0]], [0.0], [src], [vel32], [True],
                   vision_angle_deg=360.0)
    assert_both(res, [f_num], rtol=1e-5, atol=1e-6)


# ----------------------------------------------------------------------------- degenerate geometry

def test_degenerate_geometry_gives_zero_not_nan():
    pos = [[10.0, 10.0], [10.0, 10.0], [30.0, 30.0], [30.25, 30.0]]
    vel = [[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]]
    e = [[1.0, 0.0]] * 4
    # obstacles 0 and 1 coincide (r = 0): nothing between them.
    # escort A rests on obstacle 2 (r = 0). Escort B at x = 29.75 moves with s = 0.4 * 1.25 = 0.5:
    # obstacle 3 (r = 0.5 = s) sits on its second focus, obstacle 2 (r = 0.25) on the segment
    # between the foci (b = 0). Escort C on obstacle 2 has s = 0.25: r = 0 for obstacle 2 and
    # r = s for obstacle 3. All of these contribute zero; what remains is obstacles 2 <-> 3
    # (0.25 m apart, at rest) and escort A -> obstacle 3, each K exp(-0.25 / sigma) along x.
    src = [[30.0, 30.0], [29.75, 30.0], [30.0, 30.0]]
    svel = [[0.0, 0.0], [1.25, 0.0], [0.625, 0.0]]
    out, ref = run_both(pos, vel, e, [0.0] * 4, src, svel, [True, True, True],
                        vision_angle_deg=360.0)
    assert np.all(np.isfinite(out)) and np.all(np.isfinite(ref))
    mag = 26.0 * math.exp(-0.25 / 0.3)
    assert_both((out, ref), [[0.0, 0.0], [0.0, 0.0], [-mag, 0.0], [2.0 * mag, 0.0]])


# ----------------------------------------------------------------------------- kernel vs reference

def _random_case(rng, n, m, world, cluster=False):
    if cluster:  # crowd near the corners/edges to exercise wrap and cell boundaries
        pos = rng.normal(0.0, 3.0, (n, 2)) % world
    else:
        pos = rng.uniform(0.0, world, (n, 2))
    ang = rng.uniform(-math.pi, math.pi, n)
    e = np.stack([np.cos(ang), np.sin(ang)], 1)
    vel = rng.normal(0.0, 0.6, (n, 2))
    v_des = rng.uniform(0.5, 1.0, n)
    src_pos = rng.uniform(0.0, world, (m, 2))
    src_vel = rng.normal(0.0, 1.5, (m, 2))
    src_vel[rng.random(m) < 0.3] = 0.0
    src_valid = rng.random(m) < 0.7
    f32 = lambda a: np.asarray(a, np.float32)  # noqa: E731
    pos = f32(pos)
    pos[pos >= world] = 0.0
    return f32(pos), f32(vel), f32(e), f32(v_des), f32(src_pos), f32(src_vel), src_valid


def _assert_kernel_matches(out, ref):
    assert out.dtype == np.float32 and out.shape == ref.shape
    assert np.all(np.isfinite(out))
    np.testing.assert_allclose(out, ref, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("n", [0, 1, 5, 50, 200])
@pytest.mark.parametrize("weight", [0.0, 0.5])
def test_kernel_matches_reference_random_crowds(n, weight):
    rng = np.random.default_rng(1000 + n + int(10 * weight))
    for trial in range(3):
        case = _random_case(rng, n, int(rng.integers(0, 10)), WORLD, cluster=trial == 2)
        _assert_kernel_matches(*run_both(*case, out_weight=weight))


@pytest.mark.parametrize("world,cutoff", [
    (12.0, 5.0),   # 2 cells per side: all-pairs fallback
    (15.0, 5.0),   # exactly 3 cells per side
    (50.0, 3.3),   # cells wider than the cutoff
    (50.0, 25.0),  # cutoff = world / 2
    (50.0, 0.0),   # no repulsion at all
    (20.0, 0.2),   # many small cells
])
def test_kernel_matches_reference_grid_shapes(world, cutoff):
    rng = np.random.default_rng(7)
    for n in (2, 30, 120):
        case = _random_case(rng, n, 4, world, cluster=n == 30)
        _assert_kernel_matches(*run_both(*case, world_size=world, cutoff=cutoff))


def test_kernel_with_too_small_scratch_falls_back_to_all_pairs():
    rng = np.random.default_rng(3)
    case = _random_case(rng, 80, 3, WORLD)
    _assert_kernel_matches(*run_both(*case, scratch_cells=2))


# ----------------------------------------------------------------------------- the previous grid, to the bit

@nb.njit
def _linked_list_accel(pos, vel, e_des, v_des, src_pos, src_vel, src_valid, tau, V0, sigma, dt_e, cutoff,
                       cos_phi, out_weight, world_size, out):
    """The cell-grid kernel as it was before the counting-sort grid (a linked list per cell,
    the ellipse step recomputed per pair, integer modulo for the wrap): the trajectories of
    the env are defined by its summation order, which the new grid must keep exactly."""
    n_obs = pos.shape[0]
    cut2 = cutoff * cutoff
    v0 = v_des.astype(np.float64)  # driving term, elementwise: the same float64 operations as the kernel's
    out[:, 0] = (v0 * e_des[:, 0].astype(np.float64) - vel[:, 0].astype(np.float64)) * (1.0 / tau)
    out[:, 1] = (v0 * e_des[:, 1].astype(np.float64) - vel[:, 1].astype(np.float64)) * (1.0 / tau)
    for i in range(n_obs):  # the sources' sums (their own order is tested against plain sums below)
        ax, ay = _source_forces_one(np.float64(pos[i, 0]), np.float64(pos[i, 1]), np.float64(e_des[i, 0]),
                                    np.float64(e_des[i, 1]), src_pos, src_vel, src_valid, V0, sigma, dt_e, cut2,
                                    cos_phi, out_weight, world_size)
        out[i, 0] += ax
        out[i, 1] += ay
    n = grid_dims(world_size, cutoff)
    head = np.full(n * n, -1, np.int64)
    nxt = np.empty(n_obs, np.int64)
    w = world_size / n
    for j in range(n_obs):
        c = cell_index(np.float64(pos[j, 0]), w, n) * n + cell_index(np.float64(pos[j, 1]), w, n)
        nxt[j] = head[c]
        head[c] = j
    for i in range(n_obs):
        xi, yi = np.float64(pos[i, 0]), np.float64(pos[i, 1])
        ex, ey = np.float64(e_des[i, 0]), np.float64(e_des[i, 1])
        cx = cell_index(xi, w, n)
        cy = cell_index(yi, w, n)
        ax = 0.0
        ay = 0.0
        for ox in range(-1, 2):
            for oy in range(-1, 2):
                j = head[((cx + ox + n) % n) * n + (cy + oy + n) % n]
                while j >= 0:
                    if j != i:
                        fx, fy = _obstacle_repulsion(xi, yi, ex, ey, j, pos, vel, e_des, V0, sigma, dt_e, cut2,
                                                     cos_phi, out_weight, world_size)
                        ax += fx
                        ay += fy
                    j = nxt[j]
        out[i, 0] += ax
        out[i, 1] += ay


@pytest.mark.parametrize("n,world,cutoff,cluster", [(50, 50.0, 5.0, False), (200, 50.0, 5.0, True),
                                                    (90, 50.0, 3.3, False), (40, 15.0, 5.0, True),
                                                    (12, 50.0, 5.0, True)])  # few pairs: summed one by one
def test_counting_sort_grid_is_bit_identical_to_the_linked_list_grid(n, world, cutoff, cluster):
    rng = np.random.default_rng(n)
    for trial in range(4):
        pos, vel, e, v_des, src_pos, src_vel, src_valid = _random_case(rng, n, 4, world, cluster=cluster)
        cos_phi = math.cos(math.radians(200.0 / 2.0))
        for weight in (0.0, 0.5):
            new = np.empty((n, 2), np.float32)
            old = np.empty((n, 2), np.float32)
            obstacle_accel_into(pos, vel, e, v_des, src_pos, src_vel, src_valid, TAU, 7.8, 1.0, DT_E, cutoff, cos_phi,
                                weight, world, new_force_grid(n, grid_dims(world, cutoff)), new)
            _linked_list_accel(pos, vel, e, v_des, src_pos, src_vel, src_valid, TAU, 7.8, 1.0, DT_E, cutoff, cos_phi,
                               weight, world, old)
            assert np.array_equal(new.view(np.int32), old.view(np.int32)), (trial, weight)


@pytest.mark.parametrize("world,cutoff", [(50.0, 5.0), (15.0, 5.0), (50.0, 3.3)])
def test_source_forces_through_the_grid_equal_the_plain_sums_in_float64(world, cutoff):
    """Each source visits only its 3x3 cells; the float64 sums per obstacle are bit-equal to the
    plain loop over all sources, also for sources on (or within rounding of) cell boundaries."""
    rng = np.random.default_rng(int(world * cutoff))
    n = grid_dims(world, cutoff)
    w = world / n
    cos_phi = math.cos(math.radians(100.0))
    for trial in range(6):
        pos, vel, e, _, _, _, _ = _random_case(rng, 120, 0, world, cluster=trial % 2 == 1)
        edge = np.array([[w * 2, w * 3 + 1.0], [w * 4 - 1e-13, 2.5], [1e-12, world - 1e-9], [w, w]], np.float32)
        src_pos = np.concatenate([rng.uniform(0, world, (5, 2)).astype(np.float32), edge % np.float32(world)])
        # obstacles on boundaries too, next to the sources
        pos[:4] = np.float32((edge + [[0.3, -0.2], [-4.9, 0.0], [0.0, 4.99], [-0.001, 0.001]]) % world)
        src_vel = rng.normal(0.0, 1.5, src_pos.shape).astype(np.float32)
        src_valid = rng.random(len(src_pos)) < 0.8
        grid = new_force_grid(len(pos), n)
        sort_into_cells(pos, vel, e, DT_E, w, n, grid)
        _source_forces_grid(pos, e, src_pos, src_vel, src_valid, 7.8, 1.0, DT_E, cutoff * cutoff, cos_phi, 0.5,
                            world, n, grid)
        for i in range(len(pos)):
            ax, ay = _source_forces_one(np.float64(pos[i, 0]), np.float64(pos[i, 1]), np.float64(e[i, 0]),
                                        np.float64(e[i, 1]), src_pos, src_vel, src_valid, 7.8, 1.0, DT_E,
                                        cutoff * cutoff, cos_phi, 0.5, world)
            assert grid.src_acc[i, 0] == ax and grid.src_acc[i, 1] == ay, (trial, i)


@pytest.mark.parametrize("angle", [200.0, 120.0, 300.0, 360.0])
@pytest.mark.parametrize("weight", [0.0, 0.5])
def test_weighted_pair_force_equals_weight_times_force_to_the_bit(angle, weight):
    """The cheap out-of-view exit (out_weight 0) changes no result: random pairs, and pairs
    whose source lies within ~1e-12 rad of the cone's edge (where only the exact test decides)."""
    rng = np.random.default_rng(int(angle) + int(10 * weight))
    cos_phi = math.cos(math.radians(angle / 2.0))
    half = math.radians(angle / 2.0)
    cases = []
    for _ in range(3000):
        r = rng.uniform(-5, 5, 2)
        s = rng.normal(0, 0.5, 2) * rng.integers(0, 2)
        phi = rng.uniform(0, 2 * math.pi)
        cases.append((r, s, np.array([math.cos(phi), math.sin(phi)])))
    for _ in range(3000):  # e rotated so that -g sits on the cone's edge, +- a few ulps of angle
        r = rng.uniform(-5, 5, 2)
        s = rng.normal(0, 0.5, 2)
        g = r / np.linalg.norm(r) + (r - s) / np.linalg.norm(r - s)
        toward = math.atan2(-g[1], -g[0])
        phi = toward + rng.choice([-1.0, 1.0]) * half + rng.normal(0, 1e-12)
        cases.append((r, s, np.array([math.cos(phi), math.sin(phi)])))
    edge_kept = 0
    for r, s, e in cases:
        fx, fy = _pair_force(r[0], r[1], s[0], s[1], 7.8, 1.0)
        w = _view_weight(e[0], e[1], fx, fy, cos_phi, weight)
        gx, gy = _weighted_pair_force(r[0], r[1], s[0], s[1], 7.8, 1.0, e[0], e[1], cos_phi, weight)
        assert (gx, gy) == (w * fx, w * fy), (r, s, e)  # (+0.0 == -0.0: a sum does not tell them apart)
        edge_kept += w == 1.0
    assert 0 < edge_kept < len(cases) if angle < 360.0 else edge_kept == len(cases)


@pytest.mark.parametrize("angle", [200.0, 120.0, 360.0])
@pytest.mark.parametrize("weight", [0.0, 0.5])
def test_batched_pairs_sum_like_the_scalar_pair_force_to_the_bit(angle, weight):
    """_flush_pairs (branch-free geometry over all pairs, then the kept ones only) gives every
    owner the bits of summing _weighted_pair_force over its pairs in order from 0.0: random
    pairs, coincident ones (|r| = 0, r = s), the segment between the foci (b = 0), zero steps,
    and sources within ~1e-12 rad of the cone's edge."""
    rng = np.random.default_rng(int(angle) + int(10 * weight))
    cos_phi = math.cos(math.radians(angle / 2.0))
    half = math.radians(angle / 2.0)
    rows = []
    for k in range(1200):
        r = rng.uniform(-5, 5, 2)
        s = rng.normal(0, 0.5, 2) * rng.integers(0, 2)
        phi = rng.uniform(0, 2 * math.pi)
        if k % 4 == 1:  # the cone's edge
            g = r / np.linalg.norm(r) + (r - s) / max(np.linalg.norm(r - s), 1e-300)
            phi = math.atan2(-g[1], -g[0]) + rng.choice([-1.0, 1.0]) * half + rng.normal(0, 1e-12)
        elif k % 50 == 2:
            r = np.zeros(2)  # on the first focus
        elif k % 50 == 3:
            r = s.copy()  # on the second focus
        elif k % 50 == 4:
            s = rng.normal(0, 0.5, 2)
            r = 0.3 * s  # on the segment between the foci: b = 0
        rows.append((r, s, (math.cos(phi), math.sin(phi))))
    n_owner = 40
    owner = np.sort(rng.integers(0, n_owner, len(rows))).astype(np.int32)
    pairs = np.zeros((PAIR_ROWS, len(rows)), np.float64)
    for q, (r, s, e) in enumerate(rows):
        pairs[[PAIR_RX, PAIR_RY, PAIR_SX, PAIR_SY, PAIR_EX, PAIR_EY], q] = (r[0], r[1], s[0], s[1], e[0], e[1])
    acc = np.zeros((n_owner, 2), np.float64)
    _flush_pairs(len(rows), pairs, owner, np.empty(len(rows), np.int32), acc, 7.8, 1.0, cos_phi, weight)
    expected = np.zeros((n_owner, 2), np.float64)
    for q, (r, s, e) in enumerate(rows):
        fx, fy = _weighted_pair_force(r[0], r[1], s[0], s[1], 7.8, 1.0, e[0], e[1], cos_phi, weight)
        expected[owner[q], 0] += fx
        expected[owner[q], 1] += fy
    assert np.array_equal(acc.view(np.int64), expected.view(np.int64))
    assert np.count_nonzero(acc) > n_owner  # the sums are not all zero


@nb.njit
def _grid_candidates(pos, vel, e, world, cutoff, out_j, out_m):
    n_obs = pos.shape[0]
    n = grid_dims(world, cutoff)
    grid = new_force_grid(n_obs, n)
    sort_into_cells(pos, vel, e, DT_E, world / n, n, grid)
    for i in range(n_obs):
        m = gather_grid(i, np.float64(pos[i, 0]), np.float64(pos[i, 1]), n, cutoff * cutoff, world, grid)
        out_m[i] = m
        for q in range(m):
            out_j[i, q] = grid.order[int(grid.near[q, 2])]


@pytest.mark.parametrize("n,world,cutoff", [(50, 50.0, 5.0), (200, 50.0, 5.0), (40, 15.0, 5.0), (30, 50.0, 3.3)])
def test_grid_candidates_come_in_the_documented_summation_order(n, world, cutoff):
    """The order the forces are summed in, checked directly (float32 outputs hide most order
    changes): cells cx-1..cx+1 (outer) x cy-1..cy+1 (inner) with wrap, descending index within
    a cell, only obstacles within the cutoff, never the obstacle itself."""
    rng = np.random.default_rng(n + int(world))
    pos, vel, e, *_ = _random_case(rng, n, 0, world, cluster=True)
    j_got = np.full((n, n), -1, np.int64)
    m_got = np.zeros(n, np.int64)
    _grid_candidates(pos, vel, e, world, cutoff, j_got, m_got)
    cells = grid_dims(world, cutoff)
    w = world / cells
    p64 = pos.astype(np.float64)
    cx = [cell_index(x, w, cells) for x in p64[:, 0]]
    cy = [cell_index(y, w, cells) for y in p64[:, 1]]
    total = 0
    for i in range(n):
        want = []
        for ox in (-1, 0, 1):
            for oy in (-1, 0, 1):
                gx, gy = (cx[i] + ox) % cells, (cy[i] + oy) % cells
                for j in range(n - 1, -1, -1):
                    if j != i and cx[j] == gx and cy[j] == gy:
                        d = min_image_delta_np(p64[i] - p64[j], world)
                        if d @ d < cutoff * cutoff:
                            want.append(j)
        assert list(j_got[i, :m_got[i]]) == want, i
        total += len(want)
    assert total > n  # the crowd is dense enough for the order to matter


def min_image_delta_np(d, world):
    return np.array([min_image(float(d[0]), world), min_image(float(d[1]), world)])


# ----------------------------------------------------------------------------- robustness

_coord = st.one_of(st.sampled_from([0.0, 0.25, 10.0, 10.5, 11.0]),
                   st.floats(0.0, 19.998046875, allow_nan=False, width=32))
_vel = st.one_of(st.just(0.0), st.floats(-5.0, 5.0, allow_nan=False, width=32))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    data=st.data(),
    n=st.integers(0, 10),
    m=st.integers(0, 4),
    tau=st.floats(0.05, 2.0),
    v0=st.floats(0.0, 20.0),
    sigma=st.floats(0.05, 1.0),
    dt_e=st.floats(0.0, 1.0),
    cutoff=st.floats(0.0, 10.0),
    angle=st.floats(1.0, 360.0),
    weight=st.floats(0.0, 1.0),
)
def test_no_nan_or_inf_for_legal_input(data, n, m, tau, v0, sigma, dt_e, cutoff, angle, weight):
    world = 20.0
    pt = st.tuples(_coord, _coord)
    pos = np.float32(data.draw(st.lists(pt, min_size=n, max_size=n))).reshape(-1, 2)
    vel = np.float32(data.draw(st.lists(st.tuples(_vel, _vel), min_size=n, max_size=n))).reshape(-1, 2)
    ang = np.float32(data.draw(st.lists(st.floats(-4.0, 4.0), min_size=n, max_size=n)))
    e = np.stack([np.cos(ang), np.sin(ang)], 1).astype(np.float32).reshape(-1, 2)
    v_des = np.float32(data.draw(st.lists(st.floats(0.0, 1.0), min_size=n, max_size=n)))
    # sources may sit exactly on obstacles
    src_pool = st.one_of(pt, st.sampled_from([tuple(p) for p in pos.tolist()] or [(0.0, 0.0)]))
    src_pos = np.float32(data.draw(st.lists(src_pool, min_size=m, max_size=m))).reshape(-1, 2)
    src_vel = np.float32(data.draw(st.lists(st.tuples(_vel, _vel), min_size=m, max_size=m))).reshape(-1, 2)
    src_valid = np.array(data.draw(st.lists(st.booleans(), min_size=m, max_size=m)), bool)
    out, ref = run_both(pos, vel, e, v_des, src_pos, src_vel, src_valid, tau=tau, v0=v0,
                        sigma=sigma, dt_e=dt_e, cutoff=cutoff, vision_angle_deg=angle,
                        out_weight=weight, world_size=world)
    assert np.all(np.isfinite(out))
    assert np.all(np.isfinite(ref))
