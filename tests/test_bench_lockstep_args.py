"""bench/ros_lockstep.py checks its output paths before any run starts (exit 2), and never writes
into docs/ unless asked to."""

from __future__ import annotations

from pathlib import Path

import pytest

from bench_scripts import load_bench

REPO = Path(__file__).resolve().parents[1]


def _bench():
    return load_bench("ros_lockstep")


@pytest.mark.parametrize("flag", ["--md", "--json"])
def test_an_output_in_a_missing_directory_exits_2_before_running(tmp_path, flag, capsys, monkeypatch):
    bench = _bench()
    monkeypatch.setattr(bench, "_runs", lambda *a, **k: pytest.fail("ran before checking its outputs"))
    with pytest.raises(SystemExit) as exc:
        bench.main([flag, str(tmp_path / "missing" / "out.txt"), "--escorts", "1"])
    assert exc.value.code == 2
    assert "its directory does not exist" in capsys.readouterr().err


def _fake_runs(args, results, domain0):
    results["lockstep"][3] = {"steps_per_s": 360.0, "latency_ms": {"p50": 1.5, "p99": 3.0}, "steps": 10,
                              "episodes": [1], "step_timeouts": 0}


def test_the_report_is_written_to_md_and_nowhere_else(tmp_path, monkeypatch, capsys):
    bench = _bench()
    monkeypatch.setattr(bench, "_runs", _fake_runs)
    monkeypatch.chdir(tmp_path)
    before = (REPO / "docs" / "performance.md").read_bytes()
    md = tmp_path / "report.md"
    assert bench.main(["--escorts", "3", "--no-realtime", "--md", str(md)]) == 0
    text = md.read_text()
    assert "| lockstep | 3 | 360 | 1.50 | 3.00 |" in text
    assert "lockstep with 3 escorts: 360 steps/s against the >= 350 target (met)" in text
    assert text.strip() in capsys.readouterr().out
    assert bench.main(["--escorts", "3", "--no-realtime"]) == 0  # no --md: printed only
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report.md"]
    assert (REPO / "docs" / "performance.md").read_bytes() == before
