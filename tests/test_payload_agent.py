"""payload.control = "policy": the payload as the env's one agent, against plain references
(its LiDAR and beacon, its motion, goal and reward, the social force it exerts), the parallel
kernel against its serial body, and the eval / train / load paths that run a payload policy."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from escort_sim import kernels
from escort_sim.config import ConfigError, SimConfig
from escort_sim.env import EscortEnv
from escort_sim.geometry import min_image_delta
from escort_sim.lidar import scan_reference
from escort_sim.metrics import Outcome
from escort_sim.observation import normalize_scans
from escort_sim.social_force import obstacle_accel_reference

PAYLOAD = {"escorts.count": 0, "escorts.max_count": 1, "payload.control": "policy"}
CFG = SimConfig().replace(**PAYLOAD, **{"obstacles.count": 30})


def _to_goal(env, speed=1.0):
    d = min_image_delta(env.state.goal - env.state.payload_pos, env.cfg.world.size)
    return (speed * d / np.linalg.norm(d, axis=1, keepdims=True))[:, None, :].astype(np.float32)


def reference_beacon(payload, goal, cfg):
    d = min_image_delta(np.asarray(goal, np.float64) - payload, cfg.world.size)
    dist = float(np.linalg.norm(d))
    lim = cfg.lidar.max_range - cfg.payload.beacon_radius
    return payload + (d if dist <= lim else d * lim / dist)


def reference_frame(env, b):
    """The payload's scan triple from plain float64 ray casting, normalised."""
    s, cfg = env.state, env.cfg
    o = s.payload_pos[b].astype(np.float64)
    kw = dict(n_beams=cfg.lidar.n_beams, max_range=cfg.lidar.max_range, world_size=cfg.world.size)
    esc = scan_reference(o, s.escort_pos[b][s.active[b]], cfg.escorts.radius, **kw)
    bea = scan_reference(o, reference_beacon(o, s.goal[b], cfg)[None], cfg.payload.beacon_radius, **kw)
    obs = scan_reference(o, s.obstacle_pos[b], cfg.obstacles.radius, **kw)
    return normalize_scans(np.stack([esc, bea, obs]), cfg.lidar.max_range)


def test_config_needs_no_escorts():
    with pytest.raises(ConfigError, match="escorts.count"):
        SimConfig().replace(**{"payload.control": "policy"})
    with pytest.raises(ConfigError, match="payload.control"):
        SimConfig().replace(**{"payload.control": "drive"})
    assert CFG.agent_max_speed == CFG.payload.speed and SimConfig().agent_max_speed == 3.0


def test_the_payload_is_the_one_agent_and_its_observation_matches_the_reference():
    env = EscortEnv(CFG, 3, seed=4)
    obs = env.reset()
    assert env.num_agents == 1 and obs.shape == (3, 1, 3, 3 * CFG.lidar.n_beams) and env.active.shape == (3, 1)
    hist = [np.stack([reference_frame(env, b) for b in range(3)])] * 3
    rng = np.random.default_rng(1)
    for t in range(6):
        for b in range(3):
            np.testing.assert_allclose(env.obs[b, 0], np.stack([h[b] for h in hist]), atol=2e-4 / 8)
        obs, *_ = env.step((_to_goal(env) + rng.normal(0, 0.2, (3, 1, 2))).astype(np.float32))
        hist = hist[1:] + [np.stack([reference_frame(env, b) for b in range(3)])]
    # the beacon is always in view and points at the goal
    R = CFG.lidar.n_beams
    beam = np.argmin(env.obs[0, 0, -1, R:2 * R])
    d = min_image_delta(env.state.goal[0] - env.state.payload_pos[0], 50.0)
    ang = -np.pi + beam * 2 * np.pi / R
    assert abs(math.remainder(ang - math.atan2(d[1], d[0]), 2 * math.pi)) < 0.05
    with pytest.raises(RuntimeError, match="only agent"):
        env.add_escort(0, 0)
    with pytest.raises(ValueError, match=r"\(B, 1, 2\)"):
        env.step(np.zeros((3, 8, 2), np.float32))


