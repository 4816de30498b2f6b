#!/usr/bin/env python
"""ROS 2 runtime benchmark: lockstep steps/s with 1, 3, 6 escort processes, and the
scan -> command latency (p50/p99) in real-time mode.

    .venv/bin/python bench/ros_lockstep.py --json runs/lockstep.json --md runs/lockstep.md
    .venv/bin/python bench/ros_lockstep.py --escorts 3 --steps 500
    .venv/bin/python bench/ros_lockstep.py --record-pairs 3 --no-realtime   # recording cost
    .venv/bin/python bench/ros_lockstep.py --escorts 3 --with-load         # headroom

Every run goes through ``escort-launch`` (separate OS processes, untrained compact policy, so
the policy inference is included), on its own ROS domain with LOCALHOST discovery. The
simulator measures: steps/s from the first step to the last (start-up excluded), and per
answered scan triple the wall time from publishing the step to receiving the escort's
TwistStamped for that stamp (same clock, the simulator's). ``--record-pairs N``: N interleaved
pairs of 3-escort runs without and with ``record:=PATH``; ``--with-load``: everything beside a
2-thread torch job. The report (a markdown table and the verdicts against issue 13's targets) is
printed, and written to ``--md FILE`` if given; docs/performance.md is curated by hand from
these reports and their ``--json`` files (it is never overwritten).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _cpu_sampler import CpuSampler

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SECTION = "## ROS 2 runtime"
TARGET_STEPS = 350.0
TARGET_STEPS_6 = 200.0
TARGET_STEPS_LOAD = 200.0
TARGET_P99_MS = 20.0


LOAD_SCRIPT = """
import sys, time, torch
torch.set_num_threads(2)
a = torch.randn(1024, 1024)
end = time.monotonic() + float(sys.argv[1])
while time.monotonic() < end:
    (a @ a).sum()
