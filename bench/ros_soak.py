#!/usr/bin/env python
"""Lockstep soak: does memory plateau over a long run?

    .venv/bin/python bench/ros_soak.py --episodes 1000 --json runs/soak.json     # the issue-11 run
    .venv/bin/python bench/ros_soak.py --episodes 20 --sample 2                   # a quick look

One simulator process (lockstep, ``--obstacles`` obstacles, ``--episodes`` episodes, then it exits)
and one escort process running the shipped 1-escort policy, on their own ROS domain with
LOCALHOST discovery. Every ``--sample`` seconds the resident set size (VmRSS) of both processes
is read from /proc together with the number of finished episodes (the simulator's log). At the
end: the curve (JSON), a table of RSS at each tenth of the run, and the growth from 20 % of the
episodes to the end -- memory plateaus when that growth is small against the total. Exit status
0 when the run finished and the simulator's RSS grew by less than ``--max-growth-mb`` over the
last 80 % of the episodes, else 1.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time

from sigint_stops import Child, _params, isolated_env

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def rss_mb(pid: int) -> float | None:
    try:
        with open(f"/proc/{pid}/status") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def plot(result: dict, path: str) -> None:
    """RSS of both processes against finished episodes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pts = [p for p in result["curve"] if p["episodes"] > 0]
    fig, ax = plt.subplots(figsize=(6.4, 3.4), dpi=110)
    ep = [p["episodes"] for p in pts]
    ax.plot(ep, [p["sim_rss_mb"] for p in pts], label="escort-sim")
    ax.plot(ep, [p["agent_rss_mb"] for p in pts], label="escort-agent")
    ax.set_xlabel("episodes finished")
    ax.set_ylabel("RSS (MB)")
    ax.set_title(f"lockstep soak: {result['episodes_done']} episodes, {result['steps']} steps, "
                 f"{result['run_s'] / 60:.0f} min")
    ax.set_ylim(0, max(p["agent_rss_mb"] for p in pts) * 1.25)
    ax.legend(loc="lower right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    print(f"wrote {path}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--obstacles", type=int, default=10)
    ap.add_argument("--policy", default=os.path.join(ROOT, "models", "escorts1_obs30.pt"))
    ap.add_argument("--sample", type=float, default=10.0, help="seconds between RSS samples")
    ap.add_argument("--max-growth-mb", type=float, default=20.0)
    ap.add_argument("--domain-id", type=int, default=None)
    ap.add_argument("--json", default="")
    ap.add_argument("--plot", default="", help="draw the RSS curve into this PNG")
    ap.add_argument("--from-json", default="", help="only draw --plot from a saved --json result")
    args = ap.parse_args(argv)
    if args.from_json:
        if not args.plot:
            ap.error("--from-json needs --plot")
        with open(args.from_json, encoding="utf-8") as fh:
            plot(json.load(fh), args.plot)
        return 0

    env = isolated_env(args.domain_id, base=100)
    py = sys.executable
    tmp = tempfile.mkdtemp(prefix="escort-soak-")
    summary_file = os.path.join(tmp, "summary.json")
    world = {"obstacles.count": args.obstacles, "escorts.count": 1}
    sim = Child("sim", [py, "-m", "escort_sim.ros.sim_node", "--ros-args"]
                + _params({**world, "mode": "lockstep", "episodes": args.episodes, "wait_for_escorts": 1,
                           "markers": False, "summary_file": summary_file}), env)
    agent = Child("escort_0", [py, "-m", "escort_agent.ros.agent_node", "--id", "0", "--policy", args.policy,
                               "--ros-args"] + _params({**world, "use_sim_time": True}), env)
    t0 = time.monotonic()
    curve = []
    load0 = os.getloadavg()[0]
    try:
        while sim.p.poll() is None:
            episodes = sum("episode " in line and "steps, breach" in line for _, line in list(sim.lines))
            curve.append({"t_s": round(time.monotonic() - t0, 1), "episodes": episodes,
                          "sim_rss_mb": rss_mb(sim.p.pid), "agent_rss_mb": rss_mb(agent.p.pid)})
            print(f"{curve[-1]['t_s']:8.1f} s  episodes {episodes:5d}  sim {curve[-1]['sim_rss_mb'] or 0:7.1f} MB  "
                  f"escort {curve[-1]['agent_rss_mb'] or 0:7.1f} MB", flush=True)
            if agent.p.poll() is not None:
                print("the escort process exited:\n" + agent.tail(), file=sys.stderr)
                break
            time.sleep(args.sample)
    finally:
        for c in (agent, sim):
            c.signal(signal.SIGINT)
        for c in (agent, sim):
            try:
                c.p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                c.signal(signal.SIGKILL)
    summary = {}
    if os.path.exists(summary_file):
        with open(summary_file, encoding="utf-8") as fh:
            summary = json.load(fh)
    done = len(summary.get("episodes", []))
    rows = [c for c in curve if c["sim_rss_mb"] is not None]
    by_tenth = []
    for i in range(1, 11):
        target = args.episodes * i / 10
        hit = next((c for c in rows if c["episodes"] >= target), rows[-1] if rows else None)
        if hit is not None:
            by_tenth.append(hit)
    start = next((c for c in rows if c["episodes"] >= 0.2 * args.episodes), None)
    growth = (rows[-1]["sim_rss_mb"] - start["sim_rss_mb"]) if (rows and start) else None
    agent_rows = [c for c in rows if c["agent_rss_mb"] is not None]
    agent_growth = (agent_rows[-1]["agent_rss_mb"] - next(c for c in agent_rows if c is start or
                                                          c["episodes"] >= 0.2 * args.episodes)["agent_rss_mb"]
                    if agent_rows and start else None)
    result = {
        "episodes_requested": args.episodes, "episodes_done": done, "steps": summary.get("steps"),
        "run_s": summary.get("run_s"), "latency_ms": summary.get("latency_ms"),
        "sim_rss_growth_mb_after_20pct": growth, "escort_rss_growth_mb_after_20pct": agent_growth,
        "load_average_start": load0, "load_average_end": os.getloadavg()[0],
        "by_tenth": by_tenth, "curve": curve,
    }
    print(f"\n{'episodes':>8}  {'t (s)':>8}  {'sim RSS (MB)':>12}  {'escort RSS (MB)':>15}")
    for c in by_tenth:
        print(f"{c['episodes']:>8}  {c['t_s']:>8.0f}  {c['sim_rss_mb']:>12.1f}  {c['agent_rss_mb'] or 0:>15.1f}")
    print(json.dumps({k: v for k, v in result.items() if k not in ("curve", "by_tenth")}, indent=1))
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(result, fh, indent=1)
    if args.plot:
        plot(result, args.plot)
    ok = done == args.episodes and growth is not None and growth < args.max_growth_mb
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
