"""Bit-exact trajectory check: record EscortEnv trajectories to a file, or compare against one.

    .venv/bin/python bench/trajectory_check.py save runs/traj_main.npz      # on the old code
    .venv/bin/python bench/trajectory_check.py compare runs/traj_main.npz   # on the new code

A refactoring or optimisation of the kernels that claims "trajectories unchanged" is checked
with it: every scenario below is run for a few hundred steps and every state array, the
observation, the scans, the step outputs and the episode records are compared exactly (sha256
of the bytes; positions and velocities are also stored in full, so a mismatch reports the
first step, the field and the largest difference). Scenarios cover the default team layout
(3 of 8 slots), full teams, random team sizes with churn, fluctuation, the payload transform and
social force, random and non-finite actions, manual resets (``auto_reset=False`` +
``start_next_episode``), ``reset_with_team`` and mid-episode ``add_escort``/``remove_escort``.
Not a test: the file depends on the machine's libm; the tests check determinism within a run.
"""

from __future__ import annotations

import argparse
import hashlib
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from escort_sim.baselines import Interceptor, StaticFormation  # noqa: E402
from escort_sim.config import SimConfig  # noqa: E402
from escort_sim.env import EscortEnv  # noqa: E402

STATE_FIELDS = ("payload_pos", "payload_start", "payload_dir", "payload_radius", "goal", "escort_pos",
                "escort_vel", "active", "obstacle_pos", "obstacle_vel", "obstacle_dir", "obstacle_v0", "step",
                "breach_steps", "outcome", "episode_return")
FULL = ("payload_pos", "escort_pos", "escort_vel", "obstacle_pos", "obstacle_vel", "payload_radius")


def _digest(a: np.ndarray) -> str:
    a = np.ascontiguousarray(a)
    return hashlib.sha256(a.dtype.str.encode() + str(a.shape).encode() + a.tobytes()).hexdigest()[:20]


def _record(env: EscortEnv, out: dict, obs, rew, term, trunc, info) -> None:
    s = env.state
    row = {f"state.{f}": getattr(s, f) for f in STATE_FIELDS}
    row.update({"obs": obs, "scans": env.scans, "reward": rew, "terminated": term, "truncated": trunc,
                "idle": env.idle, "episode_ids": env.episode_ids})
    if info is not None:
        row.update({"info.done": info["done"], "info.final_active": info["final_active"],
                    "info.left": info["left"], "info.episode_ids": info["episode_ids"],
                    "info.final_obs": np.where(info["done"][:, None, None, None] | info["left"][:, :, None, None],
                                               info["final_obs"], 0.0)})
        eps = "|".join(repr(sorted(r.to_dict().items())) for r in info["episodes"])
        out.setdefault("episodes", []).append(eps)
    for k, v in row.items():
        out.setdefault("h." + k, []).append(_digest(np.asarray(v)))
    for f in FULL:
        out.setdefault("f." + f, []).append(np.array(getattr(s, f), copy=True))


def _run(cfg: SimConfig, B: int, seed: int, steps: int, *, ctrl="static", auto_reset=True, num_episodes=None,
         spawn_escorts=True, events=None, action_seed=0) -> dict:
    env = EscortEnv(cfg, B, seed=seed, auto_reset=auto_reset, num_episodes=num_episodes,
                    spawn_escorts=spawn_escorts)
    out: dict = {}
    obs = env.reset()
    _record(env, out, obs, np.zeros(B, np.float32), np.zeros(B, bool), np.zeros(B, bool), None)
    controller = {"static": StaticFormation(), "interceptor": Interceptor()}.get(ctrl)
    r = np.random.default_rng(action_seed)
    for t in range(steps):
        if events and t in events:
            events[t](env)
            obs = env.obs
        if controller is not None:
            a = controller(obs, env)
        else:
            a = (r.standard_normal((B, env.max_escorts, 2)) * 2.0).astype(np.float32)
            if t % 17 == 3:
                a[0, 0, 0] = np.nan
            if t % 23 == 5:
                a[-1, -1, 1] = 1e30
        obs, rew, term, trunc, info = env.step(a)
        _record(env, out, obs, rew, term, trunc, info)
        if not auto_reset:
            for b in np.flatnonzero(info["done"]):
                env.start_next_episode(int(b))
            obs = env.obs
    out["rejected_actions"] = [str(env.rejected_actions)]
    return out


