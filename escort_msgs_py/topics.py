"""Topic names, node names and frame ids: the only place in the project where they are spelled.

Escort ``k`` (``k = 0 .. escorts.max_count - 1``) lives in namespace ``/escort_<k>``.  The escort
node is created as ``Node(escort_node_name(k), namespace=escort_ns(k))`` and uses the *relative*
names below, which resolve inside that namespace; the simulator uses the absolute names from
:func:`escort_topic`.

===============================  ==================================  ==========================
topic                            type                                publisher -> subscriber
===============================  ==================================  ==========================
/escort_<k>/scan/escorts         sensor_msgs/msg/LaserScan           sim -> escort k
/escort_<k>/scan/payload         sensor_msgs/msg/LaserScan           sim -> escort k
/escort_<k>/scan/obstacles       sensor_msgs/msg/LaserScan           sim -> escort k
/escort_<k>/odom                 nav_msgs/msg/Odometry               sim -> tools
/escort_<k>/cmd_vel              geometry_msgs/msg/Twist             escort k -> sim
/escort_<k>/cmd_vel_stamped      geometry_msgs/msg/TwistStamped      escort k -> sim (lockstep)
/escort_<k>/events               std_msgs/msg/String (one JSON obj)  escort k -> sim (relayed)
/payload/odom                    nav_msgs/msg/Odometry               sim -> tools
/obstacles                       geometry_msgs/msg/PoseArray         sim -> tools
/escort_sim/markers              visualization_msgs/msg/MarkerArray  sim -> RViz / Foxglove
/escort_sim/events               std_msgs/msg/String (one JSON obj)  sim -> tools
/clock                           rosgraph_msgs/msg/Clock             sim -> everyone
/tf, /tf_static                  tf2_msgs/msg/TFMessage              sim -> RViz / Foxglove
===============================  ==================================  ==========================

The three scans of one step carry the same ``header.stamp``; a ``cmd_vel_stamped`` answer echoes
that stamp (the optional exact lockstep mechanism), a plain ``cmd_vel`` is applied at the next step.
"""

from __future__ import annotations

import fnmatch
import importlib
import operator
import re
from typing import Any

# ----------------------------------------------------------------------------- escort namespace

ESCORT_PREFIX = "escort_"

SCAN_ESCORTS = "scan/escorts"
SCAN_PAYLOAD = "scan/payload"
SCAN_OBSTACLES = "scan/obstacles"
SCAN_TOPICS = (SCAN_ESCORTS, SCAN_PAYLOAD, SCAN_OBSTACLES)
"""In channel order, matching ``escort_sim.observation.CHANNELS`` (escorts, payload, obstacles)."""
ODOM = "odom"
CMD_VEL = "cmd_vel"
"""geometry_msgs/Twist, world-frame (vx, vy) in m/s; applied at the next step."""
CMD_VEL_STAMPED = "cmd_vel_stamped"
"""geometry_msgs/TwistStamped whose header.stamp echoes the stamp of the scan triple it answers."""
ESCORT_EVENTS = "events"
"""std_msgs/String events of the escort node itself (``policy_fault``); the sim relays them."""

ESCORT_RELATIVE_TOPICS = SCAN_TOPICS + (ODOM, CMD_VEL, CMD_VEL_STAMPED, ESCORT_EVENTS)
ESCORT_PUBLISHED = (CMD_VEL, CMD_VEL_STAMPED)
"""Relative topics the escort node publishes (the sim subscribes)."""
SIM_PUBLISHED_PER_ESCORT = SCAN_TOPICS + (ODOM,)
"""Relative topics the sim publishes into each escort namespace."""

# ----------------------------------------------------------------------------- global topics

PAYLOAD_ODOM = "/payload/odom"
OBSTACLES = "/obstacles"
MARKERS = "/escort_sim/markers"
EVENTS = "/escort_sim/events"
CLOCK = "/clock"
TF = "/tf"
"""``odom -> escort_<k>/base_link`` and ``odom -> payload/base_link`` every step (escort_msgs_py.tf)."""
TF_STATIC = "/tf_static"
"""``map -> odom`` (identity: the odometry is ground truth), once, transient local."""
GLOBAL_TOPICS = (PAYLOAD_ODOM, OBSTACLES, MARKERS, EVENTS, CLOCK, TF, TF_STATIC)

# ----------------------------------------------------------------------------- frames and nodes

MAP_FRAME = "map"
ODOM_FRAME = "odom"
"""REP 105: the odometry frame, parent of every body frame (``map -> odom`` is static)."""
PAYLOAD_FRAME = "payload/base_link"
SIM_NODE_NAME = "escort_sim"


def _check_id(k: Any) -> int:
    """Escort ids are non-negative integers (numpy integers accepted, bools refused)."""
    if isinstance(k, bool):
        raise ValueError(f"escort id must be a non-negative integer, got {k!r}")
    try:
        k_int = operator.index(k)
    except TypeError:
        raise ValueError(f"escort id must be a non-negative integer, got {k!r}") from None
    if k_int < 0:
        raise ValueError(f"escort id must be a non-negative integer, got {k!r}")
    return k_int


def escort_ns(k: int) -> str:
    """``"/escort_<k>"``: the namespace of escort ``k`` (also its node's namespace)."""
    return f"/{ESCORT_PREFIX}{_check_id(k)}"


