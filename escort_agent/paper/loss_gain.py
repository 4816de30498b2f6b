"""Reading times off the mean cordon-reward curves of the loss/gain experiment.

Curves are per-step means over successful runs (``(T,)``, T = 400 steps to the goal) of
``fixed 3``, ``fixed 4`` and the ``4 -> 3 -> 4`` team. Each is smoothed with a centred moving
average of :data:`SMOOTH` steps (1 s) before times are read:

* **initial positioning**: the step at which the smoothed ``fixed 4`` curve first comes within
  :data:`BAND` of its maximum over the steps before the loss -- "from the spawned positions to
  the maximum reward";
* **repositioning** after the loss (gain): the first step after the event from which the smoothed
  ``4 -> 3 -> 4`` curve stays, for :data:`HOLD` steps, within :data:`BAND` of the smoothed curve of
  the team it now has (``fixed 3`` after the loss, ``fixed 4`` after the gain); the band is a
  fraction of the gap between the ``fixed 3`` and ``fixed 4`` curves around the event.

Intervals: a percentile bootstrap over the successful runs of each curve (resampled
independently), when the per-run traces are available.
"""

from __future__ import annotations

import numpy as np

SMOOTH = 5
BAND = 0.2
"""Tolerance as a fraction: of the curve's rise to its maximum (initial positioning) or of the
fixed-3 / fixed-4 gap (repositioning)."""
HOLD = 10
N_BOOT = 300


def smooth(x: np.ndarray, w: int = SMOOTH) -> np.ndarray:
    x = np.asarray(x, np.float64)
    k = np.ones(w)
    num = np.convolve(x, k, mode="same")
    den = np.convolve(np.ones_like(x), k, mode="same")
    return num / den


def initial_time(f4: np.ndarray, before: int) -> float:
    s = smooth(f4)[:before]
    top, start = float(s.max()), float(s[0])
    if top <= start:
        return 0.0
    thr = top - BAND * (top - start)
    return float(np.argmax(s >= thr))


def settle_time(curve: np.ndarray, target: np.ndarray, gap: float, event: int, end: int) -> float:
    s, t = smooth(curve), smooth(target)
    tol = BAND * abs(gap)
    ok = np.abs(s - t) <= tol
    for i in range(event, end - HOLD + 1):
        if ok[i:i + HOLD].all():
            return float(i - event)
    return float("nan")


def _times(curves: dict[str, np.ndarray], loss: int, gain: int) -> dict[str, float]:
    f3, f4, sw = curves["fixed 3"], curves["fixed 4"], curves["4 -> 3 -> 4"]
    T = len(f4)
    s3, s4 = smooth(f3), smooth(f4)
    gap_loss = float(np.mean(s4[loss - 25:loss] - s3[loss - 25:loss]))
    gap_gain = float(np.mean(s4[gain - 25:gain] - s3[gain - 25:gain]))
    return {"initial": initial_time(f4, loss),
            "loss": settle_time(sw, f3, gap_loss, loss, gain),
            "gain": settle_time(sw, f4, gap_gain, gain, T)}


def repositioning(curves: dict[str, np.ndarray], loss: int, gain: int,
                  runs: dict[str, np.ndarray] | None = None, seed: int = 0) -> dict[str, dict]:
    """``{"initial"|"loss"|"gain": {"steps", "lo", "hi", "how"}}``; ``runs`` (per-run traces
    ``(n, T)`` by curve name) gives bootstrap intervals."""
    est = _times(curves, loss, gain)
    boot: dict[str, list[float]] = {k: [] for k in est}
    if runs:
        gen = np.random.default_rng(seed)
        for _ in range(N_BOOT):
            c = {k: v[gen.integers(0, len(v), len(v))].mean(0) for k, v in runs.items()}
            for k, v in _times(c, loss, gain).items():
                boot[k].append(v)
    how = {"initial": f"fixed 4: first step within {BAND:.0%} of the maximum before step {loss} "
                      f"({SMOOTH}-step smoothing)",
           "loss": f"first step after {loss} staying {HOLD} steps within {BAND:.0%} of the 3/4 gap of fixed 3",
           "gain": f"first step after {gain} staying {HOLD} steps within {BAND:.0%} of the 3/4 gap of fixed 4"}
    out = {}
    for k, v in est.items():
        b = np.asarray([x for x in boot[k] if np.isfinite(x)])
        lo, hi = (float(np.percentile(b, 2.5)), float(np.percentile(b, 97.5))) if b.size >= 20 else (None, None)
        out[k] = {"steps": v, "lo": lo, "hi": hi, "how": how[k]}
    return out
