"""The escort's policy-health bookkeeping (escort_agent.ros.policy_health), driven directly."""

from __future__ import annotations

import pytest

from escort_agent.ros.policy_health import GOOD, NONFINITE, OVERSPEED, PolicyHealth


def test_good_outputs_pass_and_reset_the_streak():
    h = PolicyHealth(max_consecutive=3)
    assert h.check(None) is GOOD
    assert h.check(NONFINITE).consecutive == 1
    assert h.check(None) is GOOD and h.consecutive == 0
    with pytest.raises(ValueError, match="unknown policy fault"):
        h.check("clipped")


def test_bad_outputs_are_counted_logged_once_and_fatal_after_n_in_a_row():
    h = PolicyHealth(max_consecutive=3)
    a = h.check(NONFINITE)
    assert (a.reason, a.count, a.consecutive, a.first, a.publish_event, a.fatal) == (NONFINITE, 1, 1, True, True, False)
    b = h.check(OVERSPEED)
    assert (b.reason, b.count, b.consecutive, b.first, b.fatal) == (OVERSPEED, 1, 2, True, False)
    c = h.check(NONFINITE)
    assert (c.reason, c.count, c.first, c.fatal) == (NONFINITE, 2, False, True)
    assert h.counts == {NONFINITE: 2, OVERSPEED: 1} and h.bad == 3 and h.outputs == 3


def test_zero_disables_the_stop_and_events_are_thinned():
    h = PolicyHealth(max_consecutive=0)
    got = [h.check(NONFINITE) for _ in range(250)]
    assert not any(x.fatal for x in got)
    assert [x.count for x in got if x.publish_event] == list(range(1, 21)) + [100, 200]
