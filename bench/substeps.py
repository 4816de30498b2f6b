"""Sub-step count: accuracy against a fine reference vs cost (justifies world.substeps).

    .venv/bin/python bench/substeps.py

From the same episode starts, runs one control period and ten control periods with the
static formation for substeps in {1, 2, 4, 8, 16} and compares obstacle and escort positions
with substeps = 64 (the reference); reports the cost per env-step at B = 64.
"""

from __future__ import annotations

import time

import numpy as np

from escort_sim.baselines import StaticFormation
from escort_sim.config import SimConfig
from escort_sim.env import EscortEnv
from escort_sim.geometry import min_image_delta


def run(substeps: int, periods: int, B: int = 64):
    cfg = SimConfig().replace(**{"world.substeps": substeps, "escorts.max_count": 3})
    env = EscortEnv(cfg, B, seed=123, auto_reset=False)
    obs = env.reset()
    ctrl = StaticFormation()
    alive = np.ones(B, bool)
    for _ in range(periods):
        obs, _, term, trunc, _ = env.step(ctrl(obs, env))
        alive &= ~(term | trunc)
    return env.state.obstacle_pos.copy(), env.state.escort_pos.copy(), alive


def cost(substeps: int, B: int = 64, seconds: float = 2.0) -> float:
    cfg = SimConfig().replace(**{"world.substeps": substeps, "escorts.max_count": 3})
    env = EscortEnv(cfg, B, seed=1)
    env.reset()
    a = np.zeros((B, 3, 2), np.float32)
    env.step(a)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        env.step(a)
        n += 1
    return (time.perf_counter() - t0) / (n * B) * 1e6


def main() -> None:
    print("substeps | max obstacle error after 1 / 10 periods (m) | us per env-step (B=64)")
    for periods in (1, 10):
        ref = run(64, periods)
        for s in (1, 2, 4, 8, 16):
            o, e, alive = run(s, periods)
            m = alive & ref[2]
            err = np.abs(min_image_delta(o[m] - ref[0][m], 50.0)).max() if m.any() else float("nan")
            print(f"  periods={periods:2d} substeps={s:2d}: max obstacle error {err:.2e} m")
    for s in (1, 2, 4, 8, 16):
        print(f"  substeps={s:2d}: {cost(s):.1f} us/env-step")


if __name__ == "__main__":
    main()
