"""``escort-compare A.json B.json``: two ``escort-eval --json`` results on the same episodes, paired.

    escort-eval --controller models/escorts3_obs50.pt --episodes 200 --seed 2 --json > a.json
    escort-eval --controller models/escorts3_obs50_distilled.pt --episodes 200 --seed 2 --json > b.json
    escort-compare a.json b.json [--json]

Prints how many episodes both, only A, only B and neither got the payload to the goal, the
success difference A - B with Newcombe's paired 95% interval, the exact McNemar p-value and the
mean paired difference of breach time (:mod:`escort_sim.paired`). The two files must be the same
task (config), seed and episodes -- the only case in which episode ``j`` starts from the same
world in both; anything else, a missing file or a file without ``per_episode`` (written before
it existed) exits with code 2 and one line that says which.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .config import flatten_mapping
from .paired import PairedComparison, compare

EXIT_BAD_INPUT = 2


class CompareError(ValueError):
    """Two evaluations that cannot be paired, or a file that is not one."""


def load_eval(path: str) -> dict:
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except OSError as exc:
        raise CompareError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    except json.JSONDecodeError as exc:
        raise CompareError(f"{path}: not JSON ({exc.msg} at line {exc.lineno}); expected escort-eval --json output") from None
    if not isinstance(data, dict) or "per_episode" not in data or "seed" not in data or "config" not in data:
        raise CompareError(f"{path}: no per_episode, seed or config: expected the output of escort-eval --json "
                           f"(files written before per_episode existed must be re-run)")
    pe = data["per_episode"]
    if not isinstance(pe, dict) or not isinstance(data["config"], dict):
        raise CompareError(f"{path}: per_episode and config must be JSON objects (escort-eval --json output)")
    n = len(pe.get("episode_id", []))
    if n == 0 or any(len(pe.get(k, [])) != n for k in ("outcome", "breach_time")):
        raise CompareError(f"{path}: per_episode columns are empty or of different lengths")
    return data


def pair(a: dict, b: dict, name_a: str, name_b: str) -> PairedComparison:
    """The paired comparison, after checking that ``a`` and ``b`` ran the same episodes."""
    if a["seed"] != b["seed"]:
        raise CompareError(f"not paired: {name_a} has seed {a['seed']}, {name_b} seed {b['seed']}")
    ia, ib = a["per_episode"]["episode_id"], b["per_episode"]["episode_id"]
    if ia != ib:
        raise CompareError(f"not paired: {name_a} has {len(ia)} episodes, {name_b} {len(ib)} "
                           f"(or other episode ids): evaluate both with the same --episodes")
    fa, fb = flatten_mapping(a["config"]), flatten_mapping(b["config"])
    diff = sorted(k for k in set(fa) | set(fb) if fa.get(k) != fb.get(k))
    if diff:
        k = diff[0]
        raise CompareError(f"not paired: the tasks differ ({len(diff)} config keys, first {k}: "
                           f"{fa.get(k)!r} in {name_a}, {fb.get(k)!r} in {name_b})")
    sa = [o == "goal" for o in a["per_episode"]["outcome"]]
    sb = [o == "goal" for o in b["per_episode"]["outcome"]]
    return compare(sa, sb, a["per_episode"]["breach_time"], b["per_episode"]["breach_time"])


def load_pair(path_a: str, path_b: str) -> tuple[dict, dict, PairedComparison]:
    """Both files and their paired comparison; CompareError for anything that is not a pair."""
    a, b = load_eval(path_a), load_eval(path_b)
    return a, b, pair(a, b, path_a, path_b)


def _p_text(p: float) -> str:
    """``= 0.0005``; a p-value below the smallest float (it underflows to 0.0) reads ``< 1e-300``."""
    return "< 1e-300" if p == 0.0 else f"= {p:.3g}"


def report(c: PairedComparison, name_a: str, name_b: str, seed: int) -> str:
    lo, hi = c.diff_ci95
    blo, bhi = c.breach_diff_ci95
    return "\n".join([
        f"A: {name_a}  success {100 * c.success_a:.1f}%",
        f"B: {name_b}  success {100 * c.success_b:.1f}%",
        f"paired episodes: {c.n} (seed {seed})",
        f"  both succeeded {c.both}, only A {c.only_a}, only B {c.only_b}, neither {c.neither}",
        f"success A - B:     {100 * c.diff:+.1f} pp  (95% CI {100 * lo:+.1f} to {100 * hi:+.1f}, Newcombe paired)"
        f"  exact McNemar p {_p_text(c.p_value)}",
        f"breach time A - B: {c.breach_diff:+.2f} pp  (95% CI {blo:+.2f} to {bhi:+.2f}, paired mean)",
    ])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="escort-compare", description=__doc__.split("\n")[0])
    p.add_argument("a", help="escort-eval --json output of controller A")
    p.add_argument("b", help="escort-eval --json output of controller B (same task, seed, episodes)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the report")
    args = p.parse_args(argv)
    try:
        a, _, c = load_pair(args.a, args.b)
    except CompareError as exc:
        print(f"escort-compare: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if args.json:
        print(json.dumps({"a": args.a, "b": args.b, "seed": a["seed"], **c.to_dict()}))
    else:
        print(report(c, args.a, args.b, a["seed"]))
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
