"""The ROS contract (escort_msgs_py): pure functions, no ROS graph, no rclpy.init."""

from __future__ import annotations

import array
import math
import os
import sys

import numpy as np
import pytest
import yaml

import escort_msgs_py  # noqa: F401  (sets the ROS environment)
from escort_msgs_py import convert, events, markers, qos, topics
from escort_msgs_py.ros_env import ensure_ros_environment

R = 512
MAX_RANGE = 8.0


# ----------------------------------------------------------------------------- environment

def test_ensure_ros_environment_sets_and_is_idempotent(monkeypatch):
    monkeypatch.delenv("AMENT_PREFIX_PATH", raising=False)
    monkeypatch.delenv("RMW_IMPLEMENTATION", raising=False)
    changed = ensure_ros_environment()
    assert os.environ["AMENT_PREFIX_PATH"] == sys.prefix
    assert os.environ["RMW_IMPLEMENTATION"] == "rmw_fastrtps_cpp"
    assert set(changed) == {"AMENT_PREFIX_PATH", "RMW_IMPLEMENTATION"}
    assert ensure_ros_environment() == {}
    assert os.environ["AMENT_PREFIX_PATH"] == sys.prefix


def test_ensure_ros_environment_appends_and_keeps_user_choices(monkeypatch):
    monkeypatch.setenv("AMENT_PREFIX_PATH", "/opt/ros/jazzy")
    monkeypatch.setenv("RMW_IMPLEMENTATION", "rmw_cyclonedds_cpp")
    ensure_ros_environment()
    assert os.environ["AMENT_PREFIX_PATH"] == os.pathsep.join(["/opt/ros/jazzy", sys.prefix])
    assert os.environ["RMW_IMPLEMENTATION"] == "rmw_cyclonedds_cpp"
    ensure_ros_environment()
    assert os.environ["AMENT_PREFIX_PATH"].count(sys.prefix) == 1


# ----------------------------------------------------------------------------- topics

def test_topic_names_for_each_escort():
    for k in range(8):
        assert topics.escort_ns(k) == f"/escort_{k}"
        assert topics.escort_node_name(k) == f"escort_{k}"
        assert topics.base_frame(k) == f"escort_{k}/base_link"
        assert topics.escort_topic(k, topics.CMD_VEL) == f"/escort_{k}/cmd_vel"
        assert topics.escort_topic(k, topics.SCAN_OBSTACLES) == f"/escort_{k}/scan/obstacles"
        for name in topics.escort_topics(k):
            k2, rel = topics.parse_escort_topic(name)
            assert k2 == k and topics.escort_topic(k, rel) == name
            assert topics.topic_type(name) == topics.ESCORT_TOPIC_TYPES[rel]
            assert topics.match_topic_pattern(name) == f"/escort_*/{rel}"
    assert topics.escort_ns(np.int64(3)) == "/escort_3"


def test_scan_topics_match_observation_channels():
    from escort_sim.observation import CHANNELS

    assert [rel.split("/")[-1] for rel in topics.SCAN_TOPICS] == list(CHANNELS)
    assert topics.SCAN_TOPICS == (topics.SCAN_ESCORTS, topics.SCAN_PAYLOAD, topics.SCAN_OBSTACLES)


@pytest.mark.parametrize("name", [
    "/escort_/cmd_vel", "/escort_03/cmd_vel", "/escort_-1/cmd_vel", "/escort_x/cmd_vel",
    "escort_3/cmd_vel", "/escort_3", "/escort_3/", "/escort_3/unknown", "/escort_3/cmd_vel/extra",
    "/escorts_3/cmd_vel", "/escort_3//cmd_vel", "/escort_3/scan", "", "/payload/odom", None, 3,
])
def test_parse_escort_topic_rejects(name):
    assert topics.parse_escort_topic(name) is None


def test_parse_escort_topic_bounds_and_bad_ids():
    assert topics.parse_escort_topic("/escort_10/odom") == (10, "odom")
    assert topics.parse_escort_topic("/escort_10/odom", max_count=8) is None
    assert topics.parse_escort_topic("/escort_7/odom", max_count=8) == (7, "odom")
    for bad in (-1, True, 1.5, "2"):
        with pytest.raises(ValueError):
            topics.escort_ns(bad)
    with pytest.raises(ValueError, match="unknown escort topic"):
        topics.escort_topic(0, "cmd")


