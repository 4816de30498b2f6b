"""Claim rows: the paper's number, ours with its 95% interval, and the verdict.

A row is a plain dict (it goes into ``results.json`` as is)::

    {"claim": str, "paper": str, "paper_value": float | None, "unit": a key of UNITS,
     "ours": float | None, "lo": float | None, "hi": float | None, "verdict": str, "note": str}

Rates and differences of rates are stored as fractions and shown in percent / percentage points;
breach times are percent of steps already.
"""

from __future__ import annotations

import math
from typing import Optional

import numpy as np

from escort_sim.metrics import mean_ci

from .stats import NOT_RUN, NOT_SETTLED, bootstrap_ci, diff_ci, rate_ci, ratio_ci, verdict

NO_NUMBER = "no number"
"""Verdict of a row the paper gives no number for (a diagnostic or our own parameter)."""


def row(claim: str, paper: str, paper_value: Optional[float], unit: str, ours: Optional[float],
        lo: Optional[float], hi: Optional[float], *, higher_is_better: bool = True, kind: str = "equal",
        note: str = "") -> dict:
    if ours is None or (isinstance(ours, float) and math.isnan(ours)):
        v = NOT_RUN
    elif paper_value is None:
        v = NO_NUMBER
    else:
        if lo is None or hi is None:  # no interval: judged on the estimate alone
            note = (note + "; " if note else "") + "no interval"
        v = verdict(paper_value, ours if lo is None else lo, ours if hi is None else hi,
                    higher_is_better=higher_is_better, claim=kind)
    clean = (lambda x: None if x is None or (isinstance(x, float) and not math.isfinite(x)) else float(x))
    out = {"claim": claim, "paper": paper, "paper_value": paper_value, "unit": unit, "ours": clean(ours),
           "lo": clean(lo), "hi": clean(hi), "verdict": v, "note": note}
    if clean(ours) is not None and lo is not None and hi is not None and hi == math.inf:
        out["hi_unbounded"] = True  # results.json stays plain JSON (no Infinity); shown as "lo to ∞"
    return out


def unsettled_row(claim: str, paper: str, paper_value: Optional[float], unit: str, note: str) -> dict:
    """A settling time whose experiment ran but whose mean curve never settled (verdict
    :data:`NOT_SETTLED`, not :data:`NOT_RUN`: nothing is missing)."""
    return {**row(claim, paper, paper_value, unit, None, None, None, note=note), "verdict": NOT_SETTLED}


def missing_row(claim: str, paper: str, note: str) -> dict:
    return row(claim, paper, None, "", None, None, None, note=note)


def successes(res: dict) -> tuple[int, int]:
    s = res["summary"]
    n = int(s["episodes"])
    return int(round(s["success_rate"] * n)), n


def rate(res: dict) -> tuple[float, float, float]:
    x, n = successes(res)
    lo, hi = rate_ci(x, n)
    return x / n, lo, hi


def pooled_rate(results: list[dict]) -> tuple[float, float, float]:
    x = sum(successes(r)[0] for r in results)
    n = sum(successes(r)[1] for r in results)
    lo, hi = rate_ci(x, n)
    return x / n, lo, hi


def rate_diff(a: dict, b: dict) -> tuple[float, float, float]:
    return diff_ci(*successes(a), *successes(b))


def rate_ratio(a: dict, base: dict) -> tuple[float, float, float]:
    return ratio_ci(*successes(a), *successes(base))


def breach(res: dict) -> np.ndarray:
    return np.array([e["breach_time"] for e in res["episodes"]], np.float64)


def breach_mean(res: dict) -> tuple[float, float, float]:
    return mean_ci(breach(res))


def breach_diff(a: dict, b: dict) -> tuple[float, float, float]:
    """Mean of ``breach(a) - breach(b)`` per episode (paired: the same episode ids)."""
    ia = [e["id"] for e in a["episodes"]]
    ib = [e["id"] for e in b["episodes"]]
    if ia != ib:
        raise ValueError("breach_diff: the two points ran different episodes")
    return mean_ci(breach(a) - breach(b))


def breach_reduction_ratio(pol: dict, ref: dict, none: dict) -> tuple[float, float, float]:
    """``(B_none - B_pol) / (B_none - B_ref)``: the share of the reference policy's breach-time
    reduction (against the payload alone) that ``pol`` keeps; paired bootstrap interval."""
    def stat(bp, br, bn):
        den = bn.mean() - br.mean()
        return (bn.mean() - bp.mean()) / den if den != 0 else float("nan")

    return bootstrap_ci(stat, [breach(pol), breach(ref), breach(none)])


UNITS = {"rate": " %", "rate_pp": " pp", "pct": " %", "pct_pp": " pp", "x": "×", "steps": " steps", "": ""}
"""``rate``: a fraction shown in percent; ``rate_pp``: a difference of fractions in percentage
points; ``pct`` / ``pct_pp``: a value already in percent (breach time) / a difference of two;
``x``: a ratio; ``steps``: control periods (0.2 s)."""


def fmt(value: Optional[float], unit: str) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    if math.isinf(value):
        return "∞" if value > 0 else "−∞"
    scale, spec = _FORMATS.get(unit, (1.0, ".3g"))
    return format(scale * value, spec)


_FORMATS = {"rate": (100.0, ".1f"), "rate_pp": (100.0, "+.1f"), "pct": (1.0, ".1f"), "pct_pp": (1.0, "+.1f"),
            "x": (1.0, ".2f"), "steps": (1.0, ".0f")}
"""unit -> (scale, format spec) of :func:`fmt`."""


def fmt_row(r: dict) -> str:
    """``ours unit (lo to hi)``."""
    u = r["unit"]
    if r["ours"] is None:
        return "–"
    if r.get("hi_unbounded") and r["lo"] is not None:
        return f"{fmt(r['ours'], u)}{UNITS.get(u, '')} ({fmt(r['lo'], u)} to ∞)"
    if r["lo"] is None or r["hi"] is None:
        return f"{fmt(r['ours'], u)}{UNITS.get(u, '')}"
    return f"{fmt(r['ours'], u)}{UNITS.get(u, '')} ({fmt(r['lo'], u)} to {fmt(r['hi'], u)})"
