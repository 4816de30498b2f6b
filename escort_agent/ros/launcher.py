"""``escort-launch``: the simulator and K escort processes, with prefixed logs and clean stops.

    escort-launch --escorts 3 --obstacles 50 [--mode lockstep|realtime] [--episodes N]
                  [--policy PATH|untrained] [--record run.mcap] [--seed S] [--domain-id D]

Without ``--policy`` every escort runs the shipped policy for the team size from ``models/``
(:func:`default_policy`; the log says which); with none shipped for that size it stops with a
message instead of silently running an untrained network.

Each node is a separate OS process (``python -m escort_sim.ros.sim_node`` and
``python -m escort_agent.ros.agent_node --id k``) in its own process group, with
``PR_SET_PDEATHSIG`` so that even a SIGKILLed launcher leaves no orphans. Every child's
stdout/stderr line is printed with a ``[sim]`` / ``[escort_k]`` prefix.

Stopping: Ctrl-C (SIGINT) or SIGTERM -> SIGINT to every child group, then SIGTERM after
``--grace`` seconds, then SIGKILL. When the simulator finishes its episodes the escorts are
stopped the same way. An escort process that dies does not end the launch: the simulator
suspends it and takes it out of the world, the team goes on, and with ``--respawn`` the launcher
starts it again (``--max-respawns`` times at most), and it rejoins. A child that fails with a
configuration error (status 2) stops everything. Exit status: 0 when no child died unexpectedly;
2 if one failed with a configuration error (bad policy file, parameters); 1 otherwise (a crash,
a signal it was not sent, respawned or not). The simulator's summary table is printed last,
without a prefix.

This launcher exists because the ROS 2 PyPI wheels have no ``ros2 launch``; users with a full
ROS 2 install can also use ``ros_ws/src/escort_bringup/launch/escort.launch.py``.
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from escort_agent.ros.supervisor import Child, Launcher


# ---------------------------------------------------------------- argv construction

def _p(name: str, value) -> list[str]:
    if isinstance(value, bool):
        value = "true" if value else "false"
    return ["-p", f"{name}:={value}"]


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="escort-launch",
        description="Start the escort simulator and K escort nodes (separate processes).")
    ap.add_argument("--escorts", type=int, default=3, help="number of escort processes (ids 0..K-1)")
    ap.add_argument("--obstacles", type=int, default=None, help="obstacles.count (default: config tree)")
    ap.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    ap.add_argument("--rate", type=float, default=None, help="realtime: real-time factor")
    ap.add_argument("--episodes", type=int, default=5, help="episodes to run (0 = forever)")
    ap.add_argument("--policy", default=None,
                    help="TorchScript policy for every escort, or 'untrained' (an exported untrained "
                         "network: the plumbing demo). Default: the shipped policy for the team size "
                         "in models/ (escorts{K}_obs*.pt, else a variable-team escorts{A}-{B}_obs*.pt); "
                         "none shipped -> an error")
    ap.add_argument("--record", default="", help="record the run to this MCAP file")
    ap.add_argument("--seed", type=int, default=None)
    ap.add_argument("--domain-id", type=int, default=None,
                    help="ROS_DOMAIN_ID for every child (default: inherit)")
    ap.add_argument("--localhost", action="store_true",
                    help="ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST for the children")
    ap.add_argument("--params-file", default=None, help="ROS params file passed to every node")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="config override for every node, e.g. --set payload.transform=true")
    ap.add_argument("--plain-twist", action="store_true",
                    help="escorts publish plain Twist on cmd_vel (default: TwistStamped)")
    ap.add_argument("--sim-time", action="store_true",
                    help="escorts run with use_sim_time (subscribe /clock). Off by default: an escort reads "
                         "no clock on its control path (it echoes the scan stamps), and /clock would cost "
                         "each escort a wake-up per step (docs/ros.md, 'Time')")
    ap.add_argument("--no-wait", action="store_true",
                    help="lockstep: start the first episode at once instead of waiting for the team")
    ap.add_argument("--grace", type=float, default=5.0, help="seconds between SIGINT, SIGTERM, SIGKILL")
    ap.add_argument("--respawn", action="store_true",
                    help="restart an escort process that dies (not one that fails with a configuration "
                         "error, status 2); without it the team goes on without the escort")
    ap.add_argument("--max-respawns", type=int, default=5, help="with --respawn: restarts per escort")
    ap.add_argument("--sim-arg", action="append", default=[], metavar="NAME:=VALUE",
                    help="extra ROS parameter for the simulator only")
    return ap


def build_children(args, policy_path: str) -> list[Child]:
    py = sys.executable
    common: list[str] = []
    if args.params_file:
        common += ["--params-file", args.params_file]
    for item in args.set:
        if "=" not in item:
            raise ValueError(f"--set {item!r} is invalid: expected key=value, e.g. obstacles.count=30")
        key, value = item.split("=", 1)
        common += _p(key.strip(), value)
    if args.obstacles is not None:
        common += _p("obstacles.count", args.obstacles)
    common += _p("escorts.count", args.escorts)
    if getattr(args, "max_count", None):
        common += _p("escorts.max_count", args.max_count)

    sim = [py, "-u", "-m", "escort_sim.ros.sim_node", "--ros-args"] + common
    sim += _p("mode", args.mode) + _p("episodes", args.episodes)
    if args.seed is not None:
        sim += _p("seed", args.seed)
    if args.rate is not None:
        sim += _p("rate", args.rate)
    if args.record:
        sim += _p("record", os.path.abspath(args.record))
    if args.mode == "lockstep" and not args.no_wait:
        sim += _p("wait_for_escorts", args.escorts)
    for item in args.sim_arg:
        sim += ["-p", item]
    children = [Child("sim", sim)]
    for k in range(args.escorts):
        argv = [py, "-u", "-m", "escort_agent.ros.agent_node", "--id", str(k), "--policy", policy_path,
                "--ros-args"] + common + _p("stamped", not args.plain_twist)
        if getattr(args, "sim_time", False):
            argv += _p("use_sim_time", True)
        children.append(Child(f"escort_{k}", argv))
    return children


def launch_config(args):
    """The config tree every node of this launch resolves (params file not included)."""
    from escort_sim.config import SimConfig, check_task, parse_set_args, with_overrides

    over: dict = dict(parse_set_args(args.set))
    if args.obstacles is not None:
        over["obstacles.count"] = args.obstacles
    over["escorts.count"] = args.escorts
    base = SimConfig()
    if args.params_file:
        base = _config_from_params_file(args.params_file)
    if args.escorts > base.escorts.max_count and "escorts.max_count" not in over:
        over["escorts.max_count"] = args.escorts
    return check_task(with_overrides(base, over))


def _config_from_params_file(path: str):
    """Config leaves from a ROS params file (``/**`` and ``escort_sim`` sections)."""
    import yaml

    from escort_sim.config import ConfigError, SimConfig, leaf_types, with_overrides

    try:
        with open(path, encoding="utf-8") as fh:
            data = yaml.safe_load(fh) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f"cannot read params file {path!r}: {exc}") from None
    flat: dict = {}

    def walk(d, prefix=""):
        for k, v in d.items():
            if isinstance(v, dict):
                walk(v, f"{prefix}{k}.")
            else:
                flat[f"{prefix}{k}"] = v

    for node_name, section in data.items():
        if node_name in ("/**", "escort_sim", "/escort_sim") and isinstance(section, dict):
            walk(section.get("ros__parameters", {}) or {})
    leaves = leaf_types(SimConfig)
    return with_overrides(SimConfig(), {k: v for k, v in flat.items() if k in leaves})


def _export_untrained(args, tmpdir: str) -> str:
    """One untrained policy for the whole team (exported once, so every escort runs the same net)."""
    from escort_agent.export import export_untrained

    path = os.path.join(tmpdir, "untrained_policy.pt")
    export_untrained(path, launch_config(args), "compact")
    return path


MODELS_DIR = Path(__file__).resolve().parents[2] / "models"
"""The shipped policies (models/README.md)."""
_SHIPPED_NAME = re.compile(r"^escorts(\d+)(?:-(\d+))?_obs(\d+)\.pt$")


@dataclass(frozen=True)
class ShippedPolicy:
    path: Path
    min_escorts: int
    max_escorts: int
    obstacles: int

    def describe(self) -> str:
        team = (f"{self.min_escorts} escorts" if self.min_escorts == self.max_escorts
                else f"teams of {self.min_escorts}-{self.max_escorts} escorts")
        return f"the shipped policy for {team}, trained with {self.obstacles} obstacles"


def shipped_policies(models_dir: Path | None = None) -> list[ShippedPolicy]:
    """The policies in ``models_dir`` (default :data:`MODELS_DIR`) named as shipped ones are."""
    out = []
    for f in sorted(Path(MODELS_DIR if models_dir is None else models_dir).glob("escorts*_obs*.pt")):
        m = _SHIPPED_NAME.match(f.name)
        if m:
            lo = int(m.group(1))
            out.append(ShippedPolicy(f, lo, int(m.group(2) or lo), int(m.group(3))))
    return out


def default_policy(escorts: int, obstacles: int, models_dir: Path | None = None) -> ShippedPolicy | None:
    """The shipped policy for a team of ``escorts``: one trained for exactly that team size
    (``escorts{K}_obs*.pt``), else one trained on variable teams that include it
    (``escorts{A}-{B}_obs*.pt``); among several, the one trained nearest ``obstacles``."""
    shipped = shipped_policies(models_dir)
    exact = [p for p in shipped if p.min_escorts == p.max_escorts == escorts]
    ranged = [p for p in shipped if p.min_escorts <= escorts <= p.max_escorts and p.min_escorts != p.max_escorts]
    pool = exact or ranged
    if not pool:
        return None
    return min(pool, key=lambda p: (abs(p.obstacles - obstacles), p.obstacles))


def _relative(path: Path) -> str:
    try:
        return os.path.relpath(path)
    except ValueError:  # pragma: no cover - another drive
        return str(path)


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from escort_sim.config import ConfigError

    if args.escorts < 0:
        print("escort-launch: error: --escorts must be >= 0", file=sys.stderr)
        return 2
    if args.episodes < 0:
        print("escort-launch: error: --episodes must be >= 0 (0 = forever)", file=sys.stderr)
        return 2
    if args.max_respawns < 0:
        print("escort-launch: error: --max-respawns must be >= 0", file=sys.stderr)
        return 2
    try:
        if args.params_file:
            from escort_sim.ros.params import check_params_file_sections

            check_params_file_sections([args.params_file])
        cfg = launch_config(args)
    except ConfigError as exc:
        print(f"escort-launch: error: {exc}", file=sys.stderr)
        return 2
    if args.policy is None and args.escorts > 0:
        pick = default_policy(args.escorts, cfg.obstacles.count)
        if pick is None:
            have = ", ".join(p.path.name for p in shipped_policies()) or "none"
            print(f"escort-launch: error: no shipped policy for {args.escorts} escorts in {_relative(MODELS_DIR)} "
                  f"(escorts{args.escorts}_obs*.pt; shipped: {have}); pass --policy PATH, or "
                  f"--policy untrained for an untrained network", file=sys.stderr)
            return 2
        args.policy = str(pick.path)
        print(f"[launch] no --policy given: using {_relative(pick.path)} ({pick.describe()})", flush=True)
    elif args.policy is None:
        args.policy = "untrained"  # no escorts: nothing runs a policy

    if args.policy != "untrained" and not os.path.isfile(args.policy):
        print(f"escort-launch: error: policy file {args.policy!r} not found", file=sys.stderr)
        return 2
    if args.policy != "untrained":
        from escort_agent.policy import PolicyError, load_policy

        try:
            load_policy(args.policy, cfg, probe=False)
        except PolicyError as exc:
            print(f"escort-launch: error: {exc}", file=sys.stderr)
            return 2
    from escort_sim.ros.runtime import prepare_environment

    env = prepare_environment(dict(os.environ))  # the children's: ROS variables, DDS profile
    env["PYTHONUNBUFFERED"] = "1"
    if args.domain_id is not None:
        if not 0 <= args.domain_id <= 232:
            print("escort-launch: error: --domain-id must be in 0..232", file=sys.stderr)
            return 2
        env["ROS_DOMAIN_ID"] = str(args.domain_id)
    if args.localhost:
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

    with tempfile.TemporaryDirectory(prefix="escort-launch-") as tmp:
        policy = args.policy
        if policy == "untrained" and args.escorts > 0:
            try:
                policy = _export_untrained(args, tmp)
            except ConfigError as exc:
                print(f"escort-launch: error: {exc}", file=sys.stderr)
                return 2
            print("[launch] policy: UNTRAINED network (exported for this run; the escorts move but "
                  "do not defend -- pass --policy PATH for a trained one)", flush=True)
        else:
            print(f"[launch] policy: {policy}", flush=True)
        from escort_sim.config import SimConfig

        if cfg.escorts.max_count != SimConfig().escorts.max_count:
            args.max_count = cfg.escorts.max_count  # e.g. raised for --escorts 10
        try:
            children = build_children(args, policy)
        except ValueError as exc:
            print(f"escort-launch: error: {exc}", file=sys.stderr)
            return 2
        launcher = Launcher(children, env, grace=args.grace, respawn=args.respawn,
                            max_respawns=args.max_respawns)
        old = {s: signal.signal(s, launcher.request_stop) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            dom = env.get("ROS_DOMAIN_ID", "inherited/0")
            print(f"[launch] mode={args.mode} escorts={args.escorts} episodes={args.episodes or 'forever'} "
                  f"domain={dom}", flush=True)
            return launcher.run()
        finally:
            for s, h in old.items():
                signal.signal(s, h)


if __name__ == "__main__":
    sys.exit(main())
