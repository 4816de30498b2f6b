"""Success rate against obstacle density (the paper's Fig. 3a/b), as a plot.

    .venv/bin/python bench/density_curve.py [--episodes 100] [--out docs/img/density.png]

For obstacles in {10, 30, 50, 70, 90}: no escorts, static formations and the shipped policies
(whichever exist in models/), 100 held-out episodes each (seed 2: never trained on, never used to
pick a checkpoint). Writes the PNG and a JSON
with every point next to it.

The full set of the paper's experiments (with the payload-DRL baseline and CIs) is
`escort-paper` (docs/results.md).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from escort_sim.baselines import NoEscorts, StaticFormation  # noqa: E402
from escort_sim.config import SimConfig  # noqa: E402
from escort_sim.evaluation import run_episodes  # noqa: E402
from escort_sim.metrics import summarize  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DENSITIES = (10, 30, 50, 70, 90)


def curves(episodes: int, seed: int) -> dict[str, dict]:
    from escort_agent.policy import TorchPolicyController, load_policy

    series: list[tuple[str, int, object]] = [("payload alone, straight line (not the paper's payload DRL)", 0, NoEscorts())]
    series += [(f"static {k}", k, StaticFormation()) for k in (1, 2, 3, 5)]
    for k, f in ((1, "escorts1_obs30.pt"), (2, "escorts2_obs50.pt"), (3, "escorts3_obs50.pt")):
        if (ROOT / "models" / f).is_file():
            series.append((f"DRL {k}", k, TorchPolicyController(load_policy(ROOT / "models" / f))))
    out: dict[str, dict] = {}
    for label, k, ctrl in series:
        pts = []
        for n in DENSITIES:
            cfg = SimConfig().replace(**{"escorts.count": k, "obstacles.count": n})
            s = summarize(run_episodes(cfg, ctrl, episodes, seed, progress=False))
            pts.append({"obstacles": n, "success_rate": s["success_rate"], "success_ci95": s["success_ci95"],
                        "breach_time_mean": s["breach_time_mean"]})
            print(f"{label:12s} N={n:3d}: success {s['success_rate']:.2f}", flush=True)
        out[label] = {"escorts": k, "points": pts}
    return out


def plot(data: dict, path: Path, episodes: int) -> None:
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    for label, d in data.items():
        xs = [p["obstacles"] for p in d["points"]]
        style = "-o" if label.startswith("DRL") else ("--s" if label.startswith("static") else ":^")
        ax[0].plot(xs, [100 * p["success_rate"] for p in d["points"]], style, label=label)
        ax[1].plot(xs, [p["breach_time_mean"] for p in d["points"]], style, label=label)
    ax[0].set(xlabel="obstacles", ylabel="success rate (%)", title=f"Success ({episodes} held-out episodes)")
    ax[1].set(xlabel="obstacles", ylabel="cordon breach time (%)", title="Cordon breach time")
    for a in ax:
        a.grid(alpha=0.3)
    ax[0].legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=2)
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "img" / "density.png")
    a = p.parse_args()
    data = curves(a.episodes, a.seed)
    plot(data, a.out, a.episodes)
    a.out.with_suffix(".json").write_text(json.dumps(data, indent=1) + "\n")
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
