"""Wire templates (escort_msgs_py.wire / .templates): the bytes they publish decode to exactly
the messages of escort_msgs_py.convert / .tf, and the fast scan reader reads what rclpy reads."""

from __future__ import annotations

import array

import numpy as np
import pytest

import escort_msgs_py  # noqa: F401  (AMENT_PREFIX_PATH)
from geometry_msgs.msg import PoseArray, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import LaserScan

from escort_msgs_py import convert, templates, tf, topics
from escort_msgs_py.wire import Field, WireError, WireTemplate

R = 512


def _roundtrip(msg):
    """What a subscriber receives for ``msg`` (float32 fields rounded as on the wire)."""
    return deserialize_message(serialize_message(msg), type(msg))


def _stamps(rng, n=20):
    return [0, 1, 999_999_999, 1_000_000_000] + [int(x) for x in rng.integers(0, 2**31 * 10**9, n)]


def test_scan_template_equals_the_message_path():
    rng = np.random.default_rng(0)
    for frame in ("escort_0/base_link", "escort_17/base_link", "f"):
        out = templates.ScanOut(frame, R, range_max=8.0, scan_time=0.2)
        for stamp in _stamps(rng):
            r = (rng.random(R) * 8).astype(np.float32)
            r[rng.integers(0, R)] = 8.0
            got = deserialize_message(out.fill(stamp, r), LaserScan)
            ref = convert.make_scan(r, convert.stamp_from_nanoseconds(stamp), frame, range_max=8.0, scan_time=0.2)
            assert got == _roundtrip(ref)


