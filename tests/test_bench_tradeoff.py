"""bench/plot_tradeoff.py: the points it plots (hand-computed), the figure, and exit 2 for bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from escort_sim.metrics import Z95, wilson_interval

from bench_scripts import load_bench



def _bench():
    return load_bench("plot_tradeoff")


def _eval(outcomes, breach, returns, seed=2, config=None):
    n = len(outcomes)
    return {"seed": seed, "escorts": 3, "obstacles": 50, "config": config or {"obstacles": {"count": 50}},
            "per_episode": {"episode_id": list(range(n)), "outcome": list(outcomes), "length": [400] * n,
                            "breach_time": list(breach), "return": list(returns)}}


def _write(tmp_path, name, data):
    p = tmp_path / name
    p.write_text(json.dumps(data))
    return str(p)


def test_a_point_is_the_success_rate_breach_mean_and_return_with_their_intervals():
    bench = _bench()
    data = _eval(["goal", "goal", "escort_obstacle", "goal"], [10.0, 20.0, 30.0, 40.0], [1.0, 2.0, 3.0, 4.0])
    p = bench.point("a", "a.json", data)
    assert p.success == 0.75 and p.n == 4
    assert p.success_ci == pytest.approx(wilson_interval(3, 4))
    half = Z95 * np.std([10, 20, 30, 40], ddof=1) / 2.0  # = 12.652
    assert p.breach == 25.0
    assert p.breach_ci == pytest.approx((25.0 - half, 25.0 + half))
    assert half == pytest.approx(12.652, abs=1e-3)
    assert p.ret == 2.5


def test_it_writes_the_figure_and_the_paired_differences(tmp_path, capsys):
    bench = _bench()
    a = _write(tmp_path, "a.json", _eval(["goal", "goal", "goal", "timeout"], [10, 10, 10, 10], [3, 3, 3, 0]))
    b = _write(tmp_path, "b.json", _eval(["goal", "timeout", "timeout", "timeout"], [20, 20, 20, 20], [3, 0, 0, 0]))
    out = tmp_path / "t.png"
    assert bench.main([f"A={a}", f"B={b}", "--ref", "B", "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = capsys.readouterr().out
    assert "A - B: success +50.0 pp" in text
    assert "breach -10.00 pp" in text


@pytest.mark.parametrize("case, needle", [
    ("no_equals", "expected LABEL=PATH"),
    ("duplicate", "labels must be unique"),
    ("unknown_ref", "is not one of the labels"),
    ("not_paired", "not paired"),
    ("missing_dir", "does not exist"),
    ("missing_file", "cannot read it"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, case, needle):
    bench = _bench()
    a = _write(tmp_path, "a.json", _eval(["goal"] * 2, [1, 2], [1, 1]))
    b = _write(tmp_path, "b.json", _eval(["goal"] * 2, [1, 2], [1, 1], seed=3))
    out = str(tmp_path / "t.png")
    argv = {"no_equals": [a, "--out", out],
            "duplicate": [f"A={a}", f"A={a}", "--out", out],
            "unknown_ref": [f"A={a}", "--ref", "Z", "--out", out],
            "not_paired": [f"A={a}", f"B={b}", "--out", out],
            "missing_dir": [f"A={a}", "--out", str(tmp_path / "nope" / "t.png")],
            "missing_file": [f"A={tmp_path / 'none.json'}", "--out", out]}[case]
    assert bench.main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1
    assert not Path(out).exists()
