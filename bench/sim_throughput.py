"""Simulator throughput: our numba env against VMAS 1.5.2 and PySocialForce 1.1.2, side by side.

    .venv/bin/python bench/sim_throughput.py [--quick] [--json out.json] [--threads 1]

Runs in the project venv (.venv). The peers run in a worker subprocess with the benchmark venv's
interpreter (.venv-bench/bin/python, see bench/README.md), so the project venv never sees torch-
based VMAS or PySocialForce. Without .venv-bench only our figures are measured (and it says so).

What is timed (details and the figures: docs/performance.md, "Simulator throughput"):
  1. full step: EscortEnv.step for B in {1, 64, 512} x obstacles in {10, 50, 90, 200}, 3 escorts
     (escorts.count = max_count = 3, so no empty slots), full LiDAR (3 channels x 512 beams per
     escort), auto-reset on. Actions are the static-formation controller's, computed outside the
     timed region (only the env.step call is on the clock). Against it: VMAS env.step with zero
     actions on the closest equivalent scene (bench/_vmas_scene.py).
  2. crowd step: one social-force evaluation (escort_sim.social_force.obstacle_accel_into, cell
     grid) plus the integration exactly as escort_sim.physics.physics_period does it, for one env
     of N obstacles (a numba loop, no Python per step), against PySocialForce's Simulator.step_once
     at the same pedestrian count (its Moussaid et al. 2009 model, not HM95: cost only).
  3. linearity: cost per env-step per obstacle over 10..200 obstacles; obstacle_accel_into alone
     at fixed density (N in {50, 200, 800}, world side scaled by sqrt(N / 50)) with the number of
     candidate pairs the cell grid visits, against all pairs.
Each measurement is repeated ``--rounds`` times, ours and the peer's blocks interleaved
(ours, peer, ours, peer, ...); medians are reported and the ratios are ratios of medians (the
per-round ratios' range is printed too). Rates are per second of each process's own CPU time
(robust to other load on a shared machine; one thread per side by default) and per wall-clock
second; the verdicts use CPU time.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import NamedTuple

import numba as nb
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from escort_sim import social_force  # noqa: E402
from escort_sim.baselines import StaticFormation  # noqa: E402
from escort_sim.config import SimConfig  # noqa: E402
from escort_sim.env import EscortEnv  # noqa: E402
from escort_sim.geometry import min_image_delta, wrap_coord  # noqa: E402
from escort_sim.force_grid import grid_dims, new_force_grid  # noqa: E402
from escort_sim.social_force import obstacle_accel_into  # noqa: E402

N_ESCORTS = 3
TARGET_VMAS = 100.0
TARGET_PSF = 30.0


# --------------------------------------------------------------------------- our side: full step

def make_env(B: int, N: int, seed: int = 0) -> tuple[EscortEnv, StaticFormation]:
    cfg = SimConfig().replace(**{"escorts.count": N_ESCORTS, "escorts.max_count": N_ESCORTS,
                                 "obstacles.count": N})
    env = EscortEnv(cfg, B, seed=seed)
    env.reset()
    return env, StaticFormation()


class OursFull:
    """Times EscortEnv.step only (the controller runs between the timed calls)."""

    def __init__(self, B: int, N: int) -> None:
        self.env, self.ctrl = make_env(B, N)
        self.obs = self.env.obs
        self.episodes = 0
        self.steps = 0
        for _ in range(3):  # warm-up (numba compiled already; fills caches)
            self._one()

    def _one(self) -> tuple[float, float]:
        a = self.ctrl(self.obs, self.env)
        t0, c0 = time.perf_counter(), time.process_time()
        self.obs, _, _, _, info = self.env.step(a)
        dt, dc = time.perf_counter() - t0, time.process_time() - c0
        self.episodes += len(info["episodes"])
        self.steps += 1
        return dt, dc

    def block(self, min_time: float, min_steps: int = 3) -> Rate:
        """Env-steps per second (wall clock, CPU time) over one timed block."""
        wall, cpu, k = 0.0, 0.0, 0
        while wall < min_time or k < min_steps:
            dt, dc = self._one()
            wall += dt
            cpu += dc
            k += 1
        B = self.env.num_envs
        return Rate(B * k / wall, B * k / max(cpu, 1e-9))


# --------------------------------------------------------------------------- our side: crowd step

# The bench kernels are compiled without cache=True: numba would keep a cached one whose escort_sim types
# have since changed (escort_sim/jit_cache.py guards only that package's own cache).
@nb.njit
def crowd_steps(n_steps, pos, vel, e_des, v_des, src_pos, src_vel, src_valid, tau, V0, sigma, dt_e,
                cutoff, cos_phi, out_weight, world, grid, acc, h, vmax):
    """``n_steps`` crowd sub-steps of one env: social force + the integration of physics_period
    (no fluctuation: its default std is 0)."""
    N = pos.shape[0]
    for _ in range(n_steps):
        obstacle_accel_into(pos, vel, e_des, v_des, src_pos, src_vel, src_valid, tau, V0, sigma, dt_e,
                            cutoff, cos_phi, out_weight, world, grid, acc)
        for j in range(N):
            wx = vel[j, 0] + h * acc[j, 0]
            wy = vel[j, 1] + h * acc[j, 1]
            sp = math.sqrt(wx * wx + wy * wy)
            if sp > vmax:
                wx *= vmax / sp
                wy *= vmax / sp
            vel[j, 0] = wx
            vel[j, 1] = wy
            pos[j, 0] = wrap_coord(pos[j, 0] + h * wx, world)
            pos[j, 1] = wrap_coord(pos[j, 1] + h * wy, world)


@nb.njit
def accel_calls(n_calls, pos, vel, e_des, v_des, src_pos, src_vel, src_valid, tau, V0, sigma, dt_e,
                cutoff, cos_phi, out_weight, world, grid, acc):
    for _ in range(n_calls):
        obstacle_accel_into(pos, vel, e_des, v_des, src_pos, src_vel, src_valid, tau, V0, sigma, dt_e,
                            cutoff, cos_phi, out_weight, world, grid, acc)


class Crowd:
    """One env's obstacles, uniform in a world of side ``world`` with 3 escorts near the centre."""

    def __init__(self, N: int, world: float = 50.0, seed: int = 0) -> None:
        cfg = SimConfig()
        o = cfg.obstacles
        rng = np.random.default_rng(seed)
        self.N, self.world = N, float(world)
        self.pos = rng.uniform(0.0, world, (N, 2)).astype(np.float32)
        ang = rng.uniform(0.0, 2 * np.pi, N)
        self.e_des = np.stack([np.cos(ang), np.sin(ang)], axis=1).astype(np.float32)
        self.v_des = np.full(N, o.desired_speed, np.float32)
        self.vel = (self.e_des * o.desired_speed).astype(np.float32)
        E = N_ESCORTS
        self.src_pos = np.zeros((E + 1, 2), np.float32)
        self.src_pos[:E] = world / 2 + rng.uniform(-3, 3, (E, 2))
        self.src_vel = np.zeros((E + 1, 2), np.float32)
        self.src_valid = np.zeros(E + 1, np.bool_)
        self.src_valid[:E] = True  # payload exerts no force by default
        self.par = social_force.params_from_config(o, self.world)
        n = grid_dims(self.world, o.cutoff)
        self.grid = new_force_grid(N, n)
        self.acc = np.zeros((N, 2), np.float32)
        self.h = cfg.world.dt / cfg.world.substeps
        self.vmax = o.max_speed
        self.n_cells = n
        self._k: dict = {}

    def _args(self):
        return (self.pos, self.vel, self.e_des, self.v_des, self.src_pos, self.src_vel, self.src_valid,
                *self.par, self.grid, self.acc)

    def steps(self, k: int) -> None:
        crowd_steps(k, *self._args(), self.h, self.vmax)

    def accel(self, k: int) -> None:
        accel_calls(k, *self._args())

    def block(self, fn, min_time: float) -> Rate:
        """Calls per second (wall clock, CPU time) of ``fn`` (self.steps or self.accel), one block."""
        k = self._k.get(fn.__name__, 16)
        while True:
            t0, c0 = time.perf_counter(), time.process_time()
            fn(k)
            dt, dc = time.perf_counter() - t0, time.process_time() - c0
            if dt >= min_time:
                self._k[fn.__name__] = k
                return Rate(k / dt, k / max(dc, 1e-9))
            k = max(2 * k, int(k * 1.2 * min_time / max(dt, 1e-9)))

    def pair_counts(self) -> tuple[int, int]:
        """(candidate pairs the 3x3 cell search visits, pairs within the cutoff), i != j."""
        n, cut = self.n_cells, SimConfig().obstacles.cutoff
        w = self.world / n
        cx = np.clip((self.pos[:, 0] / w).astype(int), 0, n - 1)
        cy = np.clip((self.pos[:, 1] / w).astype(int), 0, n - 1)
        counts = np.zeros((n, n), np.int64)
        np.add.at(counts, (cx, cy), 1)
        neigh = sum(np.roll(np.roll(counts, dx, 0), dy, 1) for dx in (-1, 0, 1) for dy in (-1, 0, 1))
        cand = int((counts * neigh).sum()) - self.N if n >= 3 else self.N * (self.N - 1)
        d = min_image_delta(self.pos[:, None, :] - self.pos[None, :, :], self.world)
        within = int(((d ** 2).sum(-1) < cut * cut).sum()) - self.N
        return cand, within


