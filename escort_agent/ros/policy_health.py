"""Is the escort's policy still sane? Plain Python (no ROS, no torch), driven by the escort node.

An exported policy returns a finite world-frame velocity already clipped to
``escorts.max_speed`` (docs/architecture.md). An output that is not finite, or faster than that
(beyond float rounding), means the network or its file is broken: the node still publishes the
sanitized command (zero, or clipped onto the speed circle), but :class:`PolicyHealth` counts it,
says when to log it (the first of each kind), when to publish a ``policy_fault`` event (thinned
like every repeated event) and when to give up (``max_consecutive`` bad outputs in a row; 0 =
never).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from escort_msgs_py.events import thinned

NONFINITE, OVERSPEED = "nonfinite", "overspeed"
SPEED_TOLERANCE = 1e-3
"""Relative slack on ``max_speed`` for float32 rounding of an output clipped onto the circle."""


@dataclass(frozen=True)
class HealthCheck:
    reason: str | None        # None: a good output; else NONFINITE or OVERSPEED
    count: int = 0            # bad outputs of this reason so far
    consecutive: int = 0      # bad outputs in a row, this one included
    first: bool = False       # the first of its reason: log it
    publish_event: bool = False
    fatal: bool = False       # max_consecutive reached: stop the escort


GOOD = HealthCheck(None)


@dataclass
class PolicyHealth:
    max_speed: float
    max_consecutive: int = 25
    counts: dict = field(default_factory=dict)  # reason -> count
    consecutive: int = 0
    outputs: int = 0

    def check(self, vx: float, vy: float) -> HealthCheck:
        """Classify one raw policy output ``(vx, vy)`` (m/s)."""
        self.outputs += 1
        if not (math.isfinite(vx) and math.isfinite(vy)):
            reason = NONFINITE
        elif math.hypot(vx, vy) > self.max_speed * (1.0 + SPEED_TOLERANCE):
            reason = OVERSPEED
        else:
            self.consecutive = 0
            return GOOD
        n = self.counts[reason] = self.counts.get(reason, 0) + 1
        self.consecutive += 1
        return HealthCheck(reason, n, self.consecutive, first=n == 1, publish_event=thinned(n),
                           fatal=0 < self.max_consecutive <= self.consecutive)

    @property
    def bad(self) -> int:
        return sum(self.counts.values())
