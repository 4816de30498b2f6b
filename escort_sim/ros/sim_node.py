"""``escort-sim``: the simulator as a ROS 2 node (one EscortEnv, B = 1, stepped per control period).

Published every step (stamp = sim time of the step, ``convert.stamp_for_step``):

* per active escort k, under ``/escort_<k>/``: ``scan/escorts``, ``scan/payload``,
  ``scan/obstacles`` (one stamp per triple, frame ``escort_<k>/base_link``) and ``odom``;
* ``/payload/odom``, ``/obstacles`` (PoseArray), ``/clock``; ``/escort_sim/markers`` (rate
  limited, wall time) and ``/escort_sim/events`` (JSON, :mod:`escort_msgs_py.events`).

Sim time is ``g * dt`` for a global step counter ``g`` that never goes back. When a step ends an
episode, its final state (the collision, the goal, the time limit) is published at ``g`` as
ground truth only (odometry, obstacles, clock, markers -- no scans: nothing is left to answer),
and the next episode's reset state follows at ``g + 1`` with scans. The escorts therefore see
two periods between the last triple of an episode and the first of the next, and restart their
observation history on any stamp gap that is not one period (the env restarts it at a reset and
at a join).

Modes (``mode`` parameter):

* ``lockstep``: publish step g, wait until every active escort has answered step g (or
  ``step_timeout``; a missing escort idles for that step and a ``step_timeout`` event lists it),
  step, publish g+1. Answers are matched to steps by one of two mechanisms (docs/ros.md):
  ``TwistStamped`` on ``cmd_vel_stamped`` echoing the triple's stamp (exact), or plain ``Twist``
  on ``cmd_vel`` with owed-reply accounting (after a timeout the escort owes one reply; the next
  Twist it sends is that late reply and is discarded with a ``command_rejected``/``late`` event).
* ``realtime``: a wall-clock timer at ``rate / world.dt`` Hz applies each escort's latest command
  (zero before its first).

Escorts join by appearing in the ROS graph (a publisher on ``/escort_<k>/cmd_vel`` or
``cmd_vel_stamped``, polled every ``graph_period``); the sim creates their scan publishers,
waits until their scan subscriptions have matched, then adds them at the next step boundary.
They leave when their publisher disappears from the graph (clean exit), or through the watchdog
(no command for ``escort_timeout`` while it had scans to answer: dead or hung). Ids
>= ``escorts.max_count`` and duplicates are refused with an event and a warning.

Exit codes: 0 after the requested episodes or on SIGINT/SIGTERM, 2 for bad parameters.
"""

from __future__ import annotations

import math
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

import escort_msgs_py  # noqa: F401  (sets AMENT_PREFIX_PATH / RMW_IMPLEMENTATION)
from geometry_msgs.msg import PoseArray, Twist, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import LaserScan
from std_msgs.msg import String
from visualization_msgs.msg import MarkerArray

from escort_msgs_py import convert, events, qos, topics
from escort_sim.env import EscortEnv
from escort_sim.geometry import min_image_delta
from escort_sim.metrics import EpisodeRecord, summarize, summary_table
from escort_sim.ros.summary import SUMMARY_BEGIN, SUMMARY_END
from escort_sim.ros import runtime
from escort_sim.ros.params import SIM_NODE_PARAMS, ParamError, SimSettings, declare_sim_parameters

NS = 1_000_000_000
TICK_S = 0.005
"""Housekeeping timer: step timeouts, the watchdog, joins waiting for matched subscriptions."""
RESEND_AFTER_S = 0.1
MAX_RESENDS = 3
"""lockstep: an escort that has not answered step g after 0.1, 0.2, 0.3 s gets the triple again."""
MAX_EVENTS_PER_REASON = 20
"""command_rejected events per (escort, reason) before they are thinned to every 100th."""



def _single_numba_thread() -> None:
    """One env (B = 1) gains nothing from numba's parallel kernels, and on busy cores the
    thread pool costs ~100x the step itself (6.6 ms against 0.07 ms measured on 2 cores).

    When torch shares the process (in-process tests: sim and escort nodes in one executor),
    numba's OpenMP layer and torch fight over the OpenMP thread count (each policy call then
    takes ~30 ms); the workqueue layer avoids that, if numba has not started its threads yet."""
    try:
        import numba
        from numba.np.ufunc import parallel as _nb_parallel

        if "torch" in sys.modules and not getattr(_nb_parallel, "_is_initialized", True):
            numba.config.THREADING_LAYER = "workqueue"
        numba.set_num_threads(1)
    except Exception:  # pragma: no cover
        pass


