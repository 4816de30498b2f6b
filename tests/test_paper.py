"""escort-paper: bad input before work, the per-point cache, missing policies, value maps from a
tiny trained run, the statistics, and the --quick budget."""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from escort_agent.paper import cli
from escort_agent.paper.exp_robustness import paper_to_ours
from escort_agent.paper.loss_gain import initial_positioning, settle, times
from escort_agent.paper.registry import EXPERIMENTS
from escort_agent.paper.stats import BETTER, REPRODUCED, WORSE, diff_ci, ratio_ci, verdict

REPO = Path(__file__).resolve().parents[1]
MODELS = REPO / "models"


def _run(argv, capsys):
    rc = cli.main(argv)
    err = capsys.readouterr().err
    return rc, err


@pytest.mark.parametrize("extra, match", [
    (["--only", "density", "nonsense"], "unknown experiment 'nonsense'"),
    (["--seed", "1000"], "--seed=1000 is invalid"),
    (["--episodes", "0"], "--episodes=0 is invalid"),
    (["--policy", "drl9=x.pt"], "unknown policy name 'drl9'"),
    (["--dry-run"], "go with --train"),
    (["--only", "sigma", "--policy", f"drl3={MODELS / 'escorts2_obs50.pt'}"], "trained for 2 escorts"),
    (["--only", "sigma", "--policy", f"drl3={REPO / 'README.md'}"], "not a TorchScript policy"),
])
def test_bad_input_is_one_line_and_exit_2_before_any_work(tmp_path, capsys, extra, match):
    out = tmp_path / "out"
    rc, err = _run(["--out", str(out), "--quick", "--no-progress"] + extra, capsys)
    assert rc == 2
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("escort-paper: error:") and match in lines[0], err
    assert not (out / "points").exists()


