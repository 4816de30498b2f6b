"""Two controllers on the same episodes: paired statistics for "is A better than B?".

``escort-eval`` seeds episode ``j`` from ``(seed, j)`` alone, so two evaluations with the same
seed, episode count and task start every episode from the same world: their outcomes are
paired. Comparing their two Wilson intervals ignores that and is conservative (most episodes
end the same way for both); the paired view counts only the episodes where they differ:

* :func:`mcnemar_exact`: the exact McNemar test, a two-sided binomial test of the discordant
  episodes (A succeeded, B failed: ``b``; the reverse: ``c``) against ``b = c``;
* :func:`paired_diff_ci`: Newcombe's score interval for a difference of paired proportions
  (Newcombe 1998, *Stat. Med.* 17:2635, method 10): the two Wilson intervals combined with the
  observed correlation ``phi`` of the paired outcomes (phi = 0 gives the unpaired hybrid);
* :func:`compare`: both, plus the mean paired difference of breach time with a normal interval.

Plain Python and numpy; no ROS, no torch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .metrics import Z95, mean_ci, wilson_interval


def mcnemar_exact(b: int, c: int) -> float:
    """Two-sided exact McNemar p-value for ``b`` and ``c`` discordant pairs (1.0 when none)."""
    b, c = int(b), int(c)
    if b < 0 or c < 0:
        raise ValueError(f"discordant counts must be >= 0, got b={b}, c={c}")
    n = b + c
    if n == 0:
        return 1.0
    k = min(b, c)
    tail = sum(math.comb(n, i) for i in range(k + 1))  # exact integers: 2.0 ** n overflows past n = 1023
    return min(1.0, (2 * tail) / (1 << n))


def paired_diff_ci(both: int, only_a: int, only_b: int, neither: int,
                   z: float = Z95) -> tuple[float, float, float]:
    """``(pA - pB, lo, hi)`` for paired binary outcomes given as the 2x2 table's cells
    (Newcombe's method 10)."""
    cells = [int(both), int(only_a), int(only_b), int(neither)]
    if min(cells) < 0 or sum(cells) == 0:
        raise ValueError(f"paired_diff_ci: cells must be >= 0 and not all 0, got {cells}")
    a, b, c, d = cells
    n = a + b + c + d
    p1, p2 = (a + b) / n, (a + c) / n
    l1, u1 = wilson_interval(a + b, n, z)
    l2, u2 = wilson_interval(a + c, n, z)
    den = (a + b) * (c + d) * (a + c) * (b + d)
    phi = (a * d - b * c) / math.sqrt(den) if den > 0 else 0.0
    dl = math.sqrt(max(0.0, (p1 - l1) ** 2 - 2 * phi * (p1 - l1) * (u2 - p2) + (u2 - p2) ** 2))
    du = math.sqrt(max(0.0, (u1 - p1) ** 2 - 2 * phi * (u1 - p1) * (p2 - l2) + (p2 - l2) ** 2))
    diff = p1 - p2
    return diff, max(-1.0, diff - dl), min(1.0, diff + du)


@dataclass(frozen=True)
class PairedComparison:
    """A against B on ``n`` shared episodes."""

    n: int
    both: int      # episodes both succeeded
    only_a: int    # A succeeded, B failed
    only_b: int    # B succeeded, A failed
    neither: int
    success_a: float
    success_b: float
    diff: float                  # success_a - success_b
    diff_ci95: tuple[float, float]
    p_value: float               # exact McNemar, two-sided
    breach_diff: float           # mean over episodes of breach_a - breach_b (percentage points)
    breach_diff_ci95: tuple[float, float]

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}


def compare(success_a: Sequence[bool], success_b: Sequence[bool],
            breach_a: Sequence[float], breach_b: Sequence[float]) -> PairedComparison:
    """Paired comparison of two controllers' per-episode outcomes (the same episodes, in order)."""
    sa, sb = np.asarray(success_a, bool), np.asarray(success_b, bool)
    ba, bb = np.asarray(breach_a, np.float64), np.asarray(breach_b, np.float64)
    n = sa.shape[0]
    if n == 0 or sb.shape != (n,) or ba.shape != (n,) or bb.shape != (n,):
        raise ValueError(f"compare: four non-empty sequences of one length expected, got "
                         f"{sa.shape}, {sb.shape}, {ba.shape}, {bb.shape}")
    both, only_a = int(np.sum(sa & sb)), int(np.sum(sa & ~sb))
    only_b, neither = int(np.sum(~sa & sb)), int(np.sum(~sa & ~sb))
    diff, lo, hi = paired_diff_ci(both, only_a, only_b, neither)
    m, blo, bhi = mean_ci(ba - bb)
    return PairedComparison(n=n, both=both, only_a=only_a, only_b=only_b, neither=neither,
                            success_a=float(sa.mean()), success_b=float(sb.mean()), diff=diff,
                            diff_ci95=(lo, hi), p_value=mcnemar_exact(only_a, only_b),
                            breach_diff=m, breach_diff_ci95=(blo, bhi))
