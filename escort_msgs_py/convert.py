"""numpy <-> ROS message conversion (pure; no ``rclpy.init`` needed).

Scans follow the project's beam convention (``docs/architecture.md``): beam ``i`` points at
``-pi + i * 2*pi / n`` in the world frame, ranges in metres, ``+inf`` = no return (REP 117),
``0`` = origin inside a disc.  Escorts have no heading, so every body frame is world-aligned:
odometry orientation is the identity and twists in the child frame equal world velocities.

Time: stamps are sim time.  Step ``s`` of a run with control period ``dt`` has stamp
``s * dt`` computed in integer nanoseconds (:func:`stamp_for_step`), so
``step_from_stamp(stamp_for_step(s, dt), dt) == s`` exactly.
"""

from __future__ import annotations

import array
import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Pose, PoseArray, Twist, TwistStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import LaserScan

from escort_msgs_py import topics

NS_PER_S = 1_000_000_000
DEFAULT_RANGE_MAX = 8.0

# ----------------------------------------------------------------------------- time


def stamp_from_nanoseconds(ns: int) -> Time:
    """Non-negative integer nanoseconds -> ``builtin_interfaces/Time``."""
    ns = int(ns)
    if ns < 0:
        raise ValueError(f"stamps must be non-negative, got {ns} ns")
    sec, nanosec = divmod(ns, NS_PER_S)
    if sec > 2**31 - 1:
        raise ValueError(f"stamp {ns} ns does not fit builtin_interfaces/Time (int32 seconds)")
    return Time(sec=sec, nanosec=nanosec)


def stamp_from_seconds(t: float) -> Time:
    """Sim time in seconds (finite, >= 0) -> ``builtin_interfaces/Time`` (nearest nanosecond)."""
    if not math.isfinite(t) or t < 0:
        raise ValueError(f"stamp time must be a finite number of seconds >= 0, got {t!r}")
    return stamp_from_nanoseconds(round(t * NS_PER_S))


def nanoseconds_from_stamp(stamp: Any) -> int:
    """``builtin_interfaces/Time`` (or an ``rclpy.time.Time``) -> integer nanoseconds."""
    if hasattr(stamp, "sec") and hasattr(stamp, "nanosec"):
        return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)
    if hasattr(stamp, "nanoseconds"):  # rclpy.time.Time
        return int(stamp.nanoseconds)
    raise TypeError(f"expected builtin_interfaces/Time or rclpy.time.Time, got {type(stamp).__name__}")


def seconds_from_stamp(stamp: Any) -> float:
    """``builtin_interfaces/Time`` -> seconds (float)."""
    return nanoseconds_from_stamp(stamp) / NS_PER_S


def _dt_ns(dt: float) -> int:
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
    dt_ns = round(dt * NS_PER_S)
    if dt_ns <= 0:
        raise ValueError(f"dt={dt!r} is below one nanosecond")
    return dt_ns


def stamp_for_step(step: int, dt: float) -> Time:
    """The stamp of control step ``step``: ``step * dt`` in exact integer nanoseconds."""
    step = int(step)
    if step < 0:
        raise ValueError(f"step must be >= 0, got {step}")
    return stamp_from_nanoseconds(step * _dt_ns(dt))


