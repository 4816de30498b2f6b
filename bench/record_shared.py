"""The writer process's hand-over, shared buffer against the pipe, side by side in one process.

    .venv/bin/python bench/record_shared.py [--rounds 6] [--steps 1000] [--json FILE]

Two ``McapRecorder(process=True)`` recorders on two ``SimPublisher`` s of one 1-env
``EscortEnv`` (3 escorts, markers on, nobody subscribed: everything is built for the
recording), one with the shared buffer (``memfd``, the default on Linux) and one with it off
(``SHARED_SIZE = 0``: every batch through the pipe, as before). Blocks of ``--steps`` steps,
paced like ``bench/record_cost.py`` (2.5 ms between steps), alternate between the two, in
swapped order every round. Per step: CPU of the simulator's thread in ``publish_state`` and the
command log (``time.thread_time``), and of each writer process (``/proc``, 10 ms ticks).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(REPO))

from record_cost import child_cpu_s  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=6)
    ap.add_argument("--steps", type=int, default=1000, help="steps per timed block")
    ap.add_argument("--json", help="also write the figures here")
    a = ap.parse_args(argv)
    if a.rounds < 1 or a.steps < 1:
        print("record_shared: --rounds and --steps must be >= 1", file=sys.stderr)
        return 2
    if not hasattr(os, "memfd_create"):
        print("record_shared: this platform has no memfd_create (no shared buffer to compare)", file=sys.stderr)
        return 2

    from escort_sim.ros.runtime import ensure_ros_environment

    ensure_ros_environment()
    import numpy as np
    import rclpy

    from escort_sim.config import SimConfig
    from escort_sim.env import EscortEnv
    from escort_sim.ros import mcap_sink_client
    from escort_sim.ros.recorder import McapRecorder
    from escort_sim.ros.sim_publisher import SimPublisher

    cfg = SimConfig().replace(**{"escorts.count": 3})
    env = EscortEnv(cfg, 1, seed=0)
    env.reset()
    ks = [int(k) for k in np.flatnonzero(env.active[0])]
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("record_shared_bench", context=ctx)
    tmp = tempfile.mkdtemp(prefix="record_shared_")
    recs, pubs = {}, {}
    size = mcap_sink_client.SHARED_SIZE
    for name, shared in (("shared buffer", size), ("pipe", 0)):
        mcap_sink_client.SHARED_SIZE = shared
        recs[name] = McapRecorder(os.path.join(tmp, f"{shared}.mcap"), process=True, flush_period_ns=800_000_000)
        pubs[name] = p = SimPublisher(node, cfg, markers=True, markers_rate=10.0, recorder=recs[name])
        for k in ks:
            p.add_escort(k)
    mcap_sink_client.SHARED_SIZE = size
    zero = np.zeros((1, env.max_escorts, 2), np.float32)
    step = [0]

    def block(name: str, n: int) -> dict:
        rec, pub = recs[name], pubs[name]
        main_s, c0 = 0.0, child_cpu_s(rec._sink.pid)
        for _ in range(n):
            step[0] += 1
            ns = step[0] * 200_000_000
            env.step(zero)
            t0 = time.thread_time()
            pub.publish_state(env, ns, ks, ks, now=time.monotonic())
            for k in ks:
                rec.record_command(k, step[0], ns, 0.1, -0.2, "ok")
            main_s += time.thread_time() - t0
            time.sleep(0.0025)
        rec.flush()
        return {"simulator thread": 1e6 * main_s / n, "writer process": 1e6 * (child_cpu_s(rec._sink.pid) - c0) / n}

    for name in recs:  # warm both
        block(name, 200)
    names = list(recs)
    rounds = {name: [] for name in names}
    print(f"load average {os.getloadavg()[0]:.2f}; 3 escorts, {a.steps} steps a block; CPU us per step", flush=True)
    for r in range(a.rounds):
        for name in (names if r % 2 == 0 else names[::-1]):
            rounds[name].append(block(name, a.steps))
        print(f"round {r + 1}: " + ", ".join(f"{n} {rounds[n][-1]['simulator thread']:.0f} + "
                                             f"{rounds[n][-1]['writer process']:.0f}" for n in names), flush=True)
    for rec in recs.values():
        rec.close()
    node.destroy_node()
    rclpy.shutdown(context=ctx)
    med = {n: {k: statistics.median(b[k] for b in rounds[n]) for k in rounds[n][0]} for n in names}
    for n in names:
        print(f"{n:14s} simulator thread {med[n]['simulator thread']:5.0f} us, writer process "
              f"{med[n]['writer process']:5.0f} us (medians)")
    print(f"load average {os.getloadavg()[0]:.2f} at the end")
    if a.json:
        Path(a.json).write_text(json.dumps({"args": vars(a), "median_us": med, "rounds": rounds}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
