"""Join/leave, ownership, suspension and rate decisions (escort_sim.ros.membership.Roster) driven
directly: no DDS, no rclpy, no clock. Graph snapshots are built by hand."""

from __future__ import annotations

from escort_sim.ros.membership import (ACTIVE, AMBIGUOUS, EVICTED, PENDING, PROBE_RETRY_S, SUSPENDED, TIMEOUT,
                                       CommandCheck, Discovered, Endpoint, Left, Refused, Rejoin, Resume, Roster,
                                       Source, Suspend)

ST, PL = "cmd_vel_stamped", "cmd_vel"


def esc(k: int, gid: bytes) -> Endpoint:
    """A publisher of escort k's own node."""
    return Endpoint(gid, f"/escort_{k}/escort_{k}")


def other(gid: bytes, node: str = "/_ros2cli_4242") -> Endpoint:
    return Endpoint(gid, node)


def _roster(**kw) -> Roster:
    return Roster(4, join_timeout_s=2.0, escort_timeout_s=0.5, remove_after_s=2.0, **kw)


def _active(r: Roster, k: int = 0, gid: bytes = b"a", topic: str = ST, now: float = 0.0) -> None:
    assert r.graph({k: {topic: [esc(k, gid)]}}, now=now) == [Discovered(k)]
    assert r.ready(k, matched=True, now=now) == (True, False)
    r.activated(k, now=now)


def test_discover_ready_join_and_clean_leave():
    r = _roster()
    assert r.graph({0: {ST: [esc(0, b"a")]}}, now=0.0) == [Discovered(0)]
    assert r.get(0).state == PENDING and r.get(0).owner == {b"a"} and r.get(0).owner_topics == {ST}
    assert r.ready(0, matched=False, now=1.0) == (False, False)
    assert r.ready(0, matched=True, now=1.1) == (True, False)
    r.activated(0, now=1.1)
    assert r.graph({0: {ST: [esc(0, b"a")]}}, now=1.2) == []
    assert r.command(0, ST, now=1.3).source == Source.OWNER
    assert r.graph({}, now=1.4) == [Left(0, "shutdown", destroy=True)]
    assert r.left(0, destroy=True) and r.get(0) is None


def test_unmatched_escort_is_never_forced_in():
    """No robot without matched scan subscriptions: a warning once after join_timeout, no join."""
    r = _roster()
    r.graph({2: {PL: [esc(2, b"x")]}}, now=0.0)
    assert r.ready(2, matched=False, now=2.01) == (False, True)
    assert r.ready(2, matched=False, now=5.0) == (False, False)  # warned once, still waiting
    assert r.ready(2, matched=True, now=5.1) == (True, False)


def test_a_publisher_that_is_not_an_escort_node_spawns_nothing():
    r = _roster()
    d = r.graph({3: {PL: [other(b"t")]}}, now=0.0)
    assert [type(x) for x in d] == [Refused] and "not an escort node (/_ros2cli_4242)" in d[0].reason
    assert d[0].publishers == (("/_ros2cli_4242", b"t".hex()),)
    assert r.get(3) is None and r.graph({3: {PL: [other(b"t")]}}, now=0.1) == []  # reported once
    assert r.command(3, PL, now=0.2).source == Source.FOREIGN
    assert r.rejected(3, "foreign").count == 1 and r.foreign == {3: {"foreign": 1}}
    # the same node name in the wrong namespace is not escort 3's node either
    assert [type(x) for x in r.graph({3: {PL: [Endpoint(b"u", "/escort_3")]}}, now=0.3)] == [Refused]


def test_ids_beyond_max_count_are_refused_once():
    r = _roster()
    assert r.graph({7: {PL: [esc(7, b"x")]}}, now=0.0) == [
        Refused(7, "id 7 >= escorts.max_count=4", "refusing escort 7: ids must be < escorts.max_count=4",
                (("/escort_7/escort_7", b"x".hex()),))]
    assert r.graph({7: {PL: [esc(7, b"x")]}}, now=0.1) == []
    assert r.get(7) is None


def test_plain_twist_on_a_stamped_escorts_topic_is_foreign():
    """The issue's hijack: a teleop publishing Twist on /escort_0/cmd_vel. The owner publishes on
    cmd_vel_stamped, so every message on cmd_vel is someone else's; the owner is unaffected."""
    r = _roster()
    _active(r)
    d = r.graph({0: {ST: [esc(0, b"a")], PL: [other(b"t")]}}, now=0.5)
    assert [type(x) for x in d] == [Refused]
    assert r.command(0, PL, now=0.6).source == Source.FOREIGN
    assert r.command(0, ST, now=0.6).source == Source.OWNER
    assert r.get(0).state == ACTIVE


