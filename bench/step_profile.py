"""Where the time of one env-step goes: the step kernel taken apart, CPU time, one thread.

    .venv/bin/python bench/step_profile.py [--batch 64] [--obstacles 50] [--escorts 3] [--max-count 3]

Builds an env like bench/sim_throughput.py's (static-formation actions, auto-reset on), steps
it into a typical mid-episode state, then times, per env-step (CPU time of this process,
median of ``--rounds`` blocks):
  * ``EscortEnv.step`` (the whole call), ``kernels.step_kernel_serial`` and the parallel
    ``kernels.step_kernel`` at one thread (the env runs the parallel one from
    ``PARALLEL_MIN_ENVS`` envs even on one thread; the whole call minus the kernel it runs is the
    Python shell: validation, dispatch, episode records, the info dict);
  * the parts of ``step_one`` on a frozen snapshot of the state (restored before each rep; the
    restore is timed alone and subtracted): physics (of which the social force, the collision
    checks and the rest: integration, source set-up), the cordon term, the LiDAR scans, the
    observation history, the per-step scratch set-up, and the episode resets (cost of one reset
    times the measured resets per env-step).
The parts are measured apart, so they need not add up to the kernel exactly (caches warm
differently); "unattributed" is the kernel minus the sum of the parts.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import numba as nb
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from escort_sim import kernels, physics, sensing  # noqa: E402
from escort_sim.baselines import StaticFormation  # noqa: E402
from escort_sim.config import SimConfig  # noqa: E402
from escort_sim.env import PARALLEL_MIN_ENVS, EscortEnv  # noqa: E402
from escort_sim.social_force import obstacle_accel_into  # noqa: E402


# The bench kernels are compiled without cache=True: numba would keep a cached one whose escort_sim types
# have since changed (escort_sim/jit_cache.py guards only that package's own cache).
@nb.njit
def _restore(S, S0, b):
    """Copy env b's moving parts (not obs/scans) from snapshot S0 back into S."""
    S.payload_pos[b] = S0.payload_pos[b]
    S.payload_radius[b] = S0.payload_radius[b]
    S.escort_pos[b] = S0.escort_pos[b]
    S.escort_vel[b] = S0.escort_vel[b]
    S.obstacle_pos[b] = S0.obstacle_pos[b]
    S.obstacle_vel[b] = S0.obstacle_vel[b]
    S.rng[b] = S0.rng[b]
    S.step[b] = S0.step[b]


@nb.njit
def t_restore(reps, S, S0):
    for _ in range(reps):
        for b in range(S.step.shape[0]):
            _restore(S, S0, b)


@nb.njit
def t_physics(reps, actions, S, S0, P, scratch):
    """physics_period of every env from the snapshot S0 (restored before each call)."""
    sink = 0
    for _ in range(reps):
        for b in range(actions.shape[0]):
            _restore(S, S0, b)
            sink += physics.physics_period(b, actions, S, P, scratch)
    return sink


@nb.njit
def t_social_force(reps, S, P, scratch):
    """obstacle_accel_into once per sub-step with the escorts as sources (as physics_period)."""
    acc, src_pos, src_vel, src_valid, grid = scratch
    E = S.escort_pos.shape[1]
    sink = 0.0
    for _ in range(reps):
        for b in range(S.step.shape[0]):
            for k in range(E):
                src_valid[k] = S.active[b, k]
                src_pos[k, 0] = S.escort_pos[b, k, 0]
                src_pos[k, 1] = S.escort_pos[b, k, 1]
                src_vel[k, 0] = S.escort_vel[b, k, 0]
                src_vel[k, 1] = S.escort_vel[b, k, 1]
            src_valid[E] = P.payload_force
            for s in range(P.substeps):
                obstacle_accel_into(S.obstacle_pos[b], S.obstacle_vel[b], S.obstacle_dir[b], S.obstacle_v0[b],
                                    src_pos, src_vel, src_valid, P.tau, P.V0, P.sigma, P.dt_e, P.cutoff,
                                    P.cos_phi, P.out_weight, P.world, grid, acc)
                sink += acc[0, 0]
    return sink


