"""TF for RViz and Foxglove: numpy poses -> ``tf2_msgs/msg/TFMessage`` (pure; no ``rclpy.init``).

The frame tree (REP 105; escorts and the payload have no heading, so every rotation is the
identity and every body frame is world-aligned)::

    map ──(static, identity)──> odom ─┬─> escort_<k>/base_link   one per active escort slot k
                                      └─> payload/base_link

``/tf_static`` carries ``map -> odom`` once (TRANSIENT_LOCAL, so a late subscriber or a
recording started later still gets it); ``/tf`` carries ``odom -> escort_<k>/base_link`` and
``odom -> payload/base_link`` every step, with the same stamp as that step's scans, so a viewer
places each ``escort_<k>/base_link`` LaserScan exactly. The simulator's odometry is ground
truth, hence ``map -> odom`` is the identity.

``tf2_msgs`` has no PyPI wheel: ``./setup.sh`` builds it from ``ros_ws/interfaces/tf2_msgs``
(the upstream definition; the type hash equals the official Jazzy one, ``tests/test_tf.py``).

Topic names and the frame id are in :mod:`escort_msgs_py.topics` (``TF``, ``TF_STATIC``,
``ODOM_FRAME``, ``TF_MESSAGE``), the QoS profiles in :mod:`escort_msgs_py.qos` (``TF_QOS``,
``TF_STATIC_QOS``); the simulator's :class:`escort_sim.ros.sim_publisher.SimPublisher` publishes them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from geometry_msgs.msg import TransformStamped

try:
    from tf2_msgs.msg import TFMessage
except ImportError as _exc:  # pragma: no cover - only without ./setup.sh
    raise ImportError("tf2_msgs is not installed: it has no wheel; ./setup.sh builds it from "
                      "ros_ws/interfaces/tf2_msgs (scripts/build_interfaces.sh)") from _exc

from escort_msgs_py import topics
from escort_msgs_py.convert import as_stamp, nanoseconds_from_stamp

TF_MESSAGE_TYPE_HASH = "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"
"""The official ROS 2 Jazzy type hash of tf2_msgs/msg/TFMessage (what RViz, Foxglove and every
Jazzy tf2 node expect in discovery and in MCAP ``topic_type_hash``)."""


@dataclass(frozen=True)
class FrameTransform:
    """One decoded ``TransformStamped``: ``parent`` -> ``child`` at ``stamp_ns``."""

    parent: str
    child: str
    translation: tuple[float, float, float]
    rotation: tuple[float, float, float, float]  # quaternion x, y, z, w
    stamp_ns: int


def _planar(parent: str, child: str, x: float, y: float, stamp) -> TransformStamped:
    t = TransformStamped()
    t.header.stamp = stamp
    t.header.frame_id = parent
    t.child_frame_id = child
    t.transform.translation.x = x
    t.transform.translation.y = y
    t.transform.rotation.w = 1.0
    return t


def static_transforms_message(stamp: Any = 0.0) -> TFMessage:
    """The ``/tf_static`` message: ``map -> odom``, identity (ground-truth odometry)."""
    return TFMessage(transforms=[_planar(topics.MAP_FRAME, topics.ODOM_FRAME, 0.0, 0.0, as_stamp(stamp))])


def _finite_xy(a: Any, shape: tuple[int, ...], what: str) -> np.ndarray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.shape != shape:
        raise ValueError(f"{what} must have shape {shape}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{what} must be finite, got {arr.tolist()}")
    return arr


def transforms_message(stamp: Any, escort_pos: Any, active: Any, payload_pos: Any) -> TFMessage:
    """The ``/tf`` message of one step.

    stamp: the step's stamp (``builtin_interfaces/Time``, ``rclpy.time.Time`` or sim seconds);
    escort_pos: (E, 2) world positions in m of every slot; active: (E,) bool, which slots hold
    an escort (only those get a frame); payload_pos: (2,). For the simulator node:
    ``transforms_message(stamp, env.state.escort_pos[0], env.active[0], env.state.payload_pos[0])``.
    Raises ValueError for a wrong shape or a non-finite position of an active escort or the payload.
    """
    mask = np.asarray(active, dtype=bool)
    if mask.ndim != 1:
        raise ValueError(f"active must have shape (E,), got {mask.shape}")
    pos = np.asarray(escort_pos, dtype=np.float64)
    if pos.shape != (mask.shape[0], 2):
        raise ValueError(f"escort_pos must have shape (E, 2) = ({mask.shape[0]}, 2), got {pos.shape}")
    slots = np.flatnonzero(mask)
    _finite_xy(pos[slots], (len(slots), 2), "escort_pos of the active slots")
    px, py = _finite_xy(payload_pos, (2,), "payload_pos")
    t = as_stamp(stamp)
    out = [_planar(topics.ODOM_FRAME, topics.base_frame(int(k)), float(pos[k, 0]), float(pos[k, 1]), t) for k in slots]
    out.append(_planar(topics.ODOM_FRAME, topics.PAYLOAD_FRAME, float(px), float(py), t))
    return TFMessage(transforms=out)


def decode(msg: TFMessage) -> dict[str, FrameTransform]:
    """Child frame id -> :class:`FrameTransform` for every transform in ``msg``."""
    out = {}
    for t in msg.transforms:
        tr, q = t.transform.translation, t.transform.rotation
        out[t.child_frame_id] = FrameTransform(
            parent=t.header.frame_id, child=t.child_frame_id, translation=(tr.x, tr.y, tr.z),
            rotation=(q.x, q.y, q.z, q.w), stamp_ns=nanoseconds_from_stamp(t.header.stamp))
    return out


def positions_from_message(msg: TFMessage, max_count: int) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """The inverse of :func:`transforms_message`: ``(escort_pos (E, 2) float32 (0 where
    inactive), active (E,) bool, payload_pos (2,) float32 or None)``, with ``E = max_count``.
    Only ``odom``-parented frames of the tree above count; others are ignored."""
    pos = np.zeros((max_count, 2), np.float32)
    active = np.zeros(max_count, bool)
    payload = None
    for child, ft in decode(msg).items():
        if ft.parent != topics.ODOM_FRAME:
            continue
        xy = np.asarray(ft.translation[:2], np.float32)
        if child == topics.PAYLOAD_FRAME:
            payload = xy
            continue
        prefix, _, rest = child.partition("/")
        if rest != "base_link" or not prefix.startswith(topics.ESCORT_PREFIX):
            continue
        k_text = prefix[len(topics.ESCORT_PREFIX):]
        if k_text.isdigit() and int(k_text) < max_count and topics.base_frame(int(k_text)) == child:
            pos[int(k_text)] = xy
            active[int(k_text)] = True
    return pos, active, payload
