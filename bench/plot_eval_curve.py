"""Success rate of exported checkpoints against the samples they were trained on, from
``escort-eval --json`` results (one curve per labelled group, Wilson 95% bands).

    .venv/bin/python bench/plot_eval_curve.py "seed 1002=runs/eval/ft5m_s1002_e*.s2.n2000.json" \
        "seed 1003=runs/eval/ft5m_s1003_e*.s2.n2000.json" --ref "distilled start=models/escorts3_obs50_distilled.eval.json" \
        --title "..." --out docs/img/heldout_curve.png

A group's x values are the ``train_steps`` in each result's policy metadata; every result of a
figure must be the same task, seed and episode count (they are then curves over the same
episodes). ``--ref NAME=JSON`` draws a result as a horizontal line (a baseline, a start point).
Bad input (no files, mixed tasks, a result without a trained policy) exits with code 2.
"""

from __future__ import annotations

import argparse
import glob
import json
import sys
from pathlib import Path

class PlotError(ValueError):
    """Bad input (exit code 2)."""


def _task(res: dict) -> tuple:
    return res.get("escorts"), res.get("obstacles"), res.get("seed"), res.get("episodes")


def load_group(spec: str) -> tuple[str, list[tuple[int, dict]]]:
    name, sep, pattern = spec.partition("=")
    if not sep or not name or not pattern:
        raise PlotError(f"{spec!r} is invalid: expected NAME=GLOB")
    files = sorted(glob.glob(pattern))
    if not files:
        raise PlotError(f"{name}: no files match {pattern!r}")
    points = []
    for f in files:
        res = json.loads(Path(f).read_text())
        steps = (res.get("controller", {}).get("meta", {}) or {}).get("train_steps")
        if not isinstance(steps, int):
            raise PlotError(f"{f}: not the result of a trained policy (no controller.meta.train_steps)")
        points.append((steps, res))
    return name, sorted(points, key=lambda p: p[0])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("groups", nargs="+", metavar="NAME=GLOB")
    ap.add_argument("--ref", action="append", default=[], metavar="NAME=JSON")
    ap.add_argument("--title", default=None)
    ap.add_argument("--out", required=True, type=Path)
    args = ap.parse_args(argv)
    try:
        groups = [load_group(g) for g in args.groups]
        refs = []
        for r in args.ref:
            name, sep, path = r.partition("=")
            if not sep or not Path(path).is_file():
                raise PlotError(f"--ref {r!r} is invalid: expected NAME=JSON of an existing file")
            refs.append((name, json.loads(Path(path).read_text())))
        tasks = {_task(res) for _, pts in groups for _, res in pts} | {_task(res) for _, res in refs}
        if len(tasks) != 1:
            raise PlotError(f"the results are not one task (escorts, obstacles, seed, episodes): {sorted(map(str, tasks))}")
    except (PlotError, OSError, ValueError) as exc:
        print(f"plot_eval_curve: error: {exc}", file=sys.stderr)
        return 2
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    escorts, obstacles, seed, episodes = tasks.pop()
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for name, pts in groups:
        xs = [s / 1e6 for s, _ in pts]
        ys = [100 * r["success_rate"] for _, r in pts]
        ci = [r["success_ci95"] for _, r in pts]  # escort-eval's own Wilson interval
        line, = ax.plot(xs, ys, "o-", label=name)
        ax.fill_between(xs, [100 * lo for lo, _ in ci], [100 * hi for _, hi in ci], color=line.get_color(), alpha=0.2)
    ax.set_xlim(0, max(s for _, pts in groups for s, _ in pts) / 1e6 * 1.05)
    for name, res in refs:
        ax.axhline(100 * res["success_rate"], ls="--", lw=1, color="gray")
        ax.text(0, 100 * res["success_rate"] + 0.3, f" {name} {100 * res['success_rate']:.1f}%",
                fontsize=8, color="gray", va="bottom")
    lo, hi = ax.get_ylim()
    ax.set_ylim(lo, max([hi] + [100 * res["success_rate"] + 1.5 for _, res in refs]))
    ax.set_xlabel("samples trained (M)")
    ax.set_ylabel(f"success, % (seed {seed}, {episodes} episodes, Wilson 95%)")
    ax.set_title(args.title or f"{escorts} escorts, {obstacles} obstacles")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
