"""Evaluate a policy as PPO's behaviour policy: its mean action plus Gaussian noise.

    .venv/bin/python bench/noisy_eval.py POLICY.pt [--log-std -1.2] [--episodes 1000] [--seed 2]
        [--noise-seed 0] [--escorts 3] [--obstacles 50] [--set KEY=VALUE ...] [--json OUT.json]

PPO fine-tunes the stochastic policy ``a ~ N(mean(o), exp(log_std)^2 I)`` (``train.finetune_log_std``
= -1.2, 0.30 m/s per axis, unclipped; the env clips the speed), while escort-eval and the ROS
escort node run the deterministic mean. This runs the episodes of escort-eval's evaluation path
(``run_episodes``, episode j seeded from (seed, j)) with that noise added to the policy's actions,
so the objective PPO improves can be compared with the one we publish (docs/training.md, "PPO from
the robust file"). The noise comes from its own generator (``--noise-seed``): the same arguments
give the same result. Prints success (Wilson 95%), breach time and the mean team return; ``--json``
writes escort-eval's JSON layout (``per_episode`` included), which escort-compare can pair.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from escort_sim.config import to_dict  # noqa: E402
from escort_sim.evaluation import run_episodes  # noqa: E402
from escort_sim.metrics import per_episode, summarize  # noqa: E402

from _policy_args import add_policy_args, config_and_policy  # noqa: E402


class NoisyController:
    """``controller(obs, env) + N(0, std^2)`` on every action component (inactive slots included:
    the env ignores them). ``rng`` is the only source of noise."""

    def __init__(self, controller, std: float, rng: np.random.Generator) -> None:
        if not (math.isfinite(std) and std >= 0.0):
            raise ValueError(f"noise std must be finite and >= 0, got {std}")
        self.controller, self.std, self.rng = controller, float(std), rng

    def __call__(self, obs: np.ndarray, env) -> np.ndarray:
        a = np.asarray(self.controller(obs, env), np.float32)
        return a + self.rng.normal(0.0, self.std, a.shape).astype(np.float32)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    add_policy_args(p, episodes=1000)
    p.add_argument("--log-std", type=float, default=-1.2, help="log of the noise std per axis (m/s); PPO's default")
    p.add_argument("--noise-seed", type=int, default=0)
    a = p.parse_args(argv)
    if not math.isfinite(a.log_std) or a.log_std > 2.0:
        print(f"noisy_eval: --log-std must be finite and <= 2 (std <= 7.4 m/s), got {a.log_std}", file=sys.stderr)
        return 2
    loaded = config_and_policy("noisy_eval", a)
    if loaded is None:
        return 2
    cfg, policy = loaded
    std = math.exp(a.log_std)
    ctrl = NoisyController(policy, std, np.random.default_rng(a.noise_seed))
    records = run_episodes(cfg, ctrl, a.episodes, a.seed)
    res = summarize(records)
    res.update({"seed": a.seed, "escorts": a.escorts, "obstacles": a.obstacles, "policy": a.policy,
                "action_noise_std": std, "noise_seed": a.noise_seed, "config": to_dict(cfg),
                "per_episode": per_episode(records)})
    lo, hi = res["success_ci95"]
    print(f"{a.policy} + N(0, {std:.3f}^2) m/s: {a.episodes} episodes, seed {a.seed}: success "
          f"{100 * res['success_rate']:.1f}% ({100 * lo:.1f}-{100 * hi:.1f}), breach {res['breach_time_mean']:.1f}%, "
          f"return {res['return_mean']:.3f}")
    if a.json is not None:
        a.json.write_text(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
