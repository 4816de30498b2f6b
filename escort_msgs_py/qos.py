"""QoS profiles of every topic in :mod:`escort_msgs_py.topics`, and their rosbag2 YAML form.

DDS matching rules worth keeping in mind (``rclpy.qos.qos_check_compatible`` checks them):

* a BEST_EFFORT publisher never connects to a RELIABLE subscription (the reverse is fine);
* a VOLATILE publisher never connects to a TRANSIENT_LOCAL subscription (the reverse is fine);
* a subscription with a deadline only connects to publishers offering a deadline no longer
  than it (a publisher *without* deadline does not match a subscription *with* one); the same
  holds for the liveliness lease duration.

RELIABLE is not lossless: with KEEP_LAST a writer drops its oldest sample when ``depth`` samples
are still unacknowledged, and a reader drops when its own queue overflows.  Liveliness is set to
AUTOMATIC explicitly everywhere, so profiles do not depend on "system default" values.
"""

from __future__ import annotations

import math

from rclpy.duration import Duration
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
)

from escort_msgs_py import topics


def _profile(depth: int, reliability: ReliabilityPolicy, durability: DurabilityPolicy, **extra) -> QoSProfile:
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=reliability,
        durability=durability,
        liveliness=LivelinessPolicy.AUTOMATIC,
        **extra,
    )


SCAN_QOS = _profile(10, ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE)
"""Scans: RELIABLE, KEEP_LAST 10, VOLATILE.

Lockstep must not lose a step: the sim waits for each escort's answer to the scan triple it
sent, so a dropped scan stalls the escort until the step timeout.  The subscription must be
RELIABLE too (a best-effort reader would silently lose samples).  Depth 10 gives slack for a
burst of steps without blocking; VOLATILE because a scan of an old step is useless to a late
joiner (it waits for the next triple)."""

ODOM_QOS = _profile(10, ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE)
"""Escort and payload odometry: RELIABLE, KEEP_LAST 10, VOLATILE.

Ground truth published once per step for tools (recorder, plots, RViz); reliable so a recording
has every step.  Best-effort subscribers still connect."""

OBSTACLES_QOS = _profile(10, ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE)
"""Obstacle positions (PoseArray) once per step: same reasoning as :data:`ODOM_QOS`."""

DEFAULT_CMD_DEADLINE_S = 0.5


def _duration(seconds: float | None, what: str) -> Duration | None:
    if seconds is None:
        return None
    if not (isinstance(seconds, (int, float)) and math.isfinite(seconds) and seconds > 0):
        raise ValueError(f"{what} must be a positive number of seconds or None, got {seconds!r}")
    return Duration(nanoseconds=int(round(seconds * 1e9)))


def cmd_qos(deadline_s: float | None = None, *, liveliness_lease_s: float | None = None) -> QoSProfile:
    """Velocity commands: RELIABLE, KEEP_LAST 10, VOLATILE, optionally a deadline / lease.

    Reliable because a lost command costs the escort a step (lockstep waits for it, or the sim
    applies the previous one).  ``deadline_s`` (e.g. 0.5) lets the sim get "requested deadline
    missed" events from a silent escort; ``liveliness_lease_s`` lets it notice a dead escort
    process (liveliness lost).  Both must be given to *both* sides, with the publisher's value no
    longer than the subscription's: a subscription with a deadline or finite lease does not
    connect to a publisher without one.
    """
    extra = {}
    deadline = _duration(deadline_s, "deadline_s")
    if deadline is not None:
        extra["deadline"] = deadline
    lease = _duration(liveliness_lease_s, "liveliness_lease_s")
    if lease is not None:
        extra["liveliness_lease_duration"] = lease
    return _profile(10, ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE, **extra)


CMD_QOS = cmd_qos(None)
"""Velocity commands without deadline (see :func:`cmd_qos`)."""

EVENTS_QOS = _profile(100, ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL)
"""Events: RELIABLE, KEEP_LAST 100, TRANSIENT_LOCAL.

Rare and important (episode outcomes, joins/leaves); a late-joining tool subscribing with
TRANSIENT_LOCAL receives the last 100.  VOLATILE subscriptions connect too (without history)."""

MARKERS_QOS = _profile(1, ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL)
"""Visualisation markers: RELIABLE, KEEP_LAST 1, TRANSIENT_LOCAL.

Each MarkerArray is the complete scene, so only the latest matters (depth 1; a slow viewer just
skips frames).  Reliable and transient-local publishers match every subscriber RViz or the
Foxglove bridge create, and a viewer opened later immediately gets the current scene."""

CLOCK_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
"""/clock: KEEP_LAST 1, BEST_EFFORT, VOLATILE.

Exactly the subscription ``rclpy.time_source.TimeSource`` creates for ``use_sim_time``
(``QoSProfile(depth=1, reliability=BEST_EFFORT)`` in rclpy 7.1.6) and rclcpp's ``ClockQoS``;
only the newest time matters.  Nodes must not rely on /clock for lockstep (best effort may
drop, and ``now()`` is 0 until the first /clock arrives): the scan stamps carry the step."""

TF_QOS = _profile(100, ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE)
"""``/tf``: RELIABLE, KEEP_LAST 100, VOLATILE -- tf2_ros's TransformBroadcaster/Listener default."""

TF_STATIC_QOS = _profile(1, ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL)
"""``/tf_static``: RELIABLE, KEEP_LAST 1, TRANSIENT_LOCAL -- tf2_ros's static broadcaster/listener
default; one message holds every static transform (a later one replaces it), and a late
subscriber or recording still gets it."""

