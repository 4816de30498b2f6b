"""A bounded latency record: a log-spaced histogram instead of a list of samples (plain Python).

The simulator measures one scan -> command latency per accepted answer: a long lockstep run
gives millions. :class:`LatencyHistogram` keeps counts in fixed bins whose edges grow by
:data:`BIN_RATIO` (2 %) from :data:`LOW_NS` (1 µs) to :data:`HIGH_NS` (1,000 s), so its memory is
constant (~1,050 counters) and every percentile it reports lies within 2 % of the exact one (the
bin's geometric centre; below 1 µs and above 1,000 s the bins are open). ``n``, the minimum, the
maximum and the mean are exact.
"""

from __future__ import annotations

import math

import numpy as np

LOW_NS = 1_000
HIGH_NS = 1_000_000_000_000
BIN_RATIO = 1.02
_LOG_RATIO = math.log(BIN_RATIO)
N_BINS = int(math.ceil(math.log(HIGH_NS / LOW_NS) / _LOG_RATIO)) + 2
"""Bin 0 holds everything below LOW_NS, the last one everything from HIGH_NS up."""


class LatencyHistogram:
    def __init__(self) -> None:
        self.counts = np.zeros(N_BINS, np.int64)
        self.n = 0
        self.min_ns = 0
        self.max_ns = 0
        self._sum_ns = 0

    def add(self, ns: int) -> None:
        ns = int(ns)
        if ns < LOW_NS:
            i = 0
        elif ns >= HIGH_NS:
            i = N_BINS - 1
        else:
            i = 1 + int(math.log(ns / LOW_NS) / _LOG_RATIO)
        self.counts[min(i, N_BINS - 1)] += 1
        self.min_ns = ns if self.n == 0 else min(self.min_ns, ns)
        self.max_ns = max(self.max_ns, ns)
        self._sum_ns += ns
        self.n += 1

    def percentile_ns(self, q: float) -> float:
        """The ``q``-th percentile (0..100), within 2 % (clamped to the exact min and max)."""
        if self.n == 0:
            raise ValueError("no latencies recorded")
        rank = max(1, int(math.ceil(q / 100.0 * self.n)))
        i = int(np.searchsorted(np.cumsum(self.counts), rank))
        if i == 0:
            value = float(self.min_ns)
        elif i == N_BINS - 1:
            value = float(self.max_ns)
        else:
            lo = LOW_NS * BIN_RATIO ** (i - 1)
            value = lo * math.sqrt(BIN_RATIO)
        return min(max(value, float(self.min_ns)), float(self.max_ns))

    def summary_ms(self) -> dict:
        """``{"n", "p50", "p99", "max", "mean"}`` in milliseconds, or ``{"n": 0}``."""
        if self.n == 0:
            return {"n": 0}
        return {"n": self.n, "p50": self.percentile_ns(50) / 1e6, "p99": self.percentile_ns(99) / 1e6,
                "max": self.max_ns / 1e6, "mean": self._sum_ns / self.n / 1e6}