def escort_topic(k: int, rel: str) -> str:
    """``"/escort_<k>/<rel>"`` for one of :data:`ESCORT_RELATIVE_TOPICS`."""
    if rel not in ESCORT_RELATIVE_TOPICS:
        raise ValueError(f"unknown escort topic {rel!r}; expected one of {', '.join(ESCORT_RELATIVE_TOPICS)}")
    return f"{escort_ns(k)}/{rel}"


def escort_topics(k: int) -> tuple[str, ...]:
    """Every absolute topic of escort ``k`` (sim-published first)."""
    return tuple(escort_topic(k, rel) for rel in ESCORT_RELATIVE_TOPICS)


def escort_node_name(k: int) -> str:
    """``"escort_<k>"``; create the node with ``namespace=escort_ns(k)``."""
    return f"{ESCORT_PREFIX}{_check_id(k)}"


def escort_node_fqn(k: int) -> str:
    """``"/escort_<k>/escort_<k>"``: the fully qualified name of escort ``k``'s node, the only
    node whose command publisher may own id ``k`` (docs/ros.md, ownership)."""
    return f"{escort_ns(k)}/{escort_node_name(k)}"


def base_frame(k: int) -> str:
    """``"escort_<k>/base_link"``: the (world-aligned, escorts have no heading) body frame."""
    return f"{ESCORT_PREFIX}{_check_id(k)}/base_link"


_ESCORT_TOPIC_RE = re.compile(r"^/escort_(0|[1-9][0-9]{0,5})/(.+)$")


def parse_escort_topic(name: str, max_count: int | None = None) -> tuple[int, str] | None:
    """``"/escort_3/cmd_vel"`` -> ``(3, "cmd_vel")``; ``None`` for anything else.

    Only canonical names built by :func:`escort_topic` parse: an absolute name, a decimal id
    without leading zeros (below ``max_count`` when given) and a relative part from
    :data:`ESCORT_RELATIVE_TOPICS`.  Used by the sim to discover escorts from the ROS graph.
    """
    if not isinstance(name, str):
        return None
    m = _ESCORT_TOPIC_RE.match(name)
    if m is None:
        return None
    k, rel = int(m.group(1)), m.group(2)
    if rel not in ESCORT_RELATIVE_TOPICS:
        return None
    if max_count is not None and k >= max_count:
        return None
    return k, rel


# ----------------------------------------------------------------------------- types

LASER_SCAN = "sensor_msgs/msg/LaserScan"
ODOMETRY = "nav_msgs/msg/Odometry"
TWIST = "geometry_msgs/msg/Twist"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
POSE_ARRAY = "geometry_msgs/msg/PoseArray"
MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
STRING = "std_msgs/msg/String"
CLOCK_TYPE = "rosgraph_msgs/msg/Clock"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"

ESCORT_TOPIC_TYPES = {
    SCAN_ESCORTS: LASER_SCAN,
    SCAN_PAYLOAD: LASER_SCAN,
    SCAN_OBSTACLES: LASER_SCAN,
    ODOM: ODOMETRY,
    CMD_VEL: TWIST,
    CMD_VEL_STAMPED: TWIST_STAMPED,
    ESCORT_EVENTS: STRING,
}
"""Relative escort topic -> ROS type name."""

GLOBAL_TOPIC_TYPES = {
    PAYLOAD_ODOM: ODOMETRY,
    OBSTACLES: POSE_ARRAY,
    MARKERS: MARKER_ARRAY,
    EVENTS: STRING,
    CLOCK: CLOCK_TYPE,
    TF: TF_MESSAGE,
    TF_STATIC: TF_MESSAGE,
}

ESCORT_ID_WILDCARD = "*"
TOPIC_TYPES: dict[str, str] = {
    **{f"/{ESCORT_PREFIX}{ESCORT_ID_WILDCARD}/{rel}": t for rel, t in ESCORT_TOPIC_TYPES.items()},
    **GLOBAL_TOPIC_TYPES,
}
"""Topic pattern (``fnmatch`` syntax, ``*`` = escort id) -> ROS type name, for recorder/replay.

Prefer :func:`topic_type`, which only accepts canonical escort ids."""


def topic_type(name: str) -> str | None:
    """The ROS type name (``"pkg/msg/Name"``) of one of the project's topics, else ``None``."""
    if name in GLOBAL_TOPIC_TYPES:
        return GLOBAL_TOPIC_TYPES[name]
    parsed = parse_escort_topic(name)
    if parsed is not None:
        return ESCORT_TOPIC_TYPES[parsed[1]]
    return None


def match_topic_pattern(name: str) -> str | None:
    """The :data:`TOPIC_TYPES` key that ``name`` matches (``None`` if none)."""
    if name in TOPIC_TYPES:
        return name
    parsed = parse_escort_topic(name)
    if parsed is None:
        return None
    for pattern in TOPIC_TYPES:
        if ESCORT_ID_WILDCARD in pattern and fnmatch.fnmatchcase(name, pattern):
            return pattern
    return None  # pragma: no cover - every parsed escort topic has a pattern


def message_class(type_name: str) -> type:
    """``"sensor_msgs/msg/LaserScan"`` -> the ``sensor_msgs.msg.LaserScan`` class (imported lazily)."""
    parts = type_name.split("/")
    if len(parts) != 3 or parts[1] != "msg" or not all(parts):
        raise ValueError(f"invalid ROS message type name {type_name!r}; expected 'pkg/msg/Name'")
    try:
        module = importlib.import_module(f"{parts[0]}.msg")
        return getattr(module, parts[2])
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"ROS message type {type_name!r} is not installed: {exc}") from exc
