"""The escort's policy-health bookkeeping (escort_agent.ros.policy_health), driven directly."""

from __future__ import annotations

import math

from escort_agent.ros.policy_health import GOOD, NONFINITE, OVERSPEED, PolicyHealth


def test_good_outputs_pass_and_reset_the_streak():
    h = PolicyHealth(max_speed=3.0, max_consecutive=3)
    assert h.check(3.0, 0.0) is GOOD                       # on the circle
    assert h.check(3.0 * (1 + 5e-4), 0.0) is GOOD          # float32 rounding of a clipped output
    assert h.check(math.nan, 0.0).consecutive == 1
    assert h.check(0.1, 0.2) is GOOD and h.consecutive == 0


def test_bad_outputs_are_counted_logged_once_and_fatal_after_n_in_a_row():
    h = PolicyHealth(max_speed=3.0, max_consecutive=3)
    a = h.check(math.nan, 1.0)
    assert (a.reason, a.count, a.consecutive, a.first, a.publish_event, a.fatal) == (NONFINITE, 1, 1, True, True, False)
    b = h.check(50.0, 0.0)
    assert (b.reason, b.count, b.consecutive, b.first, b.fatal) == (OVERSPEED, 1, 2, True, False)
    c = h.check(math.inf, -math.inf)
    assert (c.reason, c.count, c.first, c.fatal) == (NONFINITE, 2, False, True)
    assert h.counts == {NONFINITE: 2, OVERSPEED: 1} and h.bad == 3 and h.outputs == 3


def test_zero_disables_the_stop_and_events_are_thinned():
    h = PolicyHealth(max_speed=3.0, max_consecutive=0)
    got = [h.check(math.nan, 0.0) for _ in range(250)]
    assert not any(x.fatal for x in got)
    assert [x.count for x in got if x.publish_event] == list(range(1, 21)) + [100, 200]
