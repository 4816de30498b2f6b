"""``escort-eval``: the console script. The baselines and the report are the torch-free core
(:mod:`escort_sim.eval_cli`); this module adds ``--controller PATH`` for an exported TorchScript
policy (torch is imported only for a policy, so ``--controller static`` never loads it).

    escort-eval --controller static|none|interceptor|PATH [options]   (escort-eval --help)
"""

from __future__ import annotations

import argparse
import sys

from escort_sim import eval_cli as core
from escort_sim.config import SimConfig


def load_policy_controller(path: str, cfg: SimConfig, args: argparse.Namespace):
    """``(TorchPolicyController, description)`` for an exported policy; a missing, corrupt or
    mismatched file raises :class:`escort_sim.eval_cli.ControllerError` (exit code 2)."""
    from escort_agent.policy import PolicyError, TorchPolicyController, load_policy

    try:
        policy = load_policy(path, cfg)
    except PolicyError as exc:
        raise core.ControllerError(str(exc)) from None
    for w in policy.warnings:
        print(f"escort-eval: warning: {w}", file=sys.stderr)
    chunk = 1 if args.per_escort_inference else 4096
    desc = {"name": "policy", "path": path, "meta": {k: v for k, v in policy.meta.items() if k != "config"}}
    return TorchPolicyController(policy, chunk_size=chunk), desc


def evaluate(argv: list[str] | None = None) -> dict:
    """escort-eval's result for the command line ``argv`` as a dict (what ``--json`` prints;
    :func:`escort_sim.eval_cli.evaluate`), policy files included."""
    return core.evaluate(argv, load_policy=load_policy_controller)


def main(argv: list[str] | None = None) -> int:
    return core.main(argv, load_policy=load_policy_controller)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
