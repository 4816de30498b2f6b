"""Plan, check, run and cache the tasks of the selected experiments, then analyse them.

1. :func:`plan` collects the tasks of every selected experiment, once each (experiments share
   points: the density curves feed ``payload_drl`` and ``payload_sf``).
2. :func:`check_models` validates every present policy for the team sizes it will run at,
   before any work (bad input -> :class:`~escort_agent.paper.models.PaperInputError`); tasks
   whose policy is missing are set aside with the message saying how to make it.
3. :func:`run_tasks` runs what is not cached (``DIR/points/<label>-<hash>.json``; ``force``
   reruns), with one progress bar over all episodes.
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path
from typing import Iterable, Optional

from .experiment import Context, Experiment, Settings
from .models import ModelSet
from .points import cache_path, load_cached, save_cached, task_id


def plan(experiments: Iterable[Experiment], s: Settings) -> list:
    seen: dict[str, object] = {}
    for e in experiments:
        for t in e.tasks(s):
            seen.setdefault(task_id(t), t)
    return list(seen.values())


def check_models(tasks: list, models: ModelSet) -> dict[str, str]:
    """``{task_id: message}`` for tasks whose policy is missing; validates the present ones."""
    teams: dict[str, set[int]] = {}
    missing: dict[str, str] = {}
    for t in tasks:
        for name in t.needs():
            if models.present(name):
                teams.setdefault(name, set()).add(int(t.escorts))
            else:
                missing[task_id(t)] = models.missing_message(name)
    for name, ks in teams.items():
        models.check(name, tuple(sorted(ks)))
    return missing


def jsonable(x):
    """NaN/inf -> None, numpy -> Python, recursively (results are strict JSON)."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if hasattr(x, "tolist"):
        return jsonable(x.tolist())
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def run_tasks(tasks: list, models: ModelSet, out_dir: Path, missing: dict[str, str], *, force: bool = False,
              progress: Optional[bool] = None, log=None) -> tuple[dict[str, Optional[dict]], dict]:
    """Run (or load) every task; returns ``({task_id: result or None}, counts)``."""
    log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
    results: dict[str, Optional[dict]] = {}
    todo = []
    counts = {"cached": 0, "ran": 0, "missing": 0, "run_wall_s": 0.0}
    for t in tasks:
        tid = task_id(t)
        if tid in missing:
            results[tid] = None
            counts["missing"] += 1
            continue
        spec = jsonable(t.spec(models))
        cached = None if force else load_cached(cache_path(out_dir, t), spec)
        if cached is not None:
            results[tid] = cached["result"]
            counts["cached"] += 1
        else:
            todo.append((t, spec))
    for msg in dict.fromkeys(missing.values()):
        log(f"escort-paper: skipped: {msg}")
    if progress is None:
        progress = sys.stderr.isatty()
    bar = None
    if progress and todo:
        from tqdm import tqdm

        bar = tqdm(total=sum(t.cost for t, _ in todo), unit="ep", desc="escort-paper", file=sys.stderr,
                   dynamic_ncols=True)
    t_all = time.perf_counter()
    try:
        for i, (t, spec) in enumerate(todo, 1):
            if bar is not None:
                bar.set_postfix_str(t.label)
            res = jsonable(t.run(models, on_episodes=bar.update if bar is not None else None))
            save_cached(cache_path(out_dir, t), spec, res)
            results[task_id(t)] = res
            counts["ran"] += 1
            if bar is None:
                s = res.get("summary")
                what = f"success {s['success_rate']:.2f}" if s else "done"
                log(f"escort-paper: [{i}/{len(todo)}] {t.label}: {what} ({res.get('wall_s', 0):.1f} s, "
                    f"cpu {res.get('cpu_s', 0):.1f} s)")
    finally:
        if bar is not None:
            bar.close()
    counts["run_wall_s"] = round(time.perf_counter() - t_all, 1)
    return results, counts


def analyse(experiments: Iterable[Experiment], s: Settings, ctx: Context) -> dict[str, dict]:
    out = {}
    for e in experiments:
        entry = e.analyse(s, ctx)
        out[e.name] = jsonable({"title": e.title, "paper": e.paper, "method": e.method, **entry})
    return out


def write_results(path: Path, entries: dict[str, dict], meta: dict, order: Iterable[str]) -> dict:
    """Merge ``entries`` into ``path`` (results.json) keeping the registry order; returns it all."""
    old = {}
    if path.is_file():
        try:
            old = json.loads(path.read_text())
        except ValueError:
            old = {}
    merged = {"meta": meta}
    for name in order:
        if name in entries:
            merged[name] = entries[name]
        elif name in old:
            merged[name] = old[name]
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(jsonable(merged), indent=1, allow_nan=False))
    tmp.replace(path)
    return merged