def test_motion_goal_and_reward_match_a_plain_reference():
    cfg = SimConfig().replace(**PAYLOAD, **{"obstacles.count": 0})
    env = EscortEnv(cfg, 2, seed=7, auto_reset=False)
    env.reset()
    pos = env.state.payload_pos.astype(np.float64).copy()
    goal = env.state.goal.astype(np.float64)
    rng = np.random.default_rng(3)
    done = np.zeros(2, bool)
    for t in range(600):
        a = _to_goal(env, speed=float(rng.choice([0.1, 0.25, 5.0])))  # some commands above the cap
        a += rng.normal(0, 0.05, a.shape).astype(np.float32)
        v = a[:, 0].astype(np.float64)
        n = np.linalg.norm(v, axis=1, keepdims=True)
        v = np.where(n > cfg.payload.speed, v * cfg.payload.speed / n, v)
        d0 = np.linalg.norm(min_image_delta(goal - pos, 50.0), axis=1)
        want = np.mod(pos + cfg.world.dt * v, 50.0)
        d1 = np.linalg.norm(min_image_delta(goal - want, 50.0), axis=1)
        _, r, term, trunc, info = env.step(a)
        for b in np.flatnonzero(~done):
            np.testing.assert_allclose(min_image_delta(env.state.payload_pos[b] - want[b], 50.0), 0, atol=1e-3)
            np.testing.assert_allclose(env.payload_vel[b], v[b], atol=1e-6)
            reached = d1[b] < cfg.payload.goal_tolerance
            assert r[b] == pytest.approx((d0[b] - d1[b]) / cfg.payload.goal_distance + (1.0 if reached else 0.0),
                                         abs=1e-4)
            assert bool(term[b]) == bool(reached)
        pos = env.state.payload_pos.astype(np.float64).copy()
        done |= info["done"]
        if done.all():
            break
    assert done.all()
    recs = [e for e in info["episodes"]]
    assert all(r.n_escorts == 0 for r in recs)
    assert env._out.ep_outcome[0] == Outcome.GOAL and env._out.ep_outcome[1] == Outcome.GOAL


def test_standing_still_times_out_and_collisions_end_the_episode():
    cfg = SimConfig().replace(**PAYLOAD, **{"obstacles.count": 60, "episode.max_steps": 200})
    env = EscortEnv(cfg, 8, seed=1, num_episodes=8)
    env.reset()
    outcomes = []
    while len(outcomes) < 8:
        _, r, _, _, info = env.step(np.zeros((8, 1, 2), np.float32))
        outcomes += [e.outcome for e in info["episodes"]]
    assert set(outcomes) <= {"timeout", "payload_obstacle"} and "payload_obstacle" in outcomes
    assert not np.any(np.isnan(r))


def test_the_payloads_social_force_uses_its_own_velocity():
    cfg = SimConfig().replace(**PAYLOAD, **{"obstacles.count": 20, "payload.social_force": True,
                                            "world.substeps": 1})
    env = EscortEnv(cfg, 1, seed=5)
    env.reset()
    s = env.state
    a = np.array([[[0.2, -0.1]]], np.float32)
    pos, vel = s.obstacle_pos[0].astype(np.float64), s.obstacle_vel[0].astype(np.float64)
    o = cfg.obstacles
    acc = obstacle_accel_reference(pos, vel, s.obstacle_dir[0], s.obstacle_v0[0], s.payload_pos[0][None],
                                   a[0], np.ones(1, bool), tau=o.relaxation_time, V0=o.potential_strength,
                                   sigma=o.potential_range, dt_e=o.ellipse_step_time, cutoff=o.cutoff,
                                   vision_angle_deg=o.vision_angle_deg, out_weight=o.out_of_view_weight,
                                   world_size=cfg.world.size)
    w = vel + cfg.world.dt * acc
    sp = np.linalg.norm(w, axis=1, keepdims=True)
    w = np.where(sp > o.max_speed, w * o.max_speed / sp, w)
    env.step(a)
    np.testing.assert_allclose(s.obstacle_vel[0], w, atol=2e-5)


