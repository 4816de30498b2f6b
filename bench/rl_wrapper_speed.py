"""Steps/s of the RL adapters against the raw engine, side by side in one process.

    .venv/bin/python bench/rl_wrapper_speed.py [--worlds 64] [--escorts 3] [--obstacles 50]
                                                 [--steps 200] [--rounds 5] [--threads 1]

Times ``EscortEnv.step`` (the engine), ``EscortVectorEnv.step`` (Gymnasium vector adapter:
reshape views, per-slot flags, a copy of the observations unless --no-copy) and, for one world,
``EscortParallelEnv.step`` (PettingZoo, dict per agent) against ``EscortEnv`` with one world.
Actions are zeros (no controller on the clock). The blocks are interleaved (raw, wrapper, raw,
wrapper, ...) and the medians of process CPU time per step reported, so other load on a shared
machine moves both sides alike; the ratio is wrapper / raw throughput.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

import numpy as np


def _cpu_rate(step, n: int) -> float:
    t0 = time.process_time()
    for _ in range(n):
        step()
    return n / max(time.process_time() - t0, 1e-9)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--worlds", type=int, default=64)
    p.add_argument("--escorts", type=int, default=3)
    p.add_argument("--obstacles", type=int, default=50)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--threads", type=int, default=1, help="numba threads (default 1: comparable CPU time)")
    p.add_argument("--no-copy", action="store_true", help="EscortVectorEnv(copy=False): return views")
    p.add_argument("--json", action="store_true")
    a = p.parse_args(argv)
    import numba

    numba.set_num_threads(a.threads)
    from escort_rl import EscortParallelEnv, EscortVectorEnv, make_config
    from escort_sim.env import EscortEnv

    cfg = make_config(a.escorts, a.obstacles)
    B, E = a.worlds, cfg.escorts.max_count
    raw = EscortEnv(cfg, B, seed=0)
    raw.reset()
    vec = EscortVectorEnv(cfg, B, seed=0, copy=not a.no_copy)
    vec.reset(seed=0)
    raw1 = EscortEnv(cfg, 1, seed=0)
    raw1.reset()
    par = EscortParallelEnv(cfg, seed=0)
    par.reset(seed=0)
    zeros_raw, zeros_vec, zeros_raw1 = np.zeros((B, E, 2), np.float32), np.zeros((B * E, 2), np.float32), \
        np.zeros((1, E, 2), np.float32)

    def par_step():
        if not par.agents:
            par.reset()
        par.step({ag: np.zeros(2, np.float32) for ag in par.agents})

    pairs = {"vector": (lambda: raw.step(zeros_raw), lambda: vec.step(zeros_vec)),
             "parallel": (lambda: raw1.step(zeros_raw1), par_step)}
    out = {"worlds": B, "escorts": a.escorts, "obstacles": a.obstacles, "threads": a.threads,
           "copy": not a.no_copy}
    for name, (f_raw, f_wrap) in pairs.items():
        n = a.steps if name == "vector" else a.steps * 10
        f_raw(), f_wrap()  # warm
        r_raw, r_wrap = [], []
        for _ in range(a.rounds):
            r_raw.append(_cpu_rate(f_raw, n))
            r_wrap.append(_cpu_rate(f_wrap, n))
        worlds = B if name == "vector" else 1
        raw_rate, wrap_rate = statistics.median(r_raw) * worlds, statistics.median(r_wrap) * worlds
        out[name] = {"raw_env_steps_per_cpu_s": round(raw_rate, 1), "wrapper_env_steps_per_cpu_s": round(wrap_rate, 1),
                     "ratio": round(wrap_rate / raw_rate, 3),
                     "ratio_range": [round(min(w / r for w, r in zip(r_wrap, r_raw)), 3),
                                     round(max(w / r for w, r in zip(r_wrap, r_raw)), 3)]}
    if a.json:
        print(json.dumps(out))
    else:
        print(f"{B} worlds x {a.escorts} escorts, {a.obstacles} obstacles, {a.threads} numba thread(s), "
              f"medians of {a.rounds} rounds (world-steps per CPU second)")
        for name in pairs:
            r = out[name]
            print(f"  {name:8s}  raw {r['raw_env_steps_per_cpu_s']:>9.1f}  wrapper {r['wrapper_env_steps_per_cpu_s']:>9.1f}"
                  f"  ratio {r['ratio']:.3f}  (rounds {r['ratio_range'][0]:.3f}-{r['ratio_range'][1]:.3f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
