"""The simulator's bounded latency record (escort_sim.ros.latency)."""

from __future__ import annotations

import numpy as np
import pytest

from escort_sim.ros.latency import BIN_RATIO, N_BINS, LatencyHistogram


def test_percentiles_within_two_percent_and_memory_constant():
    rng = np.random.default_rng(0)
    ns = (rng.lognormal(mean=np.log(4e5), sigma=0.8, size=200_000)).astype(np.int64)  # ~0.4 ms, heavy tail
    h = LatencyHistogram()
    for v in ns.tolist():
        h.add(v)
    assert h.counts.shape == (N_BINS,) and N_BINS < 1100 and h.n == ns.size  # no list of samples
    for q in (50, 90, 99, 99.9):
        exact = np.percentile(ns, q, method="inverted_cdf")
        assert abs(h.percentile_ns(q) / exact - 1) <= BIN_RATIO - 1, q
    s = h.summary_ms()
    assert s["max"] == ns.max() / 1e6 and s["mean"] == pytest.approx(ns.mean() / 1e6)


def test_edges_and_empty():
    h = LatencyHistogram()
    assert h.summary_ms() == {"n": 0}
    with pytest.raises(ValueError):
        h.percentile_ns(50)
    for v in (10, 500, 2 * 10**12):  # below the first bin, and beyond the last
        h.add(v)
    assert h.percentile_ns(0) == 10 and h.percentile_ns(100) == 2 * 10**12
    assert h.summary_ms()["n"] == 3
