"""EscortEnv.step of two checkouts side by side in one run (before/after a kernel change).

    git worktree add /tmp/escort-base main --detach            # the "before" tree, once
    .venv/bin/python bench/ab_step.py /tmp/escort-base [--batch 1 64] [--obstacles 10 50] [--rounds 9]

Starts one worker process per checkout (this one and ``BASE``; each imports its own
``escort_sim``), builds the same env in both (bench/sim_throughput.py's: 3 escorts,
``escorts.max_count = 3``, static-formation actions computed outside the timed region,
auto-reset on, seed 0) and alternates timed blocks between them (base, new, base, new, ...),
so that both see the same machine load. Prints CPU-time medians per env-step (one numba
thread) and the ratio of medians with the range of the per-round ratios.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

_WORKER = r"""
import json, sys, time
sys.path.insert(0, sys.argv[1])
import numba as nb
import numpy as np
nb.set_num_threads(1)
from escort_sim.baselines import StaticFormation
from escort_sim.config import SimConfig
from escort_sim.env import EscortEnv
envs = {}
for line in sys.stdin:
    msg = json.loads(line)
    if msg["op"] == "quit":
        break
    key = (msg["B"], msg["N"])
    if key not in envs:
        cfg = SimConfig().replace(**{"escorts.count": 3, "escorts.max_count": 3, "obstacles.count": msg["N"]})
        env = EscortEnv(cfg, msg["B"], seed=0)
        ctrl = StaticFormation()
        obs = env.reset()
        for _ in range(3):
            obs, *_ = env.step(ctrl(obs, env))
        envs[key] = [env, ctrl, obs]
    env, ctrl, obs = envs[key]
    cpu = 0.0
    k = 0
    t_end = time.perf_counter() + msg["min_time"]
    while time.perf_counter() < t_end or k < 3:
        a = ctrl(obs, env)
        c0 = time.process_time()
        obs, *_ = env.step(a)
        cpu += time.process_time() - c0
        k += 1
    envs[key][2] = obs
    print(json.dumps({"us": 1e6 * cpu / (k * msg["B"]), "steps": k}), flush=True)
"""


class Worker:
    def __init__(self, tree: Path) -> None:
        env = dict(os.environ, NUMBA_NUM_THREADS=os.environ.get("NUMBA_NUM_THREADS", "2"))
        self.proc = subprocess.Popen([sys.executable, "-c", _WORKER, str(tree)], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True, env=env, cwd=str(tree))

    def block(self, B: int, N: int, min_time: float) -> float:
        self.proc.stdin.write(json.dumps({"op": "time", "B": B, "N": N, "min_time": min_time}) + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"worker died (exit {self.proc.poll()})")
        return json.loads(line)["us"]

    def close(self) -> None:
        self.proc.stdin.write(json.dumps({"op": "quit"}) + "\n")
        self.proc.stdin.flush()
        self.proc.wait(timeout=30)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("base", help="the other checkout (the 'before')")
    ap.add_argument("--batch", type=int, nargs="+", default=[1, 64])
    ap.add_argument("--obstacles", type=int, nargs="+", default=[10, 50])
    ap.add_argument("--rounds", type=int, default=9)
    ap.add_argument("--min-time", type=float, default=0.3, help="seconds per timed block")
    ap.add_argument("--json", help="also write the figures here")
    args = ap.parse_args(argv)
    base = Path(args.base).resolve()
    if not (base / "escort_sim" / "env.py").exists():
        print(f"ab_step: {base} is not a checkout of this project (no escort_sim/env.py)", file=sys.stderr)
        return 2
    print(f"load average {os.getloadavg()[0]:.2f}; base {base}; new {REPO}; CPU time per env-step, 1 numba "
          f"thread, {args.rounds} interleaved rounds", flush=True)
    workers = {"base": Worker(base), "new": Worker(REPO)}
    rows = []
    try:
        for B in args.batch:
            for N in args.obstacles:
                for w in workers.values():  # build + warm (compiles on a cold cache)
                    w.block(B, N, 0.05)
                t = {"base": [], "new": []}
                for _ in range(args.rounds):
                    for name, w in workers.items():
                        t[name].append(w.block(B, N, args.min_time))
                mb, mn = statistics.median(t["base"]), statistics.median(t["new"])
                per = [b / n for b, n in zip(t["base"], t["new"])]
                rows.append({"B": B, "N": N, "base_us": mb, "new_us": mn, "speedup": mb / mn,
                             "speedup_rounds": [min(per), max(per)], "base_rounds": t["base"], "new_rounds": t["new"]})
                print(f"B={B:4d} N={N:3d}  base {mb:7.2f} us  new {mn:7.2f} us  speed-up x{mb / mn:.2f} "
                      f"(per round x{min(per):.2f}-x{max(per):.2f})", flush=True)
    finally:
        for w in workers.values():
            w.close()
    print(f"load average at the end {os.getloadavg()[0]:.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
