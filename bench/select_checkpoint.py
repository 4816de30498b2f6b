"""Choose a run's checkpoint on more selection episodes than the in-training evaluation used.

    .venv/bin/python bench/select_checkpoint.py RUN [--episodes 500] [--seed 1] [--out DIR]

RUN is an escort-train run directory trained with ``--set train.keep_exports=true`` (its
``exports/policy_<samples>.pt``, one per in-training evaluation) or any directory with a
``--glob`` of exported policies; the run's end (``policy.pt``) is a candidate too. Every
candidate is evaluated by escort-eval's own path on ``--episodes`` episodes of the selection
seed (default 1, the in-training ``train.eval_seed``: the held-out seed 2 stays unseen), each
result is written as an ``escort-eval --json`` file in ``--out`` (default ``RUN/select``, so
``escort-compare`` can pair any two; a rerun reuses them, ``--force`` redoes them), and the one with the highest success rate is chosen
(ties: the lower breach time). ``DIR/selection.json`` holds the table; the in-training
evaluation (``evals.jsonl``, ``train.eval_episodes`` episodes) stands beside each row.

Bad input (no such run, no candidates, the selection seed equal to the run's training seed)
exits with code 2 before anything is evaluated.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Optional

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


class SelectError(ValueError):
    """Bad input (exit code 2)."""


@dataclass(frozen=True)
class Candidate:
    path: str
    samples: int
    train_eval_success: Optional[float]
    """The in-training evaluation at the same sample count (None: no such line in evals.jsonl)."""
    success: float
    success_ci95: tuple[float, float]
    breach_time: float
    eval_json: str


def candidates(run: Path, pattern: str) -> list[tuple[int, Path]]:
    """``(samples, path)`` of the exports matching ``pattern`` under ``run`` plus the run's end,
    ordered by sample count (each is loaded and checked once, here)."""
    if not run.is_dir():
        raise SelectError(f"RUN {str(run)!r} is not a directory")
    paths = sorted(p for p in run.glob(pattern) if not p.name.endswith(".critic.pt"))
    end = run / "policy.pt"
    if end.is_file() and end not in paths:
        paths.append(end)
    if not paths:
        raise SelectError(f"no exported policies in {str(run)!r} (looked for {pattern!r} and policy.pt): "
                          f"train with --set train.keep_exports=true to keep one per evaluation")
    return sorted(((_samples(p), p) for p in paths), key=lambda sp: (sp[0], sp[1].name))


def _samples(path: Path) -> int:
    from escort_agent.policy import PolicyError, load_policy

    try:
        return int(load_policy(path).meta.get("train_steps", -1))
    except PolicyError as exc:
        raise SelectError(str(exc)) from None


def run_config(run: Path) -> dict:
    cfg = run / "config.json"
    return json.loads(cfg.read_text()) if cfg.is_file() else {}


def train_evals(run: Path) -> dict[int, float]:
    evals = run / "evals.jsonl"
    if not evals.is_file():
        return {}
    rows = [json.loads(line) for line in evals.read_text().splitlines() if line.strip()]
    return {int(r["samples"]): float(r["success_rate"]) for r in rows}


def evaluate(path: Path, episodes: int, seed: int, out: Path, sim: dict) -> dict:
    """escort-eval's result (its --json document) on the policy's own task, also written to ``out``."""
    from escort_agent import eval_cli

    argv = ["--controller", str(path), "--episodes", str(episodes), "--seed", str(seed), "--no-progress"]
    if sim:
        argv += ["--escorts", str(sim["escorts"]["count"]), "--obstacles", str(sim["obstacles"]["count"])]
    try:
        result = eval_cli.evaluate(argv)
    except ValueError as exc:  # ConfigError or ControllerError: the file does not fit its task
        raise SelectError(f"escort-eval cannot evaluate {path}: {exc}") from None
    out.write_text(json.dumps(result) + "\n")
    return result


def cached(json_path: Path, policy: Path) -> Optional[dict]:
    """A previous result for this export (same file name, samples, seed and episodes, written
    after the export), else None."""
    if not json_path.is_file() or json_path.stat().st_mtime < policy.stat().st_mtime:
        return None
    try:
        res = json.loads(json_path.read_text())
    except ValueError:
        return None
    return res if res.get("controller", {}).get("path") == str(policy) else None


def choose(rows: list[Candidate]) -> Candidate:
    """Highest selection success; ties broken by the lower breach time, then fewer samples."""
    return max(rows, key=lambda r: (r.success, -r.breach_time, -r.samples))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("--episodes", type=int, default=500)
    ap.add_argument("--seed", type=int, default=1, help="selection seed (default 1, train.eval_seed)")
    ap.add_argument("--glob", default="exports/policy_*.pt", help="candidates under RUN (default %(default)s)")
    ap.add_argument("--out", type=Path, default=None, help="folder for the eval JSONs (default RUN/select)")
    ap.add_argument("--force", action="store_true", help="re-evaluate candidates evaluated before")
    args = ap.parse_args(argv)
    try:
        if args.episodes < 1:
            raise SelectError(f"--episodes {args.episodes} is invalid: expected an integer >= 1")
        cfg = run_config(args.run) if args.run.is_dir() else {}
        train_seed = cfg.get("train", {}).get("seed")
        if train_seed is not None and args.seed == train_seed:
            raise SelectError(f"--seed {args.seed} is the run's training seed (config.json train.seed): "
                              f"choose on episodes it never trained on (default 1)")
        paths = candidates(args.run, args.glob)
    except SelectError as exc:
        print(f"select_checkpoint: error: {exc}", file=sys.stderr)
        return 2
    out = args.out or args.run / "select"
    out.mkdir(parents=True, exist_ok=True)
    in_training = train_evals(args.run)
    rows: list[Candidate] = []
    from tqdm import tqdm

    for samples, path in tqdm(paths, desc="candidates", unit="policy", disable=not sys.stderr.isatty()):
        json_path = out / f"{path.stem}_{samples}.s{args.seed}.n{args.episodes}.json"
        res = cached(json_path, path) if not args.force else None
        if res is None:
            try:
                res = evaluate(path, args.episodes, args.seed, json_path, cfg.get("sim", {}))
            except SelectError as exc:
                print(f"select_checkpoint: error: {exc}", file=sys.stderr)
                return 2
        rows.append(Candidate(str(path), samples, in_training.get(samples), float(res["success_rate"]),
                              tuple(res["success_ci95"]), float(res["breach_time_mean"]), str(json_path)))
    best = choose(rows)
    print(f"{'candidate':<34} {'samples':>9} {'in-training':>11} {'selection (95% CI)':>24} {'breach':>7}")
    for r in rows:
        tr = "-" if r.train_eval_success is None else f"{100 * r.train_eval_success:.0f}%"
        mark = "  <- chosen" if r is best else ""
        print(f"{Path(r.path).name:<34} {r.samples:>9} {tr:>11} "
              f"{100 * r.success:>8.1f}% ({100 * r.success_ci95[0]:.1f}-{100 * r.success_ci95[1]:.1f}) "
              f"{r.breach_time:>6.2f}%{mark}")
    summary = {"run": str(args.run), "seed": args.seed, "episodes": args.episodes,
               "command": "bench/select_checkpoint.py " + " ".join(sys.argv[1:] if argv is None else argv),
               "chosen": asdict(best), "candidates": [asdict(r) for r in rows]}
    (out / "selection.json").write_text(json.dumps(summary, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
