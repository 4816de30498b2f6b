"""Where the escorts are while the payload drives: a behavioural diagnostic of a team.

    .venv/bin/python bench/escort_geometry.py --controller interceptor --controller runs/x/policy.pt \
        [--escorts 3] [--obstacles 10] [--episodes 100] [--seed 2] [--set KEY=VALUE ...] [--json OUT]

Runs escort-eval's episodes (``run_episodes``, episode j seeded from (seed, j); the controllers
are escort-eval's ``--controller`` values) and measures, at every step of every episode:

* ``escort_payload_m``: the mean distance of the active escorts to the payload's centre;
* ``payload_visible``: the fraction of escorts that see the payload in their payload scan (its
  surface within ``lidar.max_range``);
* ``escort_along_mps``: the escorts' mean velocity along the payload's heading (the payload
  drives at ``payload.speed``, 0.25 m/s: an escort slower than that falls behind);
* ``escort_obstacle_m``: the distance from an escort to its nearest obstacle (mean over escorts);
* ``screened``: of the *threats* -- obstacles within ``--threat-radius`` (default: the cordon
  radius) of the payload and closing in on it -- the fraction with an escort within
  ``--screen-radius`` (2 m) of them. The privileged interceptor parks an escort 1.6 m in front
  of the most urgent threat, so this is the behaviour that separates protecting from escorting;
  steps without a threat do not count.

Each figure is the mean over all (episode, step) pairs that have it; also success (Wilson 95%)
and the outcome counts. Used in docs/training.md to say what PPO from scratch learned.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from escort_sim.config import ConfigError, SimConfig, parse_set_args, with_overrides  # noqa: E402
from escort_sim.eval_cli import ControllerError, build_parser, make_controller  # noqa: E402
from escort_sim.eval_hooks import StateTrace  # noqa: E402
from escort_sim.evaluation import run_episodes  # noqa: E402
from escort_sim.geometry import min_image_delta  # noqa: E402
from escort_sim.metrics import summarize  # noqa: E402


def _rel(env, points: np.ndarray) -> np.ndarray:
    """``points (B, K, 2)`` minus the payload, nearest image on the torus."""
    return min_image_delta(points - env.state.payload_pos[:, None, :], env.cfg.world.size)


def _mean_over_active(x: np.ndarray, active: np.ndarray) -> np.ndarray:
    """``x (B, E)`` averaged over each env's active slots; NaN for an env without one."""
    return np.where(active.any(1), (x * active).sum(1) / np.maximum(active.sum(1), 1), np.nan)


def _escort_obstacle_dist(env) -> np.ndarray:
    """``(B, E, N)`` escort-obstacle distances, nearest image."""
    s = env.state
    return np.linalg.norm(min_image_delta(s.escort_pos[:, :, None, :] - s.obstacle_pos[:, None, :, :],
                                          env.cfg.world.size), axis=-1)


def escort_payload_m(env) -> np.ndarray:
    return _mean_over_active(np.linalg.norm(_rel(env, env.state.escort_pos), axis=-1), env.state.active)


def payload_visible(env) -> np.ndarray:
    """Fraction of the active escorts whose payload scan sees the payload (its surface within
    ``lidar.max_range``)."""
    d = np.linalg.norm(_rel(env, env.state.escort_pos), axis=-1) - env.state.payload_radius[:, None]
    return _mean_over_active(d < env.cfg.lidar.max_range, env.state.active)


def escort_along_mps(env) -> np.ndarray:
    """Mean velocity of the active escorts along the payload's heading (the payload drives at
    ``payload.speed``): how well the team keeps pace."""
    s = env.state
    return _mean_over_active((s.escort_vel * s.payload_dir[:, None, :]).sum(-1), s.active)


def escort_obstacle_m(env) -> np.ndarray:
    s = env.state
    if s.obstacle_pos.shape[1] == 0:
        return np.full(s.escort_pos.shape[0], np.nan)
    return _mean_over_active(_escort_obstacle_dist(env).min(-1), s.active)


def screened(threat_radius: float, screen_radius: float):
    def fn(env) -> np.ndarray:
        s = env.state
        if s.obstacle_pos.shape[1] == 0:
            return np.full(s.escort_pos.shape[0], np.nan)
        r = _rel(env, s.obstacle_pos)  # (B, N, 2) obstacle - payload
        dist = np.linalg.norm(r, axis=-1)
        closing = (r * (s.obstacle_vel - env.payload_vel[:, None, :])).sum(-1) < 0
        threat = (dist < threat_radius) & closing  # (B, N)
        near = ((_escort_obstacle_dist(env) < screen_radius) & s.active[:, :, None]).any(1)  # (B, N)
        n = threat.sum(1)
        return np.where(n > 0, (threat & near).sum(1) / np.maximum(n, 1), np.nan)
    return fn