def _gids(infos) -> set[bytes]:
    return {bytes(i.endpoint_gid) for i in infos}


@dataclass
class EscortLink:
    """The simulator's side of one escort id."""

    k: int
    state: str = "pending"  # pending -> active -> (evicted -> pending -> active ...) ; removed = gone
    scan_pubs: list = field(default_factory=list)
    odom_pub: Any = None
    subs: list = field(default_factory=list)
    scan_msgs: list = field(default_factory=list)
    known_gids: set = field(default_factory=set)
    stale_sub_gids: set = field(default_factory=set)
    pending_since: float = 0.0
    ready: bool = False
    plain: bool = False  # publishes plain Twist on cmd_vel (owed-reply accounting applies)
    owed: int = 0
    latest: tuple[float, float] = (0.0, 0.0)
    first_unanswered: float | None = None
    resends: int = 0
    last_cmd_wall: float = 0.0
    joined_wall: float = 0.0
    rejected: dict = field(default_factory=dict)
    warned: set = field(default_factory=set)
    commands: int = 0
    timeouts: int = 0


class EscortSimNode(Node):
    """The simulator node. Spin it with any executor; ``finished`` turns true after
    ``episodes`` episodes (never with ``episodes:=0``); :meth:`summary` gives the results."""

    def __init__(self, *, context=None, parameter_overrides=None, overrides: dict | None = None,
                 **node_kwargs) -> None:
        super().__init__(topics.SIM_NODE_NAME, context=context, parameter_overrides=parameter_overrides,
                         **node_kwargs)
        if self.get_parameter("use_sim_time").value:
            # The sim is the clock source; its own timers must run on wall time.
            self.get_logger().warning("use_sim_time is ignored by escort_sim (it publishes /clock)")
            from rclpy.parameter import Parameter

            self.set_parameters([Parameter("use_sim_time", value=False)])
        self.settings: SimSettings = declare_sim_parameters(self, overrides)
        s = self.settings
        cfg = self.cfg = s.cfg
        _single_numba_thread()
        # auto_reset=False: the final state of each episode is published before the next starts
        self.env = EscortEnv(cfg, 1, seed=s.seed, spawn_escorts=False, auto_reset=False)
        self.env.reset()
        self.E = cfg.escorts.max_count
        self.dt_ns = round(cfg.world.dt * NS)
        self.max_speed = float(cfg.escorts.max_speed)
        self.lockstep = s.mode == "lockstep"
        self._actions = np.zeros((1, self.E, 2), np.float32)
        self.links: dict[int, EscortLink] = {}
        self.refused: dict[int, set] = {}  # id -> gids refused (so each is reported once)
        self.records: list[EpisodeRecord] = []
        self.finished = False
        self.stop_reason = ""
        self.g = 0  # global step counter; stamp = g * dt
        self.steps = 0  # env steps taken
        self.step_timeouts = 0
        self.resends = 0
        self.event_log: deque = deque(maxlen=10000)
        self.latencies_ns: deque = deque(maxlen=200_000)
        self._pub_wall: dict[int, float] = {}  # stamp_ns -> wall time of publication (recent)
        self._expect: set[int] = set()
        self._replies: dict[int, tuple[float, float]] = {}
        self._publish_wall = 0.0
        self._last_step_wall = 0.0
        self._last_markers_wall = -1e9
        self._markers_deleted: set[int] = set()
        self._graph_due = False
        self.started = False
        self.start_wall = time.monotonic()
        self.run_start_wall: float | None = None
        self.run_end_wall: float | None = None
        self._t0_wall = time.monotonic()
        self.recorder = None
        self._serialize = None
        if s.record:
            self._open_recorder(s.record)

        self._pub_payload = self._publisher(Odometry, topics.PAYLOAD_ODOM, qos.ODOM_QOS)
        self._pub_obstacles = self._publisher(PoseArray, topics.OBSTACLES, qos.OBSTACLES_QOS)
        self._pub_clock = self._publisher(Clock, topics.CLOCK, qos.CLOCK_QOS)
        self._pub_events = self._publisher(String, topics.EVENTS, qos.EVENTS_QOS)
        self._pub_markers = self._publisher(MarkerArray, topics.MARKERS, qos.MARKERS_QOS) if s.markers else None

        # Command subscriptions for every slot exist from the start, so a new escort's publisher
        # matches them as soon as it is created (its first answer is not lost to discovery).
        self._cmd_subs: dict[int, list] = {k: self._make_cmd_subs(k) for k in range(self.E)}
        self._graph_timer = self.create_timer(s.graph_period, self._poll_graph)
        self._tick_timer = self.create_timer(TICK_S, self._tick)
        self._rt_timer = None
        if not self.lockstep:
            self._rt_timer = self.create_timer(cfg.world.dt / s.rate, self._rt_step)
        self.get_logger().info(
            f"escort_sim: mode={s.mode} seed={s.seed} episodes={s.episodes or 'forever'} "
            f"obstacles={cfg.obstacles.count} max_escorts={self.E}"
            + (f" waiting for escorts 0..{s.wait_for_escorts - 1}" if s.wait_for_escorts else "")
            + (f" recording to {s.record}" if s.record else ""))

    # ================================================================ publishing helpers
    def _open_recorder(self, path: str) -> None:
        from rclpy.serialization import serialize_message

        from escort_sim.ros.recorder import McapRecorder, RecorderError, config_metadata

        from escort_sim.ros.mcap_layout import META_CONFIG
        meta = {META_CONFIG: config_metadata(self.cfg),
                "escort_run": {"seed": str(self.settings.seed), "mode": self.settings.mode,
                               "episodes": str(self.settings.episodes)}}
        try:
            self.recorder = McapRecorder(path, metadata=meta)
        except (RecorderError, OSError) as exc:
            raise ParamError(f"parameter record={path!r}: {exc}") from None
        self._serialize = serialize_message

    def _publisher(self, msg_type, topic: str, profile):
        pub = self.create_publisher(msg_type, topic, profile)
        if self.recorder is not None:
            self.recorder.register(pub.topic_name, msg_type, profile)
        return pub

    def _publish(self, pub, msg, t_ns: int) -> None:
        if self.recorder is None:
            pub.publish(msg)
            return
        data = self._serialize(msg)
        pub.publish(data)
        self.recorder.write_serialized(pub.topic_name, data, t_ns)

    @property
    def stamp_ns(self) -> int:
        return self.g * self.dt_ns

    def _t(self) -> float:
        return self.stamp_ns / NS

    def event(self, kind: str, **fields) -> dict:
        msg = events.make_event_msg(kind, t=self._t(), step=self.g, **fields)
        self._publish(self._pub_events, msg, self.stamp_ns)
        ev = events.parse_event(msg.data)
        ev["wall"] = time.monotonic()
        self.event_log.append(ev)
        return ev

    # ================================================================ escort links
    def _create_link(self, k: int, gids: set) -> EscortLink:
        link = EscortLink(k=k, known_gids=set(gids), pending_since=time.monotonic())
        for rel in topics.SCAN_TOPICS:
            link.scan_pubs.append(self._publisher(LaserScan, topics.escort_topic(k, rel), qos.SCAN_QOS))
            link.scan_msgs.append(LaserScan())
        link.odom_pub = self._publisher(Odometry, topics.escort_topic(k, topics.ODOM), qos.ODOM_QOS)
        self.links[k] = link
        self.get_logger().info(f"escort {k} discovered; waiting for its scan subscriptions")
        return link

    def _make_cmd_subs(self, k: int) -> list:
        from rclpy.event_handler import SubscriptionEventCallbacks

        def on_matched(info):
            if info.current_count_change < 0:
                self._graph_due = True  # a publisher went away: look at the graph now

        try:
            cbs = SubscriptionEventCallbacks(matched=on_matched)
        except TypeError:  # pragma: no cover - older rclpy
            cbs = None
        return [
            self.create_subscription(Twist, topics.escort_topic(k, topics.CMD_VEL),
                                     lambda m, k=k: self._on_cmd(k, m, False), qos.CMD_QOS, event_callbacks=cbs),
            self.create_subscription(TwistStamped, topics.escort_topic(k, topics.CMD_VEL_STAMPED),
                                     lambda m, k=k: self._on_cmd(k, m, True), qos.CMD_QOS, event_callbacks=cbs),
        ]

    def _destroy_link(self, link: EscortLink) -> None:
        for p in link.scan_pubs + [link.odom_pub]:
            if p is not None:
                self.destroy_publisher(p)
        self.links.pop(link.k, None)

    def _scan_topics(self, k: int) -> list[str]:
        return [topics.escort_topic(k, rel) for rel in topics.SCAN_TOPICS]

    def _check_ready(self, link: EscortLink) -> bool:
        """Every scan publisher of ``link`` is matched to every subscription the graph shows,
        and at least one of those is not a leftover of a dead instance."""
        if link.ready:
            return True
        if not any(sub.get_publisher_count() > 0 for sub in self._cmd_subs[link.k]):
            return self._join_timed_out(link)
        for pub, topic in zip(link.scan_pubs, self._scan_topics(link.k)):
            infos = self.get_subscriptions_info_by_topic(topic)
            fresh = _gids(infos) - link.stale_sub_gids
            if not fresh or pub.get_subscription_count() < len(infos):
                return self._join_timed_out(link)
        link.ready = True
        return True

    def _join_timed_out(self, link: EscortLink) -> bool:
        if time.monotonic() - link.pending_since > self.settings.join_timeout:
            self.get_logger().warning(
                f"escort {link.k}: its topics did not match within {self.settings.join_timeout:.1f} s; "
                f"adding it anyway")
            link.ready = True
            return True
        return False

    def _join(self, link: EscortLink) -> bool:
        if not self.env.add_escort(0, link.k):
            self.event(events.ESCORT_REFUSED, escort=link.k, reason="slot already active")
            return False
        self._activate(link)
        return True

    def _activate(self, link: EscortLink) -> None:
        link.state = "active"
        link.owed = 0
        link.latest = (0.0, 0.0)
        link.first_unanswered = None
        link.joined_wall = time.monotonic()
        pos = self.env.state.escort_pos[0, link.k]
        d = min_image_delta(self.env.state.payload_pos[0] - pos, self.cfg.world.size)
        self.event(events.ESCORT_JOINED, escort=link.k, x=float(pos[0]), y=float(pos[1]),
                   payload_distance=float(np.hypot(d[0], d[1])),
                   since_discovery=round(time.monotonic() - link.pending_since, 3))
        self._markers_deleted.discard(link.k)
        self.get_logger().info(f"escort {link.k} joined at ({pos[0]:.2f}, {pos[1]:.2f})")

    def _remove(self, link: EscortLink, reason: str, *, destroy: bool) -> None:
        was_active = link.state == "active"
        if was_active:
            self.env.remove_escort(0, link.k)
            self._markers_deleted.add(link.k)
            self.event(events.ESCORT_LEFT, escort=link.k, reason=reason,
                       active_s=round(time.monotonic() - link.joined_wall, 3))
            self.get_logger().warning(f"escort {link.k} left ({reason})") if reason != "shutdown" else \
                self.get_logger().info(f"escort {link.k} left ({reason})")
        link.ready = False
        if destroy:
            link.state = "removed"
            self._destroy_link(link)
        else:
            link.state = "evicted"
            # remember the dead instance's subscriptions: a restart must bring fresh ones
            for topic in self._scan_topics(link.k):
                link.stale_sub_gids |= _gids(self.get_subscriptions_info_by_topic(topic))
        self._expect.discard(link.k)
        self._replies.pop(link.k, None)
        self._maybe_advance()

    # ================================================================ graph
    def _poll_graph(self) -> None:
        if self.finished:
            return
        self._graph_due = False
        seen: dict[int, dict[str, set]] = {}
        for name, _types in self.get_topic_names_and_types():
            parsed = topics.parse_escort_topic(name)
            if parsed is None or parsed[1] not in topics.ESCORT_PUBLISHED:
                continue
            gids = _gids(self.get_publishers_info_by_topic(name))
            if gids:
                seen.setdefault(parsed[0], {})[parsed[1]] = gids
        for k, by_topic in seen.items():
            gids = set().union(*by_topic.values())
            if k >= self.E:
                new = gids - self.refused.get(k, set())
                if new:
                    self.refused.setdefault(k, set()).update(new)
                    self.event(events.ESCORT_REFUSED, escort=k,
                               reason=f"id {k} >= escorts.max_count={self.E}")
                    self.get_logger().warning(f"refusing escort {k}: ids must be < escorts.max_count={self.E}")
                continue
            link = self.links.get(k)
            if link is None:
                link = self._create_link(k, gids)
            elif link.state == "evicted" and gids - link.known_gids:
                self.get_logger().info(f"escort {k}: a new instance appeared; rejoining")
                self._rejoin(link)
            elif link.state == "active":
                extra = gids - link.known_gids - self.refused.get(k, set())
                if extra and len(gids) > 1:
                    self.refused.setdefault(k, set()).update(extra)
                    self.event(events.ESCORT_REFUSED, escort=k, reason=f"duplicate id {k}")
                    self.get_logger().warning(
                        f"a second node publishes commands for escort {k}; refusing it (duplicate id)")
            link.known_gids |= gids
            link.plain = topics.CMD_VEL in by_topic
        for k, link in list(self.links.items()):
            if k not in seen:  # every command publisher of k is gone: clean exit
                self._remove(link, "shutdown", destroy=True)

    def _rejoin(self, link: EscortLink) -> None:
        link.state = "pending"
        link.ready = False
        link.pending_since = time.monotonic()
        link.owed = 0

    # ================================================================ commands
    def _on_cmd(self, k: int, msg, stamped: bool) -> None:
        link = self.links.get(k)
        if link is None or self.finished:
            return
        now = time.monotonic()
        recv_ns = time.time_ns()
        raw_vx, raw_vy = convert.twist_xy(msg)
        vx, vy, status = convert.sanitize_velocity(raw_vx, raw_vy, self.max_speed)
        if not stamped:
            link.plain = True
        link.last_cmd_wall = now
        link.first_unanswered = None
        link.commands += 1
        if link.state == "evicted":
            # Alive again (it was hung): rejoin; this late answer is not applied.
            self.get_logger().info(f"escort {k} is answering again; rejoining")
            self._rejoin(link)
            self._reject(link, "late", raw_vx, raw_vy, recv_ns)
            return
        if link.state != "active":
            return  # not in the world yet (its first scans have not been sent)
        if status != convert.VELOCITY_OK:
            self._reject(link, status, raw_vx, raw_vy, recv_ns)
        if not self.lockstep:
            link.latest = (vx, vy)
            if stamped:
                self._note_latency(convert.nanoseconds_from_stamp(msg.header.stamp), now)
            self._record_cmd(k, self.g, recv_ns, raw_vx, raw_vy, "applied" if status == "ok" else status)
            return
        # lockstep: match the answer to the step it belongs to
        cur = self.stamp_ns
        if stamped:
            st = convert.nanoseconds_from_stamp(msg.header.stamp)
            if st == cur and k in self._expect and k not in self._replies:
                accept = True
            elif st == cur and k in self._replies:
                return  # the same answer again (to a re-sent triple): already applied
            else:
                accept = False
                self._reject(link, "late" if st < cur else "stale", raw_vx, raw_vy, recv_ns,
                             answered=st / NS)
        else:
            if link.owed > 0:
                link.owed -= 1
                accept = False
                self._reject(link, "late", raw_vx, raw_vy, recv_ns)
            elif k in self._expect and k not in self._replies:
                accept = True
            else:
                accept = False
                self._reject(link, "stale", raw_vx, raw_vy, recv_ns)
        if accept:
            self._replies[k] = (vx, vy)
            self._note_latency(cur, now)
            self._record_cmd(k, self.g, recv_ns, raw_vx, raw_vy, "applied" if status == "ok" else status)
            self._maybe_advance()

    def _note_latency(self, stamp_ns: int, now: float) -> None:
        t = self._pub_wall.get(stamp_ns)
        if t is not None:
            self.latencies_ns.append(int((now - t) * NS))

    def _record_cmd(self, k, step, recv_ns, vx, vy, status) -> None:
        if self.recorder is not None:
            self.recorder.record_command(k, step, recv_ns, vx, vy, status)

    def _reject(self, link: EscortLink, reason: str, vx: float, vy: float, recv_ns: int, **extra) -> None:
        n = link.rejected[reason] = link.rejected.get(reason, 0) + 1
        if reason in (convert.VELOCITY_NONFINITE, convert.VELOCITY_CLIPPED) and reason not in link.warned:
            link.warned.add(reason)
            what = "non-finite (zeroed)" if reason == convert.VELOCITY_NONFINITE else \
                f"faster than {self.max_speed} m/s (clipped)"
            self.get_logger().warning(f"escort {link.k}: command ({vx!r}, {vy!r}) is {what}; "
                                      f"further ones are counted, not logged")
        if reason in ("late", "stale"):
            self._record_cmd(link.k, self.g, recv_ns, vx, vy, reason)
        if n <= MAX_EVENTS_PER_REASON or n % 100 == 0:
            fields = {"count": n}
            if math.isfinite(vx) and math.isfinite(vy):
                fields.update(vx=vx, vy=vy)
            fields.update(extra)
            self.event(events.COMMAND_REJECTED, escort=link.k, reason=reason, **fields)

    # ================================================================ stepping
    def _start(self) -> None:
        """Begin the first episode (lockstep with wait_for_escorts: the team in slot order)."""
        team = sorted(k for k, l in self.links.items()
                      if l.state == "pending" and l.ready and k < self.settings.wait_for_escorts)
        if team:
            self.env.reset_with_team(team)
            for k in team:
                self._activate(self.links[k])
        self.started = True
        self.run_start_wall = time.monotonic()
        self.event(events.EPISODE_START, episode=int(self.env.episode_ids[0]),
                   n_escorts=int(self.env.active[0].sum()))
        self._add_ready()
        self._publish_step()

    def _add_ready(self) -> None:
        for k in sorted(self.links):
            link = self.links[k]
            if link.state == "pending" and self._check_ready(link):
                self._join(link)

    def _maybe_advance(self) -> None:
        if not (self.lockstep and self.started) or self.finished:
            return
        if self._expect and self._expect.issubset(self._replies):
            self._advance()

    def _advance(self) -> None:
        a = self._actions
        a[:] = 0.0
        for k, (vx, vy) in self._replies.items():
            if self.env.active[0, k]:
                a[0, k, 0], a[0, k, 1] = vx, vy
        self._env_step(a)

    def _rt_step(self) -> None:
        if self.finished or not self.started:
            return
        a = self._actions
        a[:] = 0.0
        for k, link in self.links.items():
            if link.state == "active":
                a[0, k, 0], a[0, k, 1] = link.latest
        self._env_step(a)

    def _env_step(self, actions: np.ndarray) -> None:
        _obs, _r, _term, _trunc, info = self.env.step(actions)
        self.steps += 1
        self._last_step_wall = time.monotonic()
        self.g += 1
        done = bool(info["done"][0])
        if done:
            # The final state of the episode (the collision, the goal): ground truth only, at
            # stamp g -- no scans, there is nothing left to answer. The next episode starts at
            # g + 1, so the escorts see a gap of two periods between triples.
            self._publish_step(with_scans=False)
        for rec in info["episodes"]:
            self.records.append(rec)
            d = rec.to_dict()
            self.event(events.EPISODE_END, episode=rec.episode_id, outcome=rec.outcome, success=rec.success,
                       length=rec.length, breach_time=round(rec.breach_time, 6), n_escorts=rec.n_escorts,
                       **{"return": round(d["return"], 6)})
            self.get_logger().info(
                f"episode {rec.episode_id}: {rec.outcome} ({'success' if rec.success else 'failure'}), "
                f"{rec.length} steps, breach {rec.breach_time:.1f}%, {rec.n_escorts} escorts")
        if self.settings.steps and self.steps >= self.settings.steps:
            self._finish("steps done")
            return
        if done:
            if self.settings.episodes and len(self.records) >= self.settings.episodes:
                self._finish("episodes done")
                return
            self.env.start_next_episode(0)
            self.g += 1
            self.event(events.EPISODE_START, episode=int(self.env.episode_ids[0]),
                       n_escorts=int(self.env.active[0].sum()))
        self._add_ready()
        self._publish_step()

    def _publish_step(self, with_scans: bool = True) -> None:
        """Publish the current state as step ``g`` and (lockstep) start waiting for answers.
        ``with_scans=False``: the ground truth only (an episode's final state)."""
        env, st_ns = self.env, self.stamp_ns
        stamp = convert.stamp_from_nanoseconds(st_ns)
        state = env.state
        now = time.monotonic()
        self._pub_wall[st_ns] = now
        if len(self._pub_wall) > 64:
            for old in sorted(self._pub_wall)[:-32]:
                del self._pub_wall[old]
        dt = self.cfg.world.dt
        rmax = self.cfg.lidar.max_range
        scans = env.scans[0]
        active = env.active[0]
        expect = set()
        for k in sorted(self.links):
            link = self.links[k]
            if link.state != "active" or not active[k]:
                continue
            frame = topics.base_frame(k)
            for c in range(3 if with_scans else 0):
                msg = convert.fill_scan(link.scan_msgs[c], scans[k, c], stamp, frame, range_max=rmax,
                                        scan_time=dt)
                self._publish(link.scan_pubs[c], msg, st_ns)
            self._publish(link.odom_pub, convert.make_odometry(state.escort_pos[0, k], state.escort_vel[0, k],
                                                               stamp, topics.MAP_FRAME, frame), st_ns)
            if not with_scans:
                continue
            if link.first_unanswered is None:
                link.first_unanswered = now
            link.resends = 0
            expect.add(k)
        self._publish(self._pub_payload, convert.make_odometry(state.payload_pos[0], env.payload_vel[0], stamp,
                                                               topics.MAP_FRAME, topics.PAYLOAD_FRAME), st_ns)
        self._publish(self._pub_obstacles, convert.make_pose_array(state.obstacle_pos[0], stamp), st_ns)
        self._publish(self._pub_clock, Clock(clock=stamp), st_ns)
        if self._pub_markers is not None and now - self._last_markers_wall >= 1.0 / self.settings.markers_rate:
            self._last_markers_wall = now
            removed = sorted(self._markers_deleted)
            self._markers_deleted.clear()
            m = convert.markers_from_state(state, 0, stamp=stamp, obstacle_radius=self.cfg.obstacles.radius,
                                           escort_radius=self.cfg.escorts.radius,
                                           cordon_radius=self.cfg.reward.cordon_radius,
                                           removed_escorts=removed, delete_all=int(state.step[0]) == 0)
            self._publish(self._pub_markers, m, st_ns)
        if self.recorder is not None:
            self.recorder.maybe_flush(st_ns)
        if not with_scans:
            return
        self._expect = expect
        self._replies = {}
        self._publish_wall = now

    def _tick(self) -> None:
        if self.finished:
            return
        now = time.monotonic()
        if self._graph_due:
            self._poll_graph()
        s = self.settings
        if not self.started:
            if now - self._t0_wall < s.start_delay:
                return
            if s.wait_for_escorts:
                need = range(s.wait_for_escorts)
                if all(k in self.links and self.links[k].state == "pending" and self._check_ready(self.links[k])
                       for k in need):
                    self._start()
                return
            self._start()
            return
        # joins waiting for matched subscriptions (realtime: added at the next timer step)
        # watchdog: an active escort that has left scans unanswered for escort_timeout
        for link in list(self.links.values()):
            if link.state == "active" and link.first_unanswered is not None \
                    and now - link.first_unanswered > s.escort_timeout:
                link.timeouts += 1
                self._remove(link, "timeout", destroy=False)
                if self.finished:
                    return
        if not self.lockstep:
            return
        if not self._expect:
            # nobody to wait for: keep going at the real-time pace
            if now - self._last_step_wall >= self.cfg.world.dt / s.rate:
                self._advance()
            return
        age = now - self._publish_wall
        for k in self._expect.difference(self._replies):
            link = self.links.get(k)
            if link is not None and link.resends < MAX_RESENDS and age > RESEND_AFTER_S * (link.resends + 1):
                # An overdue answer: the first scans after a join (or the answer) may have been
                # lost to discovery; re-send the same triple (same stamp, not re-recorded).
                link.resends += 1
                self.resends += 1
                for pub, msg in zip(link.scan_pubs, link.scan_msgs):
                    pub.publish(msg)
        if age > s.step_timeout:
            missing = sorted(self._expect - set(self._replies))
            self.step_timeouts += 1
            self.event(events.STEP_TIMEOUT, missing=missing, timeout_s=s.step_timeout)
            self.get_logger().warning(f"step {self.g}: no answer from escort(s) {missing} within "
                                      f"{s.step_timeout} s; they idle this step")
            for k in missing:
                link = self.links.get(k)
                if link is not None and link.plain:
                    link.owed += 1
            self._advance()

    # ================================================================ end
    def _finish(self, reason: str) -> None:
        if self.finished:
            return
        self.finished = True
        self.stop_reason = reason
        self.run_end_wall = time.monotonic()
        for t in (self._graph_timer, self._tick_timer, self._rt_timer):
            if t is not None:
                t.cancel()

    def close(self) -> None:
        """Stop stepping and close the recording (idempotent)."""
        self._finish(self.stop_reason or "stopped")
        if self.recorder is not None:
            try:
                self.recorder.close()
            except Exception as exc:  # pragma: no cover
                self.get_logger().error(f"closing the recording failed: {exc}")

    def summary(self) -> dict:
        lat = np.array(self.latencies_ns, np.float64) / 1e6 if self.latencies_ns else np.zeros(0)
        return {
            "stats": summarize(self.records),
            "episodes": [r.to_dict() for r in self.records],
            "steps": self.steps,
            "step_timeouts": self.step_timeouts,
            "resends": self.resends,
            "stop_reason": self.stop_reason,
            "wall_s": time.monotonic() - self.start_wall,
            "run_s": ((self.run_end_wall or time.monotonic()) - self.run_start_wall)
            if self.run_start_wall is not None else 0.0,
            "latency_ms": ({"n": int(lat.size), "p50": float(np.percentile(lat, 50)),
                            "p99": float(np.percentile(lat, 99)), "max": float(lat.max())}
                           if lat.size else {"n": 0}),
            "rejected": {k: dict(l.rejected) for k, l in self.links.items() if l.rejected},
            "env_rejected_actions": int(self.env.rejected_actions),
        }

    def summary_text(self) -> str:
        s = self.summary()
        lines = [f"{'episode':>7}  {'outcome':<17} {'success':<7} {'length':>6}  {'breach %':>8}  {'escorts':>7}"]
        for r in s["episodes"]:
            lines.append(f"{r['episode_id']:>7}  {r['outcome']:<17} {str(r['success']).lower():<7} "
                         f"{r['length']:>6}  {r['breach_time']:>8.1f}  {r['n_escorts']:>7}")
        if not s["episodes"]:
            lines.append("  (no episode finished)")
        lines.append("")
        lines.append(summary_table(s["stats"]) if s["episodes"] else "no completed episodes")
        lines.append(f"steps {s['steps']} in {s['run_s']:.1f} s ({s['steps'] / max(s['run_s'], 1e-9):.1f} steps/s), "
                     f"step timeouts {s['step_timeouts']}, re-sent triples {s['resends']}")
        lat = s["latency_ms"]
        if lat.get("n"):
            lines.append(f"scan->command latency: p50 {lat['p50']:.2f} ms, p99 {lat['p99']:.2f} ms "
                         f"({lat['n']} answers)")
        return "\n".join(lines)