def test_duplicate_id_is_refused_for_real():
    """A second escort node instance for an active id: refused (and stays refused after the owner
    leaves); while it shares the owner's topic nobody can tell the two apart, so the escort is
    suspended (ambiguous) and every message there is rejected; it resumes when the duplicate goes."""
    r = _roster()
    _active(r)
    d = r.graph({0: {ST: [esc(0, b"a"), esc(0, b"b")]}}, now=1.0)
    assert [type(x) for x in d] == [Refused, Suspend]
    assert d[0].reason == "duplicate id 0" and d[0].publishers == (("/escort_0/escort_0", b"b".hex()),)
    assert d[1] == Suspend(0, AMBIGUOUS) and r.get(0).state == SUSPENDED
    assert r.command(0, ST, now=1.1).source == Source.AMBIGUOUS
    assert r.watchdog(now=1.2) == []  # suspended, not silent: nothing to time out yet
    assert r.graph({0: {ST: [esc(0, b"a"), esc(0, b"b")]}}, now=1.3) == []  # reported once
    d = r.graph({0: {ST: [esc(0, b"a")]}}, now=1.4)
    assert [type(x) for x in d] == [Resume] and r.get(0).state == ACTIVE
    assert r.command(0, ST, now=1.5).source == Source.OWNER
    # a duplicate that outlives the owner does not inherit the id
    r.graph({0: {ST: [esc(0, b"a"), esc(0, b"c")]}}, now=2.0)
    assert r.graph({0: {ST: [esc(0, b"c")]}}, now=2.1) == [Left(0, "shutdown", destroy=True)]
    r.left(0, destroy=True)
    assert r.graph({0: {ST: [esc(0, b"c")]}}, now=2.2) == [] and r.get(0) is None


def test_an_endpoint_whose_node_is_unknown_is_not_refused_yet():
    """A node being destroyed (or created) shows its endpoints with an unknown node for a moment:
    not refused as foreign, but it does share the topic."""
    r = _roster()
    _active(r)
    d = r.graph({0: {ST: [esc(0, b"a"), Endpoint(b"z", "")]}}, now=1.0)
    assert d == [Suspend(0, AMBIGUOUS)]
    assert [type(x) for x in r.graph({0: {ST: [esc(0, b"a")]}}, now=1.1)] == [Resume]
    assert r.refused.get(0, set()) == set()


def test_watchdog_suspends_in_place_and_the_owner_resumes():
    r = _roster()
    _active(r)
    r.triple_sent(0, now=1.0)
    r.triple_sent(0, now=1.2)  # the oldest unanswered triple counts
    assert r.watchdog(now=1.4) == []
    assert r.watchdog(now=1.51) == [Suspend(0, TIMEOUT)]
    m = r.get(0)
    assert m.state == SUSPENDED and m.timeouts == 1
    # hung (SIGSTOP), then alive again (SIGCONT): a command that names no step resumes it at once
    check = r.command(0, ST, now=2.0)
    assert check.source == Source.OWNER and check.wake == Resume(0, "it is answering again")
    assert m.state == ACTIVE and r.watchdog(now=10.0) == []


def test_a_stamped_escort_resumes_only_on_an_answer_to_a_triple_sent_since_its_suspension():
    """After SIGCONT its first answers are its backlog (triples up to stamp 10): rejected as
    behind, each asking for the current triple (at most every PROBE_RETRY_S); its answer to that
    one (stamp 14) resumes it. A reliable reader may hold a newer triple back for up to 3 s (a
    sample lost while hung): resuming on the backlog would stall the lockstep on it and suspend it
    again."""
    r = _roster()
    _active(r)
    r.triple_sent(0, now=1.0)
    assert r.watchdog(now=1.6) == [Suspend(0, TIMEOUT)]
    first = r.command(0, ST, now=2.0, answers_ns=10)
    assert first == CommandCheck(Source.BEHIND, probe=True)
    r.probe_sent(0, stamp_ns=14, now=2.0)
    assert r.command(0, ST, now=2.0 + PROBE_RETRY_S / 2, answers_ns=10) == CommandCheck(Source.BEHIND, probe=False)
    assert r.get(0).state == SUSPENDED
    again = r.command(0, ST, now=2.0 + PROBE_RETRY_S * 1.5, answers_ns=13)  # still behind the probe
    assert again == CommandCheck(Source.BEHIND, probe=True)
    r.probe_sent(0, stamp_ns=15, now=2.0 + PROBE_RETRY_S * 1.5)
    assert r.get(0).probe_stamp_ns == 14  # the first probe's stamp: an answer to any probe counts
    check = r.command(0, ST, now=2.3, answers_ns=14)
    assert check == CommandCheck(Source.OWNER, Resume(0, "it is answering again"))
    assert r.get(0).state == ACTIVE
    # a second hang starts afresh: the old probe's stamp does not count
    r.triple_sent(0, now=3.0)
    assert r.watchdog(now=3.6) == [Suspend(0, TIMEOUT)]
    assert r.command(0, ST, now=4.0, answers_ns=16).source == Source.BEHIND