def step_from_stamp(stamp: Any, dt: float) -> int:
    """``round(t / dt)`` computed in integer nanoseconds (inverse of :func:`stamp_for_step`)."""
    dt_ns = _dt_ns(dt)
    ns = nanoseconds_from_stamp(stamp)
    return (ns + dt_ns // 2) // dt_ns


def as_stamp(stamp: Any) -> Time:
    """Accept a Time message, an rclpy Time, or seconds."""
    if isinstance(stamp, Time):
        return stamp
    if isinstance(stamp, (int, float, np.integer, np.floating)) and not isinstance(stamp, bool):
        return stamp_from_seconds(float(stamp))
    return stamp_from_nanoseconds(nanoseconds_from_stamp(stamp))


# ----------------------------------------------------------------------------- scans

ANGLE_TOLERANCE = 1e-5
"""Radians; LaserScan angles are float32 on the wire (~2.4e-7 relative error at pi)."""


def scan_angles(n_beams: int) -> tuple[float, float, float]:
    """``(angle_min, angle_max, angle_increment)`` of the project's ``n_beams`` scan."""
    if int(n_beams) < 1:
        raise ValueError(f"n_beams must be >= 1, got {n_beams!r}")
    inc = 2.0 * math.pi / int(n_beams)
    angle_min = -math.pi
    return angle_min, angle_min + (int(n_beams) - 1) * inc, inc


def _float32_ranges(ranges: Any) -> np.ndarray:
    arr = np.asarray(ranges)
    if arr.ndim != 1:
        raise ValueError(f"ranges must be a 1-D array of beams, got shape {arr.shape}")
    if arr.dtype != np.float32 or not arr.flags.c_contiguous:
        arr = np.ascontiguousarray(arr, dtype=np.float32)
    return arr


def fill_scan(msg: LaserScan, ranges: np.ndarray, stamp: Any, frame_id: str, *,
              range_max: float = DEFAULT_RANGE_MAX, range_min: float = 0.0,
              scan_time: float = 0.0) -> LaserScan:
    """Fill ``msg`` in place with one scan of ``n = len(ranges)`` beams; returns ``msg``.

    ``ranges`` float32 ``(n,)`` (other dtypes are converted); angles from :func:`scan_angles`;
    ``intensities`` empty.  The ranges go in through ``array.array('f', arr.tobytes())`` (~1 us
    for 512 beams, against ~100 us for assigning a numpy array or a list, which the generated
    setter checks element by element).  ``stamp``: Time message, rclpy Time or seconds.
    """
    arr = _float32_ranges(ranges)
    if arr.shape[0] < 1:
        raise ValueError("a scan needs at least one beam")
    angle_min, angle_max, inc = scan_angles(arr.shape[0])
    msg.header.stamp = as_stamp(stamp)
    msg.header.frame_id = frame_id
    msg.angle_min = angle_min
    msg.angle_max = angle_max
    msg.angle_increment = inc
    msg.time_increment = 0.0
    msg.scan_time = float(scan_time)
    msg.range_min = float(range_min)
    msg.range_max = float(range_max)
    msg.ranges = array.array("f", arr.tobytes())
    if len(msg.intensities):
        msg.intensities = array.array("f")
    return msg


def make_scan(ranges: np.ndarray, stamp: Any, frame_id: str, *,
              range_max: float = DEFAULT_RANGE_MAX, range_min: float = 0.0,
              scan_time: float = 0.0) -> LaserScan:
    """A new LaserScan, see :func:`fill_scan`."""
    return fill_scan(LaserScan(), ranges, stamp, frame_id, range_max=range_max,
                     range_min=range_min, scan_time=scan_time)


@dataclass(frozen=True)
class ScanView:
    """What a node needs from one received LaserScan: from a message (:func:`scan_view`) or
    read straight from its serialized bytes (:class:`escort_msgs_py.templates.ScanReader`)."""

    stamp_ns: int
    frame_id: str
    angle_min: float
    angle_max: float
    angle_increment: float
    scan_time: float
    range_max: float
    n_intensities: int
    ranges: np.ndarray
    """float32 ``(n,)``, a view of the message's (or the received bytes') buffer."""


def scan_view(msg: LaserScan | ScanView) -> ScanView:
    """A LaserScan -> :class:`ScanView` without copying the ranges (a ScanView is returned as is)."""
    if isinstance(msg, ScanView):
        return msg
    r = msg.ranges
    if isinstance(r, array.array) and r.typecode == "f":
        ranges = np.frombuffer(r, dtype=np.float32)
    else:  # pragma: no cover - the setter always stores array('f')
        ranges = np.asarray(r, dtype=np.float32)
    return ScanView(nanoseconds_from_stamp(msg.header.stamp), msg.header.frame_id, msg.angle_min, msg.angle_max,
                    msg.angle_increment, msg.scan_time, msg.range_max, len(msg.intensities), ranges)


def check_scan(msg: LaserScan | ScanView, n_beams: int, range_max: float = DEFAULT_RANGE_MAX) -> None:
    """Raise ValueError (naming the field, the value and what was expected) unless ``msg`` is
    a scan of ``n_beams`` beams with the project's angles and ``range_max``."""
    v = scan_view(msg)
    where = f"LaserScan (frame_id={v.frame_id!r})"
    n = len(v.ranges)
    if n != n_beams:
        raise ValueError(f"{where} has {n} ranges, expected n_beams={n_beams}")
    angle_min, angle_max, inc = scan_angles(n_beams)
    for name, value, expected in (("angle_min", v.angle_min, angle_min),
                                  ("angle_increment", v.angle_increment, inc),
                                  ("angle_max", v.angle_max, angle_max)):
        if not abs(value - expected) <= ANGLE_TOLERANCE:
            raise ValueError(f"{where} has {name}={value!r}, expected {expected!r} "
                             f"(beam i at -pi + i*2*pi/{n_beams})")
    if not abs(v.range_max - range_max) <= 1e-5 * max(1.0, abs(range_max)):
        raise ValueError(f"{where} has range_max={v.range_max!r}, expected lidar.max_range={range_max!r}")
    if v.n_intensities not in (0, n):
        raise ValueError(f"{where} has {v.n_intensities} intensities, expected 0 or {n}")


def scan_ranges(msg: LaserScan | ScanView, n_beams: int | None = None,
                range_max: float | None = None) -> np.ndarray:
    """The ranges of ``msg`` as float32 ``(n,)`` without a copy (a view of the message buffer:
    it changes if the message is refilled).  With ``n_beams`` given, :func:`check_scan` first."""
    v = scan_view(msg)
    if n_beams is not None:
        check_scan(v, n_beams, DEFAULT_RANGE_MAX if range_max is None else range_max)
    return v.ranges


def scans_to_array(msgs: Sequence[LaserScan | ScanView], n_beams: int, range_max: float = DEFAULT_RANGE_MAX,
                   out: np.ndarray | None = None) -> np.ndarray:
    """The (escorts, payload, obstacles) scan triple (messages or :class:`ScanView`) -> float32
    ``(3, n_beams)`` ranges.

    Checks each scan and that all three carry the same stamp (one step); ``out`` is reused
    when given.  The result feeds ``escort_sim.observation.ObservationHistory.push``."""
    if len(msgs) != len(topics.SCAN_TOPICS):
        raise ValueError(f"expected {len(topics.SCAN_TOPICS)} scans {topics.SCAN_TOPICS}, got {len(msgs)}")
    views = [scan_view(m) for m in msgs]
    stamps = [v.stamp_ns for v in views]
    if len(set(stamps)) != 1:
        raise ValueError(f"scan triple mixes steps: stamps {[s / NS_PER_S for s in stamps]} s "
                         f"for {topics.SCAN_TOPICS}")
    if out is None:
        out = np.empty((len(views), n_beams), np.float32)
    for i, v in enumerate(views):
        out[i] = scan_ranges(v, n_beams, range_max)
    return out


# ----------------------------------------------------------------------------- odometry


def as_xy(v: Any, what: str) -> tuple[float, float]:
    """Two numbers ``(x, y)`` from any 2-element array-like; ``what`` names it in the error."""
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    if a.shape != (2,):
        raise ValueError(f"{what} must have 2 elements (x, y), got shape {np.shape(v)}")
    return float(a[0]), float(a[1])


def make_odometry(pos_xy: Any, vel_xy: Any, stamp: Any, frame_id: str = topics.MAP_FRAME,
                  child_frame_id: str = "") -> Odometry:
    """Planar ground-truth odometry: z = 0, identity orientation (no heading), twist in the
    child frame, which is world-aligned, so it equals the world velocity.  Covariances 0."""
    x, y = as_xy(pos_xy, "pos_xy")
    vx, vy = as_xy(vel_xy, "vel_xy")
    msg = Odometry()
    msg.header.stamp = as_stamp(stamp)
    msg.header.frame_id = frame_id
    msg.child_frame_id = child_frame_id
    msg.pose.pose.position.x = x
    msg.pose.pose.position.y = y
    msg.pose.pose.orientation.w = 1.0
    msg.twist.twist.linear.x = vx
    msg.twist.twist.linear.y = vy
    return msg


def odometry_xy(msg: Odometry) -> tuple[np.ndarray, np.ndarray]:
    """``(pos (2,), vel (2,))`` float64 from an Odometry."""
    p, v = msg.pose.pose.position, msg.twist.twist.linear
    return np.array([p.x, p.y]), np.array([v.x, v.y])


# ----------------------------------------------------------------------------- twist

VELOCITY_OK = "ok"
VELOCITY_CLIPPED = "clipped"
VELOCITY_NONFINITE = "nonfinite"
VELOCITY_STATUSES = (VELOCITY_OK, VELOCITY_CLIPPED, VELOCITY_NONFINITE)
SPEED_TOLERANCE = 1e-6
"""Relative: a norm up to max_speed * (1 + 1e-6) is "ok" and passes unchanged (float32 policy
outputs clipped to max_speed can exceed it by an ulp)."""


def make_twist(vx: float, vy: float) -> Twist:
    """World-frame velocity command (linear.x, linear.y); everything else 0."""
    msg = Twist()
    msg.linear.x = float(vx)
    msg.linear.y = float(vy)
    return msg


def make_twist_stamped(vx: float, vy: float, stamp: Any, frame_id: str = topics.MAP_FRAME) -> TwistStamped:
    """Velocity command whose ``header.stamp`` is the stamp of the scan triple it answers."""
    msg = TwistStamped()
    msg.header.stamp = as_stamp(stamp)
    msg.header.frame_id = frame_id
    msg.twist.linear.x = float(vx)
    msg.twist.linear.y = float(vy)
    return msg


def twist_xy(msg: Twist | TwistStamped) -> tuple[float, float]:
    """``(vx, vy)`` of a Twist or TwistStamped (z and angular parts are ignored)."""
    twist = msg.twist if isinstance(msg, TwistStamped) else msg
    return float(twist.linear.x), float(twist.linear.y)


def sanitize_velocity(vx: float, vy: float, max_speed: float) -> tuple[float, float, str]:
    """``(vx, vy, status)``: non-finite -> ``(0, 0, "nonfinite")``; norm above ``max_speed`` ->
    scaled onto the circle, direction kept, ``"clipped"`` (robust to huge values such as 1e300
    whose norm overflows); otherwise unchanged, ``"ok"``."""
    if not (math.isfinite(max_speed) and max_speed > 0):
        raise ValueError(f"max_speed must be a positive finite number, got {max_speed!r}")
    vx, vy = float(vx), float(vy)
    if not (math.isfinite(vx) and math.isfinite(vy)):
        return 0.0, 0.0, VELOCITY_NONFINITE
    scale = max(abs(vx), abs(vy))
    if scale == 0.0:
        return 0.0, 0.0, VELOCITY_OK
    ux, uy = vx / scale, vy / scale  # max(|ux|, |uy|) == 1: hypot cannot overflow
    unit_norm = math.hypot(ux, uy)
    if scale * unit_norm <= max_speed * (1.0 + SPEED_TOLERANCE):
        return vx, vy, VELOCITY_OK
    f = max_speed / unit_norm
    return ux * f, uy * f, VELOCITY_CLIPPED


# ----------------------------------------------------------------------------- obstacles


def make_pose_array(positions: Any, stamp: Any, frame_id: str = topics.MAP_FRAME) -> PoseArray:
    """Obstacle positions ``(N, 2)`` -> PoseArray (z = 0, identity orientation)."""
    pos = np.asarray(positions, dtype=np.float64).reshape(-1, 2) if np.size(positions) else np.zeros((0, 2))
    msg = PoseArray()
    msg.header.stamp = as_stamp(stamp)
    msg.header.frame_id = frame_id
    poses = []
    for x, y in pos.tolist():
        p = Pose()
        p.position.x = x
        p.position.y = y
        p.orientation.w = 1.0
        poses.append(p)
    msg.poses = poses
    return msg


def pose_array_xy(msg: PoseArray) -> np.ndarray:
    """PoseArray -> float64 ``(N, 2)`` positions."""
    return np.array([(p.position.x, p.position.y) for p in msg.poses], dtype=np.float64).reshape(-1, 2)
