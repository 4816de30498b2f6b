"""The scene as RViz / Foxglove markers (``visualization_msgs/MarkerArray``; pure, no
``rclpy.init`` needed): payload, cordon, goal, obstacles and escorts in fixed namespaces and
ids, so each publication replaces the previous scene (``/escort_sim/markers``, docs/ros.md)."""

from __future__ import annotations

import math
from typing import Any, Iterable, Mapping

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from escort_msgs_py import topics
from escort_msgs_py.convert import as_stamp, as_xy

MARKER_NS_PAYLOAD = "payload"
MARKER_NS_CORDON = "cordon"
MARKER_NS_GOAL = "goal"
MARKER_NS_OBSTACLES = "obstacles"
MARKER_NS_ESCORTS = "escorts"
MARKER_NS_ESCORT_LABELS = "escort_labels"
MARKER_NAMESPACES = (MARKER_NS_PAYLOAD, MARKER_NS_CORDON, MARKER_NS_GOAL, MARKER_NS_OBSTACLES,
                     MARKER_NS_ESCORTS, MARKER_NS_ESCORT_LABELS)
CORDON_SEGMENTS = 64
BODY_HEIGHT = 0.4

COLOR_PAYLOAD = (0.15, 0.45, 0.95, 0.9)
COLOR_CORDON = (0.95, 0.8, 0.1, 0.8)
COLOR_GOAL = (0.1, 0.85, 0.25, 0.9)
COLOR_OBSTACLES = (0.9, 0.2, 0.2, 0.85)
COLOR_ESCORTS = (0.1, 0.85, 0.85, 0.95)
COLOR_LABELS = (1.0, 1.0, 1.0, 1.0)


def _color(rgba: tuple[float, float, float, float]) -> ColorRGBA:
    return ColorRGBA(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])


def _marker(ns: str, mid: int, mtype: int, stamp: Time, frame_id: str,
            rgba: tuple[float, float, float, float], scale: tuple[float, float, float],
            xy: tuple[float, float] = (0.0, 0.0), z: float = 0.0) -> Marker:
    m = Marker()
    m.header.stamp = stamp
    m.header.frame_id = frame_id
    m.ns = ns
    m.id = int(mid)
    m.type = mtype
    m.action = Marker.ADD
    m.pose.position.x, m.pose.position.y, m.pose.position.z = float(xy[0]), float(xy[1]), float(z)
    m.pose.orientation.w = 1.0
    m.scale.x, m.scale.y, m.scale.z = (float(s) for s in scale)
    m.color = _color(rgba)
    return m


def _delete(ns: str, mid: int, stamp: Time, frame_id: str) -> Marker:
    m = Marker()
    m.header.stamp = stamp
    m.header.frame_id = frame_id
    m.ns, m.id, m.action = ns, int(mid), Marker.DELETE
    m.pose.orientation.w = 1.0
    return m


def _escort_items(escort_pos: Any, active: Any = None) -> list[tuple[int, tuple[float, float]]]:
    if isinstance(escort_pos, Mapping):
        return [(int(k), as_xy(v, f"escort {k} position")) for k, v in sorted(escort_pos.items())]
    pos = np.asarray(escort_pos, dtype=np.float64).reshape(-1, 2)
    mask = np.ones(len(pos), bool) if active is None else np.asarray(active, bool).reshape(-1)
    if mask.shape[0] != pos.shape[0]:
        raise ValueError(f"active has {mask.shape[0]} slots but escort_pos has {pos.shape[0]}")
    return [(k, (float(pos[k, 0]), float(pos[k, 1]))) for k in range(len(pos)) if mask[k]]


