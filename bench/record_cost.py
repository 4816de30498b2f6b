"""CPU cost of recording, per simulator step, split by where it is spent (no DDS peers needed).

    .venv/bin/python bench/record_cost.py [--steps 400] [--rounds 3] [--escorts 3] [--compression zstd]

Drives the simulator's publishing path (``SimPublisher.publish_state`` on a 1-env ``EscortEnv``,
plus the three command-log entries a 3-escort lockstep step records) the way the lockstep does,
paced with a short sleep between steps (``--pace-ms``, default 2.5 ms: about the 3-escort lockstep
cycle), once without and once with an ``McapRecorder(process=True)`` (the simulator's recorder),
alternating rounds. Reported per step, CPU time:

* the simulator's main thread: env step, ``publish_state``, command log;
* the simulator's other threads (DDS; process CPU minus main thread: the recorder has no thread of its own);
* the MCAP writer process (``/proc/PID/stat``, 10 ms ticks: use enough steps).

Nobody subscribes, so without a recorder the ground truth is not built (as in the node); with
one, everything is built and recorded. The lockstep rate itself is ``bench/ros_lockstep.py
--record-pairs``; this script says where a recording's CPU goes, which on two busy cores is what
costs the rate.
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

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def child_cpu_s(pid: int) -> float:
    """CPU seconds (user + system) of process ``pid`` so far (``/proc``, 10 ms ticks)."""
    with open(f"/proc/{pid}/stat") as fh:
        fields = fh.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=400, help="steps per timed block")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--escorts", type=int, default=3)
    ap.add_argument("--compression", default="zstd", choices=["zstd", "lz4", "none"])
    ap.add_argument("--pace-ms", type=float, default=2.5, help="sleep between steps (the lockstep's wait)")
    ap.add_argument("--json", help="also write the figures here")
    args = ap.parse_args(argv)
    if args.steps < 1 or args.rounds < 1 or not 1 <= args.escorts <= 8 or args.pace_ms < 0:
        print("record_cost: --steps and --rounds >= 1, --escorts in [1, 8], --pace-ms >= 0", file=sys.stderr)
        return 2

    from escort_sim.ros.runtime import ensure_ros_environment

    ensure_ros_environment()
    import numpy as np
    import rclpy

    from escort_sim.config import SimConfig
    from escort_sim.env import EscortEnv
    from escort_sim.ros.recorder import McapRecorder
    from escort_sim.ros.sim_publisher import SimPublisher

    cfg = SimConfig().replace(**{"escorts.count": args.escorts})
    env = EscortEnv(cfg, 1, seed=0)
    env.reset()
    ks = [int(k) for k in np.flatnonzero(env.active[0])]
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("record_cost_sim", context=ctx)
    tmp = tempfile.mkdtemp(prefix="record_cost_")
    rec = McapRecorder(os.path.join(tmp, "cost.mcap"), process=True, compression=args.compression,
                       flush_period_ns=800_000_000)

    def publisher(recorder):
        p = SimPublisher(node, cfg, markers=True, markers_rate=10.0, recorder=recorder)
        for k in ks:
            p.add_escort(k)
        return p

    plain, recording = publisher(None), publisher(rec)
    zero = np.zeros((1, env.max_escorts, 2), np.float32)
    step_no = [0]

    def block(pub, recorder) -> dict:
        parts = {"env step": 0.0, "publish_state": 0.0, "command log": 0.0}
        c0 = time.process_time()
        k0 = child_cpu_s(rec._sink.pid) if recorder is not None else 0.0
        for _ in range(args.steps):
            step_no[0] += 1
            ns = step_no[0] * int(cfg.world.dt * 1e9)
            t0 = time.thread_time()
            env.step(zero)
            t1 = time.thread_time()
            pub.publish_state(env, ns, ks, ks, now=time.monotonic())
            t2 = time.thread_time()
            if recorder is not None:
                for k in ks:
                    recorder.record_command(k, step_no[0], ns, 0.1, -0.2, "ok")
            t3 = time.thread_time()
            parts["env step"] += t1 - t0
            parts["publish_state"] += t2 - t1
            parts["command log"] += t3 - t2
            if args.pace_ms:
                time.sleep(args.pace_ms / 1e3)
        if recorder is not None:
            recorder.flush()
        proc = time.process_time() - c0
        out = {k: 1e6 * v / args.steps for k, v in parts.items()}
        out["other threads"] = 1e6 * proc / args.steps - sum(out.values())
        out["writer process"] = (1e6 * (child_cpu_s(rec._sink.pid) - k0) / args.steps
                                 if recorder is not None else 0.0)
        out["total"] = sum(out.values())
        return out

    block(plain, None)  # warm both paths (templates, numba, the writer process)
    block(recording, rec)
    rounds = {"plain": [], "recording": []}
    print(f"load average {os.getloadavg()[0]:.2f}; {args.escorts} escorts, {args.steps} steps a block, "
          f"pace {args.pace_ms} ms, compression {args.compression}; CPU us per step", flush=True)
    for r in range(args.rounds):
        rounds["plain"].append(block(plain, None))
        rounds["recording"].append(block(recording, rec))
        p, q = rounds["plain"][-1], rounds["recording"][-1]
        print(f"round {r}: plain {p['total']:.0f}, recording {q['total']:.0f} "
              f"(+{q['total'] - p['total']:.0f})", flush=True)
    rec.close()
    node.destroy_node()
    rclpy.shutdown(context=ctx)
    med = {name: {k: statistics.median(b[k] for b in blocks) for k in blocks[0]} for name, blocks in rounds.items()}
    print(f"\n{'part':<16} {'plain':>8} {'recording':>10} {'difference':>11}")
    for k in med["plain"]:
        a, b = med["plain"][k], med["recording"][k]
        print(f"{k:<16} {a:8.0f} {b:10.0f} {b - a:+11.0f}")
    print(f"load average at the end {os.getloadavg()[0]:.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps({"args": vars(args), "median_us": med, "rounds": rounds}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
