"""The lockstep protocol (escort_sim.ros.lockstep) and the join/leave decisions
(escort_sim.ros.membership) driven directly: no DDS, no rclpy, no clock."""

from __future__ import annotations

from escort_sim.ros.lockstep import StepArbiter, TickDecision, Verdict
from escort_sim.ros.membership import (ACTIVE, EVICTED, PENDING, Discovered, Left, Refused, Rejoin,
                                       Roster)

DT = 200_000_000


def _arbiter(**kw) -> StepArbiter:
    return StepArbiter(step_timeout_s=kw.pop("step_timeout_s", 1.0), idle_period_s=0.2, **kw)


# --------------------------------------------------------------------------- stamped answers

def test_stamped_answers_complete_the_step():
    a = _arbiter()
    a.step_published(5 * DT, [0, 1], now=0.0)
    d = a.command(0, 1.0, 0.0, stamp_ns=5 * DT)
    assert d.verdict == Verdict.ACCEPT and not d.complete and not a.complete
    assert a.command(0, 9.0, 9.0, stamp_ns=5 * DT).verdict == Verdict.DUPLICATE  # re-sent triple
    d = a.command(1, 0.0, 2.0, stamp_ns=5 * DT)
    assert d.verdict == Verdict.ACCEPT and d.complete
    assert a.replies == {0: (1.0, 0.0), 1: (0.0, 2.0)}  # the duplicate did not overwrite


def test_stamped_late_and_stale():
    a = _arbiter()
    a.step_published(5 * DT, [0], now=0.0)
    late = a.command(0, 3.0, 0.0, stamp_ns=4 * DT)
    stale = a.command(0, 3.0, 0.0, stamp_ns=12 * DT)
    assert (late.verdict, late.answered_ns) == (Verdict.LATE, 4 * DT)
    assert (stale.verdict, stale.answered_ns) == (Verdict.STALE, 12 * DT)
    assert a.replies == {} and not a.complete
    # an escort that was not sent this step's triple cannot answer it
    assert a.command(3, 1.0, 1.0, stamp_ns=5 * DT).verdict == Verdict.STALE


# --------------------------------------------------------------------------- plain Twist

def test_plain_owed_reply_after_a_timeout_is_late():
    a = _arbiter(step_timeout_s=0.3)
    a.set_plain(0, True)
    a.step_published(1 * DT, [0], now=0.0)
    d = a.tick(0.31)
    assert d.timed_out == (0,) and d.advance and a.step_timeouts == 1 and a.owed(0) == 1
    a.step_published(2 * DT, [0], now=0.31)
    assert a.command(0, 2.0, 2.0, stamp_ns=None).verdict == Verdict.LATE  # the reply to step 1
    assert a.owed(0) == 0 and a.replies == {}
    d = a.command(0, 0.1, 0.0, stamp_ns=None)
    assert d.verdict == Verdict.ACCEPT and d.complete and a.replies == {0: (0.1, 0.0)}
    assert a.command(0, 0.1, 0.0, stamp_ns=None).verdict == Verdict.STALE  # nothing owed or waiting


def test_stamped_escort_owes_nothing_after_a_timeout():
    a = _arbiter(step_timeout_s=0.3)
    a.step_published(1 * DT, [0], now=0.0)
    assert a.tick(0.31).timed_out == (0,)
    assert a.owed(0) == 0
    a.set_plain(0, True)
    a.step_published(2 * DT, [0], now=0.31)
    assert a.tick(0.7).timed_out == (0,) and a.owed(0) == 1
    a.reset(0)  # rejoined
    assert a.owed(0) == 0


# --------------------------------------------------------------------------- time

def test_resends_then_timeout():
    a = _arbiter(step_timeout_s=1.0)
    a.step_published(DT, [0, 1], now=0.0)
    assert a.command(1, 0.0, 0.0, stamp_ns=DT).verdict == Verdict.ACCEPT
    assert a.tick(0.05) == TickDecision()
    assert a.tick(0.11).resend == (0,)
    assert a.tick(0.15) == TickDecision()
    assert a.tick(0.21).resend == (0,)
    assert a.tick(0.31).resend == (0,)
    assert a.tick(0.5) == TickDecision()  # at most three re-sends
    d = a.tick(1.01)
    assert d.timed_out == (0,) and d.advance and a.resends == 3
    assert a.replies == {1: (0.0, 0.0)}  # escort 1's answer is applied, 0 idles


def test_nobody_to_wait_for_paces_the_steps():
    a = _arbiter()
    a.stepped(10.0)
    a.step_published(DT, [], now=10.0)
    assert not a.complete
    assert a.tick(10.1) == TickDecision()
    assert a.tick(10.21).advance


