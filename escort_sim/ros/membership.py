"""Who is in the team and who may drive each escort: the simulator's decisions as plain Python
(docs/ros.md, "Joining, leaving and ownership").

:class:`Roster` keeps one :class:`Member` per escort id and turns observations into decisions.

**Ownership.** An id belongs to one *escort node instance*: the command publisher(s) of a node
named ``/escort_<k>/escort_<k>`` (:func:`escort_msgs_py.topics.escort_node_fqn`) first seen on
``/escort_<k>/cmd_vel`` or ``cmd_vel_stamped``. A publisher of any other node never owns an id
(no robot is spawned for it: :class:`Refused`, ``not an escort node``); a second escort node
instance that appears while the owner is there is refused for as long as it exists
(``duplicate id``). rclpy 7.1.6 does not tell a subscription callback which publisher sent a
message (its message info has timestamps and sequence numbers only), so a message is attributed
by its topic and the graph (:meth:`Roster.command`):

* on a command topic the owner does not publish on -> ``foreign`` (rejected);
* on the owner's topic while the graph shows no other live publisher there -> the owner's;
* on the owner's topic while another publisher shares it -> nobody can tell whose it is: the
  escort is *suspended* (``ambiguous``; it stays in the world and idles) until the other
  publisher is gone, and the messages are rejected as ``ambiguous``.

**Liveness.** :meth:`Roster.watchdog`: an active escort that leaves a triple unanswered for
``escort_timeout_s`` is suspended (``timeout``: it stays where it is, idles, nobody waits for
it); one suspended for ``remove_after_s`` more leaves the world (:class:`Left`, ``timeout``).
The owner speaking again resumes a suspended escort in place (:class:`Resume`), or
re-adds an evicted one (:class:`Rejoin`, spawned anew). A stamped escort suspended for ``timeout``
resumes only on its answer to a triple sent *since* its suspension: its first answers after a hang
are its backlog (``behind``: rejected as late), and a newer triple may still be held back by DDS
(a reliable reader delivers nothing past a sample lost while it was hung until the writer's next
heartbeat repairs it, up to 3 s). Each backlog answer asks for the current triple to be sent to
it alone (``probe``, at most every :data:`PROBE_RETRY_S`); its answer to that one resumes it. So a
resumed escort is one that receives current scans, and the lockstep never stalls on one that
does not yet (which would suspend it again: flapping). A plain-``Twist`` escort names no step:
any command resumes it. A new escort node instance appearing for
a suspended or evicted id takes it over (a restart; the old instance is retired). Every command
publisher of the owner gone from the graph -> :class:`Left` (``shutdown``).

**Rate.** Each member may send ``commands_per_step`` commands per published step
(:meth:`Roster.new_step` refills); more are rejected as ``rate`` before any other work.

The simulator node (:mod:`escort_sim.ros.sim_node`) reads the graph (:mod:`escort_sim.ros.sim_graph`),
carries the decisions out (env, publishers, events) and reports back (:meth:`Roster.activated`,
:meth:`Roster.left`).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Iterable, Mapping, Union

from escort_msgs_py.events import thinned
from escort_msgs_py.topics import escort_node_fqn

PENDING, ACTIVE, SUSPENDED, EVICTED, REMOVED = "pending", "active", "suspended", "evicted", "removed"
"""Member states: pending -> active <-> suspended -> evicted -> pending ...; removed = gone."""

TIMEOUT, AMBIGUOUS = "timeout", "ambiguous"
"""Why an escort is suspended."""

PROBE_RETRY_S = 0.1
"""A suspended escort answering triples from before its suspension is sent the current triple at
most this often (:attr:`CommandCheck.probe`)."""

COMMANDS_PER_STEP = 8
"""Default command budget per escort and step: one answer, up to three answers to re-sent triples,
and slack (``escort-agent`` sends one per triple)."""


@dataclass(frozen=True)
class Endpoint:
    """One publisher on the graph: its gid and the fully qualified name of its node ("" while
    discovery does not know the node: it is neither refused nor a candidate until it does, but it
    does share a topic)."""

    gid: bytes
    node: str


GraphSnapshot = Mapping[int, Mapping[str, Iterable[Endpoint]]]
"""escort id -> {command topic (relative) -> its publishers}, ids with at least one publisher."""


@dataclass
class Member:
    """The simulator's view of one escort id."""

    k: int
    state: str = PENDING
    owner: frozenset = frozenset()            # gids of the owning instance's command publishers
    owner_topics: frozenset = frozenset()     # the command topics it publishes on
    retired: set = field(default_factory=set)  # gids of instances it replaced (dead or hung)
    pending_since: float = 0.0
    ready: bool = False
    warned_unmatched: bool = False
    first_unanswered: float | None = None     # when its oldest unanswered triple went out
    suspended_since: float | None = None
    suspend_reason: str = ""
    probe_stamp_ns: int | None = None         # the first triple sent to it since its suspension
    probe_wall: float = -math.inf             # when the last one went out
    shared: frozenset = frozenset()           # other live publishers on the owner's topic
    budget: int = COMMANDS_PER_STEP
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
    reason: str                # for the escort_refused event
    message: str               # for the log
    publishers: tuple = ()     # (node, gid hex) of the refused publishers


