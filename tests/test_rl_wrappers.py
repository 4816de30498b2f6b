"""escort_rl: the PettingZoo ParallelEnv, the Gymnasium vector env and team env over EscortEnv.

The adapters are checked with the libraries' own checkers (PettingZoo's parallel_api_test and
seed tests, Gymnasium's check_env) and, step by step, against the raw engine run side by side
with the same seed and actions (observations, per-agent rewards, flags, final observations,
episode records), so an adapter that reorders, drops or invents anything fails.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

pettingzoo = pytest.importorskip("pettingzoo")
gymnasium = pytest.importorskip("gymnasium")

from pettingzoo.test import parallel_api_test, parallel_seed_test  # noqa: E402

from escort_rl import EscortParallelEnv, EscortTeamEnv, EscortVectorEnv, make_config  # noqa: E402
from escort_sim.config import SimConfig  # noqa: E402
from escort_sim.env import EscortEnv  # noqa: E402

FIXED = make_config(3, 20)
CHURN = make_config(3, 20, overrides={"escorts.count_min": 1, "escorts.churn_prob": 0.3, "escorts.max_count": 4})


def test_spaces_are_the_issues():
    env = EscortParallelEnv(make_config())
    a = env.possible_agents[0]
    assert a == "escort_0"
    obs_space, act_space = env.observation_space(a), env.action_space(a)
    assert obs_space.shape == (3, 1536) and obs_space.dtype == np.float32
    assert (obs_space.low == 0).all() and (obs_space.high == 1).all()
    assert act_space.shape == (2,) and (act_space.low == -3).all() and (act_space.high == 3).all()
    vec = EscortVectorEnv(make_config(3, 10), num_worlds=2)
    assert vec.single_observation_space == obs_space and vec.single_action_space == act_space
    assert vec.num_envs == 2 * 3 and vec.observation_space.shape == (6, 3, 1536)


def test_make_config_keeps_the_engine_defaults():
    cfg = make_config(3, 50)
    assert (cfg.escorts.count, cfg.escorts.max_count, cfg.obstacles.count) == (3, 3, 50)
    assert make_config(3, overrides={"escorts.count_min": 1}).escorts.max_count == SimConfig().escorts.max_count
    assert make_config(10).escorts.max_count == 10


# --------------------------------------------------------------------------- PettingZoo

@pytest.mark.parametrize("cfg", [FIXED, CHURN], ids=["fixed-team", "churn"])
def test_parallel_api_test(cfg):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # with churn not every possible agent (join names) is used in an episode: expected
        warnings.filterwarnings("ignore", message="No agents present but not all possible_agents")
        parallel_api_test(EscortParallelEnv(cfg), num_cycles=1000)


@pytest.mark.parametrize("cfg", [FIXED, CHURN], ids=["fixed-team", "churn"])
def test_parallel_seed_test(cfg):
    parallel_seed_test(lambda: EscortParallelEnv(cfg), num_cycles=300)


def _raw_single(cfg, seed):
    raw = EscortEnv(cfg, 1, seed, auto_reset=False)
    raw.reset()
    return raw


def test_parallel_env_is_the_engine_step_by_step():
    """Same seed, same actions: per-agent obs are the engine's slots, every agent gets the
    engine's team reward, flags match, the episode record arrives at the end; then reset()
    starts the engine's next episode."""
    cfg = FIXED
    par, raw = EscortParallelEnv(cfg, seed=11), _raw_single(cfg, 11)
    obs, infos = par.reset()
    assert par.agents == ["escort_0", "escort_1", "escort_2"]
    for a in par.agents:
        np.testing.assert_array_equal(obs[a], raw.obs[0, infos[a]["slot"]])
    rng = np.random.default_rng(0)
    steps = 0
    while par.agents:
        act = rng.uniform(-1, 1, (3, 2)).astype(np.float32)
        o, r, te, tr, inf = par.step({f"escort_{k}": act[k] for k in range(3)})
        ro, rr, rte, rtr, rinfo = raw.step(act[None])
        steps += 1
        for k in range(3):
            a = f"escort_{k}"
            src = rinfo["final_obs"] if rinfo["done"][0] else ro
            np.testing.assert_array_equal(o[a], src[0, k])
            assert r[a] == float(rr[0]) and te[a] == bool(rte[0]) and tr[a] == bool(rtr[0])
    rec = rinfo["episodes"][0]
    assert inf["escort_0"]["episode"]["length"] == rec.length == steps
    assert inf["escort_0"]["episode"]["return"] == rec.return_
    par.reset()  # next episode: the engine's episode 1 of seed 11
    raw.start_next_episode(0)
    np.testing.assert_array_equal(par.state(), raw.obs[0])
    with pytest.raises(RuntimeError, match="call reset"):
        EscortParallelEnv(cfg).step({})


