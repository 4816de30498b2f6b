"""Two sets of ``escort-launch`` options side by side: alternated lockstep runs, paired ratios.

    .venv/bin/python bench/ab_launch.py --a=--sim-time --b= [--escorts 3 6] [--rounds 10] [--steps 1500] [--json FILE]

Per round, for each team size in ``--escorts``, one lockstep run with the options of A and one
with those of B (``bench/ros_lockstep.run_launch``: separate processes, the untrained compact
policy, 50 obstacles, LOCALHOST discovery, its own ROS domain), A first in odd rounds and B first
in even ones. Each run gives steps/s and each process's CPU per step (``bench/_cpu_sampler.py``).
Per team size it prints every round's pair and the geometric mean of the B/A ratios of the rate
and of an escort's CPU per step, with a bootstrap 95 % interval over rounds: on a shared machine
whose speed moves by up to 2x within minutes only paired ratios mean something
(docs/performance.md). ``--a`` / ``--b`` are split like a shell command line
(``--b="--sim-time --plain-twist"``); empty means the defaults.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import shlex
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(REPO))

BOOTSTRAP = 10_000


def geo_ratio(pairs: list[tuple[float, float]], seed: int = 0) -> tuple[float, float, float] | None:
    """Geometric mean of b / a over ``pairs`` and its bootstrap 95 % interval over the pairs;
    None without a pair of positive numbers."""
    logs = [math.log(b / a) for a, b in pairs if a and b and a > 0 and b > 0]
    if not logs:
        return None
    rng = random.Random(seed)
    means = sorted(sum(rng.choice(logs) for _ in logs) / len(logs) for _ in range(BOOTSTRAP))
    return (math.exp(sum(logs) / len(logs)), math.exp(means[int(0.025 * BOOTSTRAP)]),
            math.exp(means[int(0.975 * BOOTSTRAP) - 1]))


def summarise(runs: dict, escorts: list[int]) -> list[str]:
    """``runs[k]``: a list of ``{"a": run, "b": run}`` rounds -> report lines."""
    lines = []
    for k in escorts:
        rounds = runs[str(k)]
        rate = [(r["a"]["steps_per_s"], r["b"]["steps_per_s"]) for r in rounds]
        cpu = [((r["a"].get("cpu_us_per_step") or {}).get("escort_mean"),
                (r["b"].get("cpu_us_per_step") or {}).get("escort_mean")) for r in rounds]
        lines.append(f"{k} escorts, steps/s A -> B per round: " + ", ".join(f"{a:.0f}->{b:.0f}" for a, b in rate))
        g = geo_ratio(rate)
        faster = sum(b > a for a, b in rate)
        lines.append(f"  rate B/A x{g[0]:.2f} (95 % {g[1]:.2f}-{g[2]:.2f}), B faster in {faster} of {len(rate)}")
        c = geo_ratio([p for p in cpu if None not in p])
        if c is not None:
            lines.append("  escort CPU a step A -> B: " + ", ".join(f"{a}->{b}" for a, b in cpu)
                         + f"; B/A x{c[0]:.2f} (95 % {c[1]:.2f}-{c[2]:.2f})")
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--a", default="", help="escort-launch options of A (default: none)")
    ap.add_argument("--b", default="", help="escort-launch options of B (default: none)")
    ap.add_argument("--escorts", type=int, nargs="+", default=[3, 6])
    ap.add_argument("--rounds", type=int, default=10)
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--obstacles", type=int, default=50)
    ap.add_argument("--json", help="also write every run here")
    a = ap.parse_args(argv)
    try:
        opts = {"a": tuple(shlex.split(a.a)), "b": tuple(shlex.split(a.b))}
    except ValueError as exc:
        print(f"ab_launch: --a / --b: {exc}", file=sys.stderr)
        return 2
    if opts["a"] == opts["b"]:
        print(f"ab_launch: --a and --b are the same options ({a.a!r}): nothing to compare", file=sys.stderr)
        return 2
    if a.rounds < 1 or a.steps < 1 or a.obstacles < 0 or any(k < 1 for k in a.escorts):
        print("ab_launch: --rounds, --steps and --escorts must be >= 1, --obstacles >= 0", file=sys.stderr)
        return 2
    if a.json and not Path(a.json).resolve().parent.is_dir():
        print(f"ab_launch: --json {a.json!r}: its directory does not exist", file=sys.stderr)
        return 2
    from escort_agent.ros.launcher import build_parser

    for side, o in opts.items():  # a bad option fails here, not after minutes of runs
        try:
            build_parser().parse_args(["--escorts", "1", *o])
        except SystemExit:
            print(f"ab_launch: --{side} {shlex.join(o)!r} is not a set of escort-launch options", file=sys.stderr)
            return 2

    import ros_lockstep as L
    from escort_agent.export import export_untrained
    from escort_sim.config import SimConfig

    runs: dict = {str(k): [] for k in a.escorts}
    print(f"load average {os.getloadavg()[0]:.2f} at the start; A = {a.a!r}, B = {a.b!r}, "
          f"{a.steps} steps a run", flush=True)
    with tempfile.TemporaryDirectory(prefix="escort-ab-launch-") as tmp:
        policy = os.path.join(tmp, "untrained.pt")
        export_untrained(policy, SimConfig().replace(**{"obstacles.count": a.obstacles}), "compact")
        domain = 160 + os.getpid() % 40
        for r in range(a.rounds):
            for k in a.escorts:
                pair = {}
                for side in ("a", "b") if r % 2 == 0 else ("b", "a"):
                    s = L.run_launch(k, "lockstep", a.steps, policy, domain, a.obstacles, None,
                                     timeout=120 + a.steps / 20, launch_extra=opts[side])
                    domain = 160 + (domain - 159) % 40
                    pair[side] = {"steps_per_s": s["steps_per_s"], "cpu_us_per_step": s.get("cpu_us_per_step"),
                                  "latency_ms": s.get("latency_ms"), "step_timeouts": s.get("step_timeouts")}
                runs[str(k)].append(pair)
                print(f"round {r + 1}, {k} escorts: A {pair['a']['steps_per_s']:.0f}, "
                      f"B {pair['b']['steps_per_s']:.0f} steps/s", flush=True)
    lines = summarise(runs, a.escorts)
    print("\n".join(lines))
    print(f"load average {os.getloadavg()[0]:.2f} at the end")
    if a.json:
        with open(a.json, "w", encoding="utf-8") as fh:
            json.dump({"a": a.a, "b": a.b, "steps": a.steps, "obstacles": a.obstacles, "runs": runs,
                       "summary": lines}, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