def test_a_plain_escort_resumes_on_any_command():
    r = _roster()
    _active(r, topic=PL)
    r.triple_sent(0, now=1.0)
    assert r.watchdog(now=1.6) == [Suspend(0, TIMEOUT)]
    assert r.command(0, PL, now=2.0).wake == Resume(0, "it is answering again")


def test_suspended_too_long_leaves_the_world_and_rejoins_when_it_answers():
    r = _roster()
    _active(r)
    r.triple_sent(0, now=1.0)
    assert r.watchdog(now=1.6) == [Suspend(0, TIMEOUT)]
    assert r.watchdog(now=3.5) == []
    assert r.watchdog(now=3.61) == [Left(0, TIMEOUT, destroy=False)]
    assert r.left(0, destroy=False) and r.get(0).state == EVICTED
    check = r.command(0, ST, now=4.0)
    assert check.source == Source.PENDING and check.wake == Rejoin(0, "it is answering again")
    # the same instance: its scan subscriptions are still matched
    assert r.get(0).state == PENDING and r.ready(0, matched=False, now=4.0) == (True, False)


def test_a_restart_takes_over_a_silent_id():
    """SIGKILL: suspended, then a new instance (same node name, new gid) appears while the dead
    one still lingers in the graph: it takes the id over; the dead gid never counts again."""
    r = _roster()
    _active(r)
    r.triple_sent(0, now=1.0)
    assert r.watchdog(now=1.6) == [Suspend(0, TIMEOUT)]
    assert r.graph({0: {ST: [esc(0, b"a")]}}, now=2.0) == []  # only the dead instance
    d = r.graph({0: {ST: [esc(0, b"a"), esc(0, b"n")]}}, now=2.5)
    assert d == [Rejoin(0, "a new instance appeared", new_instance=True)]
    m = r.get(0)
    assert m.owner == {b"n"} and m.retired == {b"a"} and m.state == PENDING and not m.shared
    r.ready(0, matched=True, now=2.6)
    r.activated(0, now=2.6)
    assert r.graph({0: {ST: [esc(0, b"a"), esc(0, b"n")]}}, now=2.7) == []  # not ambiguous
    assert r.command(0, ST, now=2.8).source == Source.OWNER
    # the new owner exits while the dead one still lingers: it is not discovered as a new escort
    assert r.graph({0: {ST: [esc(0, b"a")]}}, now=3.0) == [Left(0, "shutdown", destroy=True)]
    r.left(0, destroy=True)
    assert r.graph({0: {ST: [esc(0, b"a")]}}, now=3.1) == [] and r.get(0) is None


def test_per_escort_rate_limit():
    r = _roster(commands_per_step=3)
    _active(r)
    got = [r.command(0, ST, now=1.0).source for _ in range(5)]
    assert got == [Source.OWNER] * 3 + [Source.RATE] * 2
    r.new_step()
    assert r.command(0, ST, now=1.1).source == Source.OWNER
    assert r.get(0).commands == 4  # rate-limited ones are not counted as commands


def test_rejections_are_counted_and_thinned():
    r = _roster()
    r.graph({0: {PL: [esc(0, b"a")]}}, now=0.0)
    got = [r.rejected(0, "late") for _ in range(250)]
    assert [x.count for x in got[:3]] == [1, 2, 3] and r.get(0).rejected == {"late": 250}
    published = [x.count for x in got if x.publish_event]
    assert published == list(range(1, 21)) + [100, 200]
    assert not any(x.warn for x in got)
    first, second = r.rejected(0, "clipped", warn_once=True), r.rejected(0, "clipped", warn_once=True)
    assert first.warn and not second.warn and first.publish_event and second.publish_event
