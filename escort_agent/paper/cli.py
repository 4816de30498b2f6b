"""``escort-paper``: every experiment of the paper in one command, beside the paper's numbers.

    escort-paper --out runs/paper                  # all experiments, 100 episodes a point
    escort-paper --out runs/paper --docs           # ... and write docs/results.md + docs/img/paper_*.png
    escort-paper --out runs/quick --quick          # few points, few episodes (< 3 min)
    escort-paper --out runs/paper --only fluctuation transform --episodes 200
    escort-paper --out runs/paper --train          # first train the missing policies (escort-train)
    escort-paper --out runs/paper --policy nocordon=runs/nc/policy_best.pt

Each point is cached as ``DIR/points/<label>-<hash>.json`` (the hash covers the point and the
policy file's SHA-256): a rerun skips finished points, a newly shipped policy reruns exactly its
points, ``--force`` reruns everything selected. ``DIR/results.json`` has one key per experiment
(claims, series, notes); figures go to ``DIR/figures``. Every published number uses base seed 2
(training: 1000, checkpoint choice: 1). Bad input (unknown experiment, unwritable DIR, a policy
for the wrong team size or agent) is one line on stderr and exit code 2, before any work.
"""

from __future__ import annotations

import argparse
import os
import platform
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path

from escort_sim.config import ConfigError

from .experiment import PUBLISHED_SEED, RESERVED_SEEDS, Context, Settings
from .models import MODELS, MODELS_DIR, REPO, ModelSet, PaperInputError
from .registry import EXPERIMENTS
from . import report, runner, training

EXIT_BAD_INPUT = 2
QUICK_EPISODES = 4


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="escort-paper", description=__doc__.split("\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("--out", required=True, help="output directory (points cache, results.json, figures)")
    p.add_argument("--quick", action="store_true", help=f"few points, {QUICK_EPISODES} episodes a point (< 3 min)")
    p.add_argument("--episodes", type=int, default=None,
                   help="episodes per point (default 100; --quick: %d; loss/gain runs 10x)" % QUICK_EPISODES)
    p.add_argument("--only", nargs="+", metavar="NAME", default=None,
                   help=f"run only these experiments: {', '.join(EXPERIMENTS)}")
    p.add_argument("--force", action="store_true", help="rerun the selected points even if cached")
    p.add_argument("--docs", action="store_true", help="write docs/results.md and docs/img/paper_*.png")
    p.add_argument("--docs-dir", default=str(REPO / "docs"), help=argparse.SUPPRESS)
    p.add_argument("--seed", type=int, default=PUBLISHED_SEED, help="base seed (default %(default)s)")
    p.add_argument("--models", default=str(MODELS_DIR), help="directory of the shipped policies (default models/)")
    p.add_argument("--policy", action="append", default=[], metavar="NAME=PATH",
                   help=f"use this file for a policy ({', '.join(MODELS)}), e.g. nocordon=runs/nc/policy_best.pt")
    p.add_argument("--train", action="store_true",
                   help="first train the missing policies the selected experiments need (escort-train)")
    p.add_argument("--retrain", action="store_true", help="with --train: also retrain policies that exist")
    p.add_argument("--dry-run", action="store_true", help="with --train: print the training commands only")
    p.add_argument("--threads", type=int, default=1,
                   help="numba and torch threads (default 1: on a shared, oversubscribed machine every numba "
                        "parallel region cost ~15 ms with 2 threads against ~0.3 ms with 1; use 2 on an idle one)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (one line per point)")
    return p


def _fail(msg: str) -> int:
    print(f"escort-paper: error: {msg}", file=sys.stderr)
    return EXIT_BAD_INPUT


def _check_out_dir(out: Path) -> None:
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".write-test"
        probe.write_text("ok")
        probe.unlink()
    except OSError as exc:
        raise PaperInputError(f"--out {out}: not a writable directory ({exc.strerror or exc})") from None


def parse(argv: list[str] | None):
    args = build_parser().parse_args(argv)
    names = args.only or list(EXPERIMENTS)
    unknown = [n for n in names if n not in EXPERIMENTS]
    if unknown:
        raise PaperInputError(f"unknown experiment {unknown[0]!r}; expected one of {', '.join(EXPERIMENTS)}")
    episodes = args.episodes if args.episodes is not None else (QUICK_EPISODES if args.quick else 100)
    if episodes < 1:
        raise PaperInputError(f"--episodes={episodes} is invalid: expected an integer >= 1")
    if args.seed in RESERVED_SEEDS or not 0 <= args.seed < 2**62:
        raise PaperInputError(f"--seed={args.seed} is invalid: seeds {RESERVED_SEEDS} are used by training and "
                              f"checkpoint choice (or are escort-eval's default); published numbers use 2 and above")
    if args.threads is not None and args.threads < 1:
        raise PaperInputError(f"--threads={args.threads} is invalid: expected an integer >= 1")
    if (args.dry_run or args.retrain) and not args.train:
        raise PaperInputError("--dry-run and --retrain go with --train")
    overrides = {}
    for item in args.policy:
        if "=" not in item:
            raise PaperInputError(f"--policy {item!r} is invalid: expected NAME=PATH")
        k, v = item.split("=", 1)
        overrides[k.strip()] = v
    models = ModelSet(Path(args.models), overrides)
    out = Path(args.out)
    _check_out_dir(out)
    if args.docs:
        _check_out_dir(Path(args.docs_dir) / "img")
    return args, names, Settings(quick=args.quick, episodes=episodes, seed=args.seed), models, out


def _machine() -> str:
    try:
        load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:  # pragma: no cover
        load = "?"
    return f"{platform.machine()} {os.cpu_count()} cores, load average (1/5/15 min) at the end {load}"


def _rel(path: Path) -> str:
    try:
        return str(Path(path).resolve().relative_to(REPO))
    except ValueError:
        return str(path)


def _commit() -> str:
    try:
        return subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, timeout=10).stdout.strip() or "?"
    except (OSError, subprocess.SubprocessError):  # pragma: no cover
        return "?"


