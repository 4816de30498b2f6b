"""The config and policy of a bench/ script that runs one exported policy (imitation_gap.py,
noisy_eval.py): both checked at the boundary, one line to stderr for bad input."""

from __future__ import annotations

import sys

from escort_sim.config import SimConfig, parse_set_args, with_overrides


def config_and_policy(prog: str, path: str, escorts: int, obstacles: int, sets: list[str]):
    """``(SimConfig, TorchPolicyController)`` (the policy batched, as escort-eval runs it) for
    ``--escorts``, ``--obstacles`` and ``--set KEY=VALUE``, or None after printing ``prog: <why>``
    (an unknown key, a bad value, a missing or mismatched policy): the caller exits with code 2."""
    try:
        cfg = with_overrides(SimConfig(), {"escorts.count": escorts, "obstacles.count": obstacles,
                                           **parse_set_args(sets)})
    except (ValueError, KeyError) as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return None
    from escort_agent.policy import PolicyError, TorchPolicyController, load_policy

    try:
        return cfg, TorchPolicyController(load_policy(path, cfg))
    except PolicyError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return None