def _copy(nt):
    return type(nt)(*[np.array(v, copy=True) if isinstance(v, np.ndarray) else v for v in nt])


def test_parallel_kernel_matches_its_serial_body_in_payload_mode():
    cfg = CFG.replace(**{"episode.max_steps": 15, "lidar.n_beams": 64, "obstacles.fluctuation_std": 0.5})
    env = EscortEnv(cfg, 5, seed=9, num_episodes=12)
    env.reset()
    rng = np.random.default_rng(2)
    for t in range(40):
        env.state.payload_vel[:] = rng.normal(0, 0.3, (5, 2))
        a = np.zeros((5, env.max_escorts, 2), np.float32)
        S1, S2 = _copy(env.state), _copy(env.state)
        r1, r2 = _copy(env._sched), _copy(env._sched)
        o1, o2 = _copy(env._out), _copy(env._out)
        kernels.step_kernel(a, S1, env.params, r1, o1)
        kernels.step_kernel.py_func(a, S2, env.params, r2, o2)
        for x, y in ((S1, S2), (r1, r2), (o1, o2)):
            for name, u, v in zip(x._fields, x, y):
                if isinstance(u, np.ndarray):
                    assert np.array_equal(u, v, equal_nan=True), f"step {t}: {name}"
        env.step(env.state.payload_vel[:, None].copy())


