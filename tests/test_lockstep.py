"""The lockstep protocol (escort_sim.ros.lockstep) driven directly: no DDS, no rclpy, no clock.
(The join/leave/ownership decisions: tests/test_membership.py.)"""

from __future__ import annotations

from escort_sim.ros.lockstep import StepArbiter, TickDecision, Verdict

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


# --------------------------------------------------------------------------- real-time stamps

def test_realtime_stamps_must_answer_a_recent_published_step():
    from escort_sim.ros.lockstep import realtime_verdict

    cur, age = 10 * DT, 5 * DT
    assert realtime_verdict(cur, cur, None, age) == Verdict.ACCEPT
    assert realtime_verdict(cur - DT, cur, cur - 2 * DT, age) == Verdict.ACCEPT   # one behind: fine
    assert realtime_verdict(cur + DT, cur, None, age) == Verdict.STALE            # a future step
    assert realtime_verdict(cur - 6 * DT, cur, None, age) == Verdict.LATE         # too old
    assert realtime_verdict(cur - DT, cur, cur - DT, age) == Verdict.LATE         # not newer than applied
    assert realtime_verdict(2**62, cur, None, age) == Verdict.STALE


def test_an_answer_to_a_resent_triple_after_the_step_advanced_is_a_duplicate():
    """On busy cores the answers sit unread while the triple is re-sent (0.1 s): each escort then
    answers the step twice, and its second answer arrives after the step advanced. That is the
    answer it already gave (ignored), not a late one (it used to be rejected as ``late``: one per
    escort and step in tests/test_ros_inprocess.py::test_sim_and_three_agents_run_episodes)."""
    a = _arbiter()
    a.step_published(1 * DT, [0, 1], now=0.0)
    assert a.tick(0.11).resend == (0, 1)  # neither answer has been read yet
    assert a.command(0, 0.5, 0.0, stamp_ns=1 * DT).verdict == Verdict.ACCEPT
    assert a.command(1, 0.0, 0.5, stamp_ns=1 * DT).complete
    a.step_published(2 * DT, [0, 1], now=0.12)
    for k in (0, 1):  # the answers to the re-sent triple of step 1
        d = a.command(k, 9.0, 9.0, stamp_ns=1 * DT)
        assert d.verdict == Verdict.DUPLICATE and not d.complete
    assert a.replies == {}
    # one re-send, one echo: a further answer naming step 1 is late
    assert a.command(0, 9.0, 9.0, stamp_ns=1 * DT).verdict == Verdict.LATE
    # step 2 was never re-sent: an answer echoing it after step 3 went out is late
    assert a.command(0, 0.0, 0.0, stamp_ns=2 * DT).verdict == Verdict.ACCEPT
    assert a.command(1, 0.0, 0.0, stamp_ns=2 * DT).complete
    a.step_published(3 * DT, [0, 1], now=0.15)
    assert a.command(0, 0.0, 0.0, stamp_ns=2 * DT).verdict == Verdict.LATE
    # an answer to a step that went on without it is late
    a.command(1, 0.0, 0.0, stamp_ns=3 * DT)
    assert a.tick(1.3).timed_out == (0,)
    a.step_published(4 * DT, [0, 1], now=1.3)
    assert a.command(0, 0.0, 0.0, stamp_ns=3 * DT).verdict == Verdict.LATE
    # rejoined: its old answers count for nothing
    a.step_published(5 * DT, [0], now=1.4)
    assert a.tick(1.51).resend == (0,)
    assert a.command(0, 0.0, 0.0, stamp_ns=5 * DT).complete
    a.step_published(6 * DT, [0], now=1.6)
    a.reset(0)
    assert a.command(0, 0.0, 0.0, stamp_ns=5 * DT).verdict == Verdict.LATE