def write_summary_file(node: EscortSimNode) -> None:
    path = node.settings.summary_file
    if not path:
        return
    import json

    try:
        with open(path, "w", encoding="utf-8") as fh:
            json.dump(node.summary(), fh, indent=1)
    except OSError as exc:
        print(f"escort-sim: cannot write summary_file {path!r}: {exc}", file=sys.stderr)


def print_summary(node: EscortSimNode, out=None) -> None:
    out = out or sys.stdout
    out.write(f"{SUMMARY_BEGIN}\n{node.summary_text()}\n{SUMMARY_END}\n")
    out.flush()


USAGE = "usage: escort-sim [--ros-args -p name:=value ... --params-file FILE]"


def main(args: Sequence[str] | None = None) -> int:
    split = runtime.split_ros_args("escort-sim", args)
    if split is None:
        return runtime.EXIT_BAD_INPUT
    ros_argv, rest = split
    if rest:
        if rest[0] in ("-h", "--help"):
            print(__doc__)
            print("Parameters: every config leaf (e.g. -p obstacles.count:=30) and " + ", ".join(SIM_NODE_PARAMS))
            print(USAGE)
            return runtime.EXIT_OK
        print(f"escort-sim: error: unexpected arguments {rest}; parameters go after --ros-args "
              f"(e.g. escort-sim --ros-args -p obstacles.count:=30)", file=sys.stderr)
        return runtime.EXIT_BAD_INPUT
    return runtime.run("escort-sim", ros_argv, _run_sim, bad_input=(ParamError,))


def _run_sim(session: runtime.RosSession) -> int:
    node = session.add(EscortSimNode())
    try:
        session.spin(node, until=lambda: node.finished)
        if session.signal is not None:
            node.get_logger().info(f"stopping on {session.signal_name}")
            node._finish("signal")
    finally:
        node.close()
        print_summary(node)
        write_summary_file(node)
    return runtime.EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