def test_parallel_env_join_and_leave_by_hand():
    cfg = make_config(2, 10, overrides={"escorts.max_count": 4})
    env = EscortParallelEnv(cfg, seed=2, max_joins=1)  # names escort_0 .. escort_4
    env.reset()
    assert env.agents == ["escort_0", "escort_1"]
    new = env.add_escort()
    assert new == "escort_2" and env.agents == ["escort_0", "escort_1", "escort_2"]
    assert env.observe(new).shape == (3, 1536) and env.observe(new).max() <= 1.0
    zero = np.zeros(2, np.float32)
    o, r, te, tr, inf = env.step({a: zero for a in env.agents})
    assert inf[new]["slot"] == 2 and r[new] == r["escort_0"]
    env.remove_escort("escort_0")
    assert "escort_0" not in env.agents
    o, r, te, tr, inf = env.step({a: zero for a in env.agents})
    assert tr["escort_0"] and not te["escort_0"] and inf["escort_0"]["left"]
    assert "escort_0" not in env.agents
    again = env.add_escort(0)  # the same slot again: a new agent (PettingZoo never revives one)
    assert again == "escort_3" and env.add_escort(0) is None  # slot 0 is taken now
    with pytest.raises(ValueError, match="not a live agent"):
        env.step({"escort_0": zero})
    with pytest.raises(ValueError, match="shape"):
        env.step({"escort_1": np.zeros(3)})
    assert env.add_escort(3) == "escort_4"
    env.remove_escort("escort_1")
    with pytest.raises(RuntimeError, match="max_joins"):
        env.add_escort(1)
    assert not env.world.env.active[0, 1]  # refused before the engine spawned anything


def test_parallel_env_churn_names_are_fresh():
    env = EscortParallelEnv(CHURN, seed=3)
    env.reset()
    seen_dead, joins, leaves = set(), 0, 0
    while env.agents:
        before = set(env.agents)
        _, _, te, tr, inf = env.step({a: np.zeros(2, np.float32) for a in env.agents})
        for a in set(env.agents) - before:
            assert a not in seen_dead
            joins += 1
        for a, info in inf.items():
            leaves += bool(info.get("left"))
            if te.get(a) or tr.get(a):
                seen_dead.add(a)
    assert joins > 0 and leaves > 0  # churn 0.3 per step: both happen in any episode of a few steps


# --------------------------------------------------------------------------- Gymnasium

def test_team_env_passes_gymnasiums_env_checker():
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(EscortTeamEnv(FIXED), skip_render_check=True)


def test_vector_env_is_the_engine_step_by_step():
    cfg, B, seed = make_config(3, 20), 4, 5
    vec, raw = EscortVectorEnv(cfg, B, seed), EscortEnv(cfg, B, seed)
    E = cfg.escorts.max_count
    obs, infos = vec.reset(seed=seed)
    np.testing.assert_array_equal(obs, raw.reset().reshape(B * E, 3, 1536))
    assert obs in vec.observation_space and infos["active"].all()
    rng = np.random.default_rng(1)
    ended_seen = 0
    for _ in range(150):
        act = rng.uniform(-3, 3, (B * E, 2)).astype(np.float32)
        o, r, te, tr, inf = vec.step(act)
        ro, rr, rte, rtr, rinfo = raw.step(act.reshape(B, E, 2))
        np.testing.assert_array_equal(o, ro.reshape(B * E, 3, 1536))
        np.testing.assert_array_equal(r, np.repeat(rr, E))
        np.testing.assert_array_equal(te, np.repeat(rte, E))
        np.testing.assert_array_equal(tr, np.repeat(rtr, E))
        assert o.dtype == np.float32 and r.dtype == np.float32
        if rinfo["done"].any():
            ended = np.repeat(rinfo["done"], E)
            np.testing.assert_array_equal(inf["_final_obs"], ended)
            for i in np.flatnonzero(ended):
                np.testing.assert_array_equal(inf["final_obs"][i], rinfo["final_obs"].reshape(B * E, 3, 1536)[i])
            assert all(inf["final_obs"][i] is None for i in np.flatnonzero(~ended))
            for rec in rinfo["episodes"]:
                b = int(np.flatnonzero(rinfo["episode_ids"] == rec.episode_id)[0])
                assert inf["episode"]["l"][b * E] == rec.length and inf["_episode"][b * E]
                assert inf["episode"]["r"][b * E] == np.float32(rec.return_)
            ended_seen += int(rinfo["done"].sum())
        else:
            assert "final_obs" not in inf
    assert ended_seen > 0  # uniform 3 m/s actions collide: episodes end within 150 steps