def test_remove_completes_a_waiting_step():
    a = _arbiter()
    a.step_published(DT, [0, 1], now=0.0)
    a.command(0, 1.0, 1.0, stamp_ns=DT)
    assert a.remove(1) and a.complete and a.replies == {0: (1.0, 1.0)}
    assert a.command(1, 0.0, 0.0, stamp_ns=DT).verdict == Verdict.STALE
    b = _arbiter()
    b.step_published(DT, [0], now=0.0)
    assert not b.remove(0)  # an empty step is not "complete": the idle pace takes over


# --------------------------------------------------------------------------- membership

def _roster() -> Roster:
    return Roster(4, join_timeout_s=2.0, escort_timeout_s=0.5)


def test_discover_ready_join_and_clean_leave():
    r = _roster()
    assert r.graph({0: {"cmd_vel_stamped": {b"a"}}}, now=0.0) == [Discovered(0)]
    assert r.get(0).state == PENDING
    assert r.ready(0, matched=False, now=1.0) == (False, False)
    assert r.ready(0, matched=True, now=1.1) == (True, False)
    r.activated(0, now=1.1)
    assert r.graph({0: {"cmd_vel_stamped": {b"a"}}}, now=1.2) == []
    assert r.graph({}, now=1.3) == [Left(0, "shutdown", destroy=True)]
    assert r.left(0, destroy=True) and r.get(0) is None


def test_join_timeout_forces_the_join():
    r = _roster()
    r.graph({2: {"cmd_vel": {b"x"}}}, now=0.0)
    assert r.ready(2, matched=False, now=2.01) == (True, True)
    assert r.ready(2, matched=False, now=2.02) == (True, False)  # once ready, stays ready


def test_refused_ids_are_reported_once():
    r = _roster()
    assert r.graph({7: {"cmd_vel": {b"x"}}}, now=0.0) == [
        Refused(7, "id 7 >= escorts.max_count=4", "refusing escort 7: ids must be < escorts.max_count=4")]
    assert r.graph({7: {"cmd_vel": {b"x"}}}, now=0.1) == []
    assert r.get(7) is None
    r.graph({1: {"cmd_vel_stamped": {b"a"}}}, now=0.0)
    r.activated(1, now=0.0)
    d = r.graph({1: {"cmd_vel_stamped": {b"a", b"b"}}}, now=0.2)
    assert [type(x) for x in d] == [Refused] and d[0].reason == "duplicate id 1"
    assert r.graph({1: {"cmd_vel_stamped": {b"a", b"b"}}}, now=0.3) == []


def test_watchdog_evicts_and_the_escort_rejoins():
    r = _roster()
    r.graph({0: {"cmd_vel_stamped": {b"a"}}}, now=0.0)
    r.activated(0, now=0.0)
    r.triple_sent(0, now=1.0)
    r.triple_sent(0, now=1.2)  # the oldest unanswered triple counts
    assert r.watchdog(now=1.4) == []
    assert r.watchdog(now=1.51) == [Left(0, "timeout", destroy=False)]
    assert r.left(0, destroy=False, stale_sub_gids={b"s"})
    assert r.get(0).state == EVICTED and r.get(0).timeouts == 1 and r.get(0).stale_sub_gids == {b"s"}
    # hung, then alive again: rejoins on its next command
    assert r.command_received(0, now=2.0) == Rejoin(0, "it is answering again")
    assert r.get(0).state == PENDING and not r.get(0).ready
    # or: restarted (a new publisher instance appears while the old one lingers in the graph)
    r.activated(0, now=2.5)
    r.left(0, destroy=False)
    assert r.graph({0: {"cmd_vel_stamped": {b"a"}}}, now=3.0) == []  # only the dead instance
    assert r.graph({0: {"cmd_vel_stamped": {b"a", b"c"}}}, now=3.1) == [Rejoin(0, "a new instance appeared")]
    assert r.in_state(PENDING) == [0] and r.in_state(ACTIVE) == []


def test_command_clears_the_watchdog():
    r = _roster()
    r.graph({0: {"cmd_vel": {b"a"}}}, now=0.0)
    r.activated(0, now=0.0)
    r.triple_sent(0, now=1.0)
    assert r.command_received(0, now=1.3) is None
    assert r.watchdog(now=5.0) == [] and r.get(0).commands == 1


def test_rejections_are_counted_and_thinned():
    r = _roster()
    r.graph({0: {"cmd_vel": {b"a"}}}, now=0.0)
    got = [r.rejected(0, "late") for _ in range(250)]
    assert [x.count for x in got[:3]] == [1, 2, 3] and r.get(0).rejected == {"late": 250}
    published = [x.count for x in got if x.publish_event]
    assert published == list(range(1, 21)) + [100, 200]
    assert not any(x.warn for x in got)
    first, second = r.rejected(0, "clipped", warn_once=True), r.rejected(0, "clipped", warn_once=True)
    assert first.warn and not second.warn and first.publish_event and second.publish_event
