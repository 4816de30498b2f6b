"""Plots for docs/training.md from run directories (TensorBoard events + evals.jsonl).

    .venv/bin/python bench/plot_training.py --arch runs/wall_compact runs/wall_paper \
        --curve runs/e3_o50 --out docs/img

``arch.png``: distillation loss against wall-clock time for runs of different networks trained
side by side with the same recipe (equal wall time). ``learning.png``: held-out success rate
against samples and wall time for one run, with the static formations' rates as reference lines.
``--compare NAME=RUN ... --name finetune`` (``finetune.png``): several runs' held-out success with
95% bands against samples, and their PPO diagnostics from TensorBoard (approx-KL, clip fraction,
explained variance) on the same axis.

    .venv/bin/python bench/plot_training.py --compare decentralised=runs/ft1_dec central=runs/ft2_cen \
        --name finetune --ref "distilled=0.75"
"""

from __future__ import annotations

import argparse
import itertools
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt


def scalars(run: Path, tag: str) -> list[tuple[float, int, float]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    ea = EventAccumulator(str(run / "tb"))
    ea.Reload()
    ev = ea.Scalars(tag)
    t0 = ev[0].wall_time if ev else 0.0
    return [(e.wall_time - t0, e.step, e.value) for e in ev]


def arch_plot(runs: list[Path], out: Path) -> None:
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    for run in runs:
        arch = json.loads((run / "config.json").read_text())["train"]["arch"]
        pts = scalars(run, "loss/bc_loss")
        if not pts:
            continue
        ax[0].plot([p[0] for p in pts], [p[2] for p in pts], "-o", ms=3, label=f"{arch} ({pts[-1][1]:,} samples)")
        ax[1].plot([p[1] for p in pts], [p[2] for p in pts], "-o", ms=3, label=arch)
    ax[0].set(xlabel="wall time (s)", ylabel="distillation loss (MSE, (m/s)^2)", title="Equal wall time")
    ax[1].set(xlabel="samples", ylabel="distillation loss", xscale="log", title="Per sample")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "arch.png", dpi=110)


def curve_plot(run: Path, out: Path, refs: dict[str, float]) -> None:
    evals = [json.loads(x) for x in (run / "evals.jsonl").read_text().splitlines() if x.strip()]
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    for a, key, label in ((ax[0], "samples", "samples"), (ax[1], "wall_s", "wall time (s)")):
        xs = [e[key] for e in evals]
        ys = [100 * e["success_rate"] for e in evals]
        lo = [100 * e["success_ci95"][0] for e in evals]
        hi = [100 * e["success_ci95"][1] for e in evals]
        a.plot(xs, ys, "-o", label="policy (held-out)")
        a.fill_between(xs, lo, hi, alpha=0.2)
        for name, v in refs.items():
            a.axhline(100 * v, ls="--", lw=1, label=name, color="grey" if "3" in name else "black")
        a.set(xlabel=label, ylabel="success rate (%)")
        a.grid(alpha=0.3)
    ax[0].legend(fontsize=8)
    cfg = json.loads((run / "config.json").read_text())
    fig.suptitle(f"{run.name}: {cfg['sim']['escorts']['count']} escorts, {cfg['sim']['obstacles']['count']} obstacles")
    fig.tight_layout()
    fig.savefig(out / "learning.png", dpi=110)


REF_STYLES = ["--", ":", "-."]


def compare_plot(runs: dict[str, Path], out: Path, name: str, refs: dict[str, float]) -> None:
    panels = (("loss/approx_kl", "approx-KL"), ("loss/clipfrac", "clip fraction"),
              ("loss/explained_variance", "explained variance"))
    fig, ax = plt.subplots(1, 1 + len(panels), figsize=(5 + 3.6 * len(panels), 4))
    for label, run in runs.items():
        evals = [json.loads(x) for x in (run / "evals.jsonl").read_text().splitlines() if x.strip()]
        xs = [e["samples"] for e in evals]
        line, = ax[0].plot(xs, [100 * e["success_rate"] for e in evals], "-o", ms=3, label=label)
        ax[0].fill_between(xs, [100 * e["success_ci95"][0] for e in evals],
                           [100 * e["success_ci95"][1] for e in evals], alpha=0.12, color=line.get_color())
        for a, (tag, _) in zip(ax[1:], panels):
            pts = scalars(run, tag)
            a.plot([p[1] for p in pts], [p[2] for p in pts], lw=1, color=line.get_color(), label=label)
    for (rname, v), ls in zip(refs.items(), itertools.cycle(REF_STYLES)):  # one line style per reference
        ax[0].axhline(100 * v, ls=ls, lw=1, color="black", label=rname)
    ax[0].set(xlabel="samples", ylabel="in-training success (%), seed 1, 100 episodes")
    for a, (_, title) in zip(ax[1:], panels):
        a.set(xlabel="samples", title=title)
    for a in ax:
        a.grid(alpha=0.3)
    ax[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / f"{name}.png", dpi=110)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--arch", nargs="*", type=Path, default=[])
    p.add_argument("--curve", type=Path, default=None)
    p.add_argument("--ref", action="append", default=[], metavar="NAME=RATE",
                   help="reference success rate line, e.g. 'static 3=0.02'")
    p.add_argument("--compare", nargs="*", default=[], metavar="NAME=RUN")
    p.add_argument("--name", default="finetune", help="file name of the --compare figure (no extension)")
    p.add_argument("--out", type=Path, default=Path("docs/img"))
    a = p.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    if a.arch:
        arch_plot(a.arch, a.out)
    if a.curve:
        refs = {k: float(v) for k, v in (r.split("=", 1) for r in a.ref)}
        curve_plot(a.curve, a.out, refs)
    if a.compare:
        refs = {k: float(v) for k, v in (r.split("=", 1) for r in a.ref)}
        compare_plot({k: Path(v) for k, v in (c.split("=", 1) for c in a.compare)}, a.out, a.name, refs)


if __name__ == "__main__":
    main()