def test_odometry_pose_array_clock_twist_and_tf_templates_equal_the_message_path():
    rng = np.random.default_rng(1)
    odo = templates.OdometryOut(topics.ODOM_FRAME, topics.base_frame(3))
    poses = templates.PoseArrayOut(37)
    empty = templates.PoseArrayOut(0)
    clock = templates.ClockOut()
    twist = templates.TwistStampedOut(topics.base_frame(3))
    tfo = templates.TransformsOut(8, keep=2)
    for stamp in _stamps(rng):
        t = convert.stamp_from_nanoseconds(stamp)
        p, v = rng.normal(size=2) * 30, rng.normal(size=2)
        assert deserialize_message(odo.fill(stamp, p, v), Odometry) == convert.make_odometry(
            p, v, t, topics.ODOM_FRAME, topics.base_frame(3))
        xy = rng.random((37, 2)) * 50
        assert deserialize_message(poses.fill(stamp, xy), PoseArray) == convert.make_pose_array(xy, t)
        assert deserialize_message(empty.fill(stamp, np.zeros((0, 2))), PoseArray) == convert.make_pose_array(
            np.zeros((0, 2)), t)
        assert deserialize_message(clock.fill(stamp), Clock) == Clock(clock=t)
        assert deserialize_message(twist.fill(stamp, v[0], v[1]), TwistStamped) == convert.make_twist_stamped(
            v[0], v[1], t, topics.base_frame(3))
        active = rng.random(8) < 0.5  # a new slot set most steps: the template cache turns over
        ep, pp = rng.normal(size=(8, 2)) * 20, rng.normal(size=2) * 20
        assert deserialize_message(tfo.fill(stamp, ep, active, pp), tf.TFMessage) == tf.transforms_message(
            t, ep, active, pp)
    assert len(tfo._by_slots) <= 2
    with pytest.raises(ValueError, match="shape"):
        poses.fill(0, np.zeros((36, 2)))
    bad = rng.normal(size=(8, 2))
    bad[2, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        tfo.fill(0, bad, np.ones(8, bool), np.zeros(2))


def test_truth_block_writes_the_bytes_of_the_templates_filled_one_by_one():
    """templates.TruthOut (one gather, one WireBlock scatter) against OdometryOut / TransformsOut /
    PoseArrayOut / ClockOut filled one by one: the same bytes, for shown sets in any order
    (joins and leaves: the block cache turns over), float32 and float64 state, stamps at the
    edges, and no obstacles; non-finite numbers of a shown escort are refused, an absent one's
    are not read."""
    rng = np.random.default_rng(5)
    E = 8
    for n_obs in (37, 0):
        odoms = {k: templates.OdometryOut(topics.ODOM_FRAME, topics.base_frame(k)) for k in range(E)}
        payload = templates.OdometryOut(topics.ODOM_FRAME, topics.PAYLOAD_FRAME)
        tfo, obs, clock = templates.TransformsOut(E), templates.PoseArrayOut(n_obs), templates.ClockOut()
        truth = templates.TruthOut(odoms, payload, tfo, obs, clock, keep=3)
        for i, stamp in enumerate(_stamps(rng)):
            shown = tuple(int(k) for k in rng.permutation(E)[:rng.integers(0, E + 1)])
            dt = np.float32 if i % 2 else np.float64
            ep, ev = (rng.normal(size=(E, 2)) * 20).astype(dt), rng.normal(size=(E, 2)).astype(dt)
            pp, pv = (rng.normal(size=2) * 20).astype(dt), rng.normal(size=2).astype(dt)
            xy = (rng.random((n_obs, 2)) * 50).astype(dt)
            absent = [k for k in range(E) if k not in shown]
            if absent:  # never read
                ep[absent[0]] = np.nan
            got = truth.fill(stamp, shown, ep, ev, pp, pv, xy)
            mask = np.zeros(E, bool)
            mask[list(shown)] = True
            want = [odoms[k].fill(stamp, ep[k], ev[k]) for k in shown]
            want += [payload.fill(stamp, pp, pv), tfo.fill(stamp, np.nan_to_num(ep), mask, pp), obs.fill(stamp, xy),
                     clock.fill(stamp)]
            assert got == want, (shown, stamp)
        assert len(truth._blocks) <= 3
    ep = np.zeros((E, 2))
    ep[2, 1] = np.inf
    with pytest.raises(ValueError, match="finite"):
        truth.fill(0, (1, 2), ep, np.zeros((E, 2)), np.zeros(2), np.zeros(2), np.zeros((0, 2)))
    with pytest.raises(ValueError, match="obstacle_pos"):
        truth.fill(0, (1,), np.zeros((E, 2)), np.zeros((E, 2)), np.zeros(2), np.zeros(2), np.zeros((3, 2)))
    block, _floats, _gather = truth._block((1,), E)
    with pytest.raises(ValueError, match="bytes"):
        block.fill(np.zeros(block.nbytes - 1, np.uint8))


def test_markers_template_equals_make_markers():
    """templates.MarkersOut against markers.make_markers (serialized and read back): the same
    MarkerArray for changing active sets (the template cache turns over), payload radii, stamps
    at the edges; no obstacles and non-finite positions are refused."""
    from visualization_msgs.msg import MarkerArray

    from escort_msgs_py.markers import make_markers

    rng = np.random.default_rng(9)
    E, N = 8, 23
    out = templates.MarkersOut(obstacle_radius=0.4, escort_radius=0.3, cordon_radius=2.5, keep=3)
    for stamp in _stamps(rng, 12):
        active = rng.random(E) < 0.5
        pp, goal = rng.normal(size=2) * 30, rng.normal(size=2) * 30
        obs, ep = rng.random((N, 2)) * 50, (rng.normal(size=(E, 2)) * 20).astype(np.float32)
        radius = float(rng.uniform(0.5, 2.0))
        got = deserialize_message(out.fill(stamp, pp, radius, goal, obs, ep, active), MarkerArray)
        ref = make_markers(stamp=convert.stamp_from_nanoseconds(stamp), payload_pos=pp, payload_radius=radius,
                           goal=goal, obstacle_pos=obs, obstacle_radius=0.4, escort_pos=ep, escort_active=active,
                           escort_radius=0.3, cordon_radius=2.5)
        assert got == _roundtrip(ref)
    assert len(out._by_slots) <= 3
    with pytest.raises(ValueError, match="obstacle"):
        out.fill(0, pp, 1.0, goal, np.zeros((0, 2)), ep, active)
    ep[1] = np.nan
    active[:] = False
    out.fill(0, pp, 1.0, goal, obs, ep, active)  # an absent escort's numbers are not read
    active[1] = True
    with pytest.raises(ValueError, match="finite"):
        out.fill(0, pp, 1.0, goal, obs, ep, active)


def test_probing_refuses_what_it_cannot_locate():
    msg = convert.make_scan(np.zeros(R, np.float32), 0, "f")
    with pytest.raises(WireError, match="elements"):
        WireTemplate(msg, {"ranges": Field("ranges", "<f4", R + 1)})
    with pytest.raises(WireError, match="not supported"):
        WireTemplate(msg, {"sec": Field("header.stamp.sec", "<i8")})
    shared = tf.transforms_message(0, np.zeros((2, 2)), np.ones(2, bool), np.zeros(2))  # one stamp object
    with pytest.raises(WireError, match="share one object"):
        WireTemplate(shared, {"sec": Field("transforms[*].header.stamp.sec", "<i4", 3)})
    poses = convert.make_pose_array(np.zeros((3, 2)), 0)
    tpl = WireTemplate(poses, {"x": Field("poses[*].position.x", "<f8", 3)})
    assert tpl.views["x"].strides == (56,)  # a Pose is 7 float64


def test_scan_reader_reads_what_rclpy_reads():
    rng = np.random.default_rng(2)
    reader = templates.ScanReader(R)
    for frame in ("escort_0/base_link", "escort_12/base_link", "ü/base"):
        for stamp in _stamps(rng, 5):
            r = (rng.random(R) * 8).astype(np.float32)
            data = serialize_message(convert.make_scan(r, convert.stamp_from_nanoseconds(stamp), frame,
                                                       range_max=8.0, scan_time=0.2))
            v = reader.read(data)
            ref = convert.scan_view(deserialize_message(data, LaserScan))
            assert (v.stamp_ns, v.frame_id, v.n_intensities) == (stamp, frame, 0)
            for name in ("angle_min", "angle_max", "angle_increment", "scan_time", "range_max"):
                assert getattr(v, name) == getattr(ref, name)
            assert np.array_equal(v.ranges, r)
            convert.check_scan(v, R, 8.0)
    assert reader.slow == 0
    # other shapes take the deserializing path, and the checks see their real fields
    odd = convert.make_scan(np.ones(R - 2, np.float32), 0, "f")
    odd.intensities = array.array("f", [1.0, 2.0])  # same size as R ranges and no intensities
    v = reader.read(serialize_message(odd))
    assert (len(v.ranges), v.n_intensities, reader.slow) == (R - 2, 2, 1)
    with pytest.raises(ValueError, match="ranges"):
        convert.check_scan(v, R, 8.0)
    short = convert.make_scan(np.ones(16, np.float32), 0, "f")
    assert len(reader.read(serialize_message(short)).ranges) == 16
    with pytest.raises(ValueError, match="deserialize"):
        reader.read(b"\x00\x01\x00\x00" + b"\xff" * 40)


def test_check_scan_accepts_views_and_messages_alike():
    good = convert.make_scan(np.ones(R, np.float32), 0, "f")
    bad = convert.make_scan(np.ones(R, np.float32), 0, "f", range_max=10.0)
    for m in (bad, templates.ScanReader(R).read(serialize_message(bad))):
        with pytest.raises(ValueError, match="range_max=10.0"):
            convert.check_scan(m, R, 8.0)
    out = convert.scans_to_array([good, convert.scan_view(good), templates.ScanReader(R).read(
        serialize_message(good))], R, 8.0)
    assert out.shape == (3, R) and np.all(out == 1.0)


def test_string_cdr_is_what_rclpy_serializes():
    from std_msgs.msg import String

    from escort_msgs_py.wire import string_cdr

    for text in ("", "x", '{"escort":0,"vx":null}', "ü" * 7, "a" * 1000):
        assert string_cdr(text) == serialize_message(String(data=text))
        assert deserialize_message(string_cdr(text), String).data == text
