"""The vectorised Payload Protection Task: spawn rules, collisions, reward, termination,
team changes, observations, determinism, robustness."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import numba
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from escort_sim import rng, spawn
from escort_sim.baselines import StaticFormation
from escort_sim.config import SimConfig
from escort_sim.env import EscortEnv
from escort_sim.geometry import min_image_delta
from escort_sim.lidar import scan_reference
from escort_sim.observation import ObservationHistory

W = 50.0


def cfg_of(**dotted) -> SimConfig:
    return SimConfig().replace(**dotted)


def dist(a, b):
    return np.linalg.norm(min_image_delta(np.asarray(a, np.float64) - np.asarray(b, np.float64), W), axis=-1)


def frozen_world(**extra) -> SimConfig:
    """Obstacles that neither move nor repel (for hand-computed cases)."""
    return cfg_of(**{"obstacles.desired_speed": 0.0, "obstacles.potential_strength": 0.0, **extra})


def zero_actions(env):
    return np.zeros((env.num_envs, env.max_escorts, 2), np.float32)


def park_obstacles_far(env, b=0):
    """Put every obstacle of env b on a ring 12-20 m from the payload (out of the way)."""
    st_ = env.state
    n = st_.obstacle_pos.shape[1]
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
    rad = 12.0 + 8.0 * (np.arange(n) % 2)
    p = st_.payload_pos[b]
    # the payload moves along payload_dir: keep obstacles off its line
    st_.obstacle_pos[b] = (p + np.stack([rad * np.cos(ang), rad * np.sin(ang)], -1)) % W
    st_.obstacle_vel[b] = 0.0


# --------------------------------------------------------------------------- spawn rules

def test_spawn_rules_hold_for_many_episodes():
    cfg = cfg_of(**{"escorts.count": 6, "obstacles.count": 200})
    env = EscortEnv(cfg, 32, seed=3)
    env.reset()
    s = env.state
    for b in range(32):
        p = s.payload_pos[b]
        d_goal = dist(s.goal[b], p)
        assert abs(d_goal - 20.0) < 1e-4
        d_obs = dist(s.obstacle_pos[b], p)
        assert d_obs.min() >= 4.6 - 1e-5
        od = dist(s.obstacle_pos[b][:, None], s.obstacle_pos[b][None])
        od[np.diag_indices(200)] = np.inf
        assert od.min() >= 1.0 - 1e-5
        assert s.active[b].sum() == 6 and s.active[b, :6].all()
        e = s.escort_pos[b, :6]
        de = dist(e, p)
        assert de.min() >= 2.5 - 1e-5 and de.max() <= 3.5 + 1e-5
        ee = dist(e[:, None], e[None])
        ee[np.diag_indices(6)] = np.inf
        assert ee.min() >= 1.0 - 1e-5
        assert ((s.obstacle_pos[b] >= 0) & (s.obstacle_pos[b] < W)).all()
        u = s.obstacle_dir[b]
        assert np.allclose(np.linalg.norm(u, axis=-1), 1.0, atol=1e-5)


def test_numba_episode_seed_matches_python():
    for seed, ep in [(0, 0), (1, 5), (2**40 + 3, 123456)]:
        assert spawn.episode_seed(np.uint64(seed), np.int64(ep)) == rng.episode_state(seed, ep)


# --------------------------------------------------------------------------- termination causes

def test_goal_reached_after_exactly_400_steps_with_expected_return():
    cfg = cfg_of(**{"escorts.count": 0, "obstacles.count": 0})
    env = EscortEnv(cfg, 1, seed=0, auto_reset=False)
    env.reset()
    start = env.state.payload_pos[0].copy()
    total = 0.0
    for t in range(1, 401):
        _, r, term, trunc, info = env.step(zero_actions(env))
        total += float(r[0])
        if t < 400:
            assert not term[0] and not trunc[0]
            assert r[0] == pytest.approx(0.01)
    assert term[0] and not trunc[0]
    assert r[0] == pytest.approx(1.01)
    (rec,) = info["episodes"]
    assert rec.success and rec.outcome == "goal" and rec.length == 400
    assert rec.return_ == pytest.approx(total, abs=1e-4) and total == pytest.approx(5.0, abs=1e-3)
    assert dist(env.state.payload_pos[0], start) == pytest.approx(20.0, abs=1e-3)
    assert dist(env.state.payload_pos[0], env.state.goal[0]) < 1e-3


def test_time_limit_is_a_truncation():
    cfg = cfg_of(**{"escorts.count": 0, "obstacles.count": 0, "episode.max_steps": 50})
    env = EscortEnv(cfg, 1, seed=0, auto_reset=False)
    env.reset()
    for _ in range(50):
        _, r, term, trunc, info = env.step(zero_actions(env))
    assert trunc[0] and not term[0]
    assert info["episodes"][0].outcome == "timeout" and not info["episodes"][0].success
    assert r[0] == pytest.approx(0.01)


@pytest.mark.parametrize("kind", ["payload_obstacle", "payload_escort", "escort_obstacle"])
def test_each_collision_kind(kind):
    cfg = frozen_world(**{"escorts.count": 1, "obstacles.count": 4})
    env = EscortEnv(cfg, 1, seed=11, auto_reset=False)
    env.reset()
    park_obstacles_far(env)
    s = env.state
    p = s.payload_pos[0].astype(np.float64)
    side = np.array([-s.payload_dir[0, 1], s.payload_dir[0, 0]], np.float64)  # perpendicular to travel
    s.escort_pos[0, 0] = (p - 3.0 * side) % W
    if kind == "payload_obstacle":
        s.obstacle_pos[0, 0] = (p + 1.9 * side) % W  # 1.9 < 1.5 + 0.5
    elif kind == "payload_escort":
        s.escort_pos[0, 0] = (p + 1.9 * side) % W
    else:
        s.obstacle_pos[0, 0] = (s.escort_pos[0, 0] - 0.9 * side) % W  # 0.9 < 0.5 + 0.5
    _, r, term, trunc, info = env.step(zero_actions(env))
    assert term[0] and not trunc[0]
    assert info["episodes"][0].outcome == kind
    assert r[0] < -0.9  # -1 collision + 0.01 step (+ cordon)


def test_no_collision_between_objects_of_the_same_type():
    cfg = frozen_world(**{"escorts.count": 2, "obstacles.count": 2})
    env = EscortEnv(cfg, 1, seed=5, auto_reset=False)
    env.reset()
    park_obstacles_far(env)
    s = env.state
    p = s.payload_pos[0].astype(np.float64)
    side = np.array([-s.payload_dir[0, 1], s.payload_dir[0, 0]], np.float64)
    s.escort_pos[0, 0] = (p + 3.0 * side) % W
    s.escort_pos[0, 1] = (p + 3.5 * side) % W  # overlapping escorts
    s.obstacle_pos[0, 1] = (s.obstacle_pos[0, 0] + [0.3, 0.0]) % W  # overlapping obstacles
    _, _, term, trunc, _ = env.step(zero_actions(env))
    assert not term[0] and not trunc[0]


def test_reward_formula_with_cordon_penalty():
    cfg = frozen_world(**{"escorts.count": 0, "obstacles.count": 3})
    env = EscortEnv(cfg, 1, seed=2, auto_reset=False)
    env.reset()
    park_obstacles_far(env)
    s = env.state
    p = s.payload_pos[0].astype(np.float64)
    side = np.array([-s.payload_dir[0, 1], s.payload_dir[0, 0]], np.float64)
    s.obstacle_pos[0, 0] = (p + 2.5 * side) % W
    s.obstacle_pos[0, 1] = (p - 4.0 * side) % W
    _, r, term, _, _ = env.step(zero_actions(env))
    assert not term[0]
    d = dist(s.obstacle_pos[0], s.payload_pos[0])  # after the step
    inside = d < 5.0
    expected = 0.01 - 0.05 * np.sum(1.0 - d[inside] / 5.0)
    assert inside.sum() == 2
    assert r[0] == pytest.approx(expected, abs=1e-5)
    # the no-cordon variant: c = 0
    cfg0 = frozen_world(**{"escorts.count": 0, "obstacles.count": 3, "reward.cordon_coef": 0.0})
    env0 = EscortEnv(cfg0, 1, seed=2, auto_reset=False)
    env0.reset()
    park_obstacles_far(env0)
    env0.state.obstacle_pos[0, 0] = (env0.state.payload_pos[0] + 2.5 * side) % W
    _, r0, _, _, _ = env0.step(zero_actions(env0))
    assert r0[0] == pytest.approx(0.01, abs=1e-6)


def test_breach_time_counts_steps_with_an_obstacle_inside_the_cordon():
    cfg = frozen_world(**{"escorts.count": 0, "obstacles.count": 1, "episode.max_steps": 10})
    env = EscortEnv(cfg, 1, seed=4, auto_reset=False)
    env.reset()
    park_obstacles_far(env)
    s = env.state
    for t in range(10):
        if t == 3:  # three steps outside, then inside for the remaining seven
            side = np.array([-s.payload_dir[0, 1], s.payload_dir[0, 0]], np.float64)
            s.obstacle_pos[0, 0] = (s.payload_pos[0] + 4.0 * side) % W
        _, _, _, _, info = env.step(zero_actions(env))
    assert info["episodes"][0].breach_time == pytest.approx(70.0)


# --------------------------------------------------------------------------- payload transform

def test_payload_transform_triangle_wave():
    cfg = cfg_of(**{"payload.transform": True, "payload.transform_freq": 0.5, "escorts.count": 0,
                    "obstacles.count": 0})
    env = EscortEnv(cfg, 1, seed=0, auto_reset=False)
    env.reset()
    radii = []
    for _ in range(25):
        env.step(zero_actions(env))
        radii.append(float(env.state.payload_radius[0]))
    t = 0.2 * np.arange(1, 26)
    x = (t * 0.5) % 2.0
    expected = 1.5 + 1.0 * np.where(x <= 1.0, x, 2.0 - x)
    assert np.allclose(radii, expected, atol=1e-5)
    assert max(radii) == pytest.approx(2.5, abs=1e-5)  # 1.5 -> 2.5 in 2 s (10 steps)
    assert radii[9] == pytest.approx(2.5, abs=1e-5)


# --------------------------------------------------------------------------- team changes

def test_add_and_remove_escort_mid_episode():
    cfg = cfg_of(**{"escorts.count": 4, "obstacles.count": 30})
    env = EscortEnv(cfg, 1, seed=8, auto_reset=False)
    env.reset()
    ctrl = StaticFormation()
    obs = env.obs
    for _ in range(5):
        obs, *_ = env.step(ctrl(obs, env))
    assert env.remove_escort(0, 1)
    assert not env.active[0, 1] and not env.remove_escort(0, 1)
    assert (env.obs[0, 1] == 0).all() and np.isinf(env.scans[0, 1]).all()
    obs, *_ = env.step(ctrl(obs, env))
    # the others no longer see escort 1: compare escort 0's escort channel with a reference scan
    s = env.state
    others = s.escort_pos[0, [2, 3]]
    ref = scan_reference(s.escort_pos[0, 0], others, 0.5)
    assert np.allclose(np.nan_to_num(env.scans[0, 0, 0], posinf=99), np.nan_to_num(ref, posinf=99), atol=1e-4)
    # escort 1 comes back (the paper's 4 -> 3 -> 4), spawned 2.5-3.5 m from the payload
    assert env.add_escort(0, 1) and not env.add_escort(0, 1)
    d = dist(s.escort_pos[0, 1], s.payload_pos[0])
    assert 2.5 - 1e-5 <= d <= 3.5 + 1e-5
    for k in (0, 2, 3):
        assert dist(s.escort_pos[0, 1], s.escort_pos[0, k]) >= 1.0 - 1e-5
    assert (dist(s.obstacle_pos[0], s.escort_pos[0, 1]) >= 1.0 - 1e-5).all()
    # its history is filled with its first scan
    o = env.obs[0, 1]
    assert np.array_equal(o[0], o[-1]) and (o < 1).any()
    with pytest.raises(IndexError):
        env.add_escort(0, 99)


def test_random_team_size_and_churn_report_leavers():
    cfg = cfg_of(**{"escorts.count": 6, "escorts.count_min": 1, "escorts.max_count": 6,
                    "escorts.churn_prob": 0.2, "obstacles.count": 10})
    env = EscortEnv(cfg, 16, seed=1)
    env.reset()
    sizes = set(env.active.sum(1).tolist())
    assert len(sizes) > 1 and min(sizes) >= 1 and max(sizes) <= 6
    left_seen = 0
    for _ in range(40):
        before = env.active.copy()
        obs, _, _, _, info = env.step(np.zeros((16, 6, 2), np.float32))
        left = info["left"]
        ended = info["done"][:, None]
        assert not (left & ~before).any()  # only active escorts can leave
        left_seen += int((left & ~ended).sum())
        fo = info["final_obs"][left]
        assert (fo.reshape(len(fo), -1).max(axis=1) > 0).all() if len(fo) else True
    assert left_seen > 0
    assert env.active.sum(1).min() >= 1


# --------------------------------------------------------------------------- sensing

def test_observation_matches_shared_history_builder_and_lidar_reference():
    cfg = cfg_of(**{"escorts.count": 3, "obstacles.count": 40})
    env = EscortEnv(cfg, 2, seed=21)
    obs = env.reset()
    ctrl = StaticFormation()
    hist = {k: ObservationHistory(512, 8.0, 3) for k in range(3)}
    for k in range(3):
        hist[k].push(env.scans[1, k])
    for step in range(4):
        for k in range(3):
            assert np.array_equal(hist[k]._buf, env.obs[1, k]), (step, k)
        obs, _, _, _, info = env.step(ctrl(obs, env))
        if info["done"][1]:
            return
        for k in range(3):
            hist[k].push(env.scans[1, k])
    s = env.state
    for k in range(3):
        o = s.escort_pos[1, k]
        others = s.escort_pos[1, [j for j in range(3) if j != k]]
        refs = [scan_reference(o, others, 0.5), scan_reference(o, s.payload_pos[1][None], s.payload_radius[1]),
                scan_reference(o, s.obstacle_pos[1], 0.5)]
        for c, ref in enumerate(refs):
            got = env.scans[1, k, c]
            assert np.array_equal(np.isinf(got), np.isinf(ref))
            fin = np.isfinite(ref)
            assert np.abs(got[fin] - ref[fin]).max(initial=0) <= 1e-4


def test_nonfinite_actions_are_zeroed_and_counted():
    cfg = frozen_world(**{"escorts.count": 2, "obstacles.count": 0})
    env = EscortEnv(cfg, 1, seed=0, auto_reset=False)
    env.reset()
    before = env.state.escort_pos[0].copy()
    a = zero_actions(env)
    a[0, 0] = [np.nan, 1.0]
    a[0, 1] = [1e30, -1e30]  # huge: clipped to 3 m/s
    env.step(a)
    assert env.rejected_actions == 1
    assert np.allclose(env.state.escort_pos[0, 0], before[0])
    moved = dist(env.state.escort_pos[0, 1], before[1])
    assert moved == pytest.approx(3.0 * 0.2, abs=1e-4)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((1, 3, 2), np.float32))


# --------------------------------------------------------------------------- determinism

def _trajectory(num_envs, threads, steps=60, seed=9):
    old = numba.get_num_threads()
    numba.set_num_threads(threads)
    try:
        cfg = cfg_of(**{"escorts.count": 3, "obstacles.count": 50, "obstacles.fluctuation_std": 1.0})
        env = EscortEnv(cfg, num_envs, seed=seed)
        obs = env.reset()
        ctrl = StaticFormation()
        traj = []
        for _ in range(steps):
            obs, _, _, _, _ = env.step(ctrl(obs, env))
            traj.append((env.episode_ids.copy(), env.state.obstacle_pos.copy(), env.state.escort_pos.copy()))
        return traj
    finally:
        numba.set_num_threads(old)


def test_same_seed_same_trajectories_whatever_batch_size_and_threads():
    a = _trajectory(1, 1)
    b = _trajectory(4, numba.config.NUMBA_NUM_THREADS)
    for (ida, oa, ea), (idb, ob, eb) in zip(a, b):
        if ida[0] != idb[0]:  # episode 0 ended: env 0 moves on to different episodes (1 vs 4)
            break
        assert np.array_equal(oa[0], ob[0]) and np.array_equal(ea[0], eb[0])
    c = _trajectory(4, 1)
    for (_, ob, eb), (_, oc, ec) in zip(b, c):
        assert np.array_equal(ob, oc) and np.array_equal(eb, ec)
    # from PARALLEL_MIN_ENVS envs one thread runs the prange kernel, below it the serial twin
    from escort_sim.env import PARALLEL_MIN_ENVS

    B = PARALLEL_MIN_ENVS
    d = _trajectory(B, 1, steps=30)
    for (_, od, ed), (_, oc, ec) in zip(d, c[:30]):
        assert np.array_equal(od[:4], oc) and np.array_equal(ed[:4], ec)


def test_different_seeds_differ():
    a = _trajectory(1, 1, steps=2, seed=1)
    b = _trajectory(1, 1, steps=2, seed=2)
    assert not np.array_equal(a[-1][1], b[-1][1])


# --------------------------------------------------------------------------- properties

@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31), scale=st.sampled_from([0.0, 1.0, 3.0, 1e3, 1e30]),
       n_obs=st.integers(0, 60), fluct=st.sampled_from([0.0, 2.0]), transform=st.booleans())
def test_no_nan_and_positions_stay_in_world(seed, scale, n_obs, fluct, transform):
    cfg = cfg_of(**{"escorts.count": 3, "obstacles.count": n_obs, "obstacles.fluctuation_std": fluct,
                    "payload.transform": transform, "payload.social_force": bool(seed % 2)})
    env = EscortEnv(cfg, 2, seed=seed)
    env.reset()
    r = np.random.default_rng(seed)
    for _ in range(8):
        a = (r.standard_normal((2, cfg.escorts.max_count, 2)) * scale).astype(np.float32)
        obs, rew, *_ = env.step(a)
        s = env.state
        for arr in (s.payload_pos, s.escort_pos, s.obstacle_pos):
            assert np.isfinite(arr).all() and (arr >= 0).all() and (arr < W).all()
        assert np.isfinite(rew).all() and np.isfinite(obs).all()
        assert (obs >= 0).all() and (obs <= 1).all()
        assert (np.linalg.norm(s.obstacle_vel, axis=-1) <= 1.0 + 1e-5).all()
        assert (np.linalg.norm(s.escort_vel, axis=-1) <= 3.0 + 1e-4).all()


# --------------------------------------------------------------------------- the Python path

_NOJIT_SCRIPT = r"""
import json, numpy as np
from escort_sim.config import SimConfig
from escort_sim.env import EscortEnv
from escort_sim.baselines import StaticFormation
cfg = SimConfig().replace(**{"escorts.count": 2, "obstacles.count": 12, "lidar.n_beams": 64,
                             "obstacles.fluctuation_std": 0.5})
