"""Figures of the paper's experiments (matplotlib, Agg), one function per figure; each returns
the paths it wrote. Inputs are the experiments' ``results.json`` entries."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _style(label: str) -> dict:
    """Team size k keeps its colour (static k dashed squares, DRL k solid circles)."""
    k = label.split()[-1]
    if label.startswith("DRL"):
        return {"marker": "o", "ls": "-", "color": f"C{int(k) - 1}"}
    if label.startswith("static"):
        return {"marker": "s", "ls": "--", "alpha": 0.8, "color": f"C{int(k) - 1}"}
    colour = {"(none)": "k", "(payload_drl)": "C5", "(payload_sf)": "C7"}.get(k, "C9")
    return {"marker": "^", "ls": ":", "color": colour}


def _band(ax, xs, ci, **kw):
    ci = np.asarray(ci, np.float64)
    if ci.size:
        ax.fill_between(xs, ci[:, 0], ci[:, 1], alpha=0.08, **kw)


def density_figures(entry: dict, out_dir: Path) -> list[Path]:
    series = entry["series"]
    groups = {"a": [k for k in series if not k.startswith(("static", "interceptor"))],
              "b": [k for k in series if k.startswith(("static", "DRL"))]}
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.4), sharey=True)
    for ax, (tag, labels) in zip(axes, groups.items()):
        for label in labels:
            pts = series[label]
            if not pts:
                continue
            xs = [p["obstacles"] for p in pts]
            line, = ax.plot(xs, [100 * p["success"] for p in pts], label=label, **_style(label))
            _band(ax, xs, [[100 * p["success_ci"][0], 100 * p["success_ci"][1]] for p in pts], color=line.get_color())
        ax.set(xlabel="obstacles", title={"a": "(a) payload alone vs DRL escorts", "b": "(b) static vs DRL escorts"}[tag])
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    axes[0].set_ylabel("success rate (%), 95% CI")
    p1 = _save(fig, out_dir / "density_success.png")
    fig, ax = plt.subplots(figsize=(6.5, 4.4))
    for label in groups["b"]:
        pts = series[label]
        if pts:
            xs = [p["obstacles"] for p in pts]
            line, = ax.plot(xs, [p["breach"] for p in pts], label=label, **_style(label))
            _band(ax, xs, [p["breach_ci"] for p in pts], color=line.get_color())
    ax.set(xlabel="obstacles", ylabel="cordon breach time (% of steps)", title="(c) cordon breach time")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    return [p1, _save(fig, out_dir / "density_breach.png")]


def ratio_figure(series: list[dict], xkey: str, xlabel: str, title: str, paper_value: float, paper_x: float,
                 path: Path, claim_is_floor: bool = False) -> list[Path]:
    if not series:
        return []
    fig, ax = plt.subplots(figsize=(6, 4))
    xs = [p[xkey] for p in series]
    ax.plot(xs, [p["ratio"] for p in series], "-o", label="ours (3 DRL escorts)")
    _band(ax, xs, [p["ratio_ci"] for p in series])
    ax.plot([paper_x], [paper_value], "k*", ms=12, label=("paper: > %.2f" if claim_is_floor else "paper: %.2f") % paper_value)
    ax.axhline(1.0, color="grey", lw=0.8)
    ax.set(xlabel=xlabel, ylabel="success ratio to the undisturbed run", title=title, ylim=(0, 1.3))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return [_save(fig, path)]


def sigma_figure(series: dict, path: Path) -> list[Path]:
    if not series:
        return []
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for label, pts in series.items():
        xs = [p["sigma"] for p in pts]
        line, = ax[0].plot(xs, [100 * p["success"] for p in pts], "-o", label=label)
        _band(ax[0], xs, [[100 * p["success_ci"][0], 100 * p["success_ci"][1]] for p in pts], color=line.get_color())
        ax[1].plot(xs, [p["breach"] for p in pts], "-o", label=label)
    for a in ax:
        a.axvline(1.0, color="grey", ls=":", lw=1)
        a.set(xlabel="σ = obstacles.potential_range (m)")
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    ax[0].set(ylabel="success rate (%)", title="success, 50 obstacles")
    ax[1].set(ylabel="cordon breach time (%)", title="breach time, 50 obstacles")
    return [_save(fig, path)]


def no_cordon_figure(series: list[dict], path: Path) -> list[Path]:
    if not series:
        return []
    xs = [p["obstacles"] for p in series]
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    ax[0].plot(xs, [100 * p["success_standard"] for p in series], "-o", label="standard")
    ax[0].plot(xs, [100 * p["success_nocordon"] for p in series], "-s", label="no cordon term")
    ax[0].set(ylabel="success rate (%)", title="(c) success, 3 escorts")
    ax[1].plot(xs, [p["breach_standard"] for p in series], "-o", label="standard")
    ax[1].plot(xs, [p["breach_nocordon"] for p in series], "-s", label="no cordon term")
    ax[1].plot(xs, [p["breach_none"] for p in series], ":^", label="payload alone")
    ax[1].set(ylabel="cordon breach time (%)", title="(d) breach time, 3 escorts")
    for a in ax:
        a.set(xlabel="obstacles")
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    return [_save(fig, path)]


def loss_gain_figure(entry: dict, loss: int, gain: int, path: Path) -> list[Path]:
    series = entry.get("series") or {}
    if not series or not all(c.get("n", 0) for kind in series.values() for c in kind.values()):
        return []
    labels = {"cordon": "mean cordon reward per step", "gap": "largest angular gap between escorts (deg)"}
    fig, axes = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    for ax, (kind, curves) in zip(axes, series.items()):
        for name, c in curves.items():
            m, e = np.asarray(c["mean"], np.float64), np.asarray(c["sem"], np.float64)
            t = np.arange(len(m))
            line, = ax.plot(t, m, lw=1.2, label=f"{name} ({c['n']} successful runs)")
            ax.fill_between(t, m - 1.96 * e, m + 1.96 * e, alpha=0.15, color=line.get_color())
        for x in (loss, gain):
            ax.axvline(x, color="k", ls=":", lw=1)
        ax.set(ylabel=labels.get(kind, kind))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[0].set(title="Escort loss and gain (variable-team policy, 90 obstacles)")
    axes[-1].set(xlabel="step (0.2 s)")
    return [_save(fig, path)]


def value_map_figure(entry: dict, path: Path) -> list[Path]:
    maps = {k: m for k, m in (entry.get("maps") or {}).items() if "values" in m and m["values"]}
    scene = entry.get("scene")
    if not maps or scene is None:
        return []
    from .models import NO_CORDON, TWIN

    titles = {TWIN: "(a) standard reward", NO_CORDON: "(b) without the cordon term"}
    fig, axes = plt.subplots(1, len(maps), figsize=(5.2 * len(maps), 4.6), squeeze=False)
    for ax, (name, m) in zip(axes[0], maps.items()):
        off = np.asarray(m["offsets"])
        v = np.array([[np.nan if x is None else x for x in r] for r in m["values"]], np.float64)
        h = (off[1] - off[0]) / 2 if len(off) > 1 else 0.5
        cmap = plt.get_cmap("viridis").with_extremes(bad="0.85")  # grey: where the escort would collide
        im = ax.imshow(v, origin="lower", extent=(off[0] - h, off[-1] + h, off[0] - h, off[-1] + h), cmap=cmap)
        fig.colorbar(im, ax=ax, shrink=0.85, label="V (critic)")
        circ = lambda xy, r, **kw: ax.add_patch(plt.Circle(xy, r, fill=False, **kw))  # noqa: E731
        circ((0, 0), scene["payload_radius"], color="k", lw=1.5)
        circ((0, 0), scene["cordon_radius"], color="w", ls="--", lw=1)
        for xy in scene["escorts"]:
            circ(xy, scene["escort_radius"], color="k", lw=1.2)
            circ(xy, scene["lidar_range"], color="w", ls=":", lw=0.6)
        for xy in scene["obstacles"]:
            if max(abs(xy[0]), abs(xy[1])) < off[-1] + 1:
                circ(xy, scene["obstacle_radius"], color="0.3", lw=1)
        d = scene["payload_dir"]
        ax.arrow(0, 0, 1.5 * d[0], 1.5 * d[1], width=0.05, color="orange")
        ax.set(xlim=(off[0] - h, off[-1] + h), ylim=(off[0] - h, off[-1] + h), xlabel="x - payload (m)",
               ylabel="y - payload (m)", title=titles.get(name, name))
    return [_save(fig, path)]
