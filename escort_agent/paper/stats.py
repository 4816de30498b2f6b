"""Intervals and verdicts for the paper comparison (95% unless told otherwise).

* success rates: Wilson score intervals (:func:`escort_sim.metrics.wilson_interval`);
* a difference of two rates: Newcombe's hybrid score interval (method 10);
* a ratio of two rates: the Katz log interval (0.5 added to empty counts);
* means (breach time): normal interval with the sample standard deviation (escort_sim.metrics.mean_ci);
* anything else (a ratio of breach reductions): a percentile bootstrap over episodes with a
  fixed generator, resampling episode ids jointly -- every point of one run uses the same seed,
  so episode ``j`` starts from the same world in all of them (paired).

The rate intervals treat the two points as independent samples; with the shared episode seeds
they are conservative.
"""

from __future__ import annotations

import math
from typing import Callable, Sequence

import numpy as np

from escort_sim.metrics import Z95, wilson_interval

REPRODUCED, BETTER, WORSE = "reproduced", "better", "worse"
NOT_RUN = "not run"
NOT_SETTLED = "not settled"
"""Verdict of a settling time whose curve ran but never settled within its window (loss/gain)."""


def rate_ci(successes: int, n: int) -> tuple[float, float]:
    return wilson_interval(int(successes), int(n))


def diff_ci(x1: int, n1: int, x2: int, n2: int) -> tuple[float, float, float]:
    """``(p1 - p2, lo, hi)``: Newcombe's hybrid score interval for a difference of rates."""
    p1, p2 = x1 / n1, x2 / n2
    l1, u1 = wilson_interval(x1, n1)
    l2, u2 = wilson_interval(x2, n2)
    d = p1 - p2
    return d, d - math.sqrt((p1 - l1) ** 2 + (u2 - p2) ** 2), d + math.sqrt((u1 - p1) ** 2 + (p2 - l2) ** 2)


def ratio_ci(x1: int, n1: int, x0: int, n0: int) -> tuple[float, float, float]:
    """``(p1 / p0, lo, hi)``: Katz log interval; NaN ratio if ``p0 == 0``."""
    if x0 == 0:
        return float("nan"), 0.0, float("inf")
    r = (x1 / n1) / (x0 / n0)
    a = x1 if x1 > 0 else 0.5
    c = x0
    se = math.sqrt(max(0.0, 1 / a - 1 / n1 + 1 / c - 1 / n0))
    rc = (a / n1) / (c / n0)
    return r, rc * math.exp(-Z95 * se) if x1 > 0 else 0.0, rc * math.exp(Z95 * se)


def bootstrap_ci(stat: Callable[..., float], arrays: Sequence[np.ndarray], n_boot: int = 2000,
                 seed: int = 0) -> tuple[float, float, float]:
    """``(stat(*arrays), lo, hi)``; each bootstrap sample draws the same episode indices from
    every array (all of length M). NaN replicates are dropped."""
    arrays = [np.asarray(a, np.float64) for a in arrays]
    m = arrays[0].shape[0]
    if any(a.shape[0] != m for a in arrays):
        raise ValueError("bootstrap_ci: arrays must have the same length (paired episodes)")
    est = float(stat(*arrays))
    gen = np.random.default_rng(seed)
    reps = np.empty(n_boot)
    for i in range(n_boot):
        idx = gen.integers(0, m, m)
        reps[i] = stat(*(a[idx] for a in arrays))
    reps = reps[np.isfinite(reps)]
    if reps.size == 0:
        return est, float("nan"), float("nan")
    return est, float(np.percentile(reps, 2.5)), float(np.percentile(reps, 97.5))


def verdict(paper: float, lo: float, hi: float, *, higher_is_better: bool = True,
            claim: str = "equal") -> str:
    """Compare the paper's number with our 95% interval ``[lo, hi]``.

    ``claim="equal"``: reproduced if the paper's number lies in the interval;
    ``claim="above"`` (the paper says "more than X"): reproduced unless the whole interval is
    below X; ``claim="below"`` likewise. Otherwise better or worse by ``higher_is_better``.
    """
    if math.isnan(lo) or math.isnan(hi) or math.isnan(paper):
        return NOT_RUN
    if claim == "above":
        return REPRODUCED if hi >= paper else (WORSE if higher_is_better else BETTER)
    if claim == "below":
        return REPRODUCED if lo <= paper else (BETTER if higher_is_better else WORSE)
    if claim != "equal":
        raise ValueError(f"claim={claim!r} is invalid: expected 'equal', 'above' or 'below'")
    if lo <= paper <= hi:
        return REPRODUCED
    return BETTER if (lo > paper) == higher_is_better else WORSE