@nb.njit
def t_collision(reps, S, P):
    sink = 0
    for _ in range(reps):
        for b in range(S.step.shape[0]):
            for s in range(P.substeps):
                sink += physics.collision(b, S, P, S.payload_radius[b])
    return sink


@nb.njit
def t_cordon(reps, S, P):
    sink = 0.0
    for _ in range(reps):
        for b in range(S.step.shape[0]):
            pen, inside = physics.cordon_penalty(b, S, P)
            sink += pen + inside
    return sink


@nb.njit
def t_scan(reps, S, P):
    for _ in range(reps):
        for b in range(S.step.shape[0]):
            valid_e, radii_e, radii_p, valid_p, radii_o, valid_o = sensing.scan_scratch(S, P)
            for k in range(S.active.shape[1]):
                if S.active[b, k]:
                    sensing.scan_escort(b, k, S, P, valid_e, radii_e, radii_p, valid_p, radii_o, valid_o)


@nb.njit
def t_observe(reps, S, P):
    for _ in range(reps):
        for b in range(S.step.shape[0]):
            for k in range(S.active.shape[1]):
                if S.active[b, k]:
                    sensing.observe_escort(b, k, S, P)


@nb.njit
def t_scratch(reps, S, P):
    """The per-env scratch set-up of one step: physics' and sensing's."""
    E = S.escort_pos.shape[1]
    N = S.obstacle_pos.shape[1]
    sink = 0.0
    for _ in range(reps):
        for b in range(S.step.shape[0]):
            ph = physics.new_physics_scratch(E, N, P)
            sc = sensing.scan_scratch(S, P)
            sink += ph.acc.shape[0] + ph.grid.pts.shape[0] + sc[1][0]
    return sink


@nb.njit
def t_reset(reps, S, P, run):
    for _ in range(reps):
        for b in range(S.step.shape[0]):
            kernels.reset_env(b, S, P, run)


def _copy(nt):
    return type(nt)(*[np.array(v, copy=True) if isinstance(v, np.ndarray) else v for v in nt])


def _scratch(env):
    return physics.new_physics_scratch(env.max_escorts, env.num_obstacles, env.params)


