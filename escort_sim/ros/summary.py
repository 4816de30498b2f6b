"""The simulator's run summary: the statistics dict (``summary_file``), its text (printed at exit
between the markers ``escort-launch`` looks for) and writing it. Plain Python, no ROS."""

from __future__ import annotations

import json
import sys
from typing import IO, Any, Mapping, Sequence

from escort_sim.metrics import EpisodeRecord, summarize, summary_table
from escort_sim.ros.latency import LatencyHistogram

SUMMARY_BEGIN = "=== escort-sim summary ==="
SUMMARY_END = "=== end of summary ==="


def build_summary(records: Sequence[EpisodeRecord], *, steps: int, step_timeouts: int, resends: int,
                  stop_reason: str, wall_s: float, run_s: float, latency: LatencyHistogram,
                  rejected: Mapping[int, Mapping[str, int]], env_rejected_actions: int,
                  recording: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The JSON-ready summary of a run (``latency``: scan -> command, per accepted answer;
    ``recording``: the recorder's counters when recording)."""
    out = {
        "stats": summarize(records),
        "episodes": [r.to_dict() for r in records],
        "steps": steps,
        "step_timeouts": step_timeouts,
        "resends": resends,
        "stop_reason": stop_reason,
        "wall_s": wall_s,
        "run_s": run_s,
        "latency_ms": latency.summary_ms(),
        "rejected": {k: dict(v) for k, v in rejected.items() if v},
        "env_rejected_actions": int(env_rejected_actions),
    }
    if recording is not None:
        out["recording"] = dict(recording)
    return out


def summary_text(s: Mapping[str, Any]) -> str:
    """The episode table, the statistics and the timings of :func:`build_summary`'s dict."""
    lines = [f"{'episode':>7}  {'outcome':<17} {'success':<7} {'length':>6}  {'breach %':>8}  {'escorts':>7}"]
    for r in s["episodes"]:
        lines.append(f"{r['episode_id']:>7}  {r['outcome']:<17} {str(r['success']).lower():<7} "
                     f"{r['length']:>6}  {r['breach_time']:>8.1f}  {r['n_escorts']:>7}")
    if not s["episodes"]:
        lines.append("  (no episode finished)")
    lines.append("")
    lines.append(summary_table(s["stats"]) if s["episodes"] else "no completed episodes")
    lines.append(f"steps {s['steps']} in {s['run_s']:.1f} s ({s['steps'] / max(s['run_s'], 1e-9):.1f} steps/s), "
                 f"step timeouts {s['step_timeouts']}, re-sent triples {s['resends']}")
    lat = s["latency_ms"]
    if lat.get("n"):
        lines.append(f"scan->command latency: p50 {lat['p50']:.2f} ms, p99 {lat['p99']:.2f} ms "
                     f"({lat['n']} answers)")
    rec = s.get("recording")
    if rec:
        lines.append(f"recording: {rec['messages']} messages, {rec['flushes']} flushes, writer queue full "
                     f"{rec['queue_full']} times ({rec['queue_wait_s']:.2f} s waited), "
                     f"{rec.get('flush_wait_s', 0.0):.2f} s waited for flushes"
                     + (f", {rec['paused_steps']} steps paused ({len(rec.get('spans', []))} spans)"
                        if rec.get("paused_steps") else ""))
    return "\n".join(lines)


def print_summary(text: str, out: IO[str] | None = None) -> None:
    out = out or sys.stdout
    out.write(f"{SUMMARY_BEGIN}\n{text}\n{SUMMARY_END}\n")
    out.flush()


def write_summary_file(summary: Mapping[str, Any], path: str) -> None:
    """Write the summary as JSON to ``path`` ("" = don't); a failure is reported, not raised."""
    if not path:
        return
    try:
        with open(path, "w", encoding="utf-8") as fh:
            json.dump(summary, fh, indent=1)
    except OSError as exc:
        print(f"escort-sim: cannot write summary_file {path!r}: {exc}", file=sys.stderr)
