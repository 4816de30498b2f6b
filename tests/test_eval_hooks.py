"""run_episodes hooks: a no-op hook changes nothing, team schedules, reward traces, scene capture."""

from __future__ import annotations

import numpy as np
import pytest

from escort_sim.baselines import StaticFormation
from escort_sim.config import SimConfig
from escort_sim.eval_hooks import RewardTrace, SceneCapture, StateTrace, TeamEvent, TeamSchedule
from escort_sim.evaluation import run_episodes

CFG = SimConfig().replace(**{"escorts.count": 4, "obstacles.count": 20})


class _Nothing:
    def before_step(self, env):
        pass

    def after_step(self, env, reward, info):
        pass


class _TeamSize:
    """Active escorts per (episode, step) -- what the controller saw."""

    def __init__(self):
        self.seen = {}

    def before_step(self, env):
        for b in np.flatnonzero(~env.idle):
            self.seen[(int(env.episode_ids[b]), int(env.state.step[b]))] = int(env.active[b].sum())

    def after_step(self, env, reward, info):
        pass


def test_noop_hook_changes_nothing():
    a = run_episodes(CFG, StaticFormation(), 6, seed=3, num_envs=4, progress=False)
    b = run_episodes(CFG, StaticFormation(), 6, seed=3, num_envs=4, progress=False, hooks=[_Nothing()])
    assert [r.to_dict() for r in a] == [r.to_dict() for r in b]


def test_team_schedule_removes_and_adds_at_the_given_steps():
    # no obstacles, a 3 m trip (60 steps): every episode reaches both events, quickly
    cfg = CFG.replace(**{"obstacles.count": 0, "payload.goal_distance": 3.0})
    sched, sizes = TeamSchedule([TeamEvent(5, "remove", 3), TeamEvent(9, "add", 3)]), _TeamSize()
    recs = run_episodes(cfg, StaticFormation(), 6, seed=1, num_envs=3, progress=False, hooks=[sched, sizes])
    assert sched.applied == 12
    for j in range(6):
        assert [sizes.seen[(j, t)] for t in range(12)] == [4] * 5 + [3] * 4 + [4] * 3
    assert all(r.n_escorts == 4 for r in recs)
    # results do not depend on the number of parallel envs
    again = run_episodes(cfg, StaticFormation(), 6, seed=1, num_envs=6, progress=False,
                         hooks=[TeamSchedule([TeamEvent(5, "remove", 3), TeamEvent(9, "add", 3)])])
    assert [r.to_dict() for r in recs] == [r.to_dict() for r in again]


def test_team_event_validation():
    with pytest.raises(ValueError, match="action"):
        TeamEvent(3, "drop", 1)
    with pytest.raises(ValueError, match="out of range"):
        run_episodes(CFG, StaticFormation(), 1, seed=1, progress=False,
                     hooks=[TeamSchedule([TeamEvent(0, "remove", 99)])])


def test_reward_trace_sums_to_the_episode_return():
    trace = RewardTrace(8, CFG.episode.max_steps)
    recs = run_episodes(CFG, StaticFormation(), 8, seed=5, num_envs=3, progress=False, hooks=[trace])
    for r in recs:
        row = trace.trace[r.episode_id]
        assert np.isfinite(row[:r.length]).all() and np.isnan(row[r.length:]).all()
        assert float(row[:r.length].astype(np.float64).sum()) == pytest.approx(r.return_, abs=1e-3)


def test_scene_capture_is_the_lowest_surviving_episode_and_matches_the_env():
    cfg = SimConfig().replace(**{"escorts.count": 3, "obstacles.count": 10})
    caps = [SceneCapture([20, 21, 22]) for _ in range(2)]
    recs = run_episodes(cfg, StaticFormation(), 6, seed=4, num_envs=6, progress=False, hooks=[caps[0]])
    run_episodes(cfg, StaticFormation(), 6, seed=4, num_envs=2, progress=False, hooks=[caps[1]])
    first = min(r.episode_id for r in recs if r.length > 22)
    for cap in caps:
        snaps = cap.snapshots
        assert [s.episode_id for s in snaps] == [first] * 3
        assert [int(s.state["step"]) for s in snaps] == [20, 21, 22]
    for a, b in zip(caps[0].snapshots, caps[1].snapshots):
        assert np.array_equal(a.obs, b.obs) and np.array_equal(a.state["obstacle_pos"], b.state["obstacle_pos"])


def test_state_trace_records_the_statistic_before_each_period():
    cfg = CFG.replace(**{"obstacles.count": 0, "payload.goal_distance": 3.0})
    st = StateTrace(4, cfg.episode.max_steps, lambda env: env.state.step.astype(np.float32) * 10)
    recs = run_episodes(cfg, StaticFormation(), 4, seed=1, num_envs=2, progress=False, hooks=[st])
    for r in recs:
        np.testing.assert_array_equal(st.trace[r.episode_id, :r.length], 10 * np.arange(r.length))
        assert np.isnan(st.trace[r.episode_id, r.length:]).all()
