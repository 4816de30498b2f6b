"""Pausing a recording (escort_sim/ros/record_pause.py: the spans) and bench/record_toggle.py's
pairing of adjacent spans, without DDS; the node itself is in tests/test_ros_inprocess.py."""

from __future__ import annotations

import pytest

from bench_scripts import load_bench
from escort_sim.ros import record_pause
from escort_sim.ros.record_pause import RecordSpans


def test_spans_follow_the_changes():
    s = RecordSpans()
    s.start(0, 10.0)
    assert s.set_paused(False, 3, 11.0) is False  # no change: no new span
    assert s.set_paused(True, 5, 12.0) and s.set_paused(False, 9, 12.5)
    s.close(20, 14.0)
    assert s.as_list() == [{"recording": True, "first_step": 0, "steps": 5, "wall_s": 2.0},
                           {"recording": False, "first_step": 5, "steps": 4, "wall_s": 0.5},
                           {"recording": True, "first_step": 9, "steps": 11, "wall_s": 1.5}]
    assert s.paused_steps == 4
    s.close(30, 15.0)  # idempotent
    assert len(s.spans) == 3


def test_a_change_before_the_start_sets_the_first_span():
    s = RecordSpans(paused=True)
    assert s.set_paused(False, 0, 1.0) and s.spans == []
    s.start(0, 2.0)
    s.close(4, 3.0)
    assert [(x.recording, x.steps) for x in s.spans] == [(True, 4)]


def test_old_spans_are_dropped_and_counted(monkeypatch):
    monkeypatch.setattr(record_pause, "MAX_SPANS", 3)
    s = RecordSpans()
    s.start(0, 0.0)
    for i in range(1, 6):
        s.set_paused(i % 2 == 1, i, float(i))
    assert len(s.spans) == 3 and s.dropped == 3 and s.spans[0].first_step == 3


def _spans(rates):
    """Spans of 1 s: recorded (start-up), then (paused, recorded) pairs at the given steps/s."""
    out, step = [{"recording": True, "first_step": 0, "steps": 100, "wall_s": 1.0}], 100
    for plain, rec in rates:
        for recording, r in ((False, plain), (True, rec)):
            out.append({"recording": recording, "first_step": step, "steps": r, "wall_s": 1.0})
            step += r
    return out


def test_pairs_are_a_paused_span_and_the_recorded_one_after_it():
    bench = load_bench("record_toggle")
    spans = _spans([(400, 360), (300, 300), (500, 400)])
    pairs = bench.pairs_from_spans(spans)
    assert [(p.plain_steps_per_s, p.record_steps_per_s) for p in pairs] == [(400, 360), (300, 300), (500, 400)]
    assert [round(p.change_pct, 6) for p in pairs] == [-10.0, 0.0, -20.0]
    # pooled: (360 + 300 + 400) / (400 + 300 + 500) - 1
    assert bench.pooled_change_pct(pairs, spans) == pytest.approx(100 * (1060 / 1200 - 1))
    lo, hi = bench.bootstrap_ci(pairs)
    assert -20.0 <= lo <= bench.pooled_change_pct(pairs, spans) <= hi <= 0.0
    # a short span (here the recorded one of the second pair) leaves its pair out
    spans[4]["steps"] = 10
    assert [p.first_step for p in bench.pairs_from_spans(spans)] == [100, 1460]


@pytest.mark.parametrize("args, want", [(["--pairs", "0"], "--pairs >= 1"), (["--span-s", "0.1"], "--span-s"),
                                        (["--json", "/nonexistent/dir/x.json"], "does not exist")])
def test_bad_arguments_exit_2_before_running(args, want, capsys):
    bench = load_bench("record_toggle")
    assert bench.main(args) == 2
    assert want in capsys.readouterr().err
