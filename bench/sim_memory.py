#!/usr/bin/env python
"""What the simulator node keeps per episode: tracemalloc between two points of a long run.

    .venv/bin/python bench/sim_memory.py [--episodes 300] [--obstacles 10]

One in-process ``EscortSimNode`` (realtime mode at a high rate, no escort: episodes of the
payload alone, so only the node's own bookkeeping runs), on a private ROS context with discovery
off. tracemalloc snapshots after ``--episodes`` / 3 and after ``--episodes`` episodes; prints the
growth per 100 episodes by allocation site (top 12) and the total, next to what the run keeps by
design (one episode record and its events for the summary and the event log).
``bench/ros_soak.py`` measures the same growth as RSS over a real lockstep run.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import tracemalloc

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=300)
    ap.add_argument("--obstacles", type=int, default=10)
    args = ap.parse_args(argv)
    if args.episodes < 30:
        ap.error("--episodes must be >= 30")
    sys.path.insert(0, ROOT)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "OFF"
    import escort_msgs_py  # noqa: F401
    import rclpy
    from rclpy.parameter import Parameter

    from escort_sim.ros.runtime import make_executor
    from escort_sim.ros.sim_node import EscortSimNode

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    params = {"obstacles.count": args.obstacles, "mode": "realtime", "rate": 2000.0, "episodes": 0,
              "markers": False}
    node = EscortSimNode(context=ctx, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
    ex = make_executor(ctx)
    ex.add_node(node)

    def run_until(n: int) -> None:
        end = time.monotonic() + 600
        while len(node.records) < n and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.01)

    run_until(10)
    tracemalloc.start(8)
    a_n = args.episodes // 3
    run_until(a_n)
    snap_a = tracemalloc.take_snapshot()
    run_until(args.episodes)
    snap_b = tracemalloc.take_snapshot()
    n = len(node.records) - a_n
    stats = snap_b.compare_to(snap_a, "lineno")
    total = sum(s.size_diff for s in stats)
    print(f"{n} episodes between the snapshots ({node.steps} steps in all), "
          f"{len(node.event_log)} events kept, {len(node.records)} records kept")
    print(f"traced growth: {total / 1024:.1f} KiB, {total / n * 100 / 1024:.1f} KiB per 100 episodes")
    for s in stats[:12]:
        if s.size_diff <= 0:
            continue
        fr = s.traceback[0]
        print(f"  {s.size_diff / n * 100 / 1024:7.1f} KiB/100 ep  {s.count_diff / n:6.1f} blocks/ep  "
              f"{os.path.relpath(fr.filename, ROOT) if fr.filename.startswith(ROOT) else fr.filename}:{fr.lineno}")
    ex.shutdown()
    node.destroy_node()
    rclpy.try_shutdown(context=ctx)
    return 0


if __name__ == "__main__":
    sys.exit(main())
