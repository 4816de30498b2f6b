"""Success against cordon breach time for several controllers on the same episodes.

    .venv/bin/python bench/plot_tradeoff.py LABEL=A.json LABEL=B.json ... --out PNG [--ref LABEL]

Each file is an ``escort-eval --json`` output of the same task, seed and episodes (what
``escort-compare`` pairs; checked against the first file). Every controller is one point: its
success rate with the Wilson 95% interval (vertical bar) against its mean breach time with a
95% interval of the per-episode mean (horizontal bar), labelled with its mean team return (the
undiscounted return of the standard reward). The picture says what the tables in
docs/training.md say row by row: where PPO moves a policy along the reward's success-cordon
trade-off rather than up. ``--ref LABEL`` also prints each controller's paired differences
against that one (``escort-compare``'s numbers).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import NamedTuple

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


class Point(NamedTuple):
    label: str
    path: str
    success: float
    success_ci: tuple[float, float]
    breach: float
    breach_ci: tuple[float, float]
    ret: float
    n: int


def parse_items(items: list[str]) -> list[tuple[str, str]]:
    """``LABEL=PATH`` pairs; ValueError naming the item that is not one."""
    out = []
    for item in items:
        label, sep, path = item.partition("=")
        if not sep or not label or not path:
            raise ValueError(f"{item!r} is invalid: expected LABEL=PATH (an escort-eval --json file)")
        out.append((label, path))
    labels = [label for label, _ in out]
    dup = sorted({x for x in labels if labels.count(x) > 1})
    if dup:
        raise ValueError(f"labels must be unique, repeated: {', '.join(dup)}")
    return out


def point(label: str, path: str, data: dict) -> Point:
    from escort_sim.metrics import mean_ci, wilson_interval

    per = data["per_episode"]
    ok = np.array([o == "goal" for o in per["outcome"]], bool)
    ret = np.asarray(per.get("return", [np.nan]), np.float64)  # files older than the return column: nan
    n = int(ok.size)
    breach, b_lo, b_hi = mean_ci(per["breach_time"])
    lo, hi = wilson_interval(int(ok.sum()), n)
    return Point(label, path, float(ok.mean()), (float(lo), float(hi)), breach, (b_lo, b_hi), float(ret.mean()), n)


def main(argv: list[str] | None = None) -> int:
    from escort_sim.compare_cli import CompareError, load_eval, pair

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("items", nargs="+", metavar="LABEL=FILE", help="escort-eval --json outputs, same episodes")
    ap.add_argument("--out", required=True, help="PNG to write")
    ap.add_argument("--ref", default=None, help="print paired differences against this label")
    ap.add_argument("--title", default=None)
    args = ap.parse_args(argv)
    try:
        items = parse_items(args.items)
        if args.ref is not None and args.ref not in [label for label, _ in items]:
            raise ValueError(f"--ref {args.ref!r} is not one of the labels")
        out = Path(args.out)
        if out.suffix.lower() != ".png":
            raise ValueError(f"--out {args.out!r} is invalid: expected a .png path")
        if not out.parent.is_dir():
            raise ValueError(f"--out {args.out!r}: the folder {str(out.parent)!r} does not exist")
        datas = [load_eval(path) for _, path in items]
        for (label, path), data in zip(items[1:], datas[1:]):
            pair(datas[0], data, items[0][1], path)  # same task, seed and episodes, or CompareError
    except (ValueError, CompareError) as exc:
        print(f"plot_tradeoff: error: {exc}", file=sys.stderr)
        return 2
    points = [point(label, path, d) for (label, path), d in zip(items, datas)]

    if args.ref is not None:
        ref = datas[[label for label, _ in items].index(args.ref)]
        for (label, path), d in zip(items, datas):
            if label == args.ref:
                continue
            c = pair(d, ref, path, args.ref)
            lo, hi = c.diff_ci95
            print(f"{label} - {args.ref}: success {100 * c.diff:+.1f} pp ({100 * lo:+.1f} to {100 * hi:+.1f}), "
                  f"McNemar p {c.p_value:.2g}; breach {c.breach_diff:+.2f} pp")
    for p in points:
        print(f"{p.label}: success {100 * p.success:.2f}% ({100 * p.success_ci[0]:.2f}-{100 * p.success_ci[1]:.2f}), "
              f"breach {p.breach:.2f}%, return {p.ret:.3f}, {p.n} episodes")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 5.0))
    for i, p in enumerate(points):
        y = 100 * p.success
        ax.errorbar([p.breach], [y],
                    yerr=[[y - 100 * p.success_ci[0]], [100 * p.success_ci[1] - y]],
                    xerr=[[p.breach - p.breach_ci[0]], [p.breach_ci[1] - p.breach]],
                    fmt="o", color=f"C{i % 10}", capsize=3, label=f"{p.label} (return {p.ret:.2f})" if np.isfinite(p.ret) else p.label)
    ax.set_xlabel("mean cordon breach time (% of the episode), 95% interval; lower = tighter cordon")
    ax.set_ylabel("success (%), Wilson 95% interval")
    d0 = datas[0]
    ax.set_title(args.title or f"{d0['escorts']} escorts, {d0['obstacles']} obstacles: "
                 f"{points[0].n} episodes of seed {d0['seed']}", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