def _threads(n: int) -> None:
    from escort_agent.threads import set_threads

    set_threads(n)


def main(argv: list[str] | None = None) -> int:
    t0 = time.perf_counter()
    try:
        args, names, s, models, out = parse(argv)
        _threads(args.threads)  # before torch or numba start their thread pools
        exps = [EXPERIMENTS[n] for n in names]
        if args.train:
            need = {m for e in exps for t in e.tasks(s) for m in t.needs()}
            todo = [n for n in training.trainable(sorted(need)) if args.retrain or not models.present(n)]
            if not todo:
                print("escort-paper: --train: every policy the experiments need is present", file=sys.stderr)
            rc = training.train(todo, models, out, dry_run=args.dry_run,
                                log=lambda m: print(m, file=sys.stderr, flush=True))
            if args.dry_run or rc:
                return rc
        tasks = runner.plan(exps, s)
        missing = runner.check_models(tasks, models)
    except (PaperInputError, ConfigError) as exc:
        return _fail(str(exc))
    results, counts = runner.run_tasks(tasks, models, out, missing, force=args.force,
                                       progress=False if args.no_progress else None)
    ctx = Context(models, results, missing)
    entries = runner.analyse(exps, s, ctx)
    fig_dir = out / "figures"
    for name, entry in entries.items():
        entry["figures"] = [p.name for p in EXPERIMENTS[name].plot(entry, fig_dir)]
    meta = {"command": "escort-paper " + shlex.join(argv if argv is not None else sys.argv[1:]),
            "quick": s.quick, "episodes": s.episodes, "long_episodes": s.long_episodes, "seed": s.seed,
            "policies": {n: _rel(models.path(n)) for n in MODELS}, "date": time.strftime("%Y-%m-%d %H:%M"),
            "present": {n: models.present(n) for n in MODELS},
            "critics": {n: models.critic_path(n).is_file() for n in MODELS},
            "commit": _commit(), "counts": counts, "run_wall_s": counts["run_wall_s"],
            "points_wall_s": round(sum((r or {}).get("wall_s", 0.0) for r in results.values()), 1),
            "points_cpu_s": round(sum((r or {}).get("cpu_s", 0.0) for r in results.values()), 1),
            "total_wall_s": round(time.perf_counter() - t0, 1), "machine": _machine()}
    merged = runner.write_results(out / "results.json", entries, meta, EXPERIMENTS)
    if args.docs:
        docs = Path(args.docs_dir)
        for name in entries:
            for f in entries[name]["figures"]:
                shutil.copyfile(fig_dir / f, docs / "img" / f"paper_{f}")
        report.write(merged, docs / "results.md", img_rel="img")
    worse = report.worse_rows(merged)
    print(f"escort-paper: {counts['ran']} points run, {counts['cached']} cached, {counts['missing']} skipped "
          f"(missing policy); {len(worse)} claims worse than the paper; {out / 'results.json'}"
          + (f", {Path(args.docs_dir) / 'results.md'}" if args.docs else ""), file=sys.stderr)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
