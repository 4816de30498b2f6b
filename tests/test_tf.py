"""TF: the tf2_msgs package built by setup.sh (type hash, build script) and the numpy -> TFMessage
helpers of escort_msgs_py.tf (round trip through CDR, validation, /tf_static late joiners)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")
pytest.importorskip("tf2_msgs.msg", reason="tf2_msgs is built by ./setup.sh (scripts/build_interfaces.sh)")

from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402

from escort_msgs_py import convert, qos, tf, topics  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
OFFICIAL_JAZZY_HASH = "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"
"""tf2_msgs/msg/TFMessage in ROS 2 Jazzy, as published in ros2/geometry2's type-hash golden test
and by every Jazzy node in discovery (typed in here, not read from the build)."""


def test_installed_type_hash_is_the_official_one():
    share = Path(sys.prefix) / "share" / "tf2_msgs" / "msg" / "TFMessage.json"
    data = json.loads(share.read_text())
    hashes = {e["type_name"]: e["hash_string"] for e in data["type_hashes"]}
    assert hashes["tf2_msgs/msg/TFMessage"] == OFFICIAL_JAZZY_HASH
    assert tf.TF_MESSAGE_TYPE_HASH == OFFICIAL_JAZZY_HASH
    # the dependency hashes come from the message wheels; TFMessage's hash covers them
    assert hashes["geometry_msgs/msg/TransformStamped"].startswith("RIHS01_")


def test_discovery_advertises_the_official_hash(ros_context):
    import rclpy

    node = rclpy.create_node("tf_hash_probe", context=ros_context)
    try:
        node.create_publisher(tf.TFMessage, topics.TF, qos.TF_QOS)
        (info,) = node.get_publishers_info_by_topic(topics.TF)
        assert info.topic_type == topics.TF_MESSAGE
        assert str(info.topic_type_hash) == OFFICIAL_JAZZY_HASH
    finally:
        node.destroy_node()


def test_static_message():
    msg = tf.static_transforms_message(convert.stamp_from_nanoseconds(5))
    (t,) = msg.transforms
    assert (t.header.frame_id, t.child_frame_id) == (topics.MAP_FRAME, topics.ODOM_FRAME)
    d = tf.decode(deserialize_message(serialize_message(msg), tf.TFMessage))
    assert d[topics.ODOM_FRAME].translation == (0.0, 0.0, 0.0) and d[topics.ODOM_FRAME].rotation == (0.0, 0.0, 0.0, 1.0)
    assert d[topics.ODOM_FRAME].stamp_ns == 5


def test_transforms_round_trip_through_cdr():
    rng = np.random.default_rng(0)
    E = 8
    pos = rng.uniform(0, 40, (E, 2)).astype(np.float32)
    active = np.zeros(E, bool)
    active[[0, 3, 7]] = True
    pos[1] = np.nan  # an inactive slot's garbage never reaches the message
    payload = np.array([12.5, 7.25], np.float32)
    stamp = convert.stamp_for_step(37, 0.2)
    msg = tf.transforms_message(stamp, pos, active, payload)
    back = deserialize_message(serialize_message(msg), tf.TFMessage)
    d = tf.decode(back)
    assert set(d) == {"escort_0/base_link", "escort_3/base_link", "escort_7/base_link", "payload/base_link"}
    for k in (0, 3, 7):
        ft = d[topics.base_frame(k)]
        assert ft.parent == topics.ODOM_FRAME
        assert ft.translation == (float(pos[k, 0]), float(pos[k, 1]), 0.0)  # float32 -> float64 exact
        assert ft.rotation == (0.0, 0.0, 0.0, 1.0)
        assert ft.stamp_ns == 37 * 200_000_000
    assert d[topics.PAYLOAD_FRAME].translation == (12.5, 7.25, 0.0)
    got_pos, got_active, got_payload = tf.positions_from_message(back, E)
    np.testing.assert_array_equal(got_active, active)
    np.testing.assert_array_equal(got_pos[active], pos[active])
    np.testing.assert_array_equal(got_payload, payload)


def test_no_escorts_still_places_the_payload():
    msg = tf.transforms_message(1.0, np.zeros((3, 2)), np.zeros(3, bool), (1.0, 2.0))
    assert [t.child_frame_id for t in msg.transforms] == [topics.PAYLOAD_FRAME]


@pytest.mark.parametrize("kwargs, match", [
    (dict(escort_pos=np.zeros((3, 3))), "escort_pos must have shape"),
    (dict(active=np.ones((1, 3), bool)), "active must have shape"),
    (dict(escort_pos=np.array([[0, 0], [np.inf, 1], [0, 0]])), "escort_pos of the active slots must be finite"),
    (dict(payload_pos=(np.nan, 0.0)), "payload_pos must be finite"),
    (dict(payload_pos=(1.0, 2.0, 3.0)), "payload_pos must have shape"),
])
def test_transforms_message_validates(kwargs, match):
    args = dict(stamp=0.0, escort_pos=np.zeros((3, 2)), active=np.ones(3, bool), payload_pos=(0.0, 0.0))
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        tf.transforms_message(**args)


def test_tf_static_reaches_a_late_subscriber(ros_context):
    """TRANSIENT_LOCAL: a subscriber (a viewer, the recorder) created after the one static
    message was published still receives it; /tf carries the per-step frames."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    pub_node = rclpy.create_node("tf_pub", context=ros_context)
    sub_node = rclpy.create_node("tf_sub", context=ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(pub_node)
    ex.add_node(sub_node)
    try:
        static_pub = pub_node.create_publisher(tf.TFMessage, topics.TF_STATIC, qos.TF_STATIC_QOS)
        tf_pub = pub_node.create_publisher(tf.TFMessage, topics.TF, qos.TF_QOS)
        static_pub.publish(tf.static_transforms_message(0.0))
        got = {"static": [], "tf": []}
        sub_node.create_subscription(tf.TFMessage, topics.TF_STATIC, got["static"].append, qos.TF_STATIC_QOS)
        sub_node.create_subscription(tf.TFMessage, topics.TF, got["tf"].append, qos.TF_QOS)
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and not (got["static"] and got["tf"]):
            if sub_node.count_publishers(topics.TF):
                tf_pub.publish(tf.transforms_message(0.2, [[1.0, 2.0]], [True], [3.0, 4.0]))
            ex.spin_once(timeout_sec=0.05)
        assert got["static"], "the late subscriber never got /tf_static"
        assert tf.decode(got["static"][0])[topics.ODOM_FRAME].parent == topics.MAP_FRAME
        assert got["tf"], "no /tf message arrived"
        assert tf.decode(got["tf"][0])["escort_0/base_link"].translation == (1.0, 2.0, 0.0)
    finally:
        ex.shutdown()
        pub_node.destroy_node()
        sub_node.destroy_node()


# --------------------------------------------------------------------------- the build script

def test_build_script_is_idempotent():
    t0 = time.monotonic()
    res = subprocess.run([str(REPO / "scripts" / "build_interfaces.sh"), sys.prefix],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    if "up to date" in res.stdout:  # the normal case after ./setup.sh
        assert time.monotonic() - t0 < 10.0
    assert "tf2_msgs" in res.stdout


def test_build_script_fails_clearly(tmp_path):
    """A package that does not configure: exit 1, the package named, the log kept."""
    (tmp_path / "scripts").mkdir()
    script = tmp_path / "scripts" / "build_interfaces.sh"
    script.write_text((REPO / "scripts" / "build_interfaces.sh").read_text())
    script.chmod(0o755)
    pkg = tmp_path / "ros_ws" / "interfaces" / "broken_msgs"
    pkg.mkdir(parents=True)
    (pkg / "package.xml").write_text("<package format='3'><name>broken_msgs</name></package>\n")
    (pkg / "CMakeLists.txt").write_text("cmake_minimum_required(VERSION 3.16)\nproject(broken_msgs)\n"
                                        "message(FATAL_ERROR \"deliberately broken\")\n")
    venv = tmp_path / "venv"
    (venv / "bin").mkdir(parents=True)
    os.symlink(sys.executable, venv / "bin" / "python")
    res = subprocess.run([str(script), str(venv)], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert res.returncode == 1
    assert "building the ROS interface package broken_msgs" in res.stderr
    assert "deliberately broken" in res.stderr  # the log's tail is shown
    assert (tmp_path / "build" / "broken_msgs-build.log").is_file()


def test_transforms_template_equals_transforms_message():
    """The simulator's per-step /tf (escort_msgs_py.templates.TransformsOut) decodes exactly as a
    freshly built transforms_message, whatever the previous fill held."""
    from escort_msgs_py.templates import TransformsOut

    rng = np.random.default_rng(1)
    b = TransformsOut(5)
    for i in range(6):
        pos = (rng.random((5, 2)) * 50).astype(np.float32)
        active = rng.random(5) < 0.6
        payload = (rng.random(2) * 50).astype(np.float32)
        got = deserialize_message(b.fill(i * 200_000_000, pos, active, payload), tf.TFMessage)
        want = tf.transforms_message(convert.stamp_from_nanoseconds(i * 200_000_000), pos, active, payload)
        assert tf.decode(got) == tf.decode(want)
    with pytest.raises(ValueError, match="shape"):
        b.fill(0, np.zeros((4, 2)), np.ones(4, bool), np.zeros(2))
    with pytest.raises(ValueError, match="finite"):
        b.fill(0, np.full((5, 2), np.nan), np.ones(5, bool), np.zeros(2))
