"""``escort-paper --train``: the escort-train runs that make the policies the experiments need.

Each trainable :class:`~escort_agent.paper.models.ModelSpec` has its escort-train stages; stage
``i`` runs in ``DIR/train/<name>/s<i>`` and starts from stage ``i-1``'s checkpoint (``--init``);
a spec's ``start`` checkpoint, when present, stands for stages 0 .. ``start_stage`` (the
robust and transformed files start from models/escorts3_obs50.pt; the no-cordon policy fine-tunes
the shipped distilled start models/escorts3_obs50_distilled.pt).
The last stage's ``policy_best.pt`` (chosen on the in-training evaluation seed, never on the
published seed 2; ``policy.pt``, its end, for a spec with ``keep="end"``) and the critic beside
it are copied into the models directory under the spec's file name. Every command is written to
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
    return [n for n, m in MODELS.items() if m.train_stages and (names is None or n in names)]


def commands(name: str, out_dir: Path, extra: list[str] | None = None) -> list[list[str]]:
    """One escort-train argv per stage to run; stage i > 0 starts from stage i-1's checkpoint.
    When the spec's ``start`` checkpoint exists, stages 0 .. ``start_stage`` are not run and the
    next one starts from it."""
    spec = MODELS[name]
    exe = Path(sys.executable).with_name("escort-train")
    runs = [out_dir / "train" / name / f"s{i}" for i in range(len(spec.train_stages))]
    inits = [None, *(run / "checkpoint.pt" for run in runs[:-1])]
    first = 0
    if spec.start_path() is not None and len(runs) > spec.start_stage + 1:
        first = spec.start_stage + 1
        inits[first] = spec.start_path()
    return [[str(exe) if exe.exists() else "escort-train", *spec.train_stages[i], *(extra or []),
             *(["--init", str(inits[i])] if inits[i] is not None else []), "--out", str(runs[i]), "--no-progress"]
            for i in range(first, len(runs))]


def shipped_export(name: str, run: Path) -> Path:
    """The export of ``run`` (the last stage's output) that ships as ``name``'s file: its end for
    ``keep="end"``, else ``policy_best.pt`` (the end when the run wrote no best)."""
    best, end = run / "policy_best.pt", run / "policy.pt"
    return end if MODELS[name].keep == "end" or not best.is_file() else best


def _save(path: Path, record: list) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record, indent=2))


def train(names: list[str], models: ModelSet, out_dir: Path, *, dry_run: bool = False,
          extra: list[str] | None = None, log=print) -> int:
    """Run the trainings one after the other; returns 0, or the first failing exit code."""
    record_path = out_dir / "train" / "commands.json"
    record = json.loads(record_path.read_text()) if record_path.is_file() else []
    for name in names:
        cmds = commands(name, out_dir, extra)
        for cmd in cmds:
            log(f"escort-paper: train {name}: {shlex.join(cmd)}")
            if dry_run:
                continue
            record.append({"name": name, "command": shlex.join(cmd), "started": time.strftime("%Y-%m-%dT%H:%M:%S")})
            _save(record_path, record)
            t0 = time.perf_counter()
            rc = subprocess.call(cmd)
            record[-1].update({"exit_code": rc, "wall_s": round(time.perf_counter() - t0, 1)})
            _save(record_path, record)
            if rc != 0:
                log(f"escort-paper: training {name} failed (exit code {rc})")
                return rc
        if dry_run:
            continue
        src = shipped_export(name, Path(cmds[-1][cmds[-1].index("--out") + 1]))
        dst = models.path(name)
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, dst)
        if critic_file(src).is_file():
            shutil.copyfile(critic_file(src), critic_file(dst))
        record[-1]["shipped"] = {"from": str(src), "to": str(dst)}
        _save(record_path, record)
        log(f"escort-paper: {name}: {src} -> {dst}")
    return 0
