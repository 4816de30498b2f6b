"""bench/ab_record.py: its argument checks (exit 2 before any run) and its per-pair summary,
with the lockstep runs faked."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from bench_scripts import load_bench

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("args, want", [(["/nonexistent"], "not a checkout"),
                                        ([str(REPO), "--rounds", "0"], ">= 1"),
                                        ([str(REPO), "--json", "/nonexistent/dir/x.json"], "does not exist")])
def test_bad_arguments_exit_2_before_running(args, want, capsys):
    bench = load_bench("ab_record")
    assert bench.main(args) == 2
    assert want in capsys.readouterr().err


def test_pairs_are_summarised_per_checkout(tmp_path, monkeypatch, capsys):
    bench = load_bench("ab_record")
    sys.path.insert(0, str(REPO / "bench"))
    import ros_lockstep

    rates = {(str(tmp_path), False): 400.0, (str(tmp_path), True): 300.0,   # base: -25 %
             (str(REPO), False): 400.0, (str(REPO), True): 380.0}           # this: -5 %
    (tmp_path / "escort_sim").mkdir()

    def fake_run(escorts, mode, steps, policy, domain, obstacles, rate, timeout, record=False, extra=()):
        return {"steps_per_s": rates[(ros_lockstep.ROOT, record)]}

    monkeypatch.setattr(ros_lockstep, "run_launch", fake_run)
    monkeypatch.setattr(ros_lockstep, "ROOT", ros_lockstep.ROOT)
    out = tmp_path / "ab.json"
    assert bench.main([str(tmp_path), "--rounds", "2", "--steps", "10", "--json", str(out)]) == 0
    got = json.loads(out.read_text())["summary"]
    assert got["base"]["changes_pct"] == pytest.approx([-25.0, -25.0]) and got["base"]["within_10pct"] == 0
    assert got["this"]["changes_pct"] == pytest.approx([-5.0, -5.0]) and got["this"]["within_10pct"] == 2
    assert "2 of 2 within 10 %" in capsys.readouterr().out