def test_eval_train_and_load_paths(tmp_path, capsys):
    from escort_agent import eval_cli, train
    from escort_agent.export import export_untrained
    from escort_agent.policy import PolicyError, load_policy

    pol = tmp_path / "payload.pt"
    export_untrained(pol, CFG)
    meta = load_policy(pol, CFG).meta
    assert meta["max_speed"] == CFG.payload.speed
    with pytest.raises(PolicyError, match="payload's own policy"):
        load_policy(pol, SimConfig())
    rc = eval_cli.main(["--controller", f"payload:{pol}", "--obstacles", "10", "--episodes", "3", "--seed", "2",
                        "--json", "--no-progress"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["escorts"] == 0 and out["episodes"] == 3 and out["config"]["payload"]["control"] == "policy"
    assert eval_cli.main(["--controller", str(pol), "--escorts", "3", "--episodes", "1", "--no-progress"]) == 2
    assert "payload's own policy" in capsys.readouterr().err
    assert eval_cli.main(["--controller", "payload:models/escorts3_obs50.pt", "--episodes", "1"]) == 2
    assert "escort policy" in capsys.readouterr().err
    # escort-train: the payload as the agent, and --escorts 0 without it is refused
    run = tmp_path / "run"
    argv = ["--escorts", "0", "--obstacles", "5", "--total-steps", "200", "--out", str(run), "--no-progress",
            "--set", "payload.control=policy", "--set", "train.teacher=", "--set", "train.num_envs=4",
            "--set", "train.rollout_steps=16", "--set", "train.eval_every=0", "--set", "train.eval_episodes=2",
            "--set", "train.bf16=false", "--set", "train.threads=1"]
    assert train.main(argv) == 0
    assert load_policy(run / "policy.pt", CFG).meta["max_speed"] == CFG.payload.speed
    assert (run / "policy.critic.pt").is_file()
    assert train.main(["--escorts", "0", "--out", str(tmp_path / "x"), "--no-progress"]) == 2
    assert train.main(["--escorts", "0", "--out", str(tmp_path / "y"), "--set", "payload.control=policy"]) == 2
    assert "train.teacher=" in capsys.readouterr().err
    # the goal teacher: DAgger of driving straight, for the payload only
    swap = {"train.teacher=": "train.teacher=goal", str(run): str(tmp_path / "goal")}
    goal_argv = [swap.get(a, a) for a in argv] + ["--set", "train.distill_steps=100"]
    assert train.main(goal_argv) == 0
    assert load_policy(tmp_path / "goal" / "policy.pt", CFG).meta["max_speed"] == CFG.payload.speed
    assert train.main(["--escorts", "3", "--out", str(tmp_path / "z"), "--set", "train.teacher=goal"]) == 2
    assert "payload.control=policy" in capsys.readouterr().err


def test_goal_teacher_drives_straight_at_the_goal_across_the_wrap():
    from escort_sim.baselines import GoalSeeker

    cfg = SimConfig().replace(**PAYLOAD, **{"obstacles.count": 0})
    env = EscortEnv(cfg, 3, seed=4, auto_reset=False)
    env.reset()
    env.state.payload_pos[:] = [[49.0, 25.0], [1.0, 1.0], [10.0, 10.0]]
    env.state.goal[:] = [[2.0, 25.0], [48.0, 48.0], [10.0, 30.0]]  # across x, across x and y, inside
    a = GoalSeeker()(np.zeros((3, 1) + env.obs_shape, np.float32), env)
    assert a.shape == (3, 1, 2) and a.dtype == np.float32
    # a label the policy's per-component tanh can reach, along the goal direction; the env's
    # norm clip makes it >= 98% of full speed (full speed off the axes)
    np.testing.assert_allclose(a[:, 0], [[0.245, 0.0], [-0.245, -0.245], [0.0, 0.245]], atol=1e-6)
    cap = cfg.payload.speed
    executed = a[:, 0] * np.minimum(1.0, cap / np.linalg.norm(a[:, 0], axis=1, keepdims=True))
    np.testing.assert_allclose(np.linalg.norm(executed, axis=1), [0.245, 0.25, 0.245], atol=1e-6)
    # driven by it, every payload reaches its goal (20 m at 0.245-0.25 m/s) without timing out
    env.reset()
    steps, done = 0, np.zeros(3, bool)
    while not done.all():
        _, _, term, trunc, info = env.step(GoalSeeker()(None, env))
        assert not trunc[~done].any()
        done |= info["done"]
        steps += 1
    assert all(o == Outcome.GOAL for o in env._out.ep_outcome)
    want = math.ceil((cfg.payload.goal_distance - cfg.payload.goal_tolerance) / (cfg.payload.speed * cfg.world.dt))
    assert want - 1 <= steps <= math.ceil(want / GoalSeeker.reach) + 1, (steps, want)
    with pytest.raises(ValueError, match="payload.control"):
        GoalSeeker()(None, EscortEnv(SimConfig(), 1, seed=0))


@pytest.mark.slow
def test_ppo_teaches_the_payload_to_reach_its_goal(tmp_path):
    """No obstacles, a 3 m trip (60 steps at full speed): an untrained payload policy rarely gets
    there in 100 steps; PPO from scratch must learn to follow its beacon."""
    import torch

    from escort_agent import train
    from escort_agent.export import export_untrained
    from escort_agent.policy import TorchPolicyController, load_policy
    from escort_sim.evaluation import run_episodes
    from escort_sim.metrics import summarize

    torch.set_num_threads(1)
    sim = SimConfig().replace(**PAYLOAD, **{"obstacles.count": 0, "payload.goal_distance": 3.0,
                                            "episode.max_steps": 100})

    def success(path):
        ctrl = TorchPolicyController(load_policy(path, sim))
        return summarize(run_episodes(sim, ctrl, 40, 99, progress=False))["success_rate"]

    export_untrained(tmp_path / "untrained.pt", sim)
    before = success(tmp_path / "untrained.pt")
    tc = train.TrainConfig(total_steps=12_000, num_envs=32, rollout_steps=64, epochs=4, minibatch_size=1024,
                           lr=1e-3, teacher="", eval_every=0, eval_episodes=10, seed=5, eval_seed=6, threads=1,
                           bf16=False)
    train.train_ppo(sim, tc, tmp_path / "run", progress=False)
    after = success(tmp_path / "run" / "policy.pt")
    assert after >= before + 0.3 and after >= 0.8, (before, after)