@dataclass(frozen=True)
class Rejoin:
    k: int
    why: str
    new_instance: bool = False  # a restart took over: the old robot (if any) is replaced


@dataclass(frozen=True)
class Left:
    k: int
    reason: str    # "shutdown" (clean exit), "timeout" (suspended too long)
    destroy: bool  # forget the id (shutdown) or keep it to rejoin (timeout)


@dataclass(frozen=True)
class Suspend:
    k: int
    reason: str    # TIMEOUT or AMBIGUOUS


@dataclass(frozen=True)
class Resume:
    k: int
    why: str


Decision = Union[Discovered, Refused, Rejoin, Left, Suspend, Resume]


class Source(str, enum.Enum):
    """Whose command a message is (:meth:`Roster.command`)."""

    OWNER = "owner"          # apply it (the arbiter decides which step)
    PENDING = "pending"      # the owner's, but it is not in the world yet: drop silently
    FOREIGN = "foreign"      # not the owner's topic, or no owner: reject
    AMBIGUOUS = "ambiguous"  # the owner's topic is shared: nobody can tell: reject
    RATE = "rate"            # over the per-step budget: reject
    BEHIND = "behind"        # the owner's, suspended, answering a triple from before: reject as late


@dataclass(frozen=True)
class CommandCheck:
    source: Source
    wake: Resume | Rejoin | None = None  # the owner spoke again after a suspension or eviction
    probe: bool = False  # BEHIND: send it the current triple (then :meth:`Roster.probe_sent`)


@dataclass(frozen=True)
class Rejection:
    """What to do about the ``count``-th rejected command of one escort for one reason."""

    count: int
    publish_event: bool  # the first MAX_EVENTS_PER_REASON, then every 100th (events.thinned)
    warn: bool           # the first of a kind that is logged once per escort


def _hex(gid: bytes) -> str:
    return bytes(gid).hex()


