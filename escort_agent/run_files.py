"""What an escort-train run writes into its ``--out`` folder: exports (TorchScript actor + critic),
``checkpoint.pt`` (atomic, for ``--resume``), ``evals.jsonl`` and TensorBoard scalars."""

from __future__ import annotations

import dataclasses
import json
import os
import sys
from pathlib import Path
from typing import Any, Optional

import numpy as np

from escort_sim.config import SimConfig, to_dict

from .train_config import TrainConfig

__all__ = ["export", "save_checkpoint", "record_eval", "tensorboard", "log_update"]


def export(model, path: Path, sim: SimConfig, tc: TrainConfig, step: int, ret_norm,
           extra: Optional[dict[str, Any]] = None) -> None:
    """The TorchScript actor at ``path`` and the critic beside it (``*.critic.pt``, for value maps)."""
    from .critic import critic_path, save_critic
    from .export import export_policy

    export_policy(model, path, cfg=sim, arch=tc.arch, trained=True, train_steps=step, extra=extra)
    save_critic(model, critic_path(path), ret_norm=ret_norm,
                meta={"train_steps": step, "sim": to_dict(sim), "train": dataclasses.asdict(tc), **(extra or {})})


def save_checkpoint(path: Path, model, opt, run, gen, ret_norm, ref, wall: float) -> None:
    """Everything ``--resume`` needs: weights, optimizer, counters of ``run`` (``train.RunState``),
    the RNG, the return normaliser and the KL reference (``train.Reference`` or None)."""
    import torch

    tmp = path.with_name(path.name + ".tmp")
    torch.save({"model": model.state_dict(), "opt": opt.state_dict(), "global_step": run.global_step,
                "update": run.update, "gen": gen.get_state(), "wall": wall, "evals": run.evals,
                "init_report": run.init_report,
                "ret_norm": None if ret_norm is None else ret_norm.state_dict(),
                "ref": None if ref is None else ref.state_dict()}, tmp)
    os.replace(tmp, path)


def record_eval(stats: dict, step: int, wall: float, out: Path, writer) -> dict:
    """One line of ``evals.jsonl`` (returned), its TensorBoard scalars and a line on stderr."""
    row = {"samples": step, "wall_s": round(wall, 1), **{k: stats[k] for k in (
        "success_rate", "success_ci95", "breach_time_mean", "collision_rate", "timeout_rate", "episodes",
        "return_mean")}}
    with open(out / "evals.jsonl", "a", encoding="utf-8") as fh:
        fh.write(json.dumps(row) + "\n")
    if writer is not None:
        writer.add_scalar("eval/success", stats["success_rate"], step)
        writer.add_scalar("eval/breach_time", stats["breach_time_mean"], step)
        writer.add_scalar("eval/wall_s", wall, step)
    print(f"escort-train: eval @ {step} samples, {wall:.0f} s: success {stats['success_rate']:.3f} "
          f"breach {stats['breach_time_mean']:.1f}%", file=sys.stderr)
    return row


def tensorboard(out: Path):
    """A SummaryWriter on ``out/tb``, or None (with a line on stderr) when TensorBoard is missing."""
    try:
        from torch.utils.tensorboard import SummaryWriter

        return SummaryWriter(str(out / "tb"))
    except Exception as exc:  # pragma: no cover - tensorboard missing
        print(f"escort-train: TensorBoard logging disabled ({exc})", file=sys.stderr)
        return None


def log_update(writer, step: int, stats: dict, recent: list, model, opt, perf: dict) -> None:
    """One update's scalars: losses and diagnostics, timings, log std, learning rates, and the
    recent training episodes' success, return, breach time and length."""
    for k, v in stats.items():
        writer.add_scalar(f"loss/{k}", v, step)
    for k, v in perf.items():
        writer.add_scalar(f"perf/{k}", v, step)
    writer.add_scalar("policy/log_std", float(model.clamped_log_std().detach().mean()), step)
    writer.add_scalar("policy/lr_actor", opt.param_groups[0]["lr"], step)
    writer.add_scalar("policy/lr_critic", opt.param_groups[1]["lr"], step)
    if recent:
        writer.add_scalar("train/success", float(np.mean([r.success for r in recent])), step)
        writer.add_scalar("train/return", float(np.mean([r.return_ for r in recent])), step)
        writer.add_scalar("train/breach_time", float(np.mean([r.breach_time for r in recent])), step)
        writer.add_scalar("train/length", float(np.mean([r.length for r in recent])), step)
