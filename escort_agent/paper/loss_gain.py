"""Reading positioning times off the mean curves of the loss/gain experiment.

Two per-step curves per team (means over the successful runs, ``(T,)`` with T = 400 steps):

* ``cordon``: the cordon term of the team reward (the paper's Fig. 7);
* ``gap``: the formation's largest angular gap, in degrees, between neighbouring escorts around
  the payload (:func:`max_angular_gap`) -- 360/K when K escorts are evenly spread; it jumps when
  an escort leaves or joins and falls back as the team spreads out again. A direct measure of
  repositioning that the cordon term only shows through the obstacles.

A time is a *settling time*: both curves are smoothed with a centred moving average of
:data:`SMOOTH` steps (1 s); after an event at step ``t0`` the curve ``c`` has settled onto its
target ``g`` at the first step from which ``|c - g|`` stays within :data:`BAND` of its largest
value in the :data:`PEAK` steps after ``t0``, for :data:`HOLD` steps. Targets: for the initial
positioning (``t0 = 0``, fixed 4) the curve's own plateau (its mean over steps
:data:`PLATEAU`); after the loss at 125 the ``fixed 3`` curve, after the gain at 250 the
``fixed 4`` curve (the team it has now). Intervals: percentile bootstrap over the successful
runs of each curve, resampled independently; a resampled curve that never settles counts as an
infinite time (so the interval can be unbounded above), and a mean curve that never settles
gives the verdict :data:`~escort_agent.paper.stats.NOT_SETTLED`.
"""

from __future__ import annotations

import math

import numpy as np

SMOOTH = 5
BAND = 0.2
HOLD = 10
PEAK = 10
PLATEAU = (75, 125)
N_BOOT = 300
CURVES = ("fixed 3", "fixed 4", "4 -> 3 -> 4")


def max_angular_gap(env) -> np.ndarray:
    """(B,) largest angle (degrees) between neighbouring active escorts seen from the payload;
    NaN with fewer than two escorts."""
    from escort_sim.geometry import min_image_delta

    s = env.state
    d = min_image_delta(s.escort_pos - s.payload_pos[:, None, :], env.cfg.world.size)
    ang = np.degrees(np.arctan2(d[..., 1], d[..., 0]))  # (B, E)
    out = np.full(ang.shape[0], np.nan, np.float32)
    for b in range(ang.shape[0]):
        a = np.sort(ang[b][s.active[b]])
        if a.size >= 2:
            out[b] = float(np.max(np.diff(np.concatenate([a, a[:1] + 360.0]))))
    return out


def smooth(x: np.ndarray, w: int = SMOOTH) -> np.ndarray:
    x = np.asarray(x, np.float64)
    k = np.ones(w)
    return np.convolve(x, k, mode="same") / np.convolve(np.ones_like(x), k, mode="same")


def settle(curve: np.ndarray, target: np.ndarray, t0: int, end: int) -> float:
    """Steps after ``t0`` until ``curve`` settles onto ``target`` (both smoothed here)."""
    dev = np.abs(smooth(curve) - smooth(target))
    peak = float(np.nanmax(dev[t0:t0 + PEAK]))
    if not math.isfinite(peak):
        return float("nan")
    ok = dev <= BAND * peak
    for i in range(t0, end - HOLD + 1):
        if ok[i:i + HOLD].all():
            return float(i - t0)
    return float("nan")


def _initial(curve: np.ndarray, end: int) -> float:
    """Steps from the spawn until ``curve`` settles onto its own plateau (its smoothed mean over
    steps :data:`PLATEAU`)."""
    return settle(curve, np.full(len(curve), smooth(curve)[PLATEAU[0]:PLATEAU[1]].mean()), 0, end)


def _interval(steps: float, boot: list[float]) -> dict:
    """``{"steps", "lo", "hi", "boot_valid"}``: percentile interval of the bootstrap values (none
    with fewer than 20). A resampled curve that never settles within the window counts as an
    infinite time, not as a missing one: dropping those would bias the interval toward fast
    settling. So ``hi`` is ``inf`` when more than 2.5% of the curves never settle, and both ends
    are ``inf`` when more than 97.5% never do. ``boot_valid``: how many settled."""
    b = np.asarray([x if math.isfinite(x) else math.inf for x in boot], np.float64)
    lo = hi = None
    if b.size >= 20:
        lo = float(np.percentile(b, 2.5, method="lower"))
        hi = float(np.percentile(b, 97.5, method="higher"))
    return {"steps": steps, "lo": lo, "hi": hi, "boot_valid": int(np.isfinite(b).sum())}


def times(curves: dict[str, np.ndarray], loss: int, gain: int) -> dict[str, float]:
    """``{"initial", "loss", "gain"}`` settling times of one kind of curve."""
    f3, f4, sw = (np.asarray(curves[k], np.float64) for k in CURVES)
    return {"initial": _initial(f4, loss), "loss": settle(sw, f3, loss, gain), "gain": settle(sw, f4, gain, len(f4))}


def repositioning(curves: dict[str, np.ndarray], loss: int, gain: int,
                  runs: dict[str, np.ndarray] | None = None, seed: int = 0) -> dict[str, dict]:
    """``{"initial"|"loss"|"gain": {"steps", "lo", "hi"}}`` with bootstrap intervals when the
    per-run curves ``runs`` (``(n, T)`` by curve name) are given."""
    est = times(curves, loss, gain)
    boot: dict[str, list[float]] = {k: [] for k in est}
    if runs:
        gen = np.random.default_rng(seed)
        for _ in range(N_BOOT):
            c = {k: np.nanmean(v[gen.integers(0, len(v), len(v))], axis=0) for k, v in runs.items()}
            for k, v in times(c, loss, gain).items():
                boot[k].append(v)
    return {k: _interval(v, boot[k]) for k, v in est.items()}


def initial_positioning(curve: np.ndarray, runs: np.ndarray | None = None, end: int = 125,
                        seed: int = 0) -> dict:
    """``{"steps", "lo", "hi", "boot_valid"}``: the initial settling time of one team's curve onto
    its own plateau (as ``times()["initial"]`` for fixed 4), with a bootstrap over ``runs``."""
    boot = []
    if runs is not None and len(runs):
        gen = np.random.default_rng(seed)
        boot = [_initial(np.nanmean(runs[gen.integers(0, len(runs), len(runs))], axis=0), end) for _ in range(N_BOOT)]
    return _interval(_initial(np.asarray(curve, np.float64), end), boot)


HOW = (f"settling time: {SMOOTH}-step smoothing, within {BAND:.0%} of the largest deviation in the first {PEAK} "
       f"steps for {HOLD} steps (escort_agent/paper/loss_gain.py)")
