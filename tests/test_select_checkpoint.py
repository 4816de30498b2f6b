"""bench/select_checkpoint.py: every kept export is evaluated on the selection seed by escort-eval's
path, the best is chosen, and bad input exits 2 before any evaluation."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from escort_agent import train

from bench_scripts import load_bench



def _tool():
    return load_bench("select_checkpoint")


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("sel") / "run"
    argv = ["--escorts", "1", "--obstacles", "3", "--total-steps", "400", "--no-progress", "--out", str(out),
            "--set", "train.num_envs=4", "--set", "train.rollout_steps=16", "--set", "train.eval_episodes=1",
            "--set", "train.eval_every=128", "--set", "train.distill_steps=200", "--set", "train.bf16=false",
            "--set", "train.threads=1", "--set", "train.keep_exports=true", "--seed", "7"]
    assert train.main(argv) == 0
    return out


def test_evaluates_every_export_and_the_end_and_chooses_the_best(run, capsys):
    tool = _tool()
    assert tool.main([str(run), "--episodes", "3"]) == 0
    sel = json.loads((run / "select" / "selection.json").read_text())
    rows = sel["candidates"]
    kept = sorted((run / "exports").glob("policy_*[0-9].pt"))
    assert [r["path"] for r in rows] == [str(p) for p in kept] + [str(run / "policy.pt")]
    assert [r["samples"] for r in rows] == sorted(r["samples"] for r in rows)
    for r in rows:  # each row is the escort-eval JSON it points to, on the selection seed
        res = json.loads(Path(r["eval_json"]).read_text())
        assert res["seed"] == 1 and res["episodes"] == 3 and res["success_rate"] == r["success"]
        assert r["train_eval_success"] is not None  # every export sits at an in-training evaluation
    best = max(r["success"] for r in rows)
    assert sel["chosen"]["success"] == best
    assert "<- chosen" in capsys.readouterr().out


def test_a_rerun_reuses_results_and_force_redoes_them(run, tmp_path):
    tool = _tool()
    out = tmp_path / "sel"
    assert tool.main([str(run), "--episodes", "2", "--out", str(out)]) == 0
    first = {p.name: p.stat().st_mtime_ns for p in out.glob("*.s1.n2.json")}
    assert len(first) == len(list((run / "exports").glob("policy_*[0-9].pt"))) + 1
    assert tool.main([str(run), "--episodes", "2", "--out", str(out)]) == 0
    assert {p.name: p.stat().st_mtime_ns for p in out.glob("*.s1.n2.json")} == first
    assert tool.main([str(run), "--episodes", "2", "--out", str(out), "--force"]) == 0
    again = {p.name: p.stat().st_mtime_ns for p in out.glob("*.s1.n2.json")}
    assert again.keys() == first.keys() and all(again[k] > first[k] for k in first)


def test_choose_breaks_ties_by_breach_then_fewer_samples():
    tool = _tool()
    rows = [tool.Candidate("a", 100, None, 0.8, (0.7, 0.9), 40.0, ""),
            tool.Candidate("b", 200, None, 0.8, (0.7, 0.9), 35.0, ""),
            tool.Candidate("c", 300, None, 0.8, (0.7, 0.9), 35.0, ""),
            tool.Candidate("d", 400, None, 0.7, (0.6, 0.8), 10.0, "")]
    assert tool.choose(rows).path == "b"


@pytest.mark.parametrize("argv, match", [
    (["{run}", "--seed", "7"], "training seed"),
    (["{run}", "--episodes", "0"], "--episodes 0"),
    (["{run}/nope"], "not a directory"),
    (["{run}", "--glob", "none/*.pt", "--out", "{run}/x"], None),  # the end (policy.pt) still counts
])
def test_bad_input_exits_2(run, argv, match, capsys, tmp_path):
    tool = _tool()
    argv = [a.format(run=run) for a in argv]
    if match is None:
        assert tool.main(argv + ["--episodes", "1"]) == 0
        return
    assert tool.main(argv) == 2
    assert match in capsys.readouterr().err


def test_an_empty_folder_names_the_flag(tmp_path, capsys):
    assert _tool().main([str(tmp_path)]) == 2
    assert "train.keep_exports=true" in capsys.readouterr().err