def test_topic_types_and_message_classes():
    from geometry_msgs.msg import PoseArray
    from rosgraph_msgs.msg import Clock

    assert topics.topic_type(topics.OBSTACLES) == "geometry_msgs/msg/PoseArray"
    assert topics.topic_type("/escort_2/cmd_vel_stamped") == "geometry_msgs/msg/TwistStamped"
    assert topics.topic_type("/rosout") is None
    assert topics.message_class(topics.TOPIC_TYPES[topics.OBSTACLES]) is PoseArray
    assert topics.message_class(topics.TOPIC_TYPES[topics.CLOCK]) is Clock
    for type_name in set(topics.TOPIC_TYPES.values()):
        topics.message_class(type_name)  # every declared type is installed
    with pytest.raises(ValueError):
        topics.message_class("nope/msg/Nothing")
    with pytest.raises(ValueError):
        topics.message_class("LaserScan")
    assert set(topics.GLOBAL_TOPICS) == set(topics.GLOBAL_TOPIC_TYPES)


# ----------------------------------------------------------------------------- qos

def test_qos_profiles_match_their_subscribers():
    from rclpy.qos import (DurabilityPolicy, QoSCompatibility, QoSProfile, ReliabilityPolicy,
                           qos_check_compatible)

    def ok(pub, sub):  # WARNING = "system default" liveliness on a foreign side: still connects
        return qos_check_compatible(pub, sub)[0] != QoSCompatibility.ERROR

    assert qos.SCAN_QOS.reliability == ReliabilityPolicy.RELIABLE and qos.SCAN_QOS.depth == 10
    assert qos.SCAN_QOS.durability == DurabilityPolicy.VOLATILE
    assert qos.EVENTS_QOS.durability == DurabilityPolicy.TRANSIENT_LOCAL and qos.EVENTS_QOS.depth == 100
    for profile in (qos.SCAN_QOS, qos.ODOM_QOS, qos.CMD_QOS, qos.EVENTS_QOS, qos.MARKERS_QOS):
        assert qos_check_compatible(profile, profile)[0] == QoSCompatibility.OK
    # rclpy's TimeSource subscribes to /clock with exactly this profile
    time_source_sub = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
    assert qos.CLOCK_QOS == time_source_sub
    # a best-effort reader can listen to the reliable scans; the reverse never connects
    assert ok(qos.SCAN_QOS, QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
    assert not ok(QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT), qos.SCAN_QOS)
    # late joiners of events: transient-local and volatile readers both connect
    assert ok(qos.EVENTS_QOS, QoSProfile(depth=10))


def test_cmd_qos_deadline():
    from rclpy.qos import QoSCompatibility, qos_check_compatible

    with_deadline = qos.cmd_qos(0.5)
    assert with_deadline.deadline.nanoseconds == 500_000_000
    assert qos.cmd_qos(None).deadline.nanoseconds == 0
    assert qos_check_compatible(with_deadline, with_deadline)[0] == QoSCompatibility.OK
    # a subscription with a deadline does not connect to a publisher without one
    assert qos_check_compatible(qos.CMD_QOS, with_deadline)[0] == QoSCompatibility.ERROR
    lease = qos.cmd_qos(liveliness_lease_s=2.0)
    assert lease.liveliness_lease_duration.nanoseconds == 2_000_000_000
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError):
            qos.cmd_qos(bad)


def test_qos_for_topic():
    assert qos.qos_for_topic("/escort_4/scan/payload") is qos.SCAN_QOS
    assert qos.qos_for_topic(topics.escort_topic(1, topics.CMD_VEL)) is qos.CMD_QOS
    assert qos.qos_for_topic(topics.EVENTS) is qos.EVENTS_QOS
    assert qos.qos_for_topic("/chatter") is None
    assert set(qos.TOPIC_QOS) == set(topics.ESCORT_RELATIVE_TOPICS) | set(topics.GLOBAL_TOPICS)


KEYS = ["history", "depth", "reliability", "durability", "deadline", "lifespan", "liveliness",
        "liveliness_lease_duration", "avoid_ros_namespace_conventions"]
INF = {"sec": 9223372036, "nsec": 854775807}


