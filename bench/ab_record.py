"""The recording's cost in the 3-escort lockstep, for two checkouts side by side in one run.

    git worktree add /tmp/escort-base <before> --detach        # the "before" tree, once
    .venv/bin/python bench/ab_record.py /tmp/escort-base [--rounds 3] [--steps 1500] [--json FILE]

Per round and per checkout (their order alternates between rounds, and so does plain/recording
within a checkout), one plain and one ``record:=PATH`` lockstep run through that checkout's
``escort-launch`` (``bench/ros_lockstep.run_launch`` with the checkout as working directory:
each imports its own code; the same untrained compact policy file for all). Prints every run's
steps/s, each pair's recording-vs-plain change, and per checkout the median change and how many
pairs are within 10 %. The BASE checkout needs a warm numba cache (``python -m
escort_sim.warmup`` there) or its first run compiles.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(REPO))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("base", help="the other checkout (with .venv-compatible code)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--escorts", type=int, default=3)
    ap.add_argument("--json", help="also write the runs here")
    a = ap.parse_args(argv)
    base = Path(a.base).resolve()
    if not (base / "escort_sim").is_dir():
        print(f"ab_record: {a.base!r} is not a checkout of this project (no escort_sim/)", file=sys.stderr)
        return 2
    if a.rounds < 1 or a.steps < 1 or a.escorts < 1:
        print("ab_record: --rounds, --steps and --escorts must be >= 1", file=sys.stderr)
        return 2
    if a.json and not Path(a.json).resolve().parent.is_dir():
        print(f"ab_record: --json {a.json!r}: its directory does not exist", file=sys.stderr)
        return 2

    import ros_lockstep as L
    from escort_agent.export import export_untrained
    from escort_sim.config import SimConfig

    builds = {"base": str(base), "this": str(REPO)}
    runs = {b: {"plain": [], "record": []} for b in builds}
    with tempfile.TemporaryDirectory(prefix="escort-ab-record-") as tmp:
        policy = os.path.join(tmp, "untrained.pt")
        export_untrained(policy, SimConfig().replace(**{"obstacles.count": 50}), "compact")
        domain = 150
        print(f"load average {os.getloadavg()[0]:.2f} at the start; {a.escorts} escorts, {a.steps} steps a run",
              flush=True)
        for r in range(a.rounds):
            for b in (list(builds) if r % 2 == 0 else list(builds)[::-1]):
                for rec in ((False, True) if r % 2 == 0 else (True, False)):
                    L.ROOT = builds[b]
                    domain = 150 + (domain - 149) % 80
                    s = L.run_launch(a.escorts, "lockstep", a.steps, policy, domain, 50, None,
                                     timeout=120 + a.steps / 20, record=rec)
                    runs[b]["record" if rec else "plain"].append(s["steps_per_s"])
                    wait = (s.get("recording") or {}).get("flush_wait_s")
                    print(f"round {r + 1} {b:4s} {'record' if rec else 'plain ':6s} {s['steps_per_s']:6.0f} steps/s "
                          f"(load {os.getloadavg()[0]:.2f})" + (f", {wait} s waited for flushes" if wait else ""),
                          flush=True)
    out = {"args": {k: v for k, v in vars(a).items()}, "runs": runs, "summary": {}}
    for b in builds:
        p, q = runs[b]["plain"], runs[b]["record"]
        changes = [100 * (y / x - 1) for x, y in zip(p, q)]
        within = sum(c >= -10 for c in changes)
        out["summary"][b] = {"changes_pct": changes, "median_change_pct": statistics.median(changes),
                             "within_10pct": within}
        print(f"{b}: recording vs plain per pair {', '.join(f'{c:+.1f}' for c in changes)} % "
              f"(median {statistics.median(changes):+.1f} %); {within} of {len(changes)} within 10 %")
    print(f"load average {os.getloadavg()[0]:.2f} at the end")
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