TOPIC_QOS = {
    topics.SCAN_ESCORTS: SCAN_QOS,
    topics.SCAN_PAYLOAD: SCAN_QOS,
    topics.SCAN_OBSTACLES: SCAN_QOS,
    topics.ODOM: ODOM_QOS,
    topics.CMD_VEL: CMD_QOS,
    topics.CMD_VEL_STAMPED: CMD_QOS,
    topics.ESCORT_EVENTS: EVENTS_QOS,
    topics.PAYLOAD_ODOM: ODOM_QOS,
    topics.OBSTACLES: OBSTACLES_QOS,
    topics.MARKERS: MARKERS_QOS,
    topics.EVENTS: EVENTS_QOS,
    topics.CLOCK: CLOCK_QOS,
    topics.TF: TF_QOS,
    topics.TF_STATIC: TF_STATIC_QOS,
}
"""Relative escort topic or global topic -> the profile its publisher offers."""


def qos_for_topic(name: str) -> QoSProfile | None:
    """The profile the publisher of an absolute project topic offers (``None`` if not ours)."""
    if name in topics.GLOBAL_TOPIC_TYPES:
        return TOPIC_QOS[name]
    parsed = topics.parse_escort_topic(name)
    if parsed is not None:
        return TOPIC_QOS[parsed[1]]
    return None


# ----------------------------------------------------------------------------- rosbag2 YAML

RMW_DURATION_INFINITE_NS = 9223372036854775807
_INFINITE = (9223372036, 854775807)

_HISTORY_STR = {0: "system_default", 1: "keep_last", 2: "keep_all", 3: "unknown"}
_RELIABILITY_STR = {0: "system_default", 1: "reliable", 2: "best_effort", 3: "unknown", 4: "best_available"}
_DURABILITY_STR = {0: "system_default", 1: "transient_local", 2: "volatile", 3: "unknown", 4: "best_available"}
_LIVELINESS_STR = {0: "system_default", 1: "automatic", 3: "manual_by_topic", 4: "unknown", 5: "best_available"}


def _rosbag2_time(d: Duration) -> tuple[int, int]:
    """rmw_time_t as rosbag2 writes it: unset (0) and infinite both as RMW_DURATION_INFINITE.

    An unset duration in a profile means "default" = infinite; rosbag2 records what discovery
    reports for the publisher, which is infinite, as ``{sec: 9223372036, nsec: 854775807}``."""
    ns = int(d.nanoseconds)
    if ns <= 0 or ns >= RMW_DURATION_INFINITE_NS:
        return _INFINITE
    return ns // 1_000_000_000, ns % 1_000_000_000


def qos_to_rosbag2_yaml(qos: QoSProfile, *, version: int = 8) -> str:
    """rosbag2's ``offered_qos_profiles`` YAML string for one publisher offering ``qos``.

    A one-element list with the keys history, depth, reliability, durability, deadline,
    lifespan, liveliness, liveliness_lease_duration, avoid_ros_namespace_conventions, in that
    order and in yaml-cpp's block style, as ``rosbag2_storage::serialize_rclcpp_qos_vector``
    writes it.  Durations are ``{sec, nsec}``; unset/infinite ones are written as
    ``sec: 9223372036, nsec: 854775807``.

    Enum encoding depends on the bag metadata ``version`` the *reader* will assume:

    * ``version <= 8`` (default): integers (history 1 keep_last / 2 keep_all; reliability
      1 reliable / 2 best_effort; durability 1 transient_local / 2 volatile; liveliness
      1 automatic).  rosbag2 Jazzy (0.26) decodes an MCAP channel's ``offered_qos_profiles`` as
      version 8 when the file has no ``rosbag2`` metadata record with ``serialized_metadata``
      (e.g. one written with the ``mcap`` Python library), and Humble/Iron read only integers.
    * ``version >= 9``: policy names (``keep_last``, ``reliable``, ``volatile``, ``automatic``),
      what Jazzy's own recorder writes next to a version-9 ``rosbag2`` metadata record.  Jazzy
      rejects integers for reliability/durability/liveliness in a version-9 bag.

    Policies are written as given: ``SYSTEM_DEFAULT`` stays 0 (profiles in :mod:`.qos` set every
    policy explicitly).  A KEEP_ALL profile is written with its depth as stored.
    """
    if version >= 9:
        def enum(value: int, names: dict[int, str]) -> str:
            return names.get(int(value), "unknown")
    else:
        def enum(value: int, names: dict[int, str]) -> str:
            return str(int(value))

    deadline = _rosbag2_time(qos.deadline)
    lifespan = _rosbag2_time(qos.lifespan)
    lease = _rosbag2_time(qos.liveliness_lease_duration)
    lines = [
        f"- history: {enum(qos.history, _HISTORY_STR)}",
        f"  depth: {int(qos.depth)}",
        f"  reliability: {enum(qos.reliability, _RELIABILITY_STR)}",
        f"  durability: {enum(qos.durability, _DURABILITY_STR)}",
        "  deadline:",
        f"    sec: {deadline[0]}",
        f"    nsec: {deadline[1]}",
        "  lifespan:",
        f"    sec: {lifespan[0]}",
        f"    nsec: {lifespan[1]}",
        f"  liveliness: {enum(qos.liveliness, _LIVELINESS_STR)}",
        "  liveliness_lease_duration:",
        f"    sec: {lease[0]}",
        f"    nsec: {lease[1]}",
        f"  avoid_ros_namespace_conventions: {'true' if qos.avoid_ros_namespace_conventions else 'false'}",
    ]
    return "\n".join(lines)
