"""The config and policy of a bench/ script that runs one exported policy (imitation_gap.py,
noisy_eval.py): both checked at the boundary, one line to stderr for bad input."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from escort_sim.config import SimConfig, parse_set_args, with_overrides


def add_policy_args(p: argparse.ArgumentParser, episodes: int) -> None:
    """The arguments every such script takes: POLICY, --escorts, --obstacles, --episodes (default
    ``episodes``), --seed (default 2, the held-out seed), --set KEY=VALUE, --json PATH."""
    p.add_argument("policy")
    p.add_argument("--escorts", type=int, default=3)
    p.add_argument("--obstacles", type=int, default=50)
    p.add_argument("--episodes", type=int, default=episodes)
    p.add_argument("--seed", type=int, default=2)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--json", type=Path, default=None)


def config_and_policy(prog: str, a: argparse.Namespace):
    """``(SimConfig, TorchPolicyController)`` (the policy batched, as escort-eval runs it) for the
    arguments of :func:`add_policy_args`, or None after printing ``prog: <why>`` (fewer than one
    episode, an unknown key, a bad value, a missing or mismatched policy): the caller exits with
    code 2."""
    if a.episodes < 1:
        print(f"{prog}: --episodes must be >= 1, got {a.episodes}", file=sys.stderr)
        return None
    path, escorts, obstacles, sets = a.policy, a.escorts, a.obstacles, a.set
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
