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

from dataclasses import dataclass, field

from escort_msgs_py.events import thinned

NONFINITE, OVERSPEED = "nonfinite", "overspeed"
"""What is wrong with an output: the node classifies it with ``escort_msgs_py.convert.sanitize_velocity``
(its ``nonfinite`` and ``clipped`` statuses; ``clipped`` allows float32 rounding on the circle)."""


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
    max_consecutive: int = 25
    counts: dict = field(default_factory=dict)  # reason -> count
    consecutive: int = 0
    outputs: int = 0

    def check(self, reason: str | None) -> HealthCheck:
        """Record one policy output: ``None`` if it was good, else NONFINITE or OVERSPEED."""
        self.outputs += 1
        if reason is None:
            self.consecutive = 0
            return GOOD
        if reason not in (NONFINITE, OVERSPEED):
            raise ValueError(f"unknown policy fault {reason!r}; expected {NONFINITE} or {OVERSPEED}")
        n = self.counts[reason] = self.counts.get(reason, 0) + 1
        self.consecutive += 1
        return HealthCheck(reason, n, self.consecutive, first=n == 1, publish_event=thinned(n),
                           fatal=0 < self.max_consecutive <= self.consecutive)

    @property
    def bad(self) -> int:
        return sum(self.counts.values())
