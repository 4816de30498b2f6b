"""MCAP write throughput of escort_sim.ros.recorder.McapRecorder.

    python bench/mcap_write.py [--steps 2000] [--escorts 3] [--obstacles 50] [--reps 3]
                               [--synthetic] [--json]

Two measurements per compression (zstd, lz4, none), best of ``--reps``:

* ``scan``: LaserScan messages only (512 beams, ~2.1 kB each): ``write()`` (rclpy CDR
  serialization included) and ``write_serialized()`` (pre-serialized bytes: what the sim node
  does, since it serializes once for publishing and recording); msg/s and MB/s of CDR payload.
* ``step``: the lockstep per-step mix the sim records (per escort 3 scans + odom + a command log
  entry; payload odom, 50-obstacle PoseArray, /clock; flush every 1 s of sim time = 5 steps),
  as recorder cost in microseconds per step, and that cost as a fraction of a step at
  150 steps/s (the lockstep target) -- an upper bound of the recorder's overhead there.

Scans come from the real environment (EscortEnv, static controller) unless ``--synthetic``
(uniform ranges, 60 % no return: less compressible). Files go to a temporary directory.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def env_scans(steps: int, escorts: int, obstacles: int):
    from escort_sim.baselines import StaticFormation
    from escort_sim.config import SimConfig
    from escort_sim.env import EscortEnv

    cfg = SimConfig().replace(**{"escorts.count": escorts, "obstacles.count": obstacles})
    env = EscortEnv(cfg, 1, seed=3)
    obs = env.reset()
    ctrl = StaticFormation()
    scans, pay, obst, esc = [], [], [], []
    for _ in range(steps):
        obs, *_ = env.step(ctrl(obs, env))
        k_active = np.flatnonzero(env.active[0])[:escorts]
        scans.append(env.scans[0, k_active].copy())
        st = env.state
        pay.append(st.payload_pos[0].copy())
        obst.append(st.obstacle_pos[0].copy())
        esc.append(st.escort_pos[0, k_active].copy())
    return scans, pay, obst, esc


def synthetic_scans(steps: int, escorts: int, obstacles: int):
    rng = np.random.default_rng(0)
    scans, pay, obst, esc = [], [], [], []
    for _ in range(steps):
        s = rng.uniform(0.3, 8.0, (escorts, 3, 512)).astype(np.float32)
        s[rng.random(s.shape) < 0.6] = np.inf
        scans.append(s)
        pay.append(rng.uniform(0, 50, 2))
        obst.append(rng.uniform(0, 50, (obstacles, 2)))
        esc.append(rng.uniform(0, 50, (escorts, 2)))
    return scans, pay, obst, esc


def bench_scan(data, compression: str, reps: int, tmp: str) -> dict:
    from escort_msgs_py import convert, qos, topics as T
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import LaserScan

    from escort_sim.ros.recorder import McapRecorder

    scans = data[0]
    msgs = []
    for i, s in enumerate(scans):
        stamp = convert.stamp_from_nanoseconds(i * 200_000_000)
        for k in range(s.shape[0]):
            for c in range(3):
                msgs.append(convert.make_scan(s[k, c], stamp, T.base_frame(k)))
    raw = [serialize_message(m) for m in msgs]
    nbytes = sum(len(b) for b in raw)
    out = {}
    for mode in ("write", "write_serialized"):
        best = float("inf")
        size = 0
        for r in range(reps):
            path = os.path.join(tmp, f"scan_{compression}_{mode}_{r}.mcap")
            rec = McapRecorder(path, metadata={}, compression=compression)
            topic = T.escort_topic(0, T.SCAN_OBSTACLES)
            rec.register(topic, LaserScan, qos.SCAN_QOS)
            t0 = time.perf_counter()
            if mode == "write":
                for i, m in enumerate(msgs):
                    rec.write(topic, m, i * 20_000_000)
                    if i % 60 == 59:
                        rec.maybe_flush(i * 20_000_000)
            else:
                for i, b in enumerate(raw):
                    rec.write_serialized(topic, b, i * 20_000_000)
                    if i % 60 == 59:
                        rec.maybe_flush(i * 20_000_000)
            rec.close()
            best = min(best, time.perf_counter() - t0)
            size = os.path.getsize(path)
            os.unlink(path)
        out[mode] = {"msg_per_s": len(msgs) / best, "MB_per_s": nbytes / best / 1e6,
                     "messages": len(msgs), "cdr_bytes": nbytes, "file_bytes": size,
                     "ratio": nbytes / size}
    return out


def bench_step(data, compression: str, reps: int, tmp: str) -> dict:
    from escort_msgs_py import convert, qos, topics as T
    from geometry_msgs.msg import PoseArray
    from nav_msgs.msg import Odometry
    from rclpy.serialization import serialize_message
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import LaserScan

    from escort_sim.ros.recorder import McapRecorder

    scans, pay, obst, esc = data
    E = scans[0].shape[0]
    steps = []  # pre-serialized per-step message lists (the sim serializes once anyway)
    for i in range(len(scans)):
        stamp = convert.stamp_from_nanoseconds(i * 200_000_000)
        items = []
        for k in range(E):
            for c, rel in enumerate(T.SCAN_TOPICS):
                items.append((T.escort_topic(k, rel), serialize_message(
                    convert.make_scan(scans[i][k, c], stamp, T.base_frame(k)))))
            items.append((T.escort_topic(k, T.ODOM), serialize_message(
                convert.make_odometry(esc[i][k], (0.0, 0.0), stamp))))
        items.append((T.PAYLOAD_ODOM, serialize_message(convert.make_odometry(pay[i], (0.25, 0.0), stamp))))
        items.append((T.OBSTACLES, serialize_message(convert.make_pose_array(obst[i], stamp))))
        items.append((T.CLOCK, serialize_message(Clock(clock=stamp))))
        steps.append(items)
    best = float("inf")
    for r in range(reps):
        path = os.path.join(tmp, f"step_{compression}_{r}.mcap")
        rec = McapRecorder(path, metadata={}, compression=compression)
        for k in range(E):
            for rel in T.SCAN_TOPICS:
                rec.register(T.escort_topic(k, rel), LaserScan, qos.SCAN_QOS)
            rec.register(T.escort_topic(k, T.ODOM), Odometry, qos.ODOM_QOS)
        rec.register(T.PAYLOAD_ODOM, Odometry, qos.ODOM_QOS)
        rec.register(T.OBSTACLES, PoseArray, qos.OBSTACLES_QOS)
        rec.register(T.CLOCK, Clock, qos.CLOCK_QOS)
        t0 = time.perf_counter()
        for i, items in enumerate(steps):
            t = i * 200_000_000
            for k in range(E):
                rec.record_command(k, i, time.time_ns(), 0.1, -0.2, "applied")
            for topic, b in items:
                rec.write_serialized(topic, b, t)
            rec.maybe_flush(t)
        rec.close()
        best = min(best, time.perf_counter() - t0)
        size = os.path.getsize(path)
        os.unlink(path)
    us = best / len(steps) * 1e6
    return {"us_per_step": us, "msgs_per_step": len(steps[0]) + E,
            "overhead_at_150_steps_per_s": us * 1e-6 * 150, "file_bytes_per_step": size / len(steps)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--escorts", type=int, default=3)
    ap.add_argument("--obstacles", type=int, default=50)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--synthetic", action="store_true")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    from escort_msgs_py.ros_env import ensure_ros_environment

    ensure_ros_environment()
    data = (synthetic_scans if a.synthetic else env_scans)(a.steps, a.escorts, a.obstacles)
    results = {"steps": a.steps, "escorts": a.escorts, "obstacles": a.obstacles,
               "scans": "synthetic" if a.synthetic else "EscortEnv", "compression": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for comp in ("zstd", "lz4", "none"):
            results["compression"][comp] = {"scan": bench_scan(data, comp, a.reps, tmp),
                                            "step": bench_step(data, comp, a.reps, tmp)}
    if a.json:
        print(json.dumps(results, indent=1))
        return 0
    print(f"MCAP write, {a.steps} steps x {a.escorts} escorts ({results['scans']} scans), best of {a.reps}")
    print(f"{'compression':<12}{'write() msg/s':>15}{'MB/s':>8}{'raw msg/s':>12}{'MB/s':>8}"
          f"{'ratio':>7}{'us/step':>9}{'@150 Hz':>9}")
    for comp, r in results["compression"].items():
        w, s, st = r["scan"]["write"], r["scan"]["write_serialized"], r["step"]
        print(f"{comp:<12}{w['msg_per_s']:>15,.0f}{w['MB_per_s']:>8.1f}{s['msg_per_s']:>12,.0f}"
              f"{s['MB_per_s']:>8.1f}{s['ratio']:>7.2f}{st['us_per_step']:>9.0f}"
              f"{100 * st['overhead_at_150_steps_per_s']:>8.1f}%")
    return 0


if __name__ == "__main__":
    sys.exit(main())