# --------------------------------------------------------------------------- peers

class Peer:
    """The worker subprocess in the benchmark venv (bench/_peer_worker.py)."""

    def __init__(self, python: str, threads: int) -> None:
        env = dict(os.environ, BENCH_THREADS=str(threads), OMP_NUM_THREADS=str(threads),
                   MKL_NUM_THREADS=str(threads), PYTHONWARNINGS="ignore")
        self.proc = subprocess.Popen([python, str(REPO / "bench" / "_peer_worker.py")], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env,
                                     cwd=str(REPO))
        self.info = self.call(op="hello")

    def call(self, **msg):
        self.proc.stdin.write(json.dumps(msg) + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"peer worker died (exit {self.proc.poll()}) on {msg}")
        reply = json.loads(line)
        if "error" in reply:
            raise RuntimeError(f"peer worker: {reply['error']}\n{reply.get('trace', '')}")
        return reply

    def block(self, op: str, per_step_guess: float, min_time: float, min_steps: int,
              scale: int = 1) -> tuple[Rate, float]:
        """(steps per second * scale (wall clock, CPU time), wall seconds per step), one block."""
        k = max(min_steps, int(math.ceil(min_time / max(per_step_guess, 1e-6))))
        r = self.call(op=op, steps=k)
        return Rate(scale * k / r["seconds"], scale * k / max(r["cpu_seconds"], 1e-9)), r["seconds"] / k

    def close(self) -> None:
        try:
            self.proc.stdin.write(json.dumps({"op": "quit"}) + "\n")
            self.proc.stdin.flush()
            self.proc.wait(timeout=10)
        except Exception:
            self.proc.kill()