def test_qos_to_rosbag2_yaml_integer_form():
    text = qos.qos_to_rosbag2_yaml(qos.SCAN_QOS)
    data = yaml.safe_load(text)
    assert isinstance(data, list) and len(data) == 1
    (p,) = data
    assert list(p) == KEYS
    assert p["history"] == 1 and p["depth"] == 10
    assert p["reliability"] == 1 and p["durability"] == 2 and p["liveliness"] == 1
    assert p["deadline"] == INF and p["lifespan"] == INF and p["liveliness_lease_duration"] == INF
    assert p["avoid_ros_namespace_conventions"] is False
    ev = yaml.safe_load(qos.qos_to_rosbag2_yaml(qos.EVENTS_QOS))[0]
    assert ev["durability"] == 1 and ev["depth"] == 100
    clk = yaml.safe_load(qos.qos_to_rosbag2_yaml(qos.CLOCK_QOS))[0]
    assert clk["reliability"] == 2 and clk["depth"] == 1
    dl = yaml.safe_load(qos.qos_to_rosbag2_yaml(qos.cmd_qos(0.5)))[0]
    assert dl["deadline"] == {"sec": 0, "nsec": 500_000_000}
    assert qos.qos_to_rosbag2_yaml(qos.cmd_qos(2.25)).count("sec: 2\n") == 1


def test_qos_to_rosbag2_yaml_string_form():
    p = yaml.safe_load(qos.qos_to_rosbag2_yaml(qos.EVENTS_QOS, version=9))[0]
    assert list(p) == KEYS
    assert (p["history"], p["reliability"], p["durability"], p["liveliness"]) == \
        ("keep_last", "reliable", "transient_local", "automatic")
    p = yaml.safe_load(qos.qos_to_rosbag2_yaml(qos.CLOCK_QOS, version=9))[0]
    assert (p["reliability"], p["durability"]) == ("best_effort", "volatile")


# ----------------------------------------------------------------------------- time

def test_stamps_and_steps():
    st = convert.stamp_from_seconds(12.3456789)
    assert (st.sec, st.nanosec) == (12, 345678900)
    assert convert.seconds_from_stamp(st) == pytest.approx(12.3456789, abs=1e-9)
    for dt in (0.2, 0.1, 0.05, 1 / 3):
        for step in (0, 1, 2, 7, 499, 500, 12345, 10**7):
            assert convert.step_from_stamp(convert.stamp_for_step(step, dt), dt) == step
    assert convert.stamp_for_step(5, 0.2).sec == 1 and convert.stamp_for_step(5, 0.2).nanosec == 0
    assert convert.step_from_stamp(convert.stamp_from_seconds(0.2 * 3 + 0.09), 0.2) == 3
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError):
            convert.stamp_from_seconds(bad)
    with pytest.raises(ValueError):
        convert.stamp_for_step(-1, 0.2)
    with pytest.raises(ValueError):
        convert.step_from_stamp(st, 0.0)


# ----------------------------------------------------------------------------- scans

def _ranges(rng, n=R):
    r = rng.uniform(0.0, MAX_RANGE, n).astype(np.float32)
    r[rng.random(n) < 0.3] = np.inf
    r[0] = 0.0
    return r


def test_scan_round_trip_and_metadata():
    rng = np.random.default_rng(0)
    r = _ranges(rng)
    msg = convert.make_scan(r, convert.stamp_for_step(7, 0.2), topics.base_frame(2))
    assert isinstance(msg.ranges, array.array) and msg.ranges.typecode == "f"
    back = convert.scan_ranges(msg, R, MAX_RANGE)
    assert back.dtype == np.float32 and np.array_equal(back, r)  # inf == inf
    assert np.isinf(back).sum() == np.isinf(r).sum()
    assert np.shares_memory(back, convert.scan_ranges(msg))  # zero copy view
    assert msg.angle_min == pytest.approx(-math.pi)
    assert msg.angle_increment == pytest.approx(2 * math.pi / R)
    assert msg.angle_max == pytest.approx(-math.pi + (R - 1) * 2 * math.pi / R)
    assert (msg.range_min, msg.range_max) == (0.0, MAX_RANGE)
    assert msg.header.frame_id == "escort_2/base_link"
    assert convert.step_from_stamp(msg.header.stamp, 0.2) == 7
    assert len(msg.intensities) == 0
    # fill in place reuses the message; float64 input is converted
    convert.fill_scan(msg, r.astype(np.float64) / 2, 1.0, "x")
    assert np.array_equal(convert.scan_ranges(msg), r / 2)
    assert convert.seconds_from_stamp(msg.header.stamp) == 1.0


