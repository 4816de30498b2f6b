"""How far a policy's actions are from its privileged teacher's, on the states the policy visits.

    .venv/bin/python bench/imitation_gap.py POLICY.pt [--episodes 200] [--seed 2] [--set KEY=VALUE ...]
        [--bins 1.5 1.75 2.0 2.25 2.5] [--json OUT.json]

The policy drives (escort-eval's evaluation path, ``run_episodes``); at every step the
interceptor (``escort_sim.baselines.Interceptor``) is asked for its action in the same state, and
the difference ``|a_policy - a_teacher|`` (m/s, per active escort and step) is pooled by the
payload's radius at that step. With ``--set payload.transform=true`` this tells whether the
student follows its teacher less well while the payload is larger than the 1.5 m it was trained
with (docs/training.md, "Imitation under the payload transform"). Prints one line per radius bin:
escort-steps, mean and median action difference, and the mean teacher speed for scale.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from escort_agent.policy import acting_slots  # noqa: E402
from escort_sim.baselines import Interceptor  # noqa: E402
from escort_sim.evaluation import run_episodes  # noqa: E402

from _policy_args import add_policy_args, config_and_policy  # noqa: E402


class GapRecorder:
    """A controller that runs ``student`` and records its distance to ``teacher`` per escort-step.

    ``radius``, ``gap`` and ``teacher_speed`` hold one (K,) array per call, K = the call's active
    escorts (idle envs excluded): the payload's radius (m), |a_student - a_teacher| and |a_teacher| (m/s)."""

    def __init__(self, student, teacher) -> None:
        self.student, self.teacher = student, teacher
        self.radius: list[np.ndarray] = []
        self.gap: list[np.ndarray] = []
        self.teacher_speed: list[np.ndarray] = []

    def __call__(self, obs: np.ndarray, env) -> np.ndarray:
        a = self.student(obs, env)                      # (B, E, 2)
        t = self.teacher(obs, env)                      # (B, E, 2)
        bi, ei = np.nonzero(acting_slots(env, *a.shape[:2]))
        r = np.asarray(env.state.payload_radius, np.float32)[bi]
        self.radius.append(r)
        self.gap.append(np.linalg.norm(a[bi, ei] - t[bi, ei], axis=-1))
        self.teacher_speed.append(np.linalg.norm(t[bi, ei], axis=-1))
        return a


def summarise(radius: np.ndarray, gap: np.ndarray, speed: np.ndarray, edges: list[float]) -> list[dict]:
    """One row per bin ``[edges[i], edges[i+1])`` (the last bin closed): n, mean / median gap, mean teacher speed."""
    rows = []
    for i in range(len(edges) - 1):
        lo, hi = edges[i], edges[i + 1]
        m = (radius >= lo) & ((radius < hi) if i < len(edges) - 2 else (radius <= hi + 1e-6))
        n = int(m.sum())
        rows.append({"radius_lo": lo, "radius_hi": hi, "n": n,
                     "gap_mean": float(gap[m].mean()) if n else None,
                     "gap_median": float(np.median(gap[m])) if n else None,
                     "teacher_speed_mean": float(speed[m].mean()) if n else None})
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    add_policy_args(p, episodes=200)
    p.add_argument("--bins", type=float, nargs="+", default=[1.5, 1.75, 2.0, 2.25, 2.5])
    a = p.parse_args(argv)
    if len(a.bins) < 2 or any(x >= y for x, y in zip(a.bins, a.bins[1:])):
        print(f"imitation_gap: --bins must be at least two increasing radii, got {a.bins}", file=sys.stderr)
        return 2
    loaded = config_and_policy("imitation_gap", a)
    if loaded is None:
        return 2
    cfg, policy = loaded
    rec = GapRecorder(policy, Interceptor())
    records = run_episodes(cfg, rec, a.episodes, a.seed)
    radius, gap, speed = (np.concatenate(x) for x in (rec.radius, rec.gap, rec.teacher_speed))
    rows = summarise(radius, gap, speed, a.bins)
    success = float(np.mean([r.success for r in records]))
    print(f"{a.policy}: {a.episodes} episodes, seed {a.seed}, {' '.join(a.set) or 'no overrides'}: "
          f"success {100 * success:.1f}%, |a - a_teacher| over all {gap.size} escort-steps: mean {gap.mean():.3f} m/s")
    print("| payload radius (m) | escort-steps | mean | median | teacher speed |")
    print("|---|---|---|---|---|")
    for r in rows:
        if r["n"]:
            print(f"| {r['radius_lo']:.2f}-{r['radius_hi']:.2f} | {r['n']} | {r['gap_mean']:.3f} | "
                  f"{r['gap_median']:.3f} | {r['teacher_speed_mean']:.3f} |")
    if a.json is not None:
        a.json.write_text(json.dumps({"policy": a.policy, "episodes": a.episodes, "seed": a.seed, "set": a.set,
                                      "success": success, "gap_mean": float(gap.mean()), "bins": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