"""
"""The "another 2-thread job" of ``--with-load``: fp32 matmuls on two torch threads (a
training update's kind of load), at normal priority, for the duration of the runs."""


def start_load(seconds: float) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", LOAD_SCRIPT, str(seconds)])


FLOOD_SCRIPT = """
import sys, time
import escort_msgs_py
import rclpy
from geometry_msgs.msg import Twist
rclpy.init()
node = rclpy.create_node("flooder")
pub = node.create_publisher(Twist, "/escort_0/cmd_vel", 10)
msg = Twist()
msg.linear.x = 1.0
period = 1.0 / float(sys.argv[1])
time.sleep(float(sys.argv[3]))  # after the escorts' id checks (a flood before them is refused)
n, t0 = 0, time.monotonic()
end = t0 + float(sys.argv[2])
while time.monotonic() < end:
    pub.publish(msg)
    n += 1
    delay = t0 + n * period - time.monotonic()
    if delay > 0:
        time.sleep(delay)
print(f"flood: {n} Twist in {time.monotonic() - t0:.1f} s", flush=True)
"""
"""``--flood HZ``: a foreign node publishing plain Twist on escort 0's ``cmd_vel`` at HZ (the
issue-11 hijack attempt); the simulator must reject it without losing the lockstep rate."""


FLOOD_DELAY_S = 7.0
"""The flood starts this long after the launch (the escorts' 1 s id check is over: an escort that
hears commands on its topics before it starts refuses its id, exit 2) and the first step waits
:data:`FLOOD_START_DELAY_S`, so every step of the run is flooded."""
FLOOD_START_DELAY_S = 10.0


def start_flood(hz: float, seconds: float, domain: int) -> subprocess.Popen:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    return subprocess.Popen([sys.executable, "-c", FLOOD_SCRIPT, str(hz), str(seconds), str(FLOOD_DELAY_S)],
                            cwd=ROOT, env=env)


def launch_argv(escorts: int, mode: str, steps: int, policy: str, domain: int, obstacles: int,
                rate: float | None, summary: str, record: str = "", extra: tuple = (),
                launch_extra: tuple = ()) -> list[str]:
    """The ``escort-launch`` command line of one benchmark run (``record``: an MCAP path;
    ``extra``: simulator parameters; ``launch_extra``: more ``escort-launch`` options)."""
    argv = [sys.executable, "-m", "escort_agent.ros.launcher", "--escorts", str(escorts), "--obstacles",
            str(obstacles), "--mode", mode, "--episodes", "0", "--policy", policy, "--domain-id", str(domain),
            "--localhost", "--sim-arg", f"steps:={steps}", "--sim-arg", f"summary_file:={summary}"]
    if record:
        argv += ["--sim-arg", f"record:={record}"]
    for item in extra:
        argv += ["--sim-arg", item]
    if rate is not None:
        argv += ["--rate", str(rate)]
    if mode == "realtime":  # measure the steady state: start when the whole team is up
        argv += ["--sim-arg", f"wait_for_escorts:={escorts}"]
    return argv + list(launch_extra)


def run_launch(escorts: int, mode: str, steps: int, policy: str, domain: int, obstacles: int,
               rate: float | None, timeout: float, record: bool = False, extra: tuple = (),
               launch_extra: tuple = ()) -> dict:
    with tempfile.TemporaryDirectory(prefix="escort-bench-") as tmp:
        summary = os.path.join(tmp, "summary.json")
        argv = launch_argv(escorts, mode, steps, policy, domain, obstacles, rate, summary,
                           os.path.join(tmp, "run.mcap") if record else "", extra, launch_extra)
        t0 = time.monotonic()
        with CpuSampler(domain) as cpu:
            proc = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=timeout)
        wall = time.monotonic() - t0
        if proc.returncode != 0 or not os.path.exists(summary):
            raise RuntimeError(f"escort-launch failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-2000:]}")
        with open(summary, encoding="utf-8") as fh:
            s = json.load(fh)
    s["launch_wall_s"] = wall
    s["steps_per_s"] = s["steps"] / max(s["run_s"], 1e-9)
    s["cpu_us_per_step"] = cpu.per_step(s["steps_per_s"])
    return s


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return f"{os.cpu_count()} CPU cores ({cpu}), load average {load:.1f} at start, Python {platform.python_version()}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--escorts", type=int, nargs="+", default=[1, 3, 6])
    ap.add_argument("--steps", type=int, default=1500, help="lockstep steps per run")
    ap.add_argument("--obstacles", type=int, default=50)
    ap.add_argument("--realtime-escorts", type=int, default=3)
    ap.add_argument("--realtime-rate", type=float, default=4.0, help="real-time factor (4 = 20 Hz)")
    ap.add_argument("--realtime-steps", type=int, default=400)
    ap.add_argument("--md", default=None, metavar="FILE", help="also write the markdown report here")
    ap.add_argument("--no-write", action="store_true",
                    help="accepted for older commands: nothing is written unless --md or --json is given")
    ap.add_argument("--json", default=None, help="also write the raw results here")
    ap.add_argument("--record-pairs", type=int, default=0, metavar="N",
                    help="also N interleaved pairs of 3-escort lockstep runs without / with record:=PATH")
    ap.add_argument("--with-load", action="store_true",
                    help="run everything while another 2-thread job (torch matmuls) runs")
    ap.add_argument("--no-realtime", action="store_true", help="skip the real-time latency run")
    ap.add_argument("--sim-time", action="store_true",
                    help="escorts with use_sim_time (a /clock subscription each), the launcher's default "
                         "before 2026-12-25: to measure what the /clock wake-up costs")
    ap.add_argument("--flood", type=float, default=0.0, metavar="HZ",
                    help="also a 3-escort lockstep run while a foreign node floods escort 0's cmd_vel at HZ")
    args = ap.parse_args(argv)
    if args.steps < 1 or args.record_pairs < 0 or any(k < 1 for k in args.escorts):
        ap.error("--steps and --escorts must be >= 1, --record-pairs >= 0")
    for flag, path in (("--md", args.md), ("--json", args.json)):
        if path and not Path(path).resolve().parent.is_dir():
            ap.error(f"{flag}={path!r}: its directory does not exist")

    sys.path.insert(0, ROOT)
    info = machine()
    print(f"machine: {info}", flush=True)
    domain0 = 120 + os.getpid() % 60
    results = {"machine": info, "lockstep": {}, "realtime": None, "record_pairs": [],
               "with_load": bool(args.with_load)}
    load = start_load(3600) if args.with_load else None
    try:
        _runs(args, results, domain0)
    finally:
        if load is not None:
            load.kill()
            load.wait()
    return _report(args, results, info)


