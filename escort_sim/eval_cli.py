"""``escort-eval``: evaluate a controller (static, none, interceptor, or an exported policy) over E episodes.

This module is the torch-free core of the command: arguments, config resolution, the baselines,
the run and the report. The console script is :func:`escort_agent.eval_cli.main`, which passes
:func:`main` a ``load_policy`` callback for ``--controller PATH`` (the torch code lives in
``escort_agent``; see docs/architecture.md for who may import whom).

Examples::

    escort-eval --controller static --escorts 3 --obstacles 50 --episodes 100 --seed 1 --json
    escort-eval --controller none --obstacles 30 --episodes 200
    escort-eval --controller models/escorts3_obs50.pt --escorts 3 --set obstacles.fluctuation_std=2.0
    escort-eval --controller payload:models/payload_drl.pt --obstacles 30

Bad arguments, unknown ``--set`` keys or an unusable policy file exit with code 2.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Callable, NamedTuple

from .baselines import Interceptor, NoEscorts, StaticFormation, StaticFormationConfig
from .config import ConfigError, SimConfig, check_task, load_yaml, parse_set_args, to_dict, with_overrides
from .evaluation import Controller, run_episodes
from .metrics import per_episode, summarize, summary_table

EXIT_BAD_INPUT = 2

BASELINES = ("static", "none", "interceptor")
PAYLOAD_PREFIX = "payload:"
"""``--controller payload:PATH``: the payload drives itself with the policy PATH
(``payload.control = "policy"``, no escorts; docs/model.md)."""


class ControllerError(ValueError):
    """A ``--controller`` value cannot be used (exit code 2; the message says why)."""


PolicyLoader = Callable[[str, SimConfig, argparse.Namespace], "tuple[Controller, dict]"]
"""``(path, cfg, args) -> (controller, description)``; raises :class:`ControllerError`."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="escort-eval", description=__doc__.split("\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--controller", required=True,
                   help="'static', 'none', 'interceptor' (privileged expert), the path of an exported "
                        "TorchScript escort policy (.pt), or payload:PATH for a payload policy (the payload "
                        "drives itself, no escorts)")
    p.add_argument("--escorts", type=int, default=None,
                   help=f"team size (default: escorts.count = {SimConfig().escorts.count}; 0 for 'none')")
    p.add_argument("--obstacles", type=int, default=None,
                   help=f"obstacle count (default: obstacles.count = {SimConfig().obstacles.count})")
    p.add_argument("--episodes", type=int, default=100, help="episodes to run (default 100)")
    p.add_argument("--seed", type=int, default=0, help="base seed; episode j is seeded from (seed, j)")
    p.add_argument("--num-envs", type=int, default=256, help="parallel environments (does not change results)")
    p.add_argument("--config", default=None, help="YAML file with (partial) config overrides")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="config override, e.g. --set obstacles.fluctuation_std=2.0 (repeatable)")
    p.add_argument("--formation-radius", type=float, default=StaticFormationConfig().radius,
                   help="static baseline: slot circle radius in m (default %(default)s)")
    p.add_argument("--per-escort-inference", action="store_true",
                   help="policy: run the network on one escort at a time, as each ROS escort node does, "
                        "so episodes are bit-identical to an escort-launch lockstep run with the same seed "
                        "(batched inference rounds differently, and the dynamics amplify it)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.add_argument("--no-progress", action="store_true", help="never show a progress bar")
    return p


def resolve_config(args: argparse.Namespace) -> SimConfig:
    cfg = load_yaml(args.config) if args.config else SimConfig()
    flags: dict[str, object] = {}
    if args.controller == "none" or args.controller.startswith(PAYLOAD_PREFIX):
        if args.escorts not in (None, 0):
            raise ConfigError(f"--controller {args.controller} runs the payload alone: --escorts must be 0 or omitted")
        flags["escorts.count"] = 0
        flags["escorts.count_min"] = 0
        if args.controller.startswith(PAYLOAD_PREFIX):
            flags["payload.control"] = "policy"
    elif args.escorts is not None:
        flags["escorts.count"] = args.escorts
        if args.escorts > cfg.escorts.max_count:
            flags["escorts.max_count"] = args.escorts
    if args.obstacles is not None:
        flags["obstacles.count"] = args.obstacles
    flags.update(parse_set_args(args.set))
    return check_task(with_overrides(cfg, flags))


def make_controller(name: str, cfg: SimConfig, args: argparse.Namespace,
                    load_policy: PolicyLoader | None = None):
    """Returns (controller, description dict). ``name`` is a baseline or a policy path, which
    needs ``load_policy`` (see the module docstring)."""
    if name == "static":
        return StaticFormation(StaticFormationConfig(radius=args.formation_radius)), {"name": "static",
                                                                                      "radius": args.formation_radius}
    if name == "none":
        return NoEscorts(), {"name": "none"}
    if name == "interceptor":
        return Interceptor(), {"name": "interceptor", "privileged": True}
    if load_policy is None:
        raise ControllerError(f"--controller {name!r} is not a baseline ({', '.join(BASELINES)}); "
                              f"policy files are evaluated by the escort-eval command "
                              f"(escort_agent.eval_cli)")
    if name.startswith(PAYLOAD_PREFIX):
        name = name[len(PAYLOAD_PREFIX):]
        if not name:
            raise ControllerError("--controller payload:PATH needs the path of a payload policy")
    return load_policy(name, cfg, args)


def evaluate(argv: list[str] | None = None, *, load_policy: PolicyLoader | None = None) -> dict:
    """Run escort-eval with the command line ``argv`` and return what ``--json`` prints (with or
    without ``--json``): :func:`escort_sim.metrics.summarize`'s statistics plus ``controller``,
    ``seed``, ``escorts``, ``obstacles``, ``wall_time_s``, ``config`` and ``per_episode`` (what
    escort-compare pairs). Bad input raises :class:`ConfigError`, :class:`ControllerError` or
    ``ValueError`` before any episode runs (the command's exit code 2); argparse errors raise
    ``SystemExit`` as the command does."""
    args = build_parser().parse_args(argv)
    return _run(args, _prepare(args, load_policy))


class _Prepared(NamedTuple):
    cfg: SimConfig
    controller: Controller
    desc: dict
    """The controller's description (``controller`` in the result)."""


def _prepare(args: argparse.Namespace, load_policy: PolicyLoader | None) -> _Prepared:
    """Every check of the command line, and the controller; raises on bad input."""
    if args.episodes < 1:
        raise ConfigError(f"--episodes={args.episodes} is invalid: expected an integer >= 1")
    if args.num_envs < 1:
        raise ConfigError(f"--num-envs={args.num_envs} is invalid: expected an integer >= 1")
    if not 0 <= args.seed < 2**63:
        raise ConfigError(f"--seed={args.seed} is invalid: expected an integer in [0, 2**63)")
    cfg = resolve_config(args)
    if args.controller not in BASELINES and not args.controller.startswith(PAYLOAD_PREFIX) \
            and cfg.escorts.count == 0:
        raise ConfigError("a policy needs at least one escort: --escorts must be >= 1")
    controller, desc = make_controller(args.controller, cfg, args, load_policy)
    return _Prepared(cfg, controller, desc)


def _run(args: argparse.Namespace, prep: _Prepared) -> dict:
    """The episodes of ``args`` run with the prepared controller: :func:`evaluate`'s dict."""
    cfg, controller, desc = prep
    t0 = time.perf_counter()
    records = run_episodes(cfg, controller, args.episodes, args.seed, num_envs=args.num_envs,
                           progress=False if args.no_progress else None, desc=f"escort-eval {args.controller}")
    wall = time.perf_counter() - t0
    result = summarize(records)
    result.update({"controller": desc, "seed": args.seed, "escorts": cfg.escorts.count,
                   "obstacles": cfg.obstacles.count, "wall_time_s": round(wall, 3), "config": to_dict(cfg),
                   "per_episode": per_episode(records)})
    return result


def main(argv: list[str] | None = None, *, load_policy: PolicyLoader | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        prep = _prepare(args, load_policy)
    except ValueError as exc:  # ConfigError and ControllerError included
        print(f"escort-eval: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    result = _run(args, prep)
    if args.json:
        print(json.dumps(result, indent=None))
    else:
        print(f"controller {args.controller}: {result['escorts']} escorts, {result['obstacles']} obstacles, "
              f"seed {args.seed}, {result['wall_time_s']:.1f} s")
        print(summary_table(result))
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
