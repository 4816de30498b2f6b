"""bench/ab_launch.py: its argument checks (exit 2 before any run), the alternation of A and B,
and the paired summary, with the lockstep runs faked."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import pytest

from bench_scripts import load_bench

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("args, want", [(["--a=--sim-time", "--b=--sim-time"], "the same options"),
                                        (["--a=--no-such-flag"], "not a set of escort-launch options"),
                                        (["--a=--sim-time", "--rounds", "0"], ">= 1"),
                                        (["--a='unclosed"], "--a / --b"),
                                        (["--a=--sim-time", "--json", "/nonexistent/dir/x.json"], "does not exist")])
def test_bad_arguments_exit_2_before_running(args, want, capsys):
    bench = load_bench("ab_launch")
    assert bench.main(args) == 2
    assert want in capsys.readouterr().err


def test_geo_ratio_is_the_geometric_mean_with_an_interval():
    bench = load_bench("ab_launch")
    g = bench.geo_ratio([(100.0, 200.0), (100.0, 50.0), (100.0, 100.0)])
    assert g[0] == pytest.approx(1.0) and g[1] < 1.0 < g[2]
    same = bench.geo_ratio([(100.0, 120.0)] * 4)
    assert same == pytest.approx((1.2, 1.2, 1.2))
    assert bench.geo_ratio([(0.0, 1.0)]) is None


def test_rounds_alternate_and_pair_up(tmp_path, monkeypatch, capsys):
    bench = load_bench("ab_launch")
    sys.path.insert(0, str(REPO / "bench"))
    import ros_lockstep

    order = []

    def fake_run(escorts, mode, steps, policy, domain, obstacles, rate, timeout, record=False, extra=(),
                 launch_extra=()):
        side = "b" if launch_extra == ("--sim-time",) else "a"
        order.append((escorts, side))
        rate = 300.0 if side == "a" else 360.0  # B 20 % faster
        return {"steps_per_s": rate / escorts, "cpu_us_per_step": {"sim": 900, "escorts": [800] * escorts,
                                                                   "escort_mean": 800 if side == "a" else 600}}

    monkeypatch.setattr(ros_lockstep, "run_launch", fake_run)
    out = tmp_path / "ab.json"
    assert bench.main(["--b=--sim-time", "--escorts", "3", "6", "--rounds", "2", "--steps", "10",
                       "--json", str(out)]) == 0
    assert order == [(3, "a"), (3, "b"), (6, "a"), (6, "b"), (3, "b"), (3, "a"), (6, "b"), (6, "a")]
    data = json.loads(out.read_text())
    assert len(data["runs"]["3"]) == 2 and data["runs"]["6"][1]["b"]["steps_per_s"] == pytest.approx(60.0)
    text = capsys.readouterr().out
    assert "rate B/A x1.20 (95 % 1.20-1.20), B faster in 2 of 2" in text
    assert f"B/A x{math.exp(math.log(0.75)):.2f}" in text