def scenarios() -> dict:
    base = SimConfig()
    c = lambda **kw: base.replace(**kw)  # noqa: E731
    churn = c(**{"escorts.count": 6, "escorts.count_min": 1, "escorts.max_count": 6, "escorts.churn_prob": 0.2,
                 "obstacles.count": 10, "obstacles.fluctuation_std": 1.0})
    fancy = c(**{"payload.transform": True, "payload.social_force": True, "obstacles.fluctuation_std": 0.5,
                 "obstacles.count": 90, "escorts.count": 4, "obstacles.desired_speed_std": 0.2,
                 "obstacles.out_of_view_weight": 0.5})

    def team_events(env):
        return {
            20: lambda e: e.remove_escort(0, 1),
            35: lambda e: e.add_escort(0, 5),
            36: lambda e: e.add_escort(1, 1),
            60: lambda e: e.reset_with_team([0, 2, 7], 0),
            90: lambda e: e.remove_escort(1, 0),
        }

    return {
        "default_e3of8_o50": lambda: _run(base, 4, 1, 300),
        "default_seed7_o50": lambda: _run(base, 3, 7, 300, ctrl="interceptor"),
        "full_e3of3_o50": lambda: _run(c(**{"escorts.max_count": 3}), 4, 2, 300),
        "full_e3of3_o10_b64": lambda: _run(c(**{"escorts.max_count": 3, "obstacles.count": 10}), 64, 3, 120),
        "o200_e3of3": lambda: _run(c(**{"escorts.max_count": 3, "obstacles.count": 200}), 2, 4, 150),
        "churn": lambda: _run(churn, 8, 5, 300, ctrl="random"),
        "fancy_random": lambda: _run(fancy, 3, 6, 300, ctrl="random", action_seed=3),
        "manual_reset_events": lambda: _run(c(**{"episode.max_steps": 60}), 2, 8, 300, auto_reset=False,
                                            num_episodes=9, events=team_events(None)),
        "respawn_team": lambda: _run(c(**{"episode.max_steps": 50}), 2, 9, 200, spawn_escorts=False,
                                     events={0: lambda e: (e.add_escort(0, 0), e.add_escort(0, 3),
                                                           e.add_escort(1, 6))}),
        "no_obstacles_b1": lambda: _run(c(**{"obstacles.count": 0, "escorts.count": 8}), 1, 10, 100),
    }


def _pack(res: dict) -> dict:
    flat = {}
    for name, out in res.items():
        for k, v in out.items():
            flat[f"{name}/{k}"] = np.stack(v) if k.startswith("f.") else np.array(v)
    return flat


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("mode", choices=["save", "compare"])
    ap.add_argument("path")
    ap.add_argument("--only", nargs="*", help="scenario names (default: all)")
    args = ap.parse_args(argv)
    todo = {k: v for k, v in scenarios().items() if not args.only or k in args.only}
    res = {}
    for name, fn in todo.items():
        res[name] = fn()
        print(f"ran {name}: {len(res[name]['h.obs'])} records", flush=True)
    flat = _pack(res)
    if args.mode == "save":
        Path(args.path).parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(args.path, **flat)
        print(f"saved {len(flat)} arrays to {args.path}")
        return 0
    ref = np.load(args.path)
    bad = 0
    for name in todo:
        keys = sorted(k for k in ref.files if k.startswith(name + "/"))
        if not keys:
            print(f"{name}: not in {args.path}")
            bad += 1
            continue
        mism = []
        for k in keys:
            a, b = ref[k], flat.get(k)
            if b is None or a.shape != b.shape or not np.array_equal(a, b):
                if b is not None and a.shape == b.shape and a.ndim >= 1:
                    diff = np.flatnonzero(np.any((a != b).reshape(len(a), -1), axis=1))
                    step = int(diff[0]) if diff.size else -1
                    extra = ""
                    if k.split("/")[1].startswith("f."):
                        extra = f", max |diff| {np.abs(a.astype(np.float64) - b).max():.3g}"
                    mism.append(f"{k.split('/', 1)[1]} (first at record {step}{extra})")
                else:
                    mism.append(f"{k.split('/', 1)[1]} (shape {a.shape} vs {None if b is None else b.shape})")
        n_rec = len(ref[f"{name}/h.obs"])
        if mism:
            bad += 1
            print(f"{name}: DIFFERENT in {len(mism)} of {len(keys)} fields: " + "; ".join(sorted(mism)[:8]))
        else:
            print(f"{name}: identical ({len(keys)} fields x {n_rec} records)")
    print("ALL IDENTICAL" if not bad else f"{bad} scenario(s) differ")
    return 0 if not bad else 1


if __name__ == "__main__":
    sys.exit(main())
