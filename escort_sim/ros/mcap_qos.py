"""QoS profiles <-> rosbag2's ``offered_qos_profiles`` YAML (channel metadata), and the QoS a
replay publisher offers for a recorded channel."""

from __future__ import annotations

from typing import Any, Iterable


_INFINITE_NS = 2**63 - 1
_FOXY_INFINITE = {(0x7FFFFFFF, 0xFFFFFFFF), (0x7FFFFFFF, 0x7FFFFFFF)}


def qos_to_yaml(profiles: Iterable[Any]) -> str:
    """``offered_qos_profiles`` YAML for the publishers offering ``profiles`` (one entry each), in
    the integer-enum form (rosbag2 metadata version 8) that rosbag2 Jazzy assumes for an MCAP
    file without a ``rosbag2`` metadata record (see :func:`escort_msgs_py.qos.qos_to_rosbag2_yaml`)."""
    from escort_msgs_py.qos import qos_to_rosbag2_yaml

    entries = [qos_to_rosbag2_yaml(p, version=8) for p in profiles]
    return "\n".join(entries) + ("\n" if entries else "")


def _policy(enum: Any, value: Any) -> Any:
    if isinstance(value, bool):
        raise ValueError(value)
    if isinstance(value, int):
        return enum(value)
    text = str(value).strip().lower()
    for member in enum:
        if member.short_key == text or member.name.lower() == text:
            return member
    raise ValueError(f"unknown {enum.__name__} {value!r}")


def _duration_from(node: Any) -> Any:
    from rclpy.duration import Duration

    if not isinstance(node, dict):
        return Duration()
    sec, nsec = int(node.get("sec", 0)), int(node.get("nsec", 0))
    total = sec * 1_000_000_000 + nsec
    if (sec, nsec) in _FOXY_INFINITE or total >= _INFINITE_NS:
        return Duration()  # infinite = the default ("unspecified") of an rclpy profile
    return Duration(nanoseconds=total)


def qos_from_yaml(text: str) -> list[Any]:
    """Parse ``offered_qos_profiles`` back to ``rclpy.qos.QoSProfile`` objects (string or integer
    policy values, as rosbag2 versions <9 and >=9 write them). Raises ValueError if malformed."""
    import yaml
    from rclpy.qos import (DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile,
                           ReliabilityPolicy)

    if not text or not text.strip():
        return []
    data = yaml.safe_load(text)
    if not isinstance(data, list):
        raise ValueError("offered_qos_profiles is not a YAML list")
    out = []
    for node in data:
        if not isinstance(node, dict):
            raise ValueError("offered_qos_profiles entry is not a mapping")
        history = _policy(HistoryPolicy, node.get("history", "keep_last"))
        depth = int(node.get("depth", 10) or 0)
        if history == HistoryPolicy.KEEP_LAST and depth <= 0:
            depth = 10
        if history in (HistoryPolicy.SYSTEM_DEFAULT, HistoryPolicy.UNKNOWN):
            history = HistoryPolicy.KEEP_LAST
            depth = depth or 10
        out.append(QoSProfile(
            history=history, depth=depth,
            reliability=_policy(ReliabilityPolicy, node.get("reliability", "reliable")),
            durability=_policy(DurabilityPolicy, node.get("durability", "volatile")),
            deadline=_duration_from(node.get("deadline")),
            lifespan=_duration_from(node.get("lifespan")),
            liveliness=_policy(LivelinessPolicy, node.get("liveliness", "system_default")),
            liveliness_lease_duration=_duration_from(node.get("liveliness_lease_duration")),
            avoid_ros_namespace_conventions=bool(node.get("avoid_ros_namespace_conventions", False)),
        ))
    return out


def playback_qos(channel_metadata: dict[str, str], default_depth: int = 10) -> Any:
    """The QoS a replay publisher should offer for a recorded channel (rosbag2's rule: the
    recorded offer if all publishers offered the same one, else the default). Never raises."""
    from rclpy.qos import QoSProfile

    try:
        profiles = qos_from_yaml(channel_metadata.get("offered_qos_profiles", ""))
    except Exception:
        profiles = []
    if not profiles:
        return QoSProfile(depth=default_depth)
    first = profiles[0]
    same = all(p.reliability == first.reliability and p.durability == first.durability
               for p in profiles[1:])
    return first if same else QoSProfile(depth=default_depth)
