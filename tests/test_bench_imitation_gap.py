"""bench/imitation_gap.py: the recorder's per-escort-step differences (hand-computed), the radius
bins, a short real run, and exit 2 for bad input."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from bench_scripts import load_bench

MODELS = Path(__file__).resolve().parents[1] / "models"


def _bench():
    return load_bench("imitation_gap")


def test_the_recorder_measures_active_escorts_only_and_returns_the_students_action():
    bench = _bench()
    student = lambda obs, env: np.array([[[3.0, 0.0], [1.0, 1.0]], [[0.0, 0.0], [0.0, 2.0]]], np.float32)
    teacher = lambda obs, env: np.array([[[0.0, 4.0], [5.0, 5.0]], [[0.0, 0.0], [0.0, 0.0]]], np.float32)
    env = SimpleNamespace(active=np.array([[True, False], [False, True]]), idle=np.array([False, False]),
                          state=SimpleNamespace(payload_radius=np.array([1.5, 2.25], np.float32)))
    rec = bench.GapRecorder(student, teacher)
    out = rec(np.zeros((2, 2, 3, 4), np.float32), env)
    np.testing.assert_array_equal(out, student(None, None))
    np.testing.assert_allclose(np.concatenate(rec.gap), [5.0, 2.0])       # |(3,-4)| and |(0,2)|
    np.testing.assert_allclose(np.concatenate(rec.radius), [1.5, 2.25])
    np.testing.assert_allclose(np.concatenate(rec.teacher_speed), [4.0, 0.0])
    env.idle = np.array([True, False])                                     # an idle env counts for nothing
    rec2 = bench.GapRecorder(student, teacher)
    rec2(np.zeros((2, 2, 3, 4), np.float32), env)
    np.testing.assert_allclose(np.concatenate(rec2.gap), [2.0])


def test_bins_are_half_open_except_the_last():
    bench = _bench()
    radius = np.array([1.5, 1.6, 2.0, 2.5, 2.5])
    gap = np.array([1.0, 3.0, 5.0, 7.0, 9.0])
    speed = np.ones(5)
    rows = bench.summarise(radius, gap, speed, [1.5, 2.0, 2.5])
    assert [r["n"] for r in rows] == [2, 3]
    assert rows[0]["gap_mean"] == pytest.approx(2.0) and rows[1]["gap_mean"] == pytest.approx(7.0)
    assert rows[1]["gap_median"] == pytest.approx(7.0)
    empty = bench.summarise(radius, gap, speed, [0.5, 1.0, 1.5])
    assert empty[0]["n"] == 0 and empty[0]["gap_mean"] is None and empty[1]["n"] == 1


def test_a_short_run_writes_its_bins(tmp_path, capsys):
    out = tmp_path / "gap.json"
    rc = _bench().main([str(MODELS / "escorts3_obs50.pt"), "--episodes", "2", "--seed", "1",
                        "--set", "payload.transform=true", "--set", "payload.transform_freq=1.0",
                        "--json", str(out)])
    assert rc == 0
    data = json.loads(out.read_text())
    assert sum(b["n"] for b in data["bins"]) > 0 and data["gap_mean"] > 0
    assert "| payload radius (m) |" in capsys.readouterr().out


@pytest.mark.parametrize("args, needle", [
    (["--bins", "2.0", "1.5"], "--bins must be at least two increasing radii"),
    (["--set", "payload.nope=1"], "unknown config key"),
    (["--episodes", "0"], "--episodes must be >= 1"),
])
def test_bad_input_exits_2(args, needle, capsys):
    rc = _bench().main([str(MODELS / "escorts3_obs50.pt")] + args)
    assert rc == 2 and needle in capsys.readouterr().err


def test_a_missing_policy_exits_2(tmp_path, capsys):
    rc = _bench().main([str(tmp_path / "nope.pt"), "--episodes", "1"])
    assert rc == 2 and "not found" in capsys.readouterr().err
