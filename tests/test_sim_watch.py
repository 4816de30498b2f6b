"""The escort node's sim-loss detection (escort_agent.ros.sim_watch), driven directly."""

from __future__ import annotations

from escort_agent.ros.sim_watch import LOST, PRESENT, WAITING, SimBack, SimLost, SimWatch


def test_waiting_for_a_simulator_is_not_losing_it():
    w = SimWatch(2.0)
    for t in range(10):
        assert w.poll(False, float(t)) is None
    assert w.state == WAITING


def test_lost_needs_silence_and_absence_from_the_graph():
    w = SimWatch(2.0)
    w.scans(0.0)
    # silent but on the graph (lockstep waiting for another escort): present
    assert w.poll(True, 5.0) is None and w.state == PRESENT
    # gone from the graph, scans stopped at 0.0 -- but absent only since 5.5: wait 2 s more
    assert w.poll(False, 5.5) is None
    assert w.poll(False, 7.4) is None
    lost = w.poll(False, 7.5)
    assert lost == SimLost(7.5) and w.state == LOST and w.losses == 1
    assert w.poll(False, 9.0) is None  # said once
    assert w.scans(10.0) == SimBack(2.5) and w.state == PRESENT


def test_recent_scans_keep_it_present_even_off_the_graph():
    w = SimWatch(2.0)
    w.poll(True, 0.0)
    for t in (0.5, 1.0, 1.5, 2.0, 2.5, 3.0):
        w.scans(t)
        assert w.poll(False, t + 0.1) is None
    assert w.poll(False, 5.0) is None  # absent only since 3.1
    assert w.poll(False, 5.2) == SimLost(2.2)
