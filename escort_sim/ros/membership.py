"""Who is in the team: join/leave decisions of the simulator as plain Python (docs/ros.md).

:class:`Roster` keeps one :class:`Member` per escort id and turns observations into decisions:

* :meth:`~Roster.graph` -- a snapshot of the ROS graph (per id, the command topics it publishes
  and the publisher gids on each) -> :class:`Discovered` (a new id: create its publishers),
  :class:`Refused` (id out of range, or a second publisher for an active id), :class:`Rejoin`
  (a new instance of an evicted id), :class:`Left` (every command publisher gone: a clean exit);
* :meth:`~Roster.watchdog` -> :class:`Left` (``timeout``) for an active escort that has left a
  triple unanswered for ``escort_timeout_s`` (dead or hung);
* :meth:`~Roster.command_received` -> :class:`Rejoin` when an evicted escort speaks again;
* :meth:`~Roster.ready` -> whether a pending escort can be added (its topics matched, or
  ``join_timeout_s`` passed).

The simulator node (:mod:`escort_sim.ros.sim_node`) reads the graph, carries the decisions out
(env, publishers, events) and calls :meth:`Roster.activated` / :meth:`Roster.left`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping, Union

PENDING, ACTIVE, EVICTED, REMOVED = "pending", "active", "evicted", "removed"
"""Member states: pending -> active -> (evicted -> pending -> active ...); removed = gone."""


@dataclass
class Member:
    """The simulator's view of one escort id."""

    k: int
    state: str = PENDING
    known_gids: set = field(default_factory=set)       # command publishers seen for this id
    stale_sub_gids: set = field(default_factory=set)   # scan subscriptions of a dead instance
    pending_since: float = 0.0
    ready: bool = False
    first_unanswered: float | None = None  # when its oldest unanswered triple went out
    last_cmd_wall: float = 0.0
    joined_wall: float = 0.0
    commands: int = 0
    timeouts: int = 0
    rejected: dict = field(default_factory=dict)       # reason -> count
    warned: set = field(default_factory=set)           # reasons already logged as warnings


@dataclass(frozen=True)
class Discovered:
    k: int


@dataclass(frozen=True)
class Refused:
    k: int
    reason: str   # for the escort_refused event
    message: str  # for the log


@dataclass(frozen=True)
class Rejoin:
    k: int
    why: str


@dataclass(frozen=True)
class Left:
    k: int
    reason: str    # "shutdown" (clean exit) or "timeout" (watchdog)
    destroy: bool  # forget the id (shutdown) or keep it to rejoin (timeout)


Decision = Union[Discovered, Refused, Rejoin, Left]

MAX_EVENTS_PER_REASON = 20
"""command_rejected events per (escort, reason) before they are thinned to every 100th."""


@dataclass(frozen=True)
class Rejection:
    """What to do about the ``count``-th rejected command of one escort for one reason."""

    count: int
    publish_event: bool  # the first MAX_EVENTS_PER_REASON, then every 100th
    warn: bool           # the first of a kind that is logged once per escort


GraphSnapshot = Mapping[int, Mapping[str, set]]
"""escort id -> {command topic (relative) -> publisher gids}, ids with at least one publisher."""