class Roster:
    def __init__(self, max_escorts: int, *, join_timeout_s: float, escort_timeout_s: float,
                 remove_after_s: float = 2.0, commands_per_step: int = COMMANDS_PER_STEP) -> None:
        self.max_escorts = int(max_escorts)
        self.join_timeout_s = float(join_timeout_s)
        self.escort_timeout_s = float(escort_timeout_s)
        self.remove_after_s = float(remove_after_s)
        self.commands_per_step = int(commands_per_step)
        self.members: dict[int, Member] = {}
        self.refused: dict[int, set] = {}       # id -> gids refused (each reported once)
        self.foreign: dict[int, dict] = {}      # id -> reason -> count, for ids without a member

    def get(self, k: int) -> Member | None:
        return self.members.get(k)

    def in_state(self, *states: str) -> list[int]:
        return sorted(k for k, m in self.members.items() if m.state in states)

    # ------------------------------------------------------------------ graph
    def graph(self, seen: GraphSnapshot, now: float) -> list[Decision]:
        """Decisions for one snapshot of the graph (see the module docstring), in id order."""
        out: list[Decision] = []
        for k in sorted(seen):
            by_topic = {rel: frozenset(eps) for rel, eps in seen[k].items()}
            eps = frozenset().union(*by_topic.values())
            refused = self.refused.setdefault(k, set())
            refused &= {ep.gid for ep in eps}  # forget publishers that are gone
            if k >= self.max_escorts:
                new = sorted({ep for ep in eps if ep.gid not in refused}, key=lambda ep: ep.gid)
                if new:
                    refused.update(ep.gid for ep in new)
                    out.append(Refused(k, f"id {k} >= escorts.max_count={self.max_escorts}",
                                       f"refusing escort {k}: ids must be < escorts.max_count={self.max_escorts}",
                                       tuple((ep.node, _hex(ep.gid)) for ep in new)))
                continue
            fqn = escort_node_fqn(k)
            foreign = sorted({ep for ep in eps if ep.node not in (fqn, "") and ep.gid not in refused},
                             key=lambda ep: ep.gid)
            for ep in foreign:
                refused.add(ep.gid)
                out.append(Refused(k, f"not an escort node ({ep.node})",
                                   f"refusing the publisher of node {ep.node} on escort {k}'s command topics: "
                                   f"only the escort node {fqn} may drive escort {k}; its commands are rejected",
                                   ((ep.node, _hex(ep.gid)),)))
            m = self.members.get(k)
            if m is not None:
                m.retired &= {ep.gid for ep in eps}
            retired = m.retired if m is not None else set()
            candidates = {ep.gid for ep in eps if ep.node == fqn} - refused - retired
            topics_of = {gid: frozenset(rel for rel, e in by_topic.items() if gid in {x.gid for x in e})
                         for gid in candidates}
            if m is None:
                if candidates:
                    self.members[k] = self._new_member(k, candidates, topics_of, now)
                    out.append(Discovered(k))
                continue
            extra = candidates - m.owner
            if extra and m.state in (SUSPENDED, EVICTED) and m.suspend_reason != AMBIGUOUS:
                # a new instance for a silent id: a restart takes it over
                m.retired |= set(m.owner)
                self._own(m, extra, topics_of)
                self._rejoin(m, now)
                out.append(Rejoin(k, "a new instance appeared", new_instance=True))
            elif extra:
                refused.update(extra)
                out.append(Refused(k, f"duplicate id {k}",
                                   f"a second escort node instance publishes commands for escort {k}; "
                                   f"refusing it (duplicate id): run each id once",
                                   tuple((fqn, _hex(g)) for g in sorted(extra))))
            present = {ep.gid for ep in eps}
            if not m.owner & present:
                out.append(Left(k, "shutdown", destroy=True))
                continue
            live_others = frozenset(ep.gid for rel in m.owner_topics for ep in by_topic.get(rel, ())
                                    if ep.gid not in m.owner and ep.gid not in m.retired)
            out += self._ambiguity(m, live_others, now)
        for k in sorted(self.members):
            if k not in seen:  # every command publisher of k is gone: clean exit
                out.append(Left(k, "shutdown", destroy=True))
        return out

    def _new_member(self, k: int, gids: set, topics_of: dict, now: float) -> Member:
        m = Member(k=k, pending_since=now, budget=self.commands_per_step)
        self._own(m, gids, topics_of)
        return m

    @staticmethod
    def _own(m: Member, gids: set, topics_of: dict) -> None:
        m.owner = frozenset(gids)
        m.owner_topics = frozenset().union(*(topics_of[g] for g in gids))
        m.shared = frozenset()

    def _ambiguity(self, m: Member, live_others: frozenset, now: float) -> list[Decision]:
        m.shared = live_others
        if live_others and m.state == ACTIVE:
            self._suspend(m, AMBIGUOUS, now)
            return [Suspend(m.k, AMBIGUOUS)]
        if not live_others and m.state == SUSPENDED and m.suspend_reason == AMBIGUOUS:
            return [self._resume(m, "the other publisher on its command topic is gone")]
        return []

    # ------------------------------------------------------------------ liveness
    def watchdog(self, now: float) -> list[Decision]:
        """Suspend active escorts silent for ``escort_timeout_s`` with a triple to answer; remove
        escorts suspended for ``remove_after_s``."""
        out: list[Decision] = []
        for k in sorted(self.members):
            m = self.members[k]
            if m.state == ACTIVE and m.first_unanswered is not None \
                    and now - m.first_unanswered > self.escort_timeout_s:
                m.timeouts += 1
                self._suspend(m, TIMEOUT, now)
                out.append(Suspend(k, TIMEOUT))
            elif m.state == SUSPENDED and now - m.suspended_since > self.remove_after_s:
                out.append(Left(k, m.suspend_reason, destroy=False))
        return out

    def triple_sent(self, k: int, now: float) -> None:
        m = self.members[k]
        if m.first_unanswered is None:
            m.first_unanswered = now

    def new_step(self) -> None:
        """A step was published: refill every member's command budget."""
        for m in self.members.values():
            m.budget = self.commands_per_step

    def command(self, k: int, topic: str, now: float, *, answers_ns: int | None = None) -> CommandCheck:
        """A command for escort ``k`` arrived on relative command topic ``topic``, answering the
        triple stamped ``answers_ns`` (stamped commands; None: plain): whose is it? Counts it
        against the owner's budget; the owner speaking again wakes a suspended (:class:`Resume`;
        stamped and suspended for ``timeout``: only on an answer to a triple sent since, else
        ``BEHIND``) or evicted (:class:`Rejoin`) escort."""
        m = self.members.get(k)
        if m is None or topic not in m.owner_topics:
            return CommandCheck(Source.FOREIGN)
        if m.shared:
            return CommandCheck(Source.AMBIGUOUS)
        if m.budget <= 0:
            return CommandCheck(Source.RATE)
        m.budget -= 1
        m.last_cmd_wall = now
        m.first_unanswered = None
        m.commands += 1
        if m.state == SUSPENDED:
            if answers_ns is not None and m.suspend_reason == TIMEOUT and \
                    (m.probe_stamp_ns is None or answers_ns < m.probe_stamp_ns):
                return CommandCheck(Source.BEHIND, probe=now - m.probe_wall >= PROBE_RETRY_S)
            return CommandCheck(Source.OWNER, self._resume(m, "it is answering again"))
        if m.state == EVICTED:
            self._rejoin(m, now)
            m.ready = True  # the same instance: its scan subscriptions never went away
            return CommandCheck(Source.PENDING, Rejoin(k, "it is answering again"))
        if m.state == PENDING:
            return CommandCheck(Source.PENDING)
        return CommandCheck(Source.OWNER)

    def probe_sent(self, k: int, stamp_ns: int, now: float) -> None:
        """The current triple (stamp ``stamp_ns``) went out to suspended escort ``k`` alone."""
        m = self.members[k]
        m.probe_wall = now
        if m.probe_stamp_ns is None:
            m.probe_stamp_ns = int(stamp_ns)

    def rejected(self, k: int, reason: str, *, warn_once: bool = False) -> Rejection:
        """Count a rejected (or sanitized) command for escort ``k`` (member or not); ``warn_once``:
        the reason is logged as a warning the first time only."""
        m = self.members.get(k)
        counts = m.rejected if m is not None else self.foreign.setdefault(k, {})
        n = counts[reason] = counts.get(reason, 0) + 1
        warn = False
        if warn_once and m is not None and reason not in m.warned:
            m.warned.add(reason)
            warn = True
        return Rejection(n, thinned(n), warn)

    # ------------------------------------------------------------------ joining
    def ready(self, k: int, matched: bool, now: float) -> tuple[bool, bool]:
        """``(ready, warn)``: a pending escort is ready once its topics have ``matched`` (its
        command publisher is seen and its scan subscriptions match ours); ``warn`` once when that
        has not happened within ``join_timeout_s`` (it keeps waiting: nothing is spawned for a
        node that does not listen to its scans)."""
        m = self.members[k]
        if m.ready:
            return True, False
        if matched:
            m.ready = True
            return True, False
        if now - m.pending_since > self.join_timeout_s and not m.warned_unmatched:
            m.warned_unmatched = True
            return False, True
        return False, False

    def activated(self, k: int, now: float) -> None:
        m = self.members[k]
        m.state = ACTIVE
        m.first_unanswered = None
        m.suspended_since = None
        m.suspend_reason = ""
        m.joined_wall = now

    def left(self, k: int, *, destroy: bool) -> bool:
        """Record that ``k`` left the world; returns whether its robot was in it."""
        m = self.members[k]
        in_world = m.state in (ACTIVE, SUSPENDED)
        m.ready = False
        if destroy:
            m.state = REMOVED
            del self.members[k]
            # a replaced instance may still linger in the graph (a SIGKILLed process, ~20 s): it
            # must not be mistaken for a new escort once the member is gone
            self.refused.setdefault(k, set()).update(m.retired)
        else:
            m.state = EVICTED
        return in_world

    def _suspend(self, m: Member, reason: str, now: float) -> None:
        m.state = SUSPENDED
        m.suspend_reason = reason
        m.suspended_since = now
        m.probe_stamp_ns, m.probe_wall = None, -math.inf

    def _resume(self, m: Member, why: str) -> Resume:
        m.state = ACTIVE
        m.suspend_reason = ""
        m.suspended_since = None
        m.first_unanswered = None
        return Resume(m.k, why)

    def _rejoin(self, m: Member, now: float) -> None:
        m.state = PENDING
        m.ready = False
        m.warned_unmatched = False
        m.pending_since = now
        m.suspended_since = None
        m.suspend_reason = ""
