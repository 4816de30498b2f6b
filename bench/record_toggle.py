"""The recording's cost in the lockstep, in adjacent spans of one run (``record_paused``).

    .venv/bin/python bench/record_toggle.py [--escorts 3] [--pairs 30] [--span-s 0.5] [--json FILE]

One ``record:=PATH`` lockstep run through ``escort-launch`` (``bench/ros_lockstep.launch_argv``:
separate processes, the untrained compact policy, its own ROS domain, LOCALHOST discovery).
This process sets the simulator's ``record_paused`` parameter every ``--span-s`` seconds of
wall time, through the parameter service, as ``ros2 param set`` would: recorded, paused,
recorded, ... The simulator's summary lists each span's steps and wall time. The first span
(start-up) is dropped; each paused span and the recorded span right after it make a pair.

Separate runs a few seconds apart on this 2-core VM differed by up to ±40 % on their own (the
plain runs alone moved 231-510 steps/s within minutes, docs/performance.md); adjacent spans of
one run share the machine's state, which is what a per-pair comparison needs. While paused the
simulator does exactly what it does without ``record:=`` (the writer process idles).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(REPO))

TARGET_PCT = -10.0
"""Issue 13: the lockstep rate with recording within 10 % of without."""


@dataclass(frozen=True)
class Pair:
    plain_steps_per_s: float
    record_steps_per_s: float
    first_step: int

    @property
    def change_pct(self) -> float:
        return 100.0 * (self.record_steps_per_s / self.plain_steps_per_s - 1.0)


def pairs_from_spans(spans: list[dict], *, skip: int = 1, min_steps: int = 50) -> list[Pair]:
    """Pairs (paused span, the recorded span right after it) from the summary's
    ``recording.spans``, after the first ``skip`` spans; spans shorter than ``min_steps`` steps
    (or without wall time) are not used."""
    out = []
    rest = spans[skip:]
    for a, b in zip(rest, rest[1:]):
        if a["recording"] or not b["recording"]:
            continue
        if min(a["steps"], b["steps"]) < min_steps or min(a["wall_s"], b["wall_s"]) <= 0:
            continue
        out.append(Pair(a["steps"] / a["wall_s"], b["steps"] / b["wall_s"], int(a["first_step"])))
    return out


def pooled_change_pct(pairs: list[Pair], spans: list[dict], *, skip: int = 1, min_steps: int = 50) -> float:
    """The recorded spans' rate against the paused spans' (all steps over all wall time, the
    spans of ``pairs`` only), in percent."""
    used = {p.first_step for p in pairs}
    rest = spans[skip:]
    plain = [a for a in rest if not a["recording"] and a["first_step"] in used]
    after = {a["first_step"] + a["steps"] for a in plain}
    rec = [b for b in rest if b["recording"] and b["first_step"] in after]
    rate = lambda xs: sum(x["steps"] for x in xs) / sum(x["wall_s"] for x in xs)  # noqa: E731
    return 100.0 * (rate(rec) / rate(plain) - 1.0)


def bootstrap_ci(pairs: list[Pair], *, n: int = 2000, seed: int = 0) -> tuple[float, float]:
    """95 % interval of the pooled change over pairs resampled with replacement (percent)."""
    import random

    rng = random.Random(seed)
    stats = []
    for _ in range(n):
        pick = [pairs[rng.randrange(len(pairs))] for _ in pairs]
        # pooled over the resample: per-pair steps/s weighted equally (spans are of equal wall time)
        stats.append(100.0 * (sum(p.record_steps_per_s for p in pick) / sum(p.plain_steps_per_s for p in pick) - 1))
    stats.sort()
    return stats[int(0.025 * n)], stats[int(0.975 * n) - 1]


def _toggle(domain: int, spans: int, span_s: float, timeout: float) -> list[float]:
    """Join ``domain``, wait for the first episode, then set record_paused every ``span_s``
    seconds (``spans`` spans in all, the first recorded); returns the wall times of the changes."""
    os.environ["ROS_DOMAIN_ID"] = str(domain)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    from escort_sim.ros.runtime import ensure_ros_environment

    ensure_ros_environment()
    import rclpy
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient
    from std_msgs.msg import String

    from escort_msgs_py import qos, topics

    from rclpy.executors import SingleThreadedExecutor

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("record_toggle_bench", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    started = []
    node.create_subscription(String, topics.EVENTS, lambda m: started.append(1) if "episode_start" in m.data else None,
                             qos.EVENTS_QOS)
    client = AsyncParameterClient(node, "/" + topics.SIM_NODE_NAME)
    changes = []
    try:
        end = time.monotonic() + timeout
        while not started and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
        if not started or not client.wait_for_services(timeout_sec=max(1.0, end - time.monotonic())):
            raise RuntimeError("the simulator did not start (no episode_start, or no parameter service)")
        paused = False
        for _ in range(spans - 1):
            t_next = time.monotonic() + span_s
            while time.monotonic() < t_next:
                ex.spin_once(timeout_sec=min(0.05, max(0.0, t_next - time.monotonic())))
            paused = not paused
            future = client.set_parameters([Parameter("record_paused", value=paused)])
            ex.spin_until_future_complete(future, timeout_sec=10.0)
            res = future.result()
            if res is None or not res.results[0].successful:
                raise RuntimeError(f"setting record_paused={paused} failed: {res}")
            changes.append(time.monotonic())
        t_end = time.monotonic() + span_s
        while time.monotonic() < t_end:
            ex.spin_once(timeout_sec=0.05)
    finally:
        ex.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    return changes


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--escorts", type=int, default=3)
    ap.add_argument("--obstacles", type=int, default=50)
    ap.add_argument("--pairs", type=int, default=30, help="paused + recorded span pairs")
    ap.add_argument("--span-s", type=float, default=0.5, help="wall seconds per span")
    ap.add_argument("--domain", type=int, default=171)
    ap.add_argument("--json", help="also write the spans and pairs here")
    a = ap.parse_args(argv)
    if not 1 <= a.escorts <= 8 or a.pairs < 1 or not 0.2 <= a.span_s <= 600 or not 0 <= a.domain <= 232:
        print("record_toggle: --escorts in [1, 8], --pairs >= 1, --span-s in [0.2, 600], --domain in [0, 232]",
              file=sys.stderr)
        return 2
    if a.json and not Path(a.json).resolve().parent.is_dir():
        print(f"record_toggle: --json {a.json!r}: its directory does not exist", file=sys.stderr)
        return 2

    import ros_lockstep as L
    from escort_agent.export import export_untrained
    from escort_sim.config import SimConfig

    spans = 1 + 2 * a.pairs
    with tempfile.TemporaryDirectory(prefix="escort-record-toggle-") as tmp:
        policy = os.path.join(tmp, "untrained.pt")
        export_untrained(policy, SimConfig().replace(**{"obstacles.count": a.obstacles}), "compact")
        summary = os.path.join(tmp, "summary.json")
        argv = L.launch_argv(a.escorts, "lockstep", 10**9, policy, a.domain, a.obstacles, None, summary,
                             os.path.join(tmp, "run.mcap"))
        load0 = os.getloadavg()[0]
        print(f"load average {load0:.2f} at the start; {a.escorts} escorts, {a.pairs} pairs of "
              f"{a.span_s:g} s spans", flush=True)
        log = open(os.path.join(tmp, "launch.log"), "w+")
        proc = subprocess.Popen(argv, cwd=L.ROOT, stdout=log, stderr=subprocess.STDOUT, text=True)
        try:
            _toggle(a.domain, spans, a.span_s, timeout=120.0)
        except Exception:
            proc.send_signal(signal.SIGINT)
            proc.wait(timeout=60)
            log.seek(0)
            print(log.read()[-3000:], file=sys.stderr)
            raise
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(timeout=120)
        if not os.path.exists(summary):
            log.seek(0)
            print(f"record_toggle: escort-launch exited {rc} without a summary:\n{log.read()[-3000:]}", file=sys.stderr)
            return 1
        s = json.loads(Path(summary).read_text())
    rec = s["recording"]
    pairs = pairs_from_spans(rec["spans"])
    changes = [p.change_pct for p in pairs]
    for i, p in enumerate(pairs):
        print(f"pair {i + 1} (from step {p.first_step}): plain {p.plain_steps_per_s:6.0f}, recording "
              f"{p.record_steps_per_s:6.0f} steps/s, {p.change_pct:+.1f} %")
    within = sum(c >= TARGET_PCT for c in changes)
    med = statistics.median(changes) if changes else float("nan")
    pooled = pooled_change_pct(pairs, rec["spans"]) if pairs else float("nan")
    lo, hi = bootstrap_ci(pairs) if pairs else (float("nan"), float("nan"))
    print(f"recording vs plain: pooled {pooled:+.1f} % (95 % CI over pairs {lo:+.1f} to {hi:+.1f}), median pair "
          f"{med:+.1f} %, {within} of {len(changes)} pairs within 10 %; "
          f"{rec['flushes']} flushes, {rec['queue_full']} full pipes, {rec['flush_wait_s']} s waited for flushes")
    print(f"load average {os.getloadavg()[0]:.2f} at the end")
    if a.json:
        Path(a.json).write_text(json.dumps({
            "args": vars(a), "load_start": load0, "load_end": os.getloadavg()[0], "spans": rec["spans"],
            "pairs": [{**asdict(p), "change_pct": p.change_pct} for p in pairs],
            "median_change_pct": med, "within_10pct": within, "pooled_change_pct": pooled,
            "pooled_ci95_pct": [lo, hi],
            "recording": {k: v for k, v in rec.items() if k != "spans"}}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