env = EscortEnv(cfg, 2, seed=5)
obs = env.reset()
ctrl = StaticFormation()
rews = []
for _ in range(6):
    obs, r, *_ = env.step(ctrl(obs, env))
    rews.append(r.tolist())
print(json.dumps({"pos": env.state.obstacle_pos.tolist(), "esc": env.state.escort_pos.tolist(),
                  "obs": obs.tolist(), "rew": rews}))
"""


def test_kernels_python_path_matches_compiled():
    """The same kernels run as plain Python (NUMBA_DISABLE_JIT=1) give the compiled results."""
    def run(jit: bool):
        env = dict(os.environ)
        if not jit:
            env["NUMBA_DISABLE_JIT"] = "1"
        out = subprocess.run([sys.executable, "-c", _NOJIT_SCRIPT], capture_output=True, text=True, env=env,
                             timeout=600, check=True)
        return json.loads(out.stdout)
    a, b = run(True), run(False)
    for key in ("pos", "esc", "rew"):
        assert np.allclose(np.asarray(a[key]), np.asarray(b[key]), atol=1e-3), key
    assert np.allclose(np.asarray(a["obs"]), np.asarray(b["obs"]), atol=1e-3)


def test_manual_reset_matches_auto_reset():
    """auto_reset=False + start_next_episode (the ROS sim: publish the final state first) gives the
    same episodes as auto-reset."""
    cfg = cfg_of(**{"escorts.count": 2, "obstacles.count": 30, "episode.max_steps": 40})
    auto = EscortEnv(cfg, 1, seed=4)
    manual = EscortEnv(cfg, 1, seed=4, auto_reset=False, num_episodes=3)
    auto.reset()
    manual.reset()
    a = zero_actions(auto)
    ended = []
    for _ in range(200):
        _, _, _, _, ia = auto.step(a)
        _, _, _, _, im = manual.step(a)
        assert [r.to_dict() for r in ia["episodes"]] == [r.to_dict() for r in im["episodes"]]
        if im["done"][0]:
            ended.append(im["episodes"][0].episode_id)
            assert manual.idle[0]
            more = manual.start_next_episode(0)
            assert more == (len(ended) < 3)
            if not more:
                break
        assert np.array_equal(auto.state.obstacle_pos, manual.state.obstacle_pos)
    assert ended == [0, 1, 2]


@pytest.mark.parametrize("control", ["line", "policy"])
def test_payload_vel_of_one_env_is_payload_vel(control):
    """EscortEnv.payload_vel_of(b) (what the simulator node publishes) equals payload_vel[b],
    bit for bit, while the payload drives, once it has arrived, and when it is the agent."""
    extra = {"escorts.count": 0} if control == "policy" else {}
    cfg = SimConfig().replace(**{"payload.control": control, "obstacles.count": 5, **extra})
    env = EscortEnv(cfg, 3, seed=4)
    env.reset()
    rng = np.random.default_rng(0)
    for i in range(12):
        env.step(rng.uniform(-0.5, 0.5, (3, env.num_agents, 2)).astype(np.float32))
        if i == 6:  # env 1 at its goal: the line payload stops
            env.state.step[1] = cfg.steps_to_goal
        full = env.payload_vel
        for b in range(3):
            one = env.payload_vel_of(b)
            assert one.dtype == np.float32 and one.shape == (2,)
            assert np.array_equal(one, full[b])
        if i == 6 and control == "line":
            assert not full[1].any() and full[0].any()