def med(xs):
    return float(statistics.median(xs))


class Rate(NamedTuple):
    wall: float
    """per second of wall-clock time"""
    cpu: float
    """per second of this process's CPU time (robust to other load on the machine)"""


def summarize(rates: list) -> dict:
    return {"wall": med([r.wall for r in rates]), "cpu": med([r.cpu for r in rates]),
            "rounds_wall": [r.wall for r in rates], "rounds_cpu": [r.cpu for r in rates]}


# --------------------------------------------------------------------------- main

def _ratio(a: dict, b: dict) -> dict:
    """Ratio of medians, and the median of the per-round ratios (each ours/peer pair ran back to back)."""
    return {"wall": a["wall"] / b["wall"], "cpu": a["cpu"] / b["cpu"],
            "paired_cpu": med([x / y for x, y in zip(a["rounds_cpu"], b["rounds_cpu"])]),
            "paired_cpu_min": min(x / y for x, y in zip(a["rounds_cpu"], b["rounds_cpu"])),
            "paired_cpu_max": max(x / y for x, y in zip(a["rounds_cpu"], b["rounds_cpu"]))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, nargs="+", default=[1, 64, 512], help="B values")
    ap.add_argument("--obstacles", type=int, nargs="+", default=[10, 50, 90, 200], help="obstacle counts")
    ap.add_argument("--rounds", type=int, default=5, help="interleaved rounds per measurement (median)")
    ap.add_argument("--vmas-rounds", type=int, default=3, help="rounds for VMAS configs slower than 1 s/step")
    ap.add_argument("--min-time", type=float, default=0.3, help="seconds per timed block (ours, PySocialForce)")
    ap.add_argument("--vmas-max-batch", type=int, default=512, help="skip VMAS for B above this")
    ap.add_argument("--vmas-max-work", type=int, default=512 * 50,
                    help="skip VMAS where B x obstacles exceeds this (default 25600: VMAS at B=512 with 90 or "
                         "200 obstacles takes 20-50 s per step here); 0 = no limit")
    ap.add_argument("--threads", type=int, default=1,
                    help="threads for both sides: numba (ours) and torch intra-op (VMAS); default 1")
    ap.add_argument("--bench-python", default=str(REPO / ".venv-bench" / "bin" / "python"),
                    help="interpreter of the benchmark venv holding vmas and pysocialforce")
    ap.add_argument("--no-peers", action="store_true", help="time only our simulator")
    ap.add_argument("--quick", action="store_true", help="B in {1, 64}, obstacles in {10, 50}, 3 rounds")
    ap.add_argument("--json", help="also write every figure to this JSON file")
    args = ap.parse_args(argv)
    if args.quick:
        args.batch, args.obstacles, args.rounds, args.min_time = [1, 64], [10, 50], 3, 0.2
    t_start = time.perf_counter()
    nb.set_num_threads(min(args.threads, nb.config.NUMBA_NUM_THREADS))

    peer = None
    peer_note = ""
    if args.no_peers:
        peer_note = "peers not run (--no-peers)"
    elif not Path(args.bench_python).exists():
        peer_note = (f"peers not run: {args.bench_python} is missing (python3 -m venv .venv-bench && "
                     ".venv-bench/bin/pip install -r bench/requirements-bench.txt)")
    else:
        peer = Peer(args.bench_python, args.threads)
    if peer_note:
        print(f"NOTE: {peer_note}", flush=True)

    meta = {
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "machine": f"{platform.machine()} {os.cpu_count()} vCPU, {platform.platform()}",
        "python": platform.python_version(), "numba": nb.__version__, "numpy": np.__version__,
        "threads": args.threads, "rounds": args.rounds, "min_time": args.min_time,
        "peers": peer.info if peer else None, "peer_note": peer_note,
        "loadavg_start": os.getloadavg(),
    }
    print(f"machine: {meta['machine']}; load average {meta['loadavg_start'][0]:.2f}; threads per side: "
          f"{args.threads}; peers: {peer.info if peer else 'none'}", flush=True)
    print("rates: median over interleaved rounds; 'cpu' = per second of the process's own CPU time (robust to "
          "other load), 'wall' = per wall-clock second", flush=True)

    # compile / warm our kernels once
    t0 = time.perf_counter()
    OursFull(1, 10)
    Crowd(10).steps(2)
    Crowd(10).accel(2)
    print(f"warm-up (numba compile or cache load): {time.perf_counter() - t0:.1f} s", flush=True)

    results: dict = {"meta": meta, "full": [], "crowd": [], "density": [], "fixed_world_accel": []}

    # ---------------------------------------------------------------- 1. full step
    print("\n== full step: env-steps/s (escort-steps/s = 3x); ours: static-formation actions, VMAS: zero ==",
          flush=True)
    for B in args.batch:
        for N in args.obstacles:
            ours = OursFull(B, N)
            run_vmas = (peer is not None and B <= args.vmas_max_batch
                        and (args.vmas_max_work <= 0 or B * N <= args.vmas_max_work))
            vm_guess = None
            if run_vmas:
                t0 = time.perf_counter()
                peer.call(op="vmas_init", B=B, N=N, warmup=1)
                _, vm_guess = peer.block("vmas_time", 1.0, 0.0, 1)  # one probe step sizes the blocks
                init_s = time.perf_counter() - t0
            rounds = args.rounds
            if run_vmas and vm_guess > 1.0:
                rounds = min(rounds, args.vmas_rounds)
            o_rates, v_rates = [], []
            for _ in range(rounds):
                o_rates.append(ours.block(args.min_time))
                if run_vmas:
                    rate, vm_guess = peer.block("vmas_time", vm_guess, args.min_time, 1, scale=B)
                    v_rates.append(rate)
            o = summarize(o_rates)
            row = {"B": B, "N": N, "ours": o, "ours_us_per_env_step_cpu": 1e6 / o["cpu"],
                   "ours_episodes_ended": ours.episodes, "ours_steps": ours.steps}
            msg = (f"B={B:4d} N={N:3d}  ours {o['cpu']:8.0f} env-steps/s cpu ({o['wall']:8.0f} wall; "
                   f"{3 * o['cpu']:8.0f} escort-steps/s cpu; {1e6 / o['cpu']:6.1f} us/env-step)")
            if run_vmas:
                v = summarize(v_rates)
                row.update(vmas=v, ratio_vs_vmas=_ratio(o, v), vmas_setup_s=init_s)
                q = row["ratio_vs_vmas"]
                msg += (f"  VMAS {v['cpu']:7.1f} cpu ({v['wall']:7.1f} wall)  ratio {q['cpu']:5.0f}x cpu"
                        f" ({q['wall']:5.0f}x wall; per round {q['paired_cpu_min']:.0f}-{q['paired_cpu_max']:.0f}x)")
            results["full"].append(row)
            print(msg + f"  [{ours.episodes} episodes ended in {ours.steps} steps]", flush=True)
            del ours

    # ---------------------------------------------------------------- 2. crowd step
    print("\n== crowd step (one force evaluation + integration, 1 env): steps/s ==", flush=True)
    for N in args.obstacles:
        crowd = Crowd(N)
        crowd.steps(8)
        if peer is not None:
            psf_info = peer.call(op="psf_init", N=N, warmup=3)
            _, ps_guess = peer.block("psf_time", 1.0, 0.0, 5)
        o_rates, p_rates = [], []
        for _ in range(args.rounds):
            o_rates.append(crowd.block(crowd.steps, args.min_time))
            if peer is not None:
                rate, ps_guess = peer.block("psf_time", ps_guess, args.min_time, 5)
                p_rates.append(rate)
        o = summarize(o_rates)
        row = {"N": N, "ours": o, "ours_us_cpu": 1e6 / o["cpu"]}
        msg = f"N={N:3d}  ours {o['cpu']:9.0f}/s cpu ({o['wall']:9.0f} wall; {1e6 / o['cpu']:6.2f} us)"
        if peer is not None:
            p = summarize(p_rates)
            row.update(psf_step_width_s=psf_info["step_width"], psf=p, psf_us_cpu=1e6 / p["cpu"],
                       ratio_vs_psf=_ratio(o, p))
            msg += (f"  PySocialForce {p['cpu']:7.1f}/s cpu ({p['wall']:7.1f} wall; {1e6 / p['cpu']:7.1f} us)  "
                    f"ratio {row['ratio_vs_psf']['cpu']:4.0f}x cpu ({row['ratio_vs_psf']['wall']:4.0f}x wall; per round "
                    f"{row['ratio_vs_psf']['paired_cpu_min']:.0f}-{row['ratio_vs_psf']['paired_cpu_max']:.0f}x)")
        results["crowd"].append(row)
        print(msg, flush=True)

    if peer is not None:
        peer.close()

    # ---------------------------------------------------------------- 3. linearity
    print("\n== obstacle_accel_into alone at fixed density (0.02 /m^2, world side 50*sqrt(N/50)) ==", flush=True)
    for N in (50, 200, 800):
        world = 50.0 * math.sqrt(N / 50.0)
        crowd = Crowd(N, world)
        crowd.accel(4)
        c = summarize([crowd.block(crowd.accel, args.min_time / 2) for _ in range(args.rounds)])
        cand, within = crowd.pair_counts()
        row = {"N": N, "world": world, "cells": crowd.n_cells, "us_per_call_cpu": 1e6 / c["cpu"],
               "ns_per_obstacle_cpu": 1e9 / c["cpu"] / N, "rates": c, "candidate_pairs": cand,
               "pairs_within_cutoff": within, "all_pairs": N * (N - 1)}
        results["density"].append(row)
        print(f"N={N:4d} world {world:5.1f} m ({crowd.n_cells:2d}x{crowd.n_cells:2d} cells): {row['us_per_call_cpu']:7.2f} "
              f"us/call, {row['ns_per_obstacle_cpu']:5.1f} ns/obstacle; ordered pairs visited {cand} (within 5 m: "
              f"{within}; all pairs {N * (N - 1)})", flush=True)
    print("\n== obstacle_accel_into alone in the env's fixed 50 m world (density grows with N) ==", flush=True)
    for N in args.obstacles:
        crowd = Crowd(N)
        crowd.accel(4)
        c = summarize([crowd.block(crowd.accel, args.min_time / 2) for _ in range(args.rounds)])
        cand, within = crowd.pair_counts()
        row = {"N": N, "us_per_call_cpu": 1e6 / c["cpu"], "ns_per_obstacle_cpu": 1e9 / c["cpu"] / N, "rates": c,
               "candidate_pairs": cand, "pairs_within_cutoff": within, "all_pairs": N * (N - 1)}
        results["fixed_world_accel"].append(row)
        print(f"N={N:4d}: {row['us_per_call_cpu']:7.2f} us/call, {row['ns_per_obstacle_cpu']:5.1f} ns/obstacle; ordered "
              f"pairs visited {cand} (within 5 m: {within}; all pairs {N * (N - 1)})", flush=True)

    # ---------------------------------------------------------------- summary
    print("\n== full step, ours: us per env-step per obstacle (cpu) ==", flush=True)
    lin = {}
    for B in args.batch:
        rows = sorted((r for r in results["full"] if r["B"] == B), key=lambda r: r["N"])
        if len(rows) < 2:
            continue
        us = [r["ours_us_per_env_step_cpu"] for r in rows]
        per = [u / r["N"] for u, r in zip(us, rows)]
        growth = [us[i + 1] / us[i] for i in range(len(us) - 1)]
        n_growth = [rows[i + 1]["N"] / rows[i]["N"] for i in range(len(rows) - 1)]
        lin[B] = {"N": [r["N"] for r in rows], "us_per_env_step": us, "us_per_env_step_per_obstacle": per,
                  "step_growth": growth, "obstacle_growth": n_growth,
                  "total_growth": us[-1] / us[0], "total_obstacle_growth": rows[-1]["N"] / rows[0]["N"]}
        print(f"B={B:4d}: " + "  ".join(f"N={r['N']}: {u:.1f} us ({p:.2f}/obstacle)" for r, u, p in zip(rows, us, per))
              + "   growth per step of the sweep: "
              + ", ".join(f"x{g:.2f} for x{n:.1f}" for g, n in zip(growth, n_growth)), flush=True)
    results["linearity"] = lin

    print("\n== targets ==", flush=True)
    verdicts = {}
    vm = [r for r in results["full"] if "ratio_vs_vmas" in r]
    if vm:
        worst = min(vm, key=lambda r: r["ratio_vs_vmas"]["cpu"])
        ok = worst["ratio_vs_vmas"]["cpu"] >= TARGET_VMAS
        n_ok = sum(r["ratio_vs_vmas"]["cpu"] >= TARGET_VMAS for r in vm)
        verdicts["vmas_100x"] = {"met_all": ok, "met": n_ok, "of": len(vm)}
        print(f">= {TARGET_VMAS:.0f}x VMAS on the full step: {'MET' if ok else 'NOT MET'} in every config "
              f"({n_ok}/{len(vm)} configs; worst {worst['ratio_vs_vmas']['cpu']:.0f}x cpu at B={worst['B']} N={worst['N']}; "
              "at N=50: " + ", ".join(f"B={r['B']}: {r['ratio_vs_vmas']['cpu']:.0f}x" for r in vm if r["N"] == 50) + ")",
              flush=True)
    else:
        print(f">= {TARGET_VMAS:.0f}x VMAS: not measured ({peer_note})", flush=True)
    ps50 = [r for r in results["crowd"] if r["N"] == 50 and "ratio_vs_psf" in r]
    if ps50:
        ok = ps50[0]["ratio_vs_psf"]["cpu"] >= TARGET_PSF
        verdicts["psf_30x_at_50"] = ok
        print(f">= {TARGET_PSF:.0f}x PySocialForce on the crowd step at 50 obstacles: {'MET' if ok else 'NOT MET'} "
              f"({ps50[0]['ratio_vs_psf']['cpu']:.0f}x cpu, {ps50[0]['ratio_vs_psf']['wall']:.0f}x wall)", flush=True)
    else:
        print(f">= {TARGET_PSF:.0f}x PySocialForce: not measured", flush=True)
    if lin:
        ok = all(g <= n * 1.1 for v in lin.values() for g, n in zip(v["step_growth"], v["obstacle_growth"]))
        d = results["density"]
        sf_growth = d[-1]["ns_per_obstacle_cpu"] / d[0]["ns_per_obstacle_cpu"]
        pp0, pp1 = d[0]["candidate_pairs"] / d[0]["N"], d[-1]["candidate_pairs"] / d[-1]["N"]
        ok_sf = sf_growth <= 1.5 and pp1 <= 1.5 * pp0
        verdicts["linear_full_step"] = ok
        verdicts["linear_social_force_fixed_density"] = ok_sf
        print(f"full-step cost grows no worse than linearly with obstacles in the env's fixed 50 m world (us per "
              f"env-step per obstacle never rises by more than 10% along the sweep): {'MET' if ok else 'NOT MET'} ("
              + "; ".join(f"B={B}: x{v['total_growth']:.2f} for x{v['total_obstacle_growth']:.0f}" for B, v in lin.items())
              + ")", flush=True)
        fw = results["fixed_world_accel"]
        if len(fw) >= 2:
            print(f"  (in the fixed world the pairs within 5 m grow like N^2: {fw[0]['pairs_within_cutoff']} at "
                  f"N={fw[0]['N']} -> {fw[-1]['pairs_within_cutoff']} at N={fw[-1]['N']}; the grid visits "
                  f"{fw[-1]['candidate_pairs'] / max(fw[-1]['pairs_within_cutoff'], 1):.1f} candidates per such pair)",
                  flush=True)
        print(f"social force linear at fixed density (no all-pairs work): {'MET' if ok_sf else 'NOT MET'} "
              f"(ns/obstacle x{sf_growth:.2f} from N={d[0]['N']} to N={d[-1]['N']}; pairs visited per obstacle "
              f"{pp0:.1f} -> {pp1:.1f})", flush=True)
    results["verdicts"] = verdicts
    meta["loadavg_end"] = os.getloadavg()
    meta["wall_s"] = time.perf_counter() - t_start
    print(f"\ntotal wall time {meta['wall_s']:.0f} s; load average at the end {meta['loadavg_end'][0]:.2f}", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
