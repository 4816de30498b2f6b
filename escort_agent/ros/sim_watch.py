"""Is the simulator still there? The escort node's view, as plain Python (no ROS).

The escort only hears from the simulator through its scans. In lockstep the simulator may be
silent for a while and alive (waiting for another escort, or for the team at the start), so
silence alone proves nothing; a SIGKILLed simulator, on the other hand, stays in the DDS graph for
the participant lease (~20 s). :class:`SimWatch` therefore declares the simulator lost only when
both hold for ``loss_timeout_s``: no scan triple arrived, and no simulator publisher is on the
graph (the node polls the graph and reports it). Before the simulator was first seen the escort
is waiting for it, not losing it. Scans after a loss: it is back.
"""

from __future__ import annotations

from dataclasses import dataclass

WAITING, PRESENT, LOST = "waiting", "present", "lost"


@dataclass(frozen=True)
class SimLost:
    silent_s: float   # seconds since the last scan triple (or since it was last on the graph)


@dataclass(frozen=True)
class SimBack:
    lost_s: float


class SimWatch:
    def __init__(self, loss_timeout_s: float) -> None:
        self.loss_timeout_s = float(loss_timeout_s)
        self.state = WAITING
        self.last_heard: float | None = None   # last scan, or last time the graph showed it
        self.absent_since: float | None = None
        self.lost_at: float | None = None
        self.losses = 0

    def scans(self, now: float) -> SimBack | None:
        """A scan triple arrived at ``now``."""
        self.last_heard = now
        self.absent_since = None
        if self.state == LOST:
            self.state = PRESENT
            return SimBack(now - self.lost_at)
        self.state = PRESENT
        return None

    def poll(self, on_graph: bool, now: float) -> SimLost | None:
        """The graph was read at ``now``: is a simulator publisher (its scan topics) on it?"""
        if on_graph:
            self.absent_since = None
            if self.state == WAITING:
                self.state = PRESENT
                self.last_heard = now
            return None
        if self.state != PRESENT:
            return None
        if self.absent_since is None:
            self.absent_since = now
        quiet_since = max(self.last_heard if self.last_heard is not None else now, self.absent_since)
        if now - quiet_since >= self.loss_timeout_s:
            self.state = LOST
            self.lost_at = now
            self.losses += 1
            return SimLost(round(now - (self.last_heard if self.last_heard is not None else now), 3))
        return None