def test_check_scan_rejects_bad_scans():
    r = np.full(R, np.inf, np.float32)
    good = convert.make_scan(r, 0.0, "f")
    convert.check_scan(good, R, MAX_RANGE)
    with pytest.raises(ValueError, match="has 256 ranges, expected n_beams=512"):
        convert.check_scan(convert.make_scan(r[:256], 0.0, "f"), R, MAX_RANGE)
    bad = convert.make_scan(r, 0.0, "f")
    bad.angle_min = 0.0
    with pytest.raises(ValueError, match="angle_min"):
        convert.check_scan(bad, R, MAX_RANGE)
    bad = convert.make_scan(r, 0.0, "f")
    bad.angle_increment = 2 * math.pi / 511
    with pytest.raises(ValueError, match="angle_increment"):
        convert.scan_ranges(bad, R, MAX_RANGE)
    bad = convert.make_scan(r, 0.0, "f")
    bad.angle_max = math.pi
    with pytest.raises(ValueError, match="angle_max"):
        convert.check_scan(bad, R, MAX_RANGE)
    with pytest.raises(ValueError, match="range_max"):
        convert.check_scan(convert.make_scan(r, 0.0, "f", range_max=10.0), R, MAX_RANGE)
    with pytest.raises(ValueError):
        convert.make_scan(np.zeros((3, R), np.float32), 0.0, "f")


def test_scans_to_array_checks_the_triple():
    rng = np.random.default_rng(1)
    raw = np.stack([_ranges(rng) for _ in range(3)])
    stamp = convert.stamp_for_step(3, 0.2)
    msgs = [convert.make_scan(raw[i], stamp, "f") for i in range(3)]
    out = np.empty((3, R), np.float32)
    assert convert.scans_to_array(msgs, R, MAX_RANGE, out=out) is out
    assert np.array_equal(out, raw)
    msgs[1] = convert.make_scan(raw[1], convert.stamp_for_step(4, 0.2), "f")
    with pytest.raises(ValueError, match="mixes steps"):
        convert.scans_to_array(msgs, R, MAX_RANGE)


def test_serialization_round_trip_compares_decoded_fields():
    from geometry_msgs.msg import TwistStamped
    from nav_msgs.msg import Odometry
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import LaserScan

    r = _ranges(np.random.default_rng(2))
    msg = convert.make_scan(r, convert.stamp_for_step(11, 0.2), topics.base_frame(5))
    back = deserialize_message(serialize_message(msg), LaserScan)
    assert np.array_equal(convert.scan_ranges(back, R, MAX_RANGE), r)
    assert back.header == msg.header
    for f in ("angle_min", "angle_max", "angle_increment", "range_min", "range_max"):
        assert getattr(back, f) == pytest.approx(getattr(msg, f), abs=1e-6)  # float32 on the wire
    odom = convert.make_odometry((1.5, 2.5), (0.25, -0.5), 3.0, topics.MAP_FRAME, topics.base_frame(1))
    odom_back = deserialize_message(serialize_message(odom), Odometry)
    assert odom_back == odom
    tw = convert.make_twist_stamped(1.0, -2.0, msg.header.stamp)
    tw_back = deserialize_message(serialize_message(tw), TwistStamped)
    assert convert.twist_xy(tw_back) == (1.0, -2.0) and tw_back.header.stamp == msg.header.stamp


# ----------------------------------------------------------------------------- odometry, twist

def test_odometry_round_trip():
    odom = convert.make_odometry(np.array([49.9, 0.1], np.float32), [3.0, -1.0],
                                 convert.stamp_for_step(2, 0.2), topics.MAP_FRAME, topics.base_frame(0))
    pos, vel = convert.odometry_xy(odom)
    assert pos == pytest.approx([49.9, 0.1], abs=1e-5) and vel.tolist() == [3.0, -1.0]
    assert odom.pose.pose.position.z == 0.0
    q = odom.pose.pose.orientation
    assert (q.x, q.y, q.z, q.w) == (0.0, 0.0, 0.0, 1.0)
    assert odom.header.frame_id == "map" and odom.child_frame_id == "escort_0/base_link"
    with pytest.raises(ValueError):
        convert.make_odometry([1.0, 2.0, 3.0], [0, 0], 0.0)


