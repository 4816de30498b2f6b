"""Running success rate of two controllers over the same episodes, with Wilson 95% bands.

    .venv/bin/python bench/plot_paired.py A.json B.json [--label-a NAME] [--label-b NAME] --out PNG

A.json and B.json are ``escort-eval --json`` outputs of the same task, seed and episodes (what
``escort-compare`` pairs). The figure shows how far apart two policies can look after the first
200 episodes and where they end; the title carries ``escort-compare``'s paired verdict.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def main(argv=None) -> int:
    from escort_sim.compare_cli import CompareError, load_pair
    from escort_sim.metrics import wilson_interval

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("--label-a", default=None)
    ap.add_argument("--label-b", default=None)
    ap.add_argument("--mark", type=int, default=200, help="draw a line at this episode count")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    try:
        a, b, c = load_pair(args.a, args.b)
    except CompareError as exc:
        print(f"plot_paired: error: {exc}", file=sys.stderr)
        return 2
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    for data, label, color in ((a, args.label_a or args.a, "tab:blue"), (b, args.label_b or args.b, "tab:orange")):
        s = np.array([o == "goal" for o in data["per_episode"]["outcome"]], float)
        n = np.arange(1, s.size + 1)
        k = np.cumsum(s)
        lo_hi = np.array([wilson_interval(int(x), int(m)) for x, m in zip(k, n)])
        ax.plot(n, 100 * k / n, color=color, label=f"{label}: {100 * s.mean():.1f}% at {s.size}")
        ax.fill_between(n, 100 * lo_hi[:, 0], 100 * lo_hi[:, 1], color=color, alpha=0.15, linewidth=0)
    ax.axvline(args.mark, color="grey", linestyle=":", linewidth=1)
    ax.set_xscale("log")
    ax.set_xlabel(f"episodes evaluated (seed {a['seed']}, log scale)")
    ax.set_ylabel("success so far (%), Wilson 95% band")
    lo, hi = c.diff_ci95
    ax.set_title(f"paired: A - B = {100 * c.diff:+.1f} pp ({100 * lo:+.1f} to {100 * hi:+.1f}), "
                 f"McNemar p = {c.p_value:.2g}; only A {c.only_a}, only B {c.only_b}", fontsize=9)
    ax.set_ylim(40, 100)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
