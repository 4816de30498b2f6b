"""The simulator node's join / leave side: command subscriptions per slot, the ROS graph poll,
and carrying out the :class:`~escort_sim.ros.membership.Roster`'s decisions on the env, the
lockstep arbiter and the publishers.

A mixin of :class:`escort_sim.ros.sim_node.EscortSimNode` (the node is the only class that
uses it): the decisions themselves are plain Python in :mod:`escort_sim.ros.membership`, the
graph is read by :mod:`escort_sim.ros.sim_graph`; this module only converts and calls. It uses
the node's ``env``, ``roster``, ``arbiter``, ``out``, ``settings``, ``_cmd_subs``, ``_latest``,
``event()``, ``_on_cmd()`` and ``_maybe_advance()``.
"""

from __future__ import annotations

import time

import numpy as np

import escort_msgs_py  # noqa: F401  (sets AMENT_PREFIX_PATH / RMW_IMPLEMENTATION)
from geometry_msgs.msg import Twist, TwistStamped

from escort_msgs_py import events, qos, topics
from escort_sim.geometry import min_image_delta
from escort_sim.ros import sim_graph
from escort_sim.ros.membership import ACTIVE, PENDING, SUSPENDED, Discovered, Left, Refused, Rejoin, Resume, Suspend


class JoinLeave:
    """Escorts joining, being suspended, resuming and leaving (see the module docstring)."""

    def _make_cmd_subs(self, k: int) -> list:
        from rclpy.event_handler import SubscriptionEventCallbacks
        from std_msgs.msg import String

        def on_matched(info):
            if info.current_count_change < 0:
                self._graph_due = True  # a publisher went away: look at the graph now

        try:
            cbs = SubscriptionEventCallbacks(matched=on_matched)
        except TypeError:  # pragma: no cover - older rclpy
            cbs = None
        self.create_subscription(String, topics.escort_topic(k, topics.ESCORT_EVENTS),
                                 lambda m, k=k: self._relay_event(k, m), qos.EVENTS_QOS)
        return [
            self.create_subscription(Twist, topics.escort_topic(k, topics.CMD_VEL),
                                     lambda m, k=k: self._on_cmd(k, m, topics.CMD_VEL), qos.CMD_QOS,
                                     event_callbacks=cbs),
            self.create_subscription(TwistStamped, topics.escort_topic(k, topics.CMD_VEL_STAMPED),
                                     lambda m, k=k: self._on_cmd(k, m, topics.CMD_VEL_STAMPED), qos.CMD_QOS,
                                     event_callbacks=cbs, raw=True),  # bytes: TwistStampedReader
        ]

    def _relay_event(self, k: int, msg) -> None:
        """An escort node's own event (``policy_fault``): into the event stream and the recording."""
        if self.roster.get(k) is None:
            return
        try:
            ev = events.parse_event(msg)
        except ValueError:
            return
        if ev.get("kind") != events.POLICY_FAULT or ev.get("escort") != k:
            return
        ev.pop("kind")
        ev.pop("t", None)
        ev.pop("step", None)
        self.event(events.POLICY_FAULT, **ev)

    def _poll_graph(self) -> None:
        if self.finished:
            return
        self._graph_due = False
        seen = sim_graph.command_publishers(self)
        for decision in self.roster.graph(seen, time.monotonic()):
            self._carry_out(decision)
        for k in list(self.roster.members):
            m = self.roster.get(k)
            if m is not None:
                self.arbiter.set_plain(k, topics.CMD_VEL in m.owner_topics)

    def _carry_out(self, d) -> None:
        log = self.get_logger()
        if isinstance(d, Discovered):
            self.out.add_escort(d.k)
            log.info(f"escort {d.k} discovered; waiting for its scan subscriptions")
        elif isinstance(d, Refused):
            self.event(events.ESCORT_REFUSED, escort=d.k, reason=d.reason,
                       publishers=[list(p) for p in d.publishers])
            log.warning(d.message)
        elif isinstance(d, Rejoin):
            self._rejoin(d)
        elif isinstance(d, Suspend):
            self._suspend(d.k, d.reason)
        elif isinstance(d, Resume):
            self._resume(d)
        elif isinstance(d, Left):
            self._remove(d.k, d.reason, destroy=d.destroy)

    def _rejoin(self, d: Rejoin) -> None:
        if d.new_instance and self.env.active[0, d.k]:
            self._take_out(d.k, "replaced")  # the old instance's robot leaves; the new one is spawned
        self.arbiter.reset(d.k)
        self.get_logger().info(f"escort {d.k}: {d.why}; rejoining")

    def _suspend(self, k: int, reason: str) -> None:
        self._latest[k] = (0.0, 0.0)
        self.event(events.ESCORT_SUSPENDED, escort=k, reason=reason)
        what = ("silent for more than escort_timeout" if reason == "timeout" else
                "another publisher shares its command topic, so its commands cannot be attributed")
        self.get_logger().warning(f"escort {k} suspended ({what}): it idles in place")
        if self.arbiter.remove(k):
            self._maybe_advance()

    def _resume(self, d: Resume) -> None:
        self.arbiter.reset(d.k)
        self._latest[d.k] = (0.0, 0.0)
        self.event(events.ESCORT_RESUMED, escort=d.k, why=d.why)
        self.get_logger().info(f"escort {d.k} resumed in place ({d.why})")

    def _ready(self, k: int) -> bool:
        m = self.roster.get(k)
        matched = m.ready or sim_graph.escort_matched(self, self._cmd_subs[k], self.out.scan_publishers(k),
                                                      k, m.owner)
        ready, warn = self.roster.ready(k, matched, time.monotonic())
        if warn:
            self.get_logger().warning(
                f"escort {k}: its scan subscriptions have not matched within {self.settings.join_timeout:.1f} s; "
                f"it joins once they do")
        return ready

    def _add_ready(self) -> None:
        for k in self.roster.in_state(PENDING):
            if self._ready(k):
                self._join(k)

    def _join(self, k: int) -> bool:
        if not self.env.add_escort(0, k):
            self.event(events.ESCORT_REFUSED, escort=k, reason="slot already active")
            return False
        self._activate(k)
        return True

    def _activate(self, k: int) -> None:
        now = time.monotonic()
        m = self.roster.get(k)
        self.roster.activated(k, now)
        self.arbiter.reset(k)
        self._latest[k] = (0.0, 0.0)
        pos = self.env.state.escort_pos[0, k]
        d = min_image_delta(self.env.state.payload_pos[0] - pos, self.cfg.world.size)
        self.event(events.ESCORT_JOINED, escort=k, x=float(pos[0]), y=float(pos[1]),
                   payload_distance=float(np.hypot(d[0], d[1])),
                   since_discovery=round(now - m.pending_since, 3))
        self.out.marker_joined(k)
        self.get_logger().info(f"escort {k} joined at ({pos[0]:.2f}, {pos[1]:.2f})")

    def _take_out(self, k: int, reason: str) -> None:
        """Escort ``k``'s robot leaves the world (``escort_left``)."""
        m = self.roster.get(k)
        self.env.remove_escort(0, k)
        self.out.marker_left(k)
        self.event(events.ESCORT_LEFT, escort=k, reason=reason,
                   active_s=round(time.monotonic() - m.joined_wall, 3) if m is not None else 0.0)
        # (rclpy allows one severity per logging call site: two calls)
        if reason == "shutdown":
            self.get_logger().info(f"escort {k} left ({reason})")
        else:
            self.get_logger().warning(f"escort {k} left ({reason})")

    def _remove(self, k: int, reason: str, *, destroy: bool) -> None:
        m = self.roster.get(k)
        if m is None:
            return
        if self.env.active[0, k] and m.state in (ACTIVE, SUSPENDED):
            self._take_out(k, reason)
        self.roster.left(k, destroy=destroy)
        if destroy:
            self.out.remove_escort(k)
        if self.arbiter.remove(k):
            self._maybe_advance()