def measure(cfg: SimConfig, name: str, args: argparse.Namespace) -> dict:
    from escort_agent.eval_cli import load_policy_controller

    ctrl, _ = make_controller(name, cfg, build_parser().parse_args(["--controller", name]), load_policy_controller)
    T = cfg.episode.max_steps
    traces = {"escort_payload_m": StateTrace(args.episodes, T, escort_payload_m),
              "payload_visible": StateTrace(args.episodes, T, payload_visible),
              "escort_along_mps": StateTrace(args.episodes, T, escort_along_mps),
              "escort_obstacle_m": StateTrace(args.episodes, T, escort_obstacle_m),
              "screened": StateTrace(args.episodes, T, screened(args.threat_radius or cfg.reward.cordon_radius,
                                                                args.screen_radius))}
    records = run_episodes(cfg, ctrl, args.episodes, args.seed, progress=False, hooks=list(traces.values()))
    s = summarize(records)
    out = {"controller": name, "success_rate": s["success_rate"], "success_ci95": s["success_ci95"],
           "outcomes": s["outcomes"], "breach_time_mean": s["breach_time_mean"]}
    for key, tr in traces.items():
        v = tr.trace[np.isfinite(tr.trace)]
        out[key] = float(v.mean()) if v.size else None
        out[key + "_steps"] = int(v.size)
    # the distance to the payload against time: mean over the episodes still running at step t
    # (steps with fewer than 10 running are left out)
    tr = traces["escort_payload_m"].trace
    running = np.isfinite(tr).sum(0)
    curve = np.where(running >= 10, np.nansum(tr, axis=0) / np.maximum(running, 1), np.nan)
    out["escort_payload_curve"] = [None if not np.isfinite(x) else round(float(x), 3) for x in curve]
    return out


def plot(rows: list[dict], dt: float, title: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for r in rows:
        y = np.array([np.nan if v is None else v for v in r["escort_payload_curve"]], float)
        ax.plot(np.arange(y.size) * dt, y, label=f"{r['label']} ({100 * r['success_rate']:.0f}%)")
    ax.set_xlabel("time in the episode (s)")
    ax.set_ylabel("mean escort-payload distance (m)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="escort_geometry", description=__doc__.split("\n")[0])
    p.add_argument("--controller", action="append", required=True,
                   help="escort-eval --controller value, optionally LABEL=VALUE (repeat)")
    p.add_argument("--escorts", type=int, default=3)
    p.add_argument("--obstacles", type=int, default=10)
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=2)
    p.add_argument("--threat-radius", type=float, default=0.0, help="m (0 = reward.cordon_radius)")
    p.add_argument("--screen-radius", type=float, default=2.0, help="m")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--plot", type=Path, default=None, help="PNG: the escort-payload distance against time")
    a = p.parse_args(argv)
    if a.episodes < 1 or a.screen_radius <= 0 or a.threat_radius < 0:
        print("escort_geometry: --episodes must be >= 1, --screen-radius > 0, --threat-radius >= 0", file=sys.stderr)
        return 2
    try:
        cfg = with_overrides(SimConfig(), {"escorts.count": a.escorts, "obstacles.count": a.obstacles,
                                           **parse_set_args(a.set)})
        rows = []
        for spec in a.controller:
            label, _, name = spec.rpartition("=")
            rows.append({"label": label or name, **measure(cfg, name, a)})
    except (ConfigError, ControllerError, ValueError, KeyError) as exc:
        print(f"escort_geometry: {exc}", file=sys.stderr)
        return 2
    print(f"{a.escorts} escorts, {a.obstacles} obstacles, seed {a.seed}, {a.episodes} episodes")
    w = max(len("controller"), *(len(r["label"]) for r in rows))
    print(f"{'controller':<{w}} {'success':>8} {'escort-payload m':>17} {'payload seen':>13} {'along m/s':>10} "
          f"{'escort-nearest obstacle m':>26} {'threats screened':>17}")
    for r in rows:
        def f(k):
            return "-" if r[k] is None else f"{r[k]:.2f}"
        print(f"{r['label']:<{w}} {r['success_rate']:>8.3f} {f('escort_payload_m'):>17} "
              f"{f('payload_visible'):>13} {f('escort_along_mps'):>10} {f('escort_obstacle_m'):>26} {f('screened'):>17}")
    if a.json:
        a.json.write_text(json.dumps({"escorts": a.escorts, "obstacles": a.obstacles, "seed": a.seed,
                                      "episodes": a.episodes, "screen_radius": a.screen_radius, "rows": rows},
                                     indent=1))
    if a.plot:
        plot(rows, cfg.world.dt, f"{a.escorts} escorts, {a.obstacles} obstacles, seed {a.seed}, "
                                 f"{a.episodes} episodes", a.plot)
    return 0


if __name__ == "__main__":
    sys.exit(main())