def test_twist_and_sanitize():
    assert convert.twist_xy(convert.make_twist(1.0, 2.0)) == (1.0, 2.0)
    assert convert.twist_xy(convert.make_twist_stamped(-1.0, 0.5, 2.0)) == (-1.0, 0.5)
    s = convert.sanitize_velocity
    assert s(1.0, 2.0, 3.0) == (1.0, 2.0, "ok")
    assert s(0.0, 0.0, 3.0) == (0.0, 0.0, "ok")
    for vx, vy in ((math.nan, 0.0), (0.0, math.nan), (math.inf, 0.0), (-math.inf, 1.0)):
        assert s(vx, vy, 3.0) == (0.0, 0.0, "nonfinite")
    vx, vy, st = s(3.0, 4.0, 3.0)
    assert st == "clipped" and math.hypot(vx, vy) == pytest.approx(3.0) and (vx, vy) == pytest.approx((1.8, 2.4))
    for big in (1e30, 1e300, 1.7e308):
        vx, vy, st = s(big, -big, 3.0)
        assert st == "clipped" and math.hypot(vx, vy) == pytest.approx(3.0)
        assert vx == pytest.approx(3.0 / math.sqrt(2)) and vy == pytest.approx(-3.0 / math.sqrt(2))
    vx, vy, st = s(1e30, 0.0, 3.0)
    assert (vx, vy, st) == (3.0, 0.0, "clipped")
    # a float32 policy output clipped to max_speed (off by an ulp) is not "clipped"
    f = np.float32(3.0) / np.float32(math.sqrt(2))
    assert s(f, f, 3.0)[2] == "ok"
    with pytest.raises(ValueError):
        s(1.0, 1.0, 0.0)


# ----------------------------------------------------------------------------- obstacles, markers

def test_pose_array():
    pos = np.array([[1.0, 2.0], [3.5, 4.5], [0.0, 49.0]], np.float32)
    msg = convert.make_pose_array(pos, 1.2)
    assert len(msg.poses) == 3 and msg.header.frame_id == "map"
    assert np.allclose(convert.pose_array_xy(msg), pos)
    assert all(p.orientation.w == 1.0 and p.position.z == 0.0 for p in msg.poses)
    assert convert.make_pose_array(np.zeros((0, 2)), 0.0).poses == []


def test_markers_count_types_and_ids():
    from visualization_msgs.msg import Marker

    obstacles = np.random.default_rng(3).uniform(0, 50, (50, 2))
    active = np.array([True, False, True, True, False, False, False, False])
    escort_pos = np.arange(16, dtype=np.float64).reshape(8, 2)
    ma = markers.make_markers(stamp=1.0, payload_pos=(10, 10), payload_radius=1.5, goal=(25, 20),
                              obstacle_pos=obstacles, escort_pos=escort_pos, escort_active=active,
                              cordon_radius=5.0, delete_all=True, removed_escorts=[1])
    ms = ma.markers
    assert ms[0].action == Marker.DELETEALL
    by_ns = {}
    for m in ms[1:]:
        by_ns.setdefault((m.ns, m.action), []).append(m)
    (payload,) = by_ns[("payload", Marker.ADD)]
    assert payload.type == Marker.CYLINDER and payload.scale.x == pytest.approx(3.0)
    (cordon,) = by_ns[("cordon", Marker.ADD)]
    assert cordon.type == Marker.LINE_STRIP and len(cordon.points) == markers.CORDON_SEGMENTS + 1
    assert math.hypot(cordon.points[7].x, cordon.points[7].y) == pytest.approx(5.0)
    (goal,) = by_ns[("goal", Marker.ADD)]
    assert goal.type == Marker.SPHERE and goal.pose.position.x == 25.0
    (obs,) = by_ns[("obstacles", Marker.ADD)]
    assert obs.type == Marker.SPHERE_LIST and len(obs.points) == 50 and obs.scale.x == pytest.approx(1.0)
    escorts = by_ns[("escorts", Marker.ADD)]
    assert [m.id for m in escorts] == [0, 2, 3] and all(m.type == Marker.CYLINDER for m in escorts)
    assert escorts[1].pose.position.x == 4.0 and escorts[1].pose.position.y == 5.0
    labels = by_ns[("escort_labels", Marker.ADD)]
    assert [m.text for m in labels] == ["0", "2", "3"]
    assert [m.id for m in by_ns[("escorts", Marker.DELETE)]] == [1]
    assert len(ms) == 1 + 4 + 3 * 2 + 2
    assert all(m.header.frame_id == "map" and m.header.stamp.sec == 1 for m in ms)
    assert {m.ns for m in ms[1:]} <= set(markers.MARKER_NAMESPACES)
    # mapping form and no obstacles
    ma2 = markers.make_markers(stamp=0.0, payload_pos=(0, 0), payload_radius=1.5, goal=(1, 1),
                               escort_pos={5: (1.0, 2.0)})
    kinds = [(m.ns, m.id, m.action) for m in ma2.markers]
    assert ("obstacles", 0, Marker.DELETE) in kinds and ("escorts", 5, Marker.ADD) in kinds
    assert Marker.DELETEALL not in [m.action for m in ma2.markers]


