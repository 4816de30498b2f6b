"""Baselines (static formation law against its plain twin) and the escort-eval CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from escort_agent import eval_cli as eval_entry
from escort_sim import eval_cli
from escort_sim.baselines import (Interceptor, NoEscorts, StaticFormation, StaticFormationConfig,
                                  static_formation_kernel, static_formation_reference)
from escort_sim.config import SimConfig
from escort_sim.env import EscortEnv
from escort_sim.evaluation import run_episodes
from escort_sim.geometry import min_image_delta
from escort_sim.metrics import summarize, wilson_interval


def test_static_kernel_matches_reference_on_random_states():
    rng = np.random.default_rng(0)
    for _ in range(200):
        E = int(rng.integers(1, 8))
        pp = rng.uniform(0, 50, (1, 2)).astype(np.float32)
        ang = rng.uniform(0, 2 * np.pi)
        pv = (0.25 * np.array([[np.cos(ang), np.sin(ang)]])).astype(np.float32)
        ep = ((pp[:, None] + rng.uniform(-6, 6, (1, E, 2))) % 50).astype(np.float32)
        act = rng.random((1, E)) < 0.7
        out = np.zeros((1, E, 2), np.float32)
        static_formation_kernel(pp, pv, ep, act, 3.0, 2.0, 3.0, 50.0, out)
        ref = static_formation_reference(pp[0], pv[0], ep[0], act[0], radius=3.0, gain=2.0, max_speed=3.0, world=50.0)
        assert np.allclose(out[0], ref, atol=1e-4)


def test_static_formation_converges_to_evenly_spaced_slots():
    cfg = SimConfig().replace(**{"escorts.count": 4, "obstacles.count": 0})
    env = EscortEnv(cfg, 1, seed=3, auto_reset=False)
    obs = env.reset()
    ctrl = StaticFormation(StaticFormationConfig(radius=3.0))
    for _ in range(40):
        obs, _, term, _, _ = env.step(ctrl(obs, env))
        assert not term[0]
    d = min_image_delta(env.state.escort_pos[0, :4] - env.state.payload_pos[0], 50.0)
    assert np.allclose(np.linalg.norm(d, axis=1), 3.0, atol=0.05)
    ang = np.sort(np.arctan2(d[:, 1], d[:, 0]))
    gaps = np.diff(np.concatenate([ang, ang[:1] + 2 * np.pi]))
    assert np.allclose(gaps, np.pi / 2, atol=0.05)
    head = np.arctan2(env.state.payload_dir[0, 1], env.state.payload_dir[0, 0])
    assert np.min(np.abs(np.angle(np.exp(1j * (ang - head))))) < 0.05  # a slot in front


def test_formation_config_validation():
    with pytest.raises(ValueError, match="radius"):
        StaticFormationConfig(radius=-1)


def test_escorts_help_and_results_do_not_depend_on_batch_size():
    cfg = SimConfig().replace(**{"escorts.count": 5, "obstacles.count": 50})
    a = run_episodes(cfg, StaticFormation(), 24, seed=7, num_envs=24, progress=False)
    b = run_episodes(cfg, StaticFormation(), 24, seed=7, num_envs=5, progress=False)
    assert [r.to_dict() for r in a] == [r.to_dict() for r in b]
    none = summarize(run_episodes(cfg.replace(**{"escorts.count": 0}), NoEscorts(), 60, seed=3, progress=False))
    inter = summarize(run_episodes(cfg, Interceptor(), 60, seed=3, progress=False))
    assert inter["success_rate"] > none["success_rate"] + 0.2


def test_wilson_interval():
    lo, hi = wilson_interval(50, 100)
    assert lo == pytest.approx(0.4038, abs=1e-3) and hi == pytest.approx(0.5962, abs=1e-3)
    assert wilson_interval(0, 10)[0] == 0.0


def test_eval_cli_json(capsys):
    rc = eval_cli.main(["--controller", "static", "--escorts", "3", "--obstacles", "20", "--episodes", "8",
                        "--seed", "1", "--json", "--no-progress"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("success_rate", "success_ci95", "breach_time_mean", "collision_rate", "timeout_rate", "episodes",
                "config"):
        assert key in out
    assert out["episodes"] == 8 and out["config"]["obstacles"]["count"] == 20
    assert out["config"]["escorts"]["count"] == 3
    lo, hi = out["success_ci95"]
    assert 0 <= lo <= out["success_rate"] <= hi <= 1


def test_eval_cli_none_and_table(capsys):
    assert eval_cli.main(["--controller", "none", "--obstacles", "10", "--episodes", "4", "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "success rate" in text and "0 escorts" in text


@pytest.mark.parametrize("argv,match", [
    (["--controller", "static", "--set", "obstacles.cuont=3"], "unknown config key"),
    (["--controller", "static", "--set", "nokey"], "expected key=value"),
    (["--controller", "static", "--obstacles", "999"], "obstacles.count=999"),
    (["--controller", "static", "--episodes", "0"], "--episodes=0"),
    (["--controller", "none", "--escorts", "3"], "--escorts must be 0"),
    (["--controller", "/nonexistent/policy.pt"], "policy.pt"),
])
def test_eval_cli_bad_input_exits_2(argv, match, capsys):
    assert eval_entry.main(argv + ["--no-progress"]) == 2
    assert match in capsys.readouterr().err


def test_eval_core_without_a_policy_loader_refuses_a_path(capsys):
    """The torch-free core (escort_sim.eval_cli) knows only the baselines; a policy path needs the
    console script's loader (escort_agent.eval_cli)."""
    assert eval_cli.main(["--controller", "models/escorts3_obs50.pt", "--no-progress"]) == 2
    assert "not a baseline" in capsys.readouterr().err


def test_eval_cli_argparse_errors_exit_2():
    with pytest.raises(SystemExit) as exc:
        eval_cli.main(["--controller", "static", "--episodes", "many"])
    assert exc.value.code == 2


def test_evaluate_returns_what_json_prints(capsys):
    """``evaluate`` is the command without its printing: the same result dict as ``--json``."""
    argv = ["--controller", "static", "--escorts", "2", "--obstacles", "10", "--episodes", "3", "--seed", "5",
            "--no-progress"]
    result = eval_cli.evaluate(argv)
    assert capsys.readouterr().out == ""
    assert eval_cli.main(argv + ["--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    result.pop("wall_time_s"), printed.pop("wall_time_s")
    assert result == json.loads(json.dumps(result)) == printed
    assert result["per_episode"]["episode_id"] == [0, 1, 2]


def test_evaluate_raises_on_bad_input_before_running():
    with pytest.raises(eval_cli.ConfigError, match="--episodes=0"):
        eval_cli.evaluate(["--controller", "static", "--episodes", "0"])
    with pytest.raises(eval_cli.ControllerError, match="not a baseline"):
        eval_cli.evaluate(["--controller", "models/escorts3_obs50.pt", "--episodes", "1"])
