"""Evaluate the shipped policies and the baselines with escort-eval (2,000 held-out episodes).

    .venv/bin/python bench/eval_models.py [--episodes 2000] [--seed 2] [--only NAME ...]

Writes ``models/<name>.eval.json`` (escort-eval --json output) for every row of ``ROWS`` and
prints a markdown table for models/README.md. The default seed 2 is used neither by training
(``train.seed`` = 1000) nor by the in-training evaluations that chose checkpoints (seed 1):
episode j of seed s is seeded from (s, j) alone.

2,000 episodes by default (about 2 minutes a policy on one core): at 200, a 95% interval is
about +-6 points, and the shipped fine-tune's +6.5 points over its distilled start on 200
episodes was sampling noise -- on 2,000 the two have the same success (docs/training.md).
The episodes of a policy are reproducible on one machine but not across CPUs: torch's float
kernels differ (AVX2 against AVX-512/AMX) and the dynamics amplify the last bit; the baselines
(numba only) are bit-identical everywhere.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "models"
EVAL = [sys.executable, "-m", "escort_agent.eval_cli"]

sys.path.insert(0, str(ROOT))
from escort_agent.paper.models import FLUCT_2, TRANSFORM_1HZ, set_args  # noqa: E402

FLUCT2 = list(set_args(FLUCT_2)[1::2])
"""Social-force fluctuation at the paper's std 2.0 in our unit (docs/model.md): the fluctuation
experiment's claim point."""
TF_1HZ = list(set_args(TRANSFORM_1HZ)[1::2])
"""The payload transform at 1 Hz, the transform experiment's claim point."""

# name, controller, escorts, obstacles, extra --set
ROWS = [
    ("escorts3_obs50", "models/escorts3_obs50.pt", 3, 50, []),
    ("escorts3_obs50_distilled", "models/escorts3_obs50_distilled.pt", 3, 50, []),
    ("escorts3_obs50_scratch", "models/escorts3_obs50_scratch.pt", 3, 50, []),
    ("escorts3_obs50_canonical", "models/escorts3_obs50_canonical.pt", 3, 50, []),
    ("escorts3_obs50_canonical_distilled", "models/escorts3_obs50_canonical_distilled.pt", 3, 50, []),
    ("escorts3_obs50_nocordon", "models/escorts3_obs50_nocordon.pt", 3, 50, []),
    ("escorts3_obs50_twin", "models/escorts3_obs50_twin.pt", 3, 50, []),
    ("escorts3_obs50_robust", "models/escorts3_obs50_robust.pt", 3, 50, []),
    ("escorts3_obs50_robust_fluct2", "models/escorts3_obs50_robust.pt", 3, 50, FLUCT2),
    ("escorts3_obs50_fluct2", "models/escorts3_obs50.pt", 3, 50, FLUCT2),
    ("interceptor3_obs50_fluct2", "interceptor", 3, 50, FLUCT2),
    ("static3_obs50", "static", 3, 50, []),
    ("static5_obs50", "static", 5, 50, []),
    ("interceptor3_obs50", "interceptor", 3, 50, []),
    ("escorts1_obs30", "models/escorts1_obs30.pt", 1, 30, []),
    ("none_obs30", "none", 0, 30, []),
    ("static1_obs30", "static", 1, 30, []),
    ("escorts2_obs50", "models/escorts2_obs50.pt", 2, 50, []),
    ("escorts2_obs90", "models/escorts2_obs50.pt", 2, 90, []),  # the paper's 24% at 90 obstacles
    ("static2_obs50", "static", 2, 50, []),
    ("variable_3of6_obs50", "models/escorts1-6_obs50.pt", 3, 50, []),
    ("variable_6_obs50", "models/escorts1-6_obs50.pt", 6, 50, []),
    ("variable_2_obs50", "models/escorts1-6_obs50.pt", 2, 50, []),
    ("escorts2_obs50_robust", "models/escorts2_obs50_robust.pt", 2, 50, []),
    ("escorts2_obs90_robust", "models/escorts2_obs50_robust.pt", 2, 90, []),
    ("variable_robust_3of6_obs50", "models/escorts1-6_obs50_robust.pt", 3, 50, []),
    ("variable_robust_6_obs50", "models/escorts1-6_obs50_robust.pt", 6, 50, []),
    ("escorts3_obs50_transformed", "models/escorts3_obs50_transformed.pt", 3, 50, []),
    ("escorts3_obs50_transformed_tf1", "models/escorts3_obs50_transformed.pt", 3, 50, TF_1HZ),
    ("escorts3_obs50_tf1", "models/escorts3_obs50.pt", 3, 50, TF_1HZ),
    ("interceptor3_obs50_tf1", "interceptor", 3, 50, TF_1HZ),
]


def run(name: str, controller: str, escorts: int, obstacles: int, extra: list[str], episodes: int,
        seed: int) -> dict:
    cmd = EVAL + ["--controller", controller, "--obstacles", str(obstacles), "--episodes", str(episodes),
                  "--seed", str(seed), "--json", "--no-progress"]
    if controller != "none":
        cmd += ["--escorts", str(escorts)]
    for s in extra:
        cmd += ["--set", s]
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    if out.returncode != 0:
        raise SystemExit(f"{name}: escort-eval failed ({out.returncode}): {out.stderr.strip()}")
    res = json.loads(out.stdout)
    res["command"] = "escort-eval " + " ".join(cmd[len(EVAL):])
    (MODELS / f"{name}.eval.json").write_text(dumps(res) + "\n")
    return res


def dumps(res: dict) -> str:
    """``res`` with one key a line (indent 1), ``per_episode``'s columns one line each."""
    top = {k: v for k, v in res.items() if k != "per_episode"}
    text = json.dumps(top, indent=1)
    if "per_episode" not in res:
        return text
    cols = ",\n".join(f"  {json.dumps(k)}: {json.dumps(v)}" for k, v in res["per_episode"].items())
    return text[:-2] + ',\n "per_episode": {\n' + cols + "\n }\n}"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--episodes", type=int, default=2000)
    p.add_argument("--seed", type=int, default=2)
    p.add_argument("--only", nargs="*", default=None)
    a = p.parse_args()
    print("| run | controller | escorts | obstacles | success (95% CI) | breach time | collisions | timeouts |")
    print("|---|---|---|---|---|---|---|---|")
    for name, ctrl, k, n, extra in ROWS:
        if a.only and name not in a.only:
            continue
        if ctrl.endswith(".pt") and not (ROOT / ctrl).is_file():
            print(f"| {name} | {ctrl} (missing) | | | | | | |")
            continue
        r = run(name, ctrl, k, n, extra, a.episodes, a.seed)
        lo, hi = r["success_ci95"]
        print(f"| {name} | `{ctrl}` | {k} | {n} | {100 * r['success_rate']:.1f}% ({100 * lo:.1f}–{100 * hi:.1f}) "
              f"| {r['breach_time_mean']:.1f}% | {100 * r['collision_rate']:.1f}% | {100 * r['timeout_rate']:.1f}% |",
              flush=True)


if __name__ == "__main__":
    main()
