"""The lockstep protocol as plain Python: which answer belongs to which step (docs/ros.md).

:class:`StepArbiter` knows nothing of ROS. The simulator node tells it what happened --
:meth:`~StepArbiter.step_published` (step ``stamp_ns`` went out to these escorts),
:meth:`~StepArbiter.command` (escort ``k`` answered, stamped or plain),
:meth:`~StepArbiter.tick` (time passed), :meth:`~StepArbiter.stepped`, :meth:`~StepArbiter.remove`
-- and acts on the decisions it returns: apply the step's commands and advance, re-send a
triple, idle the missing escorts, reject a command as ``late`` or ``stale``.

Matching, per escort ``k`` and the current step (stamp ``cur``):

* stamped (``TwistStamped`` echoing the triple's stamp): stamp ``cur`` and ``k`` still owes
  the step -> accepted; ``cur`` again after acceptance -> a duplicate (ignored); the stamp of
  ``k``'s last accepted answer after the step advanced -> a duplicate as many times as that
  triple had been re-sent to ``k`` (its answers to the re-sent triples), else ``late``; any other
  older stamp -> ``late``; any other -> ``stale``;
* plain (``Twist``): a reply owed from a timed-out step is consumed first (``late``); else the
  step's answer if ``k`` still owes it; else ``stale``.

Real-time mode (no barrier) applies each escort's latest command; a stamped one must answer a
published step, newer than the last one applied and at most ``max_age_ns`` old
(:func:`realtime_verdict`).

A step is complete when every escort it was published to has answered; :meth:`tick` re-sends
an unanswered triple after ``resend_after_s`` x 1, 2, 3 and, after ``step_timeout_s``, times
the step out (the missing escorts idle; a plain one then owes one late reply). With nobody to
wait for, :meth:`tick` advances at ``idle_period_s`` after the last step.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Iterable

RESEND_AFTER_S = 0.1
MAX_RESENDS = 3
"""An escort that has not answered after 0.1, 0.2, 0.3 s gets the same triple again."""


class Verdict(str, enum.Enum):
    ACCEPT = "accept"        # the answer to the current step: apply it
    DUPLICATE = "duplicate"  # the same answer again (to a re-sent triple): already applied
    LATE = "late"            # an answer to an earlier step: discard
    STALE = "stale"          # an answer to no step awaiting it: discard


@dataclass(frozen=True)
class CommandDecision:
    verdict: Verdict
    complete: bool = False           # the step has all its answers: advance now
    answered_ns: int | None = None   # a rejected stamped answer: the stamp it named


@dataclass(frozen=True)
class TickDecision:
    resend: tuple[int, ...] = ()     # re-send the current triple to these escorts
    timed_out: tuple[int, ...] = ()  # step timeout: these escorts idle this step
    advance: bool = False            # step now (timeout, or nobody to wait for)


NOTHING = TickDecision()


@dataclass
class _Step:
    stamp_ns: int
    published: float
    expected: frozenset[int]
    replies: dict[int, tuple[float, float]] = field(default_factory=dict)
    resends: dict[int, int] = field(default_factory=dict)

    @property
    def missing(self) -> list[int]:
        return sorted(self.expected - set(self.replies))


class StepArbiter:
    """Lockstep matching of answers to steps (see the module docstring). Times are seconds on
    any monotonic clock; stamps are integer nanoseconds."""

    def __init__(self, step_timeout_s: float, idle_period_s: float, *,
                 resend_after_s: float = RESEND_AFTER_S, max_resends: int = MAX_RESENDS) -> None:
        self.step_timeout_s = float(step_timeout_s)
        self.idle_period_s = float(idle_period_s)
        self.resend_after_s = float(resend_after_s)
        self.max_resends = int(max_resends)
        self._step = _Step(stamp_ns=0, published=0.0, expected=frozenset())
        self._last_step = 0.0
        self._owed: dict[int, int] = {}
        self._accepted: dict[int, int] = {}  # escort -> stamp of its last accepted (stamped) answer
        self._echoes: dict[int, int] = {}  # escort -> answers to re-sent triples of that step still due
        self._plain: set[int] = set()
        self.step_timeouts = 0
        self.resends = 0

    # ------------------------------------------------------------------ what happened
    def step_published(self, stamp_ns: int, expected: Iterable[int], now: float) -> None:
        """Step ``stamp_ns`` went out to ``expected`` (the escorts sent its scan triple)."""
        exp = frozenset(expected)
        self._step = _Step(stamp_ns=int(stamp_ns), published=now, expected=exp,
                           resends={k: 0 for k in exp})

    def stepped(self, now: float) -> None:
        """The physics took a step (paces the steps when nobody is expected)."""
        self._last_step = now

    def set_plain(self, k: int, plain: bool) -> None:
        """Whether escort ``k`` publishes plain Twists (owed-reply accounting applies)."""
        (self._plain.add if plain else self._plain.discard)(k)

    def is_plain(self, k: int) -> bool:
        return k in self._plain

    def reset(self, k: int) -> None:
        """Escort ``k`` (re)joined: it owes nothing."""
        self._owed.pop(k, None)
        self._accepted.pop(k, None)
        self._echoes.pop(k, None)

    def owed(self, k: int) -> int:
        """Late replies escort ``k`` still owes (plain Twist only)."""
        return self._owed.get(k, 0)

    def command(self, k: int, vx: float, vy: float, *, stamp_ns: int | None) -> CommandDecision:
        """Escort ``k`` (active) sent ``(vx, vy)``: stamped with ``stamp_ns``, or plain (None)."""
        step = self._step
        if stamp_ns is not None:
            cur = step.stamp_ns
            if stamp_ns == cur and k in step.expected and k not in step.replies:
                self._accepted[k], self._echoes[k] = stamp_ns, step.resends.get(k, 0)
                return self._accept(k, vx, vy)
            if stamp_ns == cur and k in step.replies:
                return CommandDecision(Verdict.DUPLICATE)
            if stamp_ns == self._accepted.get(k) and self._echoes.get(k, 0) > 0:
                # its answer to a re-sent triple, read after the step advanced: already applied
                self._echoes[k] -= 1
                return CommandDecision(Verdict.DUPLICATE)
            return CommandDecision(Verdict.LATE if stamp_ns < cur else Verdict.STALE, answered_ns=stamp_ns)
        if self._owed.get(k, 0) > 0:
            self._owed[k] -= 1
            return CommandDecision(Verdict.LATE)
        if k in step.expected and k not in step.replies:
            return self._accept(k, vx, vy)
        return CommandDecision(Verdict.STALE)

    def remove(self, k: int) -> bool:
        """Escort ``k`` left: nobody waits for it. True if the step is now complete."""
        step = self._step
        step.expected = step.expected - {k}
        step.replies.pop(k, None)
        step.resends.pop(k, None)
        return self.complete

    def tick(self, now: float) -> TickDecision:
        """Time passed: re-send overdue triples, time the step out, or pace an empty step."""
        step = self._step
        if not step.expected:
            return TickDecision(advance=True) if now - self._last_step >= self.idle_period_s else NOTHING
        age = now - step.published
        resend = []
        for k in step.missing:
            n = step.resends.get(k, 0)
            if n < self.max_resends and age > self.resend_after_s * (n + 1):
                step.resends[k] = n + 1
                self.resends += 1
                resend.append(k)
        if age <= self.step_timeout_s:
            return TickDecision(resend=tuple(resend)) if resend else NOTHING
        missing = tuple(step.missing)
        self.step_timeouts += 1
        for k in missing:
            if k in self._plain:
                self._owed[k] = self._owed.get(k, 0) + 1
        return TickDecision(resend=tuple(resend), timed_out=missing, advance=True)

    # ------------------------------------------------------------------ state
    @property
    def complete(self) -> bool:
        """Every escort the step was published to has answered (and there was one)."""
        step = self._step
        return bool(step.expected) and step.expected.issubset(step.replies)

    @property
    def replies(self) -> dict[int, tuple[float, float]]:
        """The accepted ``(vx, vy)`` per escort for the current step."""
        return dict(self._step.replies)

    @property
    def expected(self) -> frozenset[int]:
        return self._step.expected

    @property
    def stamp_ns(self) -> int:
        return self._step.stamp_ns

    def _accept(self, k: int, vx: float, vy: float) -> CommandDecision:
        self._step.replies[k] = (float(vx), float(vy))
        return CommandDecision(Verdict.ACCEPT, complete=self.complete)


def realtime_verdict(stamp_ns: int, current_ns: int, last_applied_ns: int | None, max_age_ns: int) -> Verdict:
    """Real-time mode, a stamped command answering step ``stamp_ns`` while step ``current_ns`` is
    the latest published: ACCEPT if it is no newer than ``current_ns``, newer than the last one
    applied for this escort and at most ``max_age_ns`` old; LATE if older; STALE if it names a
    step not published yet."""
    if stamp_ns > current_ns:
        return Verdict.STALE
    if (last_applied_ns is not None and stamp_ns <= last_applied_ns) or current_ns - stamp_ns > max_age_ns:
        return Verdict.LATE
    return Verdict.ACCEPT
