"""Episode outcomes, per-episode records and aggregate statistics (Wilson intervals)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from enum import IntEnum
from typing import Iterable, Sequence

import numpy as np


class Outcome(IntEnum):
    RUNNING = 0
    GOAL = 1
    PAYLOAD_OBSTACLE = 2
    PAYLOAD_ESCORT = 3
    ESCORT_OBSTACLE = 4
    TIMEOUT = 5

    @property
    def label(self) -> str:
        return self.name.lower()

    @property
    def is_collision(self) -> bool:
        return self in (Outcome.PAYLOAD_OBSTACLE, Outcome.PAYLOAD_ESCORT, Outcome.ESCORT_OBSTACLE)


@dataclass(frozen=True)
class EpisodeRecord:
    episode_id: int
    success: bool
    outcome: str
    length: int
    breach_time: float
    """Percent of steps with at least one obstacle centre inside the cordon."""
    return_: float
    n_escorts: int

    def to_dict(self) -> dict:
        d = asdict(self)
        d["return"] = d.pop("return_")
        return d


Z95 = 1.959963984540054
"""The standard normal's 97.5% quantile: every 95% interval here."""


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion (95% by default)."""
    if n <= 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def summarize(records: Sequence[EpisodeRecord]) -> dict:
    """Aggregate statistics over episodes (rates in [0, 1], breach time in percent)."""
    n = len(records)
    succ = sum(r.success for r in records)
    by_outcome = {o.label: 0 for o in Outcome if o is not Outcome.RUNNING}
    for r in records:
        by_outcome[r.outcome] = by_outcome.get(r.outcome, 0) + 1
    collisions = sum(by_outcome[o.label] for o in Outcome if o.is_collision)
    mean = (lambda xs: float(sum(xs) / n) if n else float("nan"))
    return {
        "episodes": n,
        "success_rate": succ / n if n else float("nan"),
        "success_ci95": list(wilson_interval(succ, n)),
        "breach_time_mean": mean([r.breach_time for r in records]),
        "collision_rate": collisions / n if n else float("nan"),
        "timeout_rate": by_outcome["timeout"] / n if n else float("nan"),
        "outcomes": by_outcome,
        "length_mean": mean([r.length for r in records]),
        "return_mean": mean([r.return_ for r in records]),
    }


def mean_ci(values: Sequence[float]) -> tuple[float, float, float]:
    """``(mean, lo, hi)``: normal 95% interval with the sample standard deviation (NaN when empty,
    unbounded for one value)."""
    x = np.asarray(values, np.float64)
    if x.size == 0:
        return float("nan"), float("nan"), float("nan")
    m = float(x.mean())
    if x.size < 2:
        return m, float("-inf"), float("inf")
    h = Z95 * float(x.std(ddof=1)) / math.sqrt(x.size)
    return m, m - h, m + h


def per_episode(records: Sequence[EpisodeRecord]) -> dict[str, list]:
    """The records as columns, in episode order (``escort-eval --json``'s ``per_episode``: what
    ``escort-compare`` pairs): ``episode_id``, ``outcome``, ``length``, ``breach_time``, ``return``."""
    rs = sorted(records, key=lambda r: r.episode_id)
    return {"episode_id": [r.episode_id for r in rs], "outcome": [r.outcome for r in rs],
            "length": [r.length for r in rs], "breach_time": [round(r.breach_time, 4) for r in rs],
            "return": [round(r.return_, 6) for r in rs]}


def format_table(rows: Iterable[tuple[str, str]]) -> str:
    rows = list(rows)
    width = max((len(k) for k, _ in rows), default=0)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


def summary_table(stats: dict) -> str:
    lo, hi = stats["success_ci95"]
    rows = [
        ("episodes", str(stats["episodes"])),
        ("success rate", f"{100 * stats['success_rate']:.1f}%  (95% CI {100 * lo:.1f}-{100 * hi:.1f}%)"),
        ("cordon breach time", f"{stats['breach_time_mean']:.1f}% of steps"),
        ("collision rate", f"{100 * stats['collision_rate']:.1f}%"),
        ("timeout rate", f"{100 * stats['timeout_rate']:.1f}%"),
        ("mean length", f"{stats['length_mean']:.1f} steps"),
        ("mean team return", f"{stats['return_mean']:.3f}"),
    ]
    rows += [(f"  {k}", str(v)) for k, v in stats["outcomes"].items()]
    return format_table(rows)