def test_vector_env_masks_empty_slots_and_leavers():
    cfg = make_config(3, 10, overrides={"escorts.count_min": 1, "escorts.churn_prob": 0.3})
    B = 3
    vec, raw = EscortVectorEnv(cfg, B, 7), EscortEnv(cfg, B, 7)
    E = cfg.escorts.max_count
    vec.reset(seed=7)
    raw.reset()
    left_seen = 0
    for _ in range(60):
        was = raw.active.copy()
        act = np.zeros((B * E, 2), np.float32)
        o, r, te, tr, inf = vec.step(act)
        _, rr, _, rtr, rinfo = raw.step(act.reshape(B, E, 2))
        acted = (was | rinfo["left"]).reshape(-1)
        np.testing.assert_array_equal(inf["active"], acted)
        assert (r[~acted] == 0).all() and not te[~acted].any() and not tr[~acted].any()
        np.testing.assert_array_equal(r[acted], np.repeat(rr, E)[acted])
        left = rinfo["left"].reshape(-1)
        assert tr[left].all()
        left_seen += int(left.sum())
        for i in np.flatnonzero(left):
            np.testing.assert_array_equal(inf["final_obs"][i], rinfo["final_obs"].reshape(B * E, 3, 1536)[i])
    assert left_seen > 0


def test_vector_env_seeding_and_copies():
    cfg = make_config(2, 10)
    vec = EscortVectorEnv(cfg, 2, seed=0)
    a, _ = vec.reset(seed=3)
    vec.step(np.ones((4, 2), np.float32))
    b, _ = vec.reset(seed=3)
    np.testing.assert_array_equal(a, b)
    assert not np.shares_memory(a, b)
    c, _ = EscortVectorEnv(cfg, 2, seed=4).reset()
    assert not np.array_equal(a, c)
    with pytest.raises(ValueError, match="one integer seed"):
        vec.reset(seed=[1, 2])
    with pytest.raises(ValueError, match="shape"):
        vec.step(np.zeros((3, 2), np.float32))
    with pytest.raises(ValueError, match="seed"):
        EscortVectorEnv(cfg, 2, seed=-1)
    fast = EscortVectorEnv(cfg, 2, seed=0, copy=False)
    o1, _ = fast.reset()
    assert np.shares_memory(o1, fast.env.obs)  # copy=False: views of the engine's buffers


def test_import_escort_sim_needs_no_rl_library():
    import subprocess
    import sys

    code = ("import sys; sys.modules['gymnasium'] = None; sys.modules['pettingzoo'] = None\n"
            "import escort_sim.env, escort_sim.eval_cli, escort_rl\n"
            "try:\n    escort_rl.EscortVectorEnv\nexcept ImportError:\n    print('lazy ok')\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "lazy ok" in res.stdout


def test_readme_snippet_runs():
    """The README's five lines for RL users run as written."""
    from pathlib import Path

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    section = readme.split("## For RL users", 1)[1]
    code = section.split("```python\n", 1)[1].split("```", 1)[0]
    assert len(code.strip().splitlines()) == 5
    ns: dict = {}
    exec(compile(code, "README.md", "exec"), ns)  # noqa: S102 - our own documentation
    assert ns["obs"].shape == (192, 3, 1536) and ns["rew"].shape == (192,)
    assert ns["par"].possible_agents[:3] == ["escort_0", "escort_1", "escort_2"]