def _runs(args, results: dict, domain0: int) -> None:
    from escort_agent.export import export_untrained
    from escort_sim.config import SimConfig

    lx = ("--sim-time",) if args.sim_time else ()
    with tempfile.TemporaryDirectory(prefix="escort-bench-policy-") as tmp:
        policy = os.path.join(tmp, "untrained.pt")
        export_untrained(policy, SimConfig().replace(**{"obstacles.count": args.obstacles}), "compact")
        for i, k in enumerate(args.escorts):
            s = run_launch(k, "lockstep", args.steps, policy, domain0 + i, args.obstacles, None,
                           timeout=120 + args.steps / 20, launch_extra=lx)
            results["lockstep"][k] = s
            lat = s["latency_ms"]
            print(f"lockstep, {k} escort(s): {s['steps_per_s']:.1f} steps/s ({s['steps']} steps, "
                  f"{len(s['episodes'])} episodes), round trip p50 {lat.get('p50', float('nan')):.2f} ms "
                  f"p99 {lat.get('p99', float('nan')):.2f} ms, timeouts {s['step_timeouts']}, "
                  f"CPU a step: {_cpu_text(s)}", flush=True)
        if args.flood > 0:
            dom = domain0 + 40
            flood = start_flood(args.flood, 60 + args.steps / 50, dom)
            try:
                s = run_launch(3, "lockstep", args.steps, policy, dom, args.obstacles, None,
                               timeout=120 + args.steps / 20, extra=(f"start_delay:={FLOOD_START_DELAY_S}",),
                               launch_extra=lx)
            finally:
                flood.kill()
                flood.wait()
            results["flood"] = {"hz": args.flood, "steps_per_s": s["steps_per_s"], "rejected": s.get("rejected"),
                                "step_timeouts": s["step_timeouts"]}
            print(f"flood {args.flood:g} Hz on escort 0's cmd_vel: {s['steps_per_s']:.0f} steps/s, "
                  f"rejected {s.get('rejected')}, timeouts {s['step_timeouts']}", flush=True)
        for i in range(args.record_pairs):
            pair = {}
            for rec in (False, True):
                s = run_launch(3, "lockstep", args.steps, policy, domain0 + 20 + 2 * i + rec, args.obstacles, None,
                               timeout=120 + args.steps / 20, record=rec, launch_extra=lx)
                pair["record" if rec else "plain"] = s["steps_per_s"]
                pair["recording" if rec else "_"] = s.get("recording")
            pair.pop("_", None)
            pair["ratio"] = pair["record"] / pair["plain"]
            results["record_pairs"].append(pair)
            print(f"pair {i + 1}: {pair['plain']:.0f} steps/s plain, {pair['record']:.0f} recording "
                  f"({100 * (pair['ratio'] - 1):+.1f}%), recorder {pair['recording']}", flush=True)
        if args.no_realtime:
            return
        k = args.realtime_escorts
        s = run_launch(k, "realtime", args.realtime_steps, policy, domain0 + len(args.escorts), args.obstacles,
                       args.realtime_rate, timeout=120 + args.realtime_steps * 0.2 / args.realtime_rate * 2,
                       launch_extra=lx)
        results["realtime"] = s
        lat = s["latency_ms"]
        print(f"realtime x{args.realtime_rate}, {k} escorts: scan->TwistStamped latency p50 {lat['p50']:.2f} ms, "
              f"p99 {lat['p99']:.2f} ms, max {lat['max']:.2f} ms over {lat['n']} answers", flush=True)


