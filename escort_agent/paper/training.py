"""``escort-paper --train``: the escort-train runs that make the policies the experiments need.

Each trainable :class:`~escort_agent.paper.models.ModelSpec` has its escort-train arguments; the
run goes to ``DIR/train/<name>`` and its ``policy_best.pt`` (chosen on the in-training
evaluation seed 1, never on the published seed 2) and the critic beside it are copied into the
models directory under the spec's file name. Every command is written to
``DIR/train/commands.json`` before it starts (the record of how the shipped files were made).
"""

from __future__ import annotations

import json
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path

from .models import MODELS, ModelSet, critic_file


def trainable(names: list[str] | None = None) -> list[str]:
    return [n for n, m in MODELS.items() if m.train_args and (names is None or n in names)]


def command(name: str, out_dir: Path, extra: list[str] | None = None) -> list[str]:
    exe = Path(sys.executable).with_name("escort-train")
    return [str(exe) if exe.exists() else "escort-train", *MODELS[name].train_args, *(extra or []),
            "--out", str(out_dir / "train" / name), "--no-progress"]


def train(names: list[str], models: ModelSet, out_dir: Path, *, dry_run: bool = False,
          extra: list[str] | None = None, log=print) -> int:
    """Run the trainings one after the other; returns 0, or the first failing exit code."""
    record_path = out_dir / "train" / "commands.json"
    record = json.loads(record_path.read_text()) if record_path.is_file() else []
    for name in names:
        cmd = command(name, out_dir, extra)
        log(f"escort-paper: train {name}: {shlex.join(cmd)}")
        if dry_run:
            continue
        record_path.parent.mkdir(parents=True, exist_ok=True)
        record.append({"name": name, "command": shlex.join(cmd), "started": time.strftime("%Y-%m-%dT%H:%M:%S")})
        record_path.write_text(json.dumps(record, indent=2))
        t0 = time.perf_counter()
        rc = subprocess.call(cmd)
        record[-1].update({"exit_code": rc, "wall_s": round(time.perf_counter() - t0, 1)})
        record_path.write_text(json.dumps(record, indent=2))
        if rc != 0:
            log(f"escort-paper: training {name} failed (exit code {rc})")
            return rc
        run = out_dir / "train" / name
        src = run / "policy_best.pt" if (run / "policy_best.pt").is_file() else run / "policy.pt"
        dst = models.path(name)
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, dst)
        if critic_file(src).is_file():
            shutil.copyfile(critic_file(src), critic_file(dst))
        record[-1]["shipped"] = {"from": str(src), "to": str(dst)}
        record_path.write_text(json.dumps(record, indent=2))
        log(f"escort-paper: {name}: {src} -> {dst}")
    return 0