def profile(B: int, N: int, escorts: int, max_count: int, rounds: int, min_time: float, seed: int = 0) -> dict:
    cfg = SimConfig().replace(**{"escorts.count": escorts, "escorts.max_count": max_count, "obstacles.count": N})
    env = EscortEnv(cfg, B, seed=seed)
    obs = env.reset()
    ctrl = StaticFormation()
    ends = 0
    n_warm = 60
    for _ in range(n_warm):  # into mid-episode; count episode ends for the reset rate
        obs, _, _, _, info = env.step(ctrl(obs, env))
        ends += len(info["episodes"])
    P = env.params
    act = ctrl(obs, env)
    snap = _copy(env.state)

    def clock(fn, reps):
        c0 = time.process_time()
        fn(reps)
        return time.process_time() - c0

    def per_env_step(fn, label):
        fn(1)  # compile / warm
        reps = 1
        while clock(fn, reps) < min_time / 4:
            reps *= 2
        xs = [clock(fn, reps) for _ in range(rounds)]
        return 1e6 * statistics.median(xs) / (reps * B)

    # the state moves on while the whole step is timed: restore it before each block
    def whole(reps):
        for _ in range(reps):
            env.step(act)

    def kernel(reps):
        for _ in range(reps):
            kernels.step_kernel(act, env.state, P, env._sched, env._out)

    def serial(reps):
        for _ in range(reps):
            kernels.step_kernel_serial(act, env.state, P, env._sched, env._out)

    res = {}
    for label, fn in (("EscortEnv.step", whole), ("step_kernel (parallel, 1 thread)", kernel),
                      ("step_kernel_serial", serial)):
        for f in snap._fields:
            np.copyto(getattr(env.state, f), getattr(snap, f))
        res[label] = per_env_step(fn, label)
    for f in snap._fields:
        np.copyto(getattr(env.state, f), getattr(snap, f))
    S = env.state
    scratch = _scratch(env)
    restore = per_env_step(lambda r: t_restore(r, S, snap), "restore")
    parts = {
        "physics_period": per_env_step(lambda r: t_physics(r, act, S, snap, P, scratch), "physics") - restore,
        "  social force (obstacle_accel_into x substeps)": per_env_step(lambda r: t_social_force(r, S, P, scratch), "sf"),
        "  collision checks (x substeps)": per_env_step(lambda r: t_collision(r, S, P), "coll"),
        "cordon term": per_env_step(lambda r: t_cordon(r, S, P), "cordon"),
        "LiDAR scans (3 channels per active escort)": per_env_step(lambda r: t_scan(r, S, P), "scan"),
        "observation history": per_env_step(lambda r: t_observe(r, S, P), "observe"),
        "scratch set-up (allocation)": per_env_step(lambda r: t_scratch(r, S, P), "scratch"),
    }
    reset_us = per_env_step(lambda r: t_reset(r, S, P, env._sched), "reset")
    rate = ends / (n_warm * B)
    parts["episode resets (one reset x resets per env-step)"] = reset_us * rate
    parts["  physics: integration and the rest"] = (parts["physics_period"]
                                                     - parts["  social force (obstacle_accel_into x substeps)"]
                                                     - parts["  collision checks (x substeps)"])
    top = [k for k in parts if not k.startswith("  ")]
    parts["unattributed (kernel - parts)"] = res["step_kernel_serial"] - sum(parts[k] for k in top)
    used = "step_kernel_serial" if B < PARALLEL_MIN_ENVS else "step_kernel (parallel, 1 thread)"
    res.update({
        f"python shell (EscortEnv.step - the {used.split(' ')[0]} it runs)": res["EscortEnv.step"] - res[used],
        "parallel-loop cost (step_kernel - step_kernel_serial; < 0: the prange body is faster)":
            res["step_kernel (parallel, 1 thread)"] - res["step_kernel_serial"],
    })
    return {"B": B, "N": N, "escorts": escorts, "max_count": max_count, "totals_us": res, "parts_us": parts,
            "one_reset_us": reset_us, "resets_per_env_step": rate}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, nargs="+", default=[64])
    ap.add_argument("--obstacles", type=int, nargs="+", default=[50])
    ap.add_argument("--escorts", type=int, default=3)
    ap.add_argument("--max-count", type=int, nargs="+", default=[3], help="escorts.max_count (slots per env)")
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--min-time", type=float, default=0.2, help="seconds per timed block (about)")
    ap.add_argument("--json", help="also write the figures to this JSON file")
    args = ap.parse_args(argv)
    nb.set_num_threads(1)
    print(f"load average {os.getloadavg()[0]:.2f}; numba threads 1; CPU time per env-step, median of "
          f"{args.rounds} blocks", flush=True)
    rows = []
    for B in args.batch:
        for N in args.obstacles:
            for E in args.max_count:
                r = profile(B, N, args.escorts, E, args.rounds, args.min_time)
                rows.append(r)
                k = r["totals_us"]["step_kernel_serial"]
                print(f"\nB={B} obstacles={N} escorts={args.escorts} of max_count={E}")
                for name, us in r["totals_us"].items():
                    print(f"  {name:58s} {us:7.2f} us")
                print(f"  parts of the kernel (share of step_kernel_serial = {k:.1f} us):")
                for name, us in r["parts_us"].items():
                    print(f"    {name:56s} {us:7.2f} us  {100 * us / k:5.1f} %")
                print(f"  (one reset {r['one_reset_us']:.1f} us; {r['resets_per_env_step']:.4f} resets per env-step)",
                      flush=True)
    print(f"\nload average at the end {os.getloadavg()[0]:.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