def test_markers_from_state():
    B, E, N = 2, 8, 5
    state = {
        "payload_pos": np.zeros((B, 2), np.float32), "payload_radius": np.full(B, 1.5, np.float32),
        "goal": np.ones((B, 2), np.float32), "obstacle_pos": np.ones((B, N, 2), np.float32),
        "escort_pos": np.ones((B, E, 2), np.float32), "active": np.zeros((B, E), bool),
    }
    state["active"][1, [0, 4]] = True
    ma = markers.markers_from_state(state, 1, stamp=0.0, obstacle_radius=0.5, escort_radius=0.5,
                                    cordon_radius=5.0)
    assert sorted(m.id for m in ma.markers if m.ns == "escorts") == [0, 4]


# ----------------------------------------------------------------------------- events

def test_event_round_trip():
    text = events.make_event("episode_end", t=12.4, step=62, episode=np.int64(3), outcome="goal",
                             success=np.bool_(True), length=62, breach_time=np.float32(12.5),
                             return_=0.42, n_escorts=3, extra=[1, 2])
    ev = events.parse_event(text)
    assert ev == {"kind": "episode_end", "t": 12.4, "step": 62, "episode": 3, "outcome": "goal",
                  "success": True, "length": 62, "breach_time": 12.5, "return": 0.42,
                  "n_escorts": 3, "extra": [1, 2]}
    msg = events.make_event_msg("escort_left", t=1.0, step=5, escort=2, reason="replaced")
    assert events.parse_event(msg)["reason"] == "replaced"
    assert events.parse_event(events.event_msg(text).data) == ev
    assert events.parse_event(text.encode()) == ev
    for kind, fields in [
        ("episode_start", dict(episode=0)),
        ("escort_joined", dict(escort=7)),
        ("escort_refused", dict(escort=9, reason="no free slot")),
        ("command_rejected", dict(escort=0, reason="nonfinite")),
        ("step_timeout", dict(missing=[1, 3])),
    ]:
        ev = events.parse_event(events.make_event(kind, t=0.2, step=1, **fields))
        assert ev["kind"] == kind and ev["t"] == 0.2 and ev["step"] == 1


@pytest.mark.parametrize("text", [
    "", "not json", "[1, 2]", '"episode_start"', "{}",
    '{"kind": "bogus", "t": 0, "step": 0}',
    '{"kind": "episode_start", "t": 0, "step": 0}',                       # missing episode
    '{"kind": "episode_start", "step": 0, "episode": 1}',                 # missing t
    '{"kind": "episode_start", "t": NaN, "step": 0, "episode": 1}',
    '{"kind": "episode_start", "t": -1, "step": 0, "episode": 1}',
    '{"kind": "episode_start", "t": 0, "step": 1.5, "episode": 1}',
    '{"kind": "episode_start", "t": 0, "step": true, "episode": 1}',
    '{"kind": "escort_left", "t": 0, "step": 0, "escort": 1, "reason": "bored"}',
    '{"kind": "command_rejected", "t": 0, "step": 0, "escort": 1, "reason": "fast"}',
    '{"kind": "step_timeout", "t": 0, "step": 0, "missing": [1, "2"]}',
    '{"kind": "episode_end", "t": 0, "step": 0, "episode": 1, "outcome": "goal", "success": 1,'
    ' "length": 1, "breach_time": 0, "return": 0, "n_escorts": 1}',
])
def test_parse_event_rejects_malformed(text):
    with pytest.raises(ValueError):
        events.parse_event(text)


def test_make_event_rejects_malformed():
    with pytest.raises(ValueError, match="unknown"):
        events.make_event("nope", t=0.0, step=0)
    with pytest.raises(ValueError, match="lacks"):
        events.make_event("escort_joined", t=0.0, step=0)
    with pytest.raises(ValueError, match="non-finite"):
        events.make_event("escort_joined", t=float("nan"), step=0, escort=1)
    with pytest.raises(ValueError, match="reason"):
        events.make_event("escort_left", t=0.0, step=0, escort=1, reason="gone")
    with pytest.raises(ValueError):
        events.make_event("escort_joined", t=0.0, step=0, escort=1, blob=object())