def make_markers(*, stamp: Any, payload_pos: Any, payload_radius: float, goal: Any,
                 obstacle_pos: Any = (), obstacle_radius: float = 0.5,
                 escort_pos: Any = (), escort_active: Any = None, escort_radius: float = 0.5,
                 cordon_radius: float = 5.0, removed_escorts: Iterable[int] = (),
                 delete_all: bool = False, frame_id: str = topics.MAP_FRAME) -> MarkerArray:
    """The whole scene as one MarkerArray with fixed namespaces and ids.

    * ``payload`` id 0: CYLINDER of the payload radius;
    * ``cordon`` id 0: LINE_STRIP circle of ``cordon_radius`` around the payload;
    * ``goal`` id 0: SPHERE at the goal;
    * ``obstacles`` id 0: one SPHERE_LIST (all obstacles; DELETE when there are none,
      since RViz rejects an empty point list);
    * ``escorts`` id k: CYLINDER per escort, ``escort_labels`` id k: its id as text.

    ``escort_pos`` is either a mapping ``{id: (x, y)}`` or an ``(E, 2)`` array of slots with
    ``escort_active (E,)``; ids in ``removed_escorts`` get DELETE markers.  ``delete_all``
    (e.g. at episode start) puts one DELETEALL first, which clears anything left from the
    previous episode before the new scene is drawn.
    """
    st = as_stamp(stamp)
    out: list[Marker] = []
    if delete_all:
        m = Marker()
        m.header.stamp, m.header.frame_id = st, frame_id
        m.action = Marker.DELETEALL
        m.pose.orientation.w = 1.0
        out.append(m)
    px, py = as_xy(payload_pos, "payload_pos")
    d = 2.0 * float(payload_radius)
    out.append(_marker(MARKER_NS_PAYLOAD, 0, Marker.CYLINDER, st, frame_id, COLOR_PAYLOAD,
                       (d, d, BODY_HEIGHT), (px, py), BODY_HEIGHT / 2))
    cordon = _marker(MARKER_NS_CORDON, 0, Marker.LINE_STRIP, st, frame_id, COLOR_CORDON,
                     (0.05, 0.0, 0.0), (px, py), 0.02)
    angles = np.linspace(0.0, 2.0 * math.pi, CORDON_SEGMENTS + 1)
    cordon.points = [Point(x=float(cordon_radius * math.cos(a)), y=float(cordon_radius * math.sin(a)), z=0.0)
                     for a in angles]
    out.append(cordon)
    gx, gy = as_xy(goal, "goal")
    out.append(_marker(MARKER_NS_GOAL, 0, Marker.SPHERE, st, frame_id, COLOR_GOAL, (0.6, 0.6, 0.6), (gx, gy), 0.3))
    obs = np.asarray(obstacle_pos, dtype=np.float64).reshape(-1, 2) if np.size(obstacle_pos) else np.zeros((0, 2))
    if len(obs):
        od = 2.0 * float(obstacle_radius)
        m = _marker(MARKER_NS_OBSTACLES, 0, Marker.SPHERE_LIST, st, frame_id, COLOR_OBSTACLES,
                    (od, od, od), (0.0, 0.0), 0.0)
        m.points = [Point(x=x, y=y, z=float(obstacle_radius)) for x, y in obs.tolist()]
        out.append(m)
    else:
        out.append(_delete(MARKER_NS_OBSTACLES, 0, st, frame_id))
    ed = 2.0 * float(escort_radius)
    for k, (x, y) in _escort_items(escort_pos, escort_active):
        out.append(_marker(MARKER_NS_ESCORTS, k, Marker.CYLINDER, st, frame_id, COLOR_ESCORTS,
                           (ed, ed, BODY_HEIGHT), (x, y), BODY_HEIGHT / 2))
        label = _marker(MARKER_NS_ESCORT_LABELS, k, Marker.TEXT_VIEW_FACING, st, frame_id, COLOR_LABELS,
                        (0.0, 0.0, 0.5), (x, y), BODY_HEIGHT + 0.4)
        label.text = str(k)
        out.append(label)
    for k in removed_escorts:
        out.append(_delete(MARKER_NS_ESCORTS, k, st, frame_id))
        out.append(_delete(MARKER_NS_ESCORT_LABELS, k, st, frame_id))
    return MarkerArray(markers=out)


def _field(state: Any, name: str) -> Any:
    return state[name] if isinstance(state, Mapping) else getattr(state, name)


def markers_from_state(state: Any, env_index: int, *, stamp: Any, obstacle_radius: float,
                       escort_radius: float, cordon_radius: float,
                       removed_escorts: Iterable[int] = (), delete_all: bool = False,
                       frame_id: str = topics.MAP_FRAME) -> MarkerArray:
    """:func:`make_markers` for env ``env_index`` of an ``EnvState`` (object or dict with the
    fields ``payload_pos, payload_radius, goal, obstacle_pos, escort_pos, active``)."""
    b = int(env_index)
    return make_markers(
        stamp=stamp,
        payload_pos=np.asarray(_field(state, "payload_pos"))[b],
        payload_radius=float(np.asarray(_field(state, "payload_radius"))[b]),
        goal=np.asarray(_field(state, "goal"))[b],
        obstacle_pos=np.asarray(_field(state, "obstacle_pos"))[b],
        obstacle_radius=obstacle_radius,
        escort_pos=np.asarray(_field(state, "escort_pos"))[b],
        escort_active=np.asarray(_field(state, "active"))[b],
        escort_radius=escort_radius,
        cordon_radius=cordon_radius,
        removed_escorts=removed_escorts,
        delete_all=delete_all,
        frame_id=frame_id,
    )