class Roster:
    def __init__(self, max_escorts: int, *, join_timeout_s: float, escort_timeout_s: float) -> None:
        self.max_escorts = int(max_escorts)
        self.join_timeout_s = float(join_timeout_s)
        self.escort_timeout_s = float(escort_timeout_s)
        self.members: dict[int, Member] = {}
        self.refused: dict[int, set] = {}  # id -> gids refused (so each is reported once)

    def get(self, k: int) -> Member | None:
        return self.members.get(k)

    def in_state(self, state: str) -> list[int]:
        return sorted(k for k, m in self.members.items() if m.state == state)

    # ------------------------------------------------------------------ graph
    def graph(self, seen: GraphSnapshot, now: float) -> list[Decision]:
        """Decisions for one snapshot of the graph (see the module docstring), in id order."""
        out: list[Decision] = []
        for k in sorted(seen):
            gids = set().union(*seen[k].values())
            if k >= self.max_escorts:
                new = gids - self.refused.get(k, set())
                if new:
                    self.refused.setdefault(k, set()).update(new)
                    out.append(Refused(k, f"id {k} >= escorts.max_count={self.max_escorts}",
                                       f"refusing escort {k}: ids must be < escorts.max_count={self.max_escorts}"))
                continue
            m = self.members.get(k)
            if m is None:
                self.members[k] = m = Member(k=k, known_gids=set(gids), pending_since=now)
                out.append(Discovered(k))
            elif m.state == EVICTED and gids - m.known_gids:
                self._rejoin(m, now)
                out.append(Rejoin(k, "a new instance appeared"))
            elif m.state == ACTIVE:
                extra = gids - m.known_gids - self.refused.get(k, set())
                if extra and len(gids) > 1:
                    self.refused.setdefault(k, set()).update(extra)
                    out.append(Refused(k, f"duplicate id {k}",
                                       f"a second node publishes commands for escort {k}; refusing it "
                                       f"(duplicate id)"))
            m.known_gids |= gids
        for k in sorted(self.members):
            if k not in seen:  # every command publisher of k is gone: clean exit
                out.append(Left(k, "shutdown", destroy=True))
        return out

    # ------------------------------------------------------------------ liveness
    def watchdog(self, now: float) -> list[Left]:
        """Active escorts silent for ``escort_timeout_s`` with a triple to answer."""
        out = []
        for k in sorted(self.members):
            m = self.members[k]
            if m.state == ACTIVE and m.first_unanswered is not None \
                    and now - m.first_unanswered > self.escort_timeout_s:
                m.timeouts += 1
                out.append(Left(k, "timeout", destroy=False))
        return out

    def triple_sent(self, k: int, now: float) -> None:
        m = self.members[k]
        if m.first_unanswered is None:
            m.first_unanswered = now

    def command_received(self, k: int, now: float) -> Rejoin | None:
        """Escort ``k`` sent a command (any kind); an evicted one rejoins."""
        m = self.members[k]
        m.last_cmd_wall = now
        m.first_unanswered = None
        m.commands += 1
        if m.state == EVICTED:
            self._rejoin(m, now)
            return Rejoin(k, "it is answering again")
        return None

    def rejected(self, k: int, reason: str, *, warn_once: bool = False) -> Rejection:
        """Count a rejected (or sanitized) command of escort ``k``; ``warn_once``: the reason is
        logged as a warning the first time only."""
        m = self.members[k]
        n = m.rejected[reason] = m.rejected.get(reason, 0) + 1
        warn = warn_once and reason not in m.warned
        if warn:
            m.warned.add(reason)
        return Rejection(n, n <= MAX_EVENTS_PER_REASON or n % 100 == 0, warn)

    # ------------------------------------------------------------------ joining
    def ready(self, k: int, matched: bool, now: float) -> tuple[bool, bool]:
        """``(ready, forced)``: a pending escort is ready once its topics have ``matched``, or
        when ``join_timeout_s`` has passed since it was discovered (``forced``)."""
        m = self.members[k]
        if m.ready:
            return True, False
        if matched:
            m.ready = True
            return True, False
        if now - m.pending_since > self.join_timeout_s:
            m.ready = True
            return True, True
        return False, False

    def activated(self, k: int, now: float) -> None:
        m = self.members[k]
        m.state = ACTIVE
        m.first_unanswered = None
        m.joined_wall = now

    def left(self, k: int, *, destroy: bool, stale_sub_gids: set | None = None) -> bool:
        """Record that ``k`` left; returns whether it was active (in the world)."""
        m = self.members[k]
        was_active = m.state == ACTIVE
        m.ready = False
        if destroy:
            m.state = REMOVED
            del self.members[k]
        else:
            m.state = EVICTED
            m.stale_sub_gids |= set(stale_sub_gids or ())
        return was_active

    def _rejoin(self, m: Member, now: float) -> None:
        m.state = PENDING
        m.ready = False
        m.pending_since = now