def test_unwritable_out_dir(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    rc, err = _run(["--out", str(blocker / "sub"), "--quick"], capsys)
    assert rc == 2 and "not a writable directory" in err


def test_points_are_cached_and_force_reruns(tmp_path, capsys):
    argv = ["--out", str(tmp_path), "--quick", "--episodes", "2", "--only", "sigma", "--no-progress"]
    rc, err = _run(argv, capsys)
    assert rc == 0, err
    files = sorted((tmp_path / "points").glob("*.json"))
    assert len(files) == 4 and "4 points run, 0 cached" in err
    res = json.loads((tmp_path / "results.json").read_text())
    assert set(res) == {"meta", "sigma"} and res["meta"]["seed"] == 2
    one = json.loads(files[0].read_text())
    assert one["result"]["command"].startswith("escort-eval --controller ") and "--seed 2" in one["result"]["command"]
    mtimes = [f.stat().st_mtime_ns for f in files]
    rc, err = _run(argv, capsys)
    assert rc == 0 and "0 points run, 4 cached" in err
    assert [f.stat().st_mtime_ns for f in files] == mtimes
    rc, err = _run(argv + ["--force"], capsys)
    assert rc == 0 and "4 points run, 0 cached" in err
    # a point is exactly what escort-eval gives for its command
    from escort_agent import eval_cli

    drl = json.loads(next((tmp_path / "points").glob("drl3_obs50_sigma0.3-*.json")).read_text())["result"]
    args = drl["command"].split()[1:]
    assert eval_cli.main(args + ["--json", "--no-progress"]) == 0
    ev = json.loads(capsys.readouterr().out)
    assert ev["success_rate"] == drl["summary"]["success_rate"]
    assert ev["breach_time_mean"] == pytest.approx(drl["summary"]["breach_time_mean"])


def test_missing_policies_are_reported_not_fatal(tmp_path, capsys):
    empty = tmp_path / "models"
    empty.mkdir()
    rc, err = _run(["--out", str(tmp_path / "o"), "--quick", "--episodes", "1", "--only", "transform", "no_cordon",
                    "--models", str(empty), "--no-progress"], capsys)
    assert rc == 0, err
    assert "skipped: policy 'drl3'" in err and "skipped: policy 'nocordon'" in err and "skipped: policy 'twin'" in err
    res = json.loads((tmp_path / "o" / "results.json").read_text())
    for name in ("transform", "no_cordon"):
        claims = [r for r in res[name]["rows"] if not r["claim"].startswith("diagnostic")]
        assert claims and all(r["verdict"] == "not run" and "missing" in r["note"] for r in claims), claims
    # the privileged interceptor needs no policy: the transform diagnostic still ran
    assert list((tmp_path / "o" / "points").glob("interceptor3_obs50_transform_tf1.0-*.json"))


@pytest.mark.parametrize("experiment, policy, episodes, note, point_glob", [
    ("fluctuation", "robust", 10, "Measured (trained without fluctuation as the reason)",
     "robust_obs50_fluct0.894427-*.json"),
    ("transform", "transformed", 6, "Measured (trained with a constant payload as the reason)",
     "transformed_obs50_transform_tf1.0-*.json"),
])
def test_an_experiment_runs_the_policy_trained_under_its_perturbation_as_a_diagnostic(
        tmp_path, capsys, experiment, policy, episodes, note, point_glob):
    # without that policy's file: its row reads "not run" and the paper's row still runs
    only_std = tmp_path / "models"
    only_std.mkdir()
    (only_std / "escorts3_obs50.pt").symlink_to(MODELS / "escorts3_obs50.pt")
    rc, err = _run(["--out", str(tmp_path / "a"), "--quick", "--episodes", "2", "--only", experiment,
                    "--models", str(only_std), "--no-progress"], capsys)
    assert rc == 0, err
    assert f"skipped: policy '{policy}'" in err
    rows = json.loads((tmp_path / "a" / "results.json").read_text())[experiment]["rows"]
    diag = [r for r in rows if f"`{policy}`" in r["claim"]]
    assert len(diag) == 1 and diag[0]["verdict"] == "not run" and "missing" in diag[0]["note"]
    assert rows[0]["verdict"] != "not run"
    # with the shipped file: a ratio and the note that compares it with the standard policy
    rc, err = _run(["--out", str(tmp_path / "b"), "--quick", "--episodes", str(episodes), "--only", experiment,
                    "--no-progress"], capsys)
    assert rc == 0, err
    res = json.loads((tmp_path / "b" / "results.json").read_text())[experiment]
    diag = [r for r in res["rows"] if f"`{policy}`" in r["claim"]]
    assert diag[0]["verdict"] == "no number" and diag[0]["ours"] is not None
    assert any(n.startswith(note) for n in res["notes"])
    assert list((tmp_path / "b" / "points").glob(point_glob))


def test_train_dry_run_prints_the_commands(tmp_path, capsys):
    empty = tmp_path / "models"
    empty.mkdir()
    rc, err = _run(["--out", str(tmp_path / "o"), "--only", "no_cordon", "--train", "--dry-run", "--models",
                    str(empty)], capsys)
    assert rc == 0
    assert "escort-train --escorts 3 --obstacles 50" in err and "reward.cordon_coef=0" in err
    assert f"--out {tmp_path / 'o' / 'train' / 'nocordon' / 's1'}" in err


def test_a_present_start_checkpoint_stands_for_stage_0(tmp_path, monkeypatch):
    from dataclasses import replace

    from escort_agent.paper import models, training

    spec = models.MODELS["nocordon"]
    start = tmp_path / "distilled.pt"
    monkeypatch.setitem(models.MODELS, "nocordon", replace(spec, start=str(start)))
    cmds = training.commands("nocordon", tmp_path / "o")  # start missing: distil, then fine-tune from it
    assert len(cmds) == 2 and "--init" not in cmds[0] and "train.distill_steps=3000000" in cmds[0]
    assert cmds[1][cmds[1].index("--init") + 1] == str(tmp_path / "o" / "train" / "nocordon" / "s0" / "checkpoint.pt")
    start.write_bytes(b"x")
    (cmd,) = training.commands("nocordon", tmp_path / "o")  # start present: only the fine-tune, from it
    assert cmd[cmd.index("--init") + 1] == str(start) and "reward.cordon_coef=0" in cmd
    assert "train.distill_steps=0" in cmd and cmd[cmd.index("--out") + 1].endswith("s1")
    assert f"skipped when {start} exists" in models.MODELS["nocordon"].train_text()


def test_the_perturbation_diagnostics_train_from_the_standard_policy_or_its_whole_chain(tmp_path, monkeypatch):
    """robust and transformed are drl3's two stages plus a DAgger under their perturbation: with the
    standard policy's file present only the DAgger runs, from it; without it, the whole chain."""
    from dataclasses import replace

    from escort_agent.paper import models, training

    for name, key in (("robust", "obstacles.fluctuation_std=0.894427"), ("transformed", "payload.transform=true")):
        spec = models.MODELS[name]
        assert spec.train_stages[:2] == models.MODELS["drl3"].train_stages and spec.start_stage == 1
        start = tmp_path / f"{name}_std.pt"
        monkeypatch.setitem(models.MODELS, name, replace(spec, start=str(start)))
        cmds = training.commands(name, tmp_path / "o")
        assert len(cmds) == 3 and "--init" not in cmds[0] and key in cmds[2] and key not in cmds[1]
        start.write_bytes(b"x")
        (cmd,) = training.commands(name, tmp_path / "o")
        assert cmd[cmd.index("--init") + 1] == str(start) and key in cmd and "train.distill_steps=0" not in cmd
        assert cmd[cmd.index("--out") + 1].endswith("s2")
        assert f"stages 0-1 are skipped when {start} exists: stage 2 then starts from it" in \
            models.MODELS[name].train_text()


def test_the_no_cordon_policy_is_its_twins_fine_tune_with_only_the_reward_changed():
    """The no-cordon experiment compares two policies: their recipes differ in the cordon term alone,
    and both start where the standard policy starts."""
    from escort_agent.paper import exp_policies, models
    from escort_agent.paper.experiment import Settings

    std, twin, nc = models.MODELS["drl3"], models.MODELS["twin"], models.MODELS["nocordon"]
    assert std.start == twin.start == nc.start == "models/escorts3_obs50_distilled.pt"
    assert std.train_stages[0] == twin.train_stages[0] == nc.train_stages[0]
    extra = list(nc.train_stages[1][len(twin.train_stages[1]):])
    assert nc.train_stages[1][:len(twin.train_stages[1])] == twin.train_stages[1] and extra == ["--set", "reward.cordon_coef=0"]
    for spec, samples in ((twin, "5000000"), (std, "6000000")):
        args = spec.train_stages[1]
        assert "train.lr_anneal_steps=12000000" in args and args[args.index("--total-steps") + 1] == samples
    # the two experiments that need the pair run the twin, not the standard policy
    s = Settings(quick=True)
    assert {p.controller for p in exp_policies.NoCordon().tasks(s)} == {"twin", "nocordon", "none"}
    (vm,) = exp_policies.ValueMap().tasks(s)
    assert vm.critics == ("twin", "nocordon") and vm.scene_policy == "twin"


def test_the_no_cordon_pair_ships_its_ends_and_the_others_their_seed_1_best(tmp_path):
    from escort_agent.paper import training

    run = tmp_path / "run"
    run.mkdir()
    (run / "policy.pt").write_bytes(b"end")
    assert training.shipped_export("drl3", run) == run / "policy.pt"  # no best written: the end
    (run / "policy_best.pt").write_bytes(b"best")
    assert training.shipped_export("drl3", run) == run / "policy_best.pt"
    assert training.shipped_export("twin", run) == training.shipped_export("nocordon", run) == run / "policy.pt"


def _tiny_policy(out: Path, *extra: str) -> Path:
    from escort_agent import train

    argv = ["--escorts", "3", "--obstacles", "5", "--total-steps", "300", "--out", str(out), "--no-progress",
            "--set", "train.num_envs=2", "--set", "train.rollout_steps=16", "--set", "train.eval_episodes=1",
            "--set", "train.eval_every=0", "--set", "train.teacher=", "--set", "train.bf16=false",
            "--set", "train.threads=1", "--set", "episode.max_steps=60", *extra]
    assert train.main(argv) == 0
    return out / "policy.pt"


@pytest.mark.slow
def test_value_maps_from_tiny_trained_policies(tmp_path, capsys):
    """Two tiny escort-train runs (one with a centralised critic) stand in for the shipped
    standard and no-cordon policies; both maps come out with numbers."""
    models = tmp_path / "models"
    models.mkdir()
    for name, extra in (("escorts3_obs50_twin", ()), ("escorts3_obs50_nocordon", ("--set", "train.central_critic=true"))):
        src = _tiny_policy(tmp_path / name, *extra)
        shutil.copyfile(src, models / f"{name}.pt")
        shutil.copyfile(src.with_name("policy.critic.pt"), models / f"{name}.critic.pt")
    capsys.readouterr()
    rc, err = _run(["--out", str(tmp_path / "o"), "--quick", "--only", "value_map", "--models", str(models),
                    "--no-progress"], capsys)
    assert rc == 0, err
    res = json.loads((tmp_path / "o" / "results.json").read_text())["value_map"]
    assert res["maps"]["nocordon"]["critic_extra_dim"] > 0 and res["maps"]["twin"]["critic_extra_dim"] == 0
    for name in ("twin", "nocordon"):
        v = np.array([[np.nan if x is None else x for x in r] for r in res["maps"][name]["values"]])
        assert v.shape == (11, 11) and np.isfinite(v).sum() > 60
    assert all(r["ours"] is not None for r in res["rows"]), res["rows"]
    assert res["figures"] == ["value_map.png"] and (tmp_path / "o" / "figures" / "value_map.png").is_file()


@pytest.mark.slow
def test_quick_runs_every_experiment_within_3_minutes(tmp_path, capsys):
    t0 = time.perf_counter()
    rc, err = _run(["--out", str(tmp_path / "o"), "--quick", "--docs", "--docs-dir", str(tmp_path / "docs"),
                    "--no-progress"], capsys)
    wall = time.perf_counter() - t0
    assert rc == 0, err
    res = json.loads((tmp_path / "o" / "results.json").read_text())
    assert list(res) == ["meta", *EXPERIMENTS]
    md = (tmp_path / "docs" / "results.md").read_text()
    for name in EXPERIMENTS:
        assert f"(`{name}`)" in md
    assert (tmp_path / "docs" / "img" / "paper_density_success.png").is_file()
    assert wall < 180, f"--quick took {wall:.0f} s"


def test_statistics():
    d, lo, hi = diff_ci(56, 70, 48, 80)  # Newcombe (1998) example 1: 0.2000 (0.0524 to 0.3339)
    assert (d, lo, hi) == pytest.approx((0.2, 0.0524, 0.3339), abs=1e-3)
    r, lo, hi = ratio_ci(30, 100, 60, 100)
    # Katz: se = sqrt(1/30 - 1/100 + 1/60 - 1/100) = 0.1732, 0.5 * exp(-+1.96 se)
    assert (r, lo, hi) == pytest.approx((0.5, 0.3561, 0.7020), abs=1e-3)
    assert verdict(0.24, 0.05, 0.15) == WORSE and verdict(0.24, 0.30, 0.40) == BETTER
    assert verdict(0.24, 0.20, 0.30) == REPRODUCED
    assert verdict(15, 3, 8, higher_is_better=False) == BETTER
    assert verdict(0.5, 0.1, 0.3, claim="above") == WORSE and verdict(0.5, 0.4, 0.9, claim="above") == REPRODUCED


def test_fluctuation_unit_conversion():
    # equal velocity-kick variance per 0.2 s step: (2.0 m/s^2 * 0.2 s)^2 = sigma^2 * 0.2 s
    assert paper_to_ours(2.0) == pytest.approx(2.0 * np.sqrt(0.2), abs=1e-6)
    assert paper_to_ours(0.0) == 0.0


def test_settling_times_on_synthetic_curves():
    T, loss, gain = 400, 125, 250
    t = np.arange(T, dtype=np.float64)
    f3, f4 = np.full(T, 120.0), np.full(T, 90.0)
    f4[:20] = np.linspace(170, 90, 20)  # the formation forms in 20 steps
    sw = f4.copy()
    sw[loss:gain] = 120 + 60 * np.exp(-(t[loss:gain] - loss) / 4.0)  # jump to 180, relax to 120
    sw[gain:] = 90 + 50 * np.exp(-(t[gain:] - gain) / 4.0)
    got = times({"fixed 3": f3, "fixed 4": f4, "4 -> 3 -> 4": sw}, loss, gain)
    # exp(-t/4) falls to 20% at t = 6.4; smoothing blurs by up to 2 steps
    assert 5 <= got["loss"] <= 9 and 5 <= got["gain"] <= 9
    assert 14 <= got["initial"] <= 20
    assert np.isnan(settle(np.ones(50), np.zeros(50), 10, 50))  # a lasting offset never settles


def test_initial_positioning_of_one_curve_with_bootstrap():
    """One team's own plateau as the target; the bootstrap over per-run curves brackets it."""
    T = 400
    base = np.full(T, 90.0)
    base[:20] = np.linspace(170, 90, 20)
    rng = np.random.default_rng(0)
    runs = base + rng.normal(0.0, 2.0, (60, T))
    got = initial_positioning(base, runs, end=125)
    assert got["steps"] == times({"fixed 3": base, "fixed 4": base, "4 -> 3 -> 4": base}, 125, 250)["initial"]
    assert 14 <= got["steps"] <= 20 and got["boot_valid"] >= 20
    assert got["lo"] <= got["steps"] <= got["hi"]
    assert initial_positioning(base)["lo"] is None  # no runs: no interval


def test_curves_that_never_settle_count_as_infinite_not_as_missing():
    """Dropping the unsettled bootstrap curves would bias the interval toward fast settling."""
    from escort_agent.paper.loss_gain import _interval

    settled = [10.0] * 290 + [float("nan")] * 10              # 3.3% never settle: no upper bound
    got = _interval(10.0, settled)
    assert got == {"steps": 10.0, "lo": 10.0, "hi": float("inf"), "boot_valid": 290}
    got = _interval(10.0, [10.0] * 295 + [float("nan")] * 5)  # 1.7%: bounded
    assert got["hi"] == 10.0 and got["boot_valid"] == 295
    assert _interval(10.0, list(np.arange(20.0)))["lo"] == 0.0 and _interval(10.0, [1.0] * 19)["lo"] is None


def test_rows_for_unbounded_and_unsettled_times():
    from escort_agent.paper.exp_policies import _time_row
    from escort_agent.paper.rows import fmt_row
    from escort_agent.paper.stats import NOT_SETTLED

    r = _time_row("loss", "≈ 15 steps", 15.0, {"steps": 43.0, "lo": 8.0, "hi": float("inf"), "boot_valid": 150}, "n")
    assert r["verdict"] == REPRODUCED and r["hi"] is None and r["hi_unbounded"] and fmt_row(r) == "43 steps (8 to ∞)"
    json.dumps(r, allow_nan=False)                            # results.json stays plain JSON
    r = _time_row("loss", "≈ 15 steps", 15.0, {"steps": 43.0, "lo": 20.0, "hi": float("inf"), "boot_valid": 150}, "n")
    assert r["verdict"] == WORSE                              # [20, ∞) excludes 15
    r = _time_row("loss", "≈ 15 steps", 15.0, {"steps": float("nan"), "lo": 60.0, "hi": float("inf"),
                                               "boot_valid": 128}, "128/300 bootstrap curves settled")
    assert r["verdict"] == NOT_SETTLED and fmt_row(r) == "–" and r["note"].startswith("the mean curve never settled")
    r = _time_row("x", "≈ 15 steps", 15.0, {"steps": 5.0, "lo": 5.0, "hi": 6.0, "boot_valid": 300}, "n")
    assert r["verdict"] == BETTER and "hi_unbounded" not in r and fmt_row(r) == "5 steps (5 to 6)"
