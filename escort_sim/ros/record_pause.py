"""Pausing and resuming a recording while the simulator runs (``record_paused``), and the
spans it makes (plain Python: the node only converts the parameter and calls).

Like ``ros2 bag record``'s pause and resume: while paused, nothing is written -- no scans, no
ground truth, no commands, no events -- and the file has a gap in sim time; the simulator
steps exactly as before. Each span, recorded or paused, is kept with its first step, its step
count and its wall time, so that the summary says which steps are in the file and a benchmark
can compare the lockstep rate with and without recording in adjacent spans of one run
(``bench/record_toggle.py``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

MAX_SPANS = 10_000
"""Spans kept in the summary (the oldest are dropped beyond it, and counted)."""


@dataclass
class Span:
    recording: bool
    first_step: int
    steps: int = 0
    wall_s: float = 0.0


class RecordSpans:
    """The recording's spans. ``start(step, now)`` when stepping starts; ``set_paused(paused,
    step, now)`` on each change (a change to the current state is a no-op and returns False);
    ``close(step, now)`` when stepping ends. ``step`` is the global step counter, ``now`` wall
    seconds."""

    def __init__(self, *, paused: bool = False) -> None:
        self.paused = bool(paused)
        self.spans: list[Span] = []
        self.dropped = 0
        self._open_at: float | None = None

    def start(self, step: int, now: float) -> None:
        if self._open_at is None:
            self._open(step, now)

    def set_paused(self, paused: bool, step: int, now: float) -> bool:
        paused = bool(paused)
        if paused == self.paused:
            return False
        if self._open_at is not None:
            self._end(step, now)
            self.paused = paused
            self._open(step, now)
        else:
            self.paused = paused
        return True

    def close(self, step: int, now: float) -> None:
        if self._open_at is not None:
            self._end(step, now)
            self._open_at = None

    @property
    def paused_steps(self) -> int:
        return sum(s.steps for s in self.spans if not s.recording)

    def as_list(self) -> list[dict]:
        return [asdict(s) for s in self.spans]

    def _open(self, step: int, now: float) -> None:
        if len(self.spans) >= MAX_SPANS:
            self.spans.pop(0)
            self.dropped += 1
        self.spans.append(Span(recording=not self.paused, first_step=int(step)))
        self._open_at = float(now)

    def _end(self, step: int, now: float) -> None:
        span = self.spans[-1]
        span.steps = int(step) - span.first_step
        span.wall_s = round(float(now) - self._open_at, 6)