def _cpu_text(s: dict) -> str:
    c = s.get("cpu_us_per_step")
    if not c:
        return "--"
    return f"sim {c['sim']} us, escorts {c['escort_mean']} us each"


def _report(args, results: dict, info: str) -> int:
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(results, fh, indent=1, default=str)
    rows = []
    for k, s in results["lockstep"].items():
        lat = s["latency_ms"]
        rows.append(f"| lockstep | {k} | {s['steps_per_s']:.0f} | {lat.get('p50', float('nan')):.2f} | "
                    f"{lat.get('p99', float('nan')):.2f} | {s['steps']} steps, {len(s['episodes'])} episodes, "
                    f"{s['step_timeouts']} timeouts; CPU a step: {_cpu_text(s)} |")
    rt = results["realtime"]
    verdict = []
    if rt is not None:
        lat = rt["latency_ms"]
        rows.append(f"| realtime x{args.realtime_rate:g} | {args.realtime_escorts} | {rt['steps_per_s']:.0f} | "
                    f"{lat['p50']:.2f} | {lat['p99']:.2f} | {lat['n']} answers, max {lat['max']:.1f} ms |")
    for k, target in ((3, TARGET_STEPS_LOAD if args.with_load else TARGET_STEPS), (6, None if args.with_load
                                                                                 else TARGET_STEPS_6)):
        s = results["lockstep"].get(k)
        if s is not None and target is not None:
            v = s["steps_per_s"]
            verdict.append(f"lockstep with {k} escorts{' under load' if args.with_load else ''}: {v:.0f} steps/s "
                           f"against the >= {target:.0f} target ({'met' if v >= target else 'NOT met'})")
    if rt is not None:
        verdict.append(f"real-time p99 scan->command latency {lat['p99']:.1f} ms against the <= "
                       f"{TARGET_P99_MS:.0f} ms target ({'met' if lat['p99'] <= TARGET_P99_MS else 'NOT met'})")
    for i, p in enumerate(results["record_pairs"]):
        verdict.append(f"recording pair {i + 1}: {p['plain']:.0f} -> {p['record']:.0f} steps/s "
                       f"({100 * (p['ratio'] - 1):+.1f}%; the target is within -10%), writer queue full "
                       f"{(p.get('recording') or {}).get('queue_full', '?')} times, "
                       f"{(p.get('recording') or {}).get('flush_wait_s', '?')} s waited for flushes")
    if results.get("flood"):
        f = results["flood"]
        verdict.append(f"3-escort lockstep while a foreign node floods escort 0's cmd_vel at {f['hz']:g} Hz: "
                       f"{f['steps_per_s']:.0f} steps/s, rejected {f['rejected']}, {f['step_timeouts']} timeouts")
    if args.with_load:
        verdict.append("every run above ran beside a 2-thread torch matmul job (`--with-load`)")
    text = f"""{SECTION}

Measured by `bench/ros_lockstep.py` ({time.strftime('%Y-%m-%d')}) on {info}.
Each row is one `escort-launch` run: the simulator and K escort processes (untrained compact
policy, so inference is included; one torch thread per escort), {args.obstacles} obstacles,
512-beam scans, markers at 10 Hz, LOCALHOST discovery. Steps/s count from the first step to
the last (start-up excluded). Latency is the simulator's wall time from publishing a step to
receiving an escort's TwistStamped for that stamp (lockstep: the round trip the step waits for;
real time: one sample per escort and step). On a shared machine the figures move with the other
load (compare runs made together).

| mode | escorts | steps/s | latency p50 (ms) | latency p99 (ms) | notes |
|---|---|---|---|---|---|
""" + "\n".join(rows) + "\n\n" + "\n".join(f"- {v}" for v in verdict) + f"""

Command: `.venv/bin/python bench/ros_lockstep.py {' '.join(sys.argv[1:])}`.
"""
    print("\n" + text)
    if args.md:
        Path(args.md).write_text(text, encoding="utf-8")
        print(f"wrote {args.md}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
