"""Peer-simulator worker for bench/sim_throughput.py (runs in the benchmark venv .venv-bench).

Protocol: one JSON object per line on stdin, one JSON reply per line on stdout.
  {"op": "hello"}                                     -> versions
  {"op": "vmas_init", "B": 64, "N": 50, "substeps": 1} -> builds + resets + warms up the env
  {"op": "vmas_time", "steps": k}                      -> {"seconds": wall time of k env.step calls,
                                                           "cpu_seconds": this process's CPU time}
  {"op": "psf_init", "N": 50, "seed": 0}               -> builds + warms up a PySocialForce sim
  {"op": "psf_time", "steps": k}                       -> {"seconds", "cpu_seconds" of k step_once calls}
  {"op": "quit"}
Errors come back as {"error": "..."}. Nothing else is written to stdout (PySocialForce's logging
is silenced; it is imported in a temporary working directory because it writes ./file.log).
"""

from __future__ import annotations

import json
import logging
import os
import sys
import tempfile
import time
import traceback

_STATE: dict = {}


def _quiet_psf_import():
    old = os.getcwd()
    tmp = tempfile.mkdtemp(prefix="psf_")
    os.chdir(tmp)
    try:
        import pysocialforce as psf  # noqa: F401  (sets the root logger to DEBUG, writes file.log)
    finally:
        os.chdir(old)
    for name in (None, "root"):
        lg = logging.getLogger(name)
        for h in list(lg.handlers):
            lg.removeHandler(h)
            h.close()
        lg.setLevel(logging.WARNING)
    return psf


def _hello(_msg):
    import numpy
    import torch
    import vmas

    out = {"torch": torch.__version__, "vmas": getattr(vmas, "__version__", "?"), "numpy": numpy.__version__,
           "torch_threads": torch.get_num_threads()}
    try:
        from importlib.metadata import version

        out["pysocialforce"] = version("pysocialforce")
    except Exception:  # pragma: no cover
        out["pysocialforce"] = "?"
    return out


def _vmas_init(msg):
    import torch
    import vmas

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from _vmas_scene import EscortScenario

    torch.manual_seed(int(msg.get("seed", 0)))
    env = vmas.make_env(EscortScenario(), num_envs=int(msg["B"]), device="cpu", continuous_actions=True,
                        seed=int(msg.get("seed", 0)), n_escorts=3, n_obstacles=int(msg["N"]),
                        substeps=int(msg.get("substeps", 1)))
    env.reset()
    zeros = [torch.zeros(env.num_envs, 2) for _ in env.agents]
    with torch.no_grad():
        obs, _, _, _ = env.step(zeros)
        for _ in range(int(msg.get("warmup", 2))):
            env.step(zeros)
    _STATE["vmas"] = (env, zeros)
    return {"obs_shape": list(obs[0].shape), "agents": len(env.agents), "entities": len(env.world.entities)}


def _vmas_time(msg):
    import torch

    env, zeros = _STATE["vmas"]
    k = int(msg["steps"])
    with torch.no_grad():
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(k):
            env.step(zeros)
        dt, dc = time.perf_counter() - t0, time.process_time() - c0
    return {"seconds": dt, "cpu_seconds": dc}


def _psf_init(msg):
    import numpy as np

    psf = _quiet_psf_import()
    n = int(msg["N"])
    rng = np.random.default_rng(int(msg.get("seed", 0)))
    world = float(msg.get("world", 50.0))
    pos = rng.uniform(0.0, world, (n, 2))
    ang = rng.uniform(0.0, 2 * np.pi, n)
    d = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    state = np.concatenate([pos, 0.77 * d, pos + 1000.0 * d], axis=1)  # x, y, vx, vy, goal_x, goal_y
    sim = psf.Simulator(state, groups=None, obstacles=None)
    sim.step(int(msg.get("warmup", 3)))  # numba compiles its helpers on the first call
    _STATE["psf"] = sim
    return {"n": n, "step_width": float(sim.peds.step_width)}


def _psf_time(msg):
    sim = _STATE["psf"]
    k = int(msg["steps"])
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(k):
        sim.step_once()
    return {"seconds": time.perf_counter() - t0, "cpu_seconds": time.process_time() - c0}


OPS = {"hello": _hello, "vmas_init": _vmas_init, "vmas_time": _vmas_time, "psf_init": _psf_init,
       "psf_time": _psf_time}


def main() -> None:
    import torch

    threads = os.environ.get("BENCH_THREADS")
    if threads:
        torch.set_num_threads(int(threads))
    out = sys.stdout
    sys.stdout = sys.stderr  # stray prints from the peers must not corrupt the protocol
    for line in sys.stdin:
        line = line.strip()
        if not line:
            continue
        msg = json.loads(line)
        if msg.get("op") == "quit":
            break
        try:
            reply = OPS[msg["op"]](msg)
        except Exception as exc:  # report, keep serving
            reply = {"error": f"{type(exc).__name__}: {exc}", "trace": traceback.format_exc()}
        out.write(json.dumps(reply) + "\n")
        out.flush()


if __name__ == "__main__":
    main()
