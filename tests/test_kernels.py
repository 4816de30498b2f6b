"""The parallel kernels against their own serial bodies, field by field.

numba 0.68.1 silently drops a write through a NamedTuple attribute made directly inside a
``prange`` body (escort_sim/state.py). The kernels keep all per-env work in serial helpers;
these tests run each ``parallel=True`` kernel and its plain-Python body (``py_func``: the same
compiled helpers called from an ordinary loop) on copies of one state and require every field
of the state, the schedule and the outputs to come out bit-identical, over steps that end
episodes, auto-reset, go idle and churn the team. A write that the parallel lowering drops
(or any other divergence of the prange plumbing) fails here.
"""

from __future__ import annotations

import numpy as np
import pytest

from escort_sim import kernels
from escort_sim.baselines import StaticFormation
from escort_sim.config import SimConfig
from escort_sim.env import EscortEnv
from escort_sim.metrics import Outcome
from escort_sim.state import EnvState, Schedule, StepOutputs


def _copy(nt):
    return type(nt)(*[np.array(v, copy=True) if isinstance(v, np.ndarray) else v for v in nt])


def _assert_same(a, b, what):
    assert type(a) is type(b)
    for name, x, y in zip(a._fields, a, b):
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and x.shape == y.shape, f"{what}.{name}"
            assert np.array_equal(x, y, equal_nan=True), f"{what}.{name} differs between parallel and serial"
        else:
            assert x == y, f"{what}.{name}"


CASES = {
    "churn_autoreset_idle": ({"escorts.count": 4, "escorts.count_min": 1, "escorts.max_count": 5,
                              "escorts.churn_prob": 0.3, "obstacles.count": 25, "episode.max_steps": 12,
                              "lidar.n_beams": 64, "obstacles.fluctuation_std": 0.5},
                             {"num_episodes": 20}),
    "fixed_team_collisions": ({"escorts.count": 3, "obstacles.count": 120, "lidar.n_beams": 64,
                               "payload.transform": True, "payload.social_force": True}, {}),
    "respawn_team": ({"escorts.count": 2, "obstacles.count": 10, "episode.max_steps": 9,
                      "lidar.n_beams": 32}, {"spawn_escorts": False}),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_parallel_kernels_match_their_serial_body(case):
    dotted, kw = CASES[case]
    cfg = SimConfig().replace(**dotted)
    env = EscortEnv(cfg, 6, seed=17, **kw)
    state0, run0 = _copy(env.state), _copy(env._sched)
    # reset_kernel, parallel vs serial
    mask = ~env.idle
    S_par, S_ser = _copy(state0), _copy(state0)
    kernels.reset_kernel(mask, S_par, env.params, _copy(run0))
    kernels.reset_kernel.py_func(mask, S_ser, env.params, _copy(run0))
    _assert_same(S_par, S_ser, "reset state")
    if env.spawn_escorts:
        assert S_par.active.any()
    env.reset()
    if not env.spawn_escorts:
        for b in range(env.num_envs):
            env.add_escort(b, b % env.max_escorts)
    ctrl = StaticFormation()
    rng = np.random.default_rng(0)
    seen = {"done": 0, "left": 0, "idle": 0, "collision": 0}
    for t in range(40):
        a = ctrl(env.obs, env) + rng.normal(0.0, 0.5, (env.num_envs, env.max_escorts, 2)).astype(np.float32)
        a = np.ascontiguousarray(a, np.float32)
        S_par, S_ser = _copy(env.state), _copy(env.state)
        run_par, run_ser = _copy(env._sched), _copy(env._sched)
        out_par, out_ser = _copy(env._out), _copy(env._out)
        S_one, run_one, out_one = _copy(env.state), _copy(env._sched), _copy(env._out)
        kernels.step_kernel(a, S_par, env.params, run_par, out_par)
        kernels.step_kernel.py_func(a, S_ser, env.params, run_ser, out_ser)
        kernels.step_kernel_serial(a, S_one, env.params, run_one, out_one)
        for S_x, run_x, out_x, how in ((S_ser, run_ser, out_ser, "python body"),
                                       (S_one, run_one, out_one, "serial kernel")):
            _assert_same(S_par, S_x, f"step {t} state ({how})")
            _assert_same(run_par, run_x, f"step {t} schedule ({how})")
            _assert_same(out_par, out_x, f"step {t} outputs ({how})")
        env.step(a)
        _assert_same(env.state, S_par, f"step {t} env.state")
        _assert_same(env._out, out_par, f"step {t} env outputs")
        seen["done"] += int(out_par.done.sum())
        seen["left"] += int(out_par.left.sum())
        seen["idle"] = max(seen["idle"], int(env.idle.sum()))
        seen["collision"] += int(sum(Outcome(int(c)).is_collision for c in out_par.ep_outcome[out_par.done]))
    assert seen["done"] > 0  # the comparison covered episode ends and auto-resets
    if case == "churn_autoreset_idle":
        assert seen["left"] > 0 and seen["idle"] > 0
    if case == "fixed_team_collisions":
        assert seen["collision"] > 0


def test_every_output_is_written_every_step():
    """Outputs hold no stale values: each step overwrites the per-env flags and rewards
    (sentinels that survive a step would mean a dropped write)."""
    cfg = SimConfig().replace(**{"escorts.count": 2, "obstacles.count": 5, "lidar.n_beams": 32})
    env = EscortEnv(cfg, 4, seed=3, num_episodes=6)
    env.reset()
    env.idle[3] = True  # an idle env gets zero reward and cleared flags too
    out = env._out
    for arr in (out.terminated, out.truncated, out.done, out.left):
        arr[...] = True
    out.reward[...] = np.nan
    env.step(np.zeros((4, env.max_escorts, 2), np.float32))
    assert np.isfinite(out.reward).all() and out.reward[3] == 0.0
    assert not out.terminated.any() and not out.truncated.any() and not out.done.any() and not out.left.any()
    assert (env.state.step[:3] == 1).all() and env.state.step[3] == 0


def test_state_is_one_named_structure():
    env = EscortEnv(SimConfig(), 2, seed=0)
    assert isinstance(env.state, EnvState) and isinstance(env._sched, Schedule)
    assert isinstance(env._out, StepOutputs)
    # the env's convenience views are the state's own arrays, not copies
    assert env.obs is env.state.obs and env.scans is env.state.scans and env.active is env.state.active
    assert env.idle is env._sched.idle and env.episode_ids is env._sched.episode_ids
    for name in ("payload_pos", "payload_start", "payload_dir", "payload_radius", "goal", "escort_pos",
                 "escort_vel", "active", "obstacle_pos", "obstacle_vel", "obstacle_dir", "obstacle_v0", "step",
                 "breach_steps", "outcome", "episode_return"):
        assert getattr(env.state, name).shape[0] == 2, name
