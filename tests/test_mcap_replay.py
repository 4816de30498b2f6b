"""escort-replay info / render / recover / play and escort-record, on synthetic recordings."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from test_mcap_synth import (EP0_STEPS, EP1_STEPS, build_recording, independent_breach_steps,
                             ros_equal, synth)  # noqa: F401

pytestmark = pytest.mark.ros


def _info(path, capsys):
    from escort_sim.ros.replay_cli import main

    rc = main(["info", path, "--json"])
    out, err = capsys.readouterr()
    return rc, (json.loads(out) if out.strip() else None), err


# --------------------------------------------------------------------------- info

def test_info_recomputes_and_agrees(synth, capsys):  # noqa: F811
    rc, rep, _ = _info(synth.path, capsys)
    assert rc == 0 and rep["check"] == "OK"
    assert rep["escort_ids"] == [0, 1, 2]
    counts = {t["topic"]: t["count"] for t in rep["topics"]}
    assert counts["/payload/odom"] == synth.n_states
    assert counts["/escort_sim/command_log"] == 3 * (EP0_STEPS + EP1_STEPS)
    assert rep["commands"]["total"] == 3 * (EP0_STEPS + EP1_STEPS)
    e0, e1 = rep["episodes"]
    assert (e0["outcome"], e0["outcome_recomputed"], e0["terminal_recorded"]) == ("goal", "goal", True)
    assert e0["breach_time_recomputed"] == pytest.approx(100.0 * independent_breach_steps(0) / EP0_STEPS)
    assert e0["breach_time_recomputed"] == pytest.approx(e0["breach_time"])
    assert e1["outcome_recomputed"] == "payload_obstacle" and e1["terminal_recorded"] is False
    # the unrecorded last step leaves one step of slack: 7/8 .. 8/8
    assert e1["breach_time_recomputed"] == pytest.approx(87.5)
    assert e1["breach_time_recomputed_max"] == pytest.approx(100.0)
    s = rep["summary"]
    assert s["success_rate"] == s["success_rate_recomputed"] == 0.5
    assert rep["duration_s"] == pytest.approx((EP0_STEPS + EP1_STEPS) * 0.2)
    # text form
    from escort_sim.ros.replay_cli import main

    assert main(["info", synth.path]) == 0
    text = capsys.readouterr().out
    assert "check:         OK" in text and "/escort_2/scan/obstacles" in text


@pytest.mark.parametrize("doctor,why", [
    ({0: {"breach_time": 65.0}}, "breach_time"),
    ({0: {"outcome": "payload_escort", "success": False}}, "outcome"),
    ({0: {"success": False}}, "success"),
    ({1: {"outcome": "goal", "success": True}}, "impossible"),
    ({1: {"breach_time": 50.0}}, "breach_time"),
    ({1: {"outcome": "payload_escort"}}, "impossible"),
    ({0: {"length": 25}}, "step states"),
])
def test_info_detects_doctored_events(tmp_path, capsys, doctor, why):
    s = build_recording(str(tmp_path / "doctored.mcap"), doctor=doctor)
    rc, rep, _ = _info(s.path, capsys)
    assert rc == 1 and rep["check"] == "MISMATCH"
    bad = [e for e in rep["episodes"] if e["check"] == "MISMATCH"]
    assert [e["episode"] for e in bad] == list(doctor)
    assert any(why in p for p in bad[0]["problems"]), bad[0]["problems"]
    from escort_sim.ros.replay_cli import main

    assert main(["info", s.path]) == 1
    assert "MISMATCH" in capsys.readouterr().out


def test_info_with_receive_time_log_times(tmp_path, capsys):
    """escort-record logs receive times: states pair by header.stamp, events by their "t"."""
    s = build_recording(str(tmp_path / "live.mcap"), receive_clock=True)
    rc, rep, _ = _info(s.path, capsys)
    assert rc == 0 and rep["check"] == "OK" and rep["event_time_base"] == "t"
    assert [e["outcome_recomputed"] for e in rep["episodes"]] == ["goal", "payload_obstacle"]
    s2 = build_recording(str(tmp_path / "live_bad.mcap"), receive_clock=True,
                         doctor={0: {"breach_time": 5.0}})
    rc, rep, _ = _info(s2.path, capsys)
    assert rc == 1 and rep["episodes"][0]["check"] == "MISMATCH"


def test_other_escort_count_replays(tmp_path, capsys):
    s = build_recording(str(tmp_path / "two.mcap"), escorts=(1, 4))
    rc, rep, _ = _info(s.path, capsys)
    assert rc == 0 and rep["check"] == "OK" and rep["escort_ids"] == [1, 4]
    from escort_sim.ros.replay_cli import main

    out = str(tmp_path / "two.gif")
    assert main(["render", s.path, "--out", out, "--rays", "--size", "200", "--stride", "4"]) == 0
    from PIL import Image

    assert Image.open(out).n_frames == 6  # frames 0,4,..,20 of 21


# --------------------------------------------------------------------------- bad input

def _foreign_json_mcap(path):
    from mcap.writer import Writer

    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start(profile="", library="test")
        sid = w.register_schema("Foo", "jsonschema", b"{}")
        cid = w.register_channel("/foo", "json", sid)
        w.add_message(cid, 1, b"{}", 1)
        w.finish()


def _foreign_ros2_mcap(path):
    from std_msgs.msg import String

    from escort_sim.ros.recorder import McapRecorder

    with McapRecorder(path, metadata={}) as rec:
        rec.register("/chatter", String, None)
        rec.write("/chatter", String(data="hi"), 1)


def test_bad_inputs_exit_2_with_a_message(tmp_path, synth, capsys):  # noqa: F811
    from escort_sim.ros.replay_cli import main

    full = open(synth.path, "rb").read()
    cases = {}
    (tmp_path / "empty.mcap").write_bytes(b"")
    cases["empty.mcap"] = "empty"
    (tmp_path / "text.mcap").write_text("hello, not an mcap file\n")
    cases["text.mcap"] = "not an MCAP file"
    for n in (8, 200, len(full) // 2, len(full) - 30, len(full) - 1):
        (tmp_path / f"cut{n}.mcap").write_bytes(full[:n])
        cases[f"cut{n}.mcap"] = "recover"
    corrupt = bytearray(full)
    mid = len(full) // 2
    corrupt[mid:mid + 64] = bytes(64)
    (tmp_path / "corrupt.mcap").write_bytes(bytes(corrupt))
    cases["corrupt.mcap"] = "corrupt"
    _foreign_json_mcap(str(tmp_path / "json.mcap"))
    cases["json.mcap"] = "profile"
    _foreign_ros2_mcap(str(tmp_path / "chatter.mcap"))
    cases["chatter.mcap"] = "not an escort recording"
    cases["missing.mcap"] = "does not exist"
    for name, want in cases.items():
        path = str(tmp_path / name)
        for cmd in (["info", path], ["info", path, "--json"], ["play", path],
                    ["render", path, "--out", str(tmp_path / "x.gif")]):
            rc = main(cmd)
            out, err = capsys.readouterr()
            assert rc == 2, (name, cmd, err)
            assert want in err and "Traceback" not in err, (name, cmd, err)
    assert main(["render", synth.path, "--out", str(tmp_path / "x.bmp")]) == 2
    assert main(["render", synth.path, "--out", str(tmp_path / "x.gif"), "--episode", "7"]) == 2
    assert main(["play", synth.path, "--rate", "0"]) == 2
    assert main(["play", synth.path, "--topics", "/nope"]) == 2
    assert main(["bogus"]) == 2
    capsys.readouterr()
    # the installed entry point: no traceback either
    exe = os.path.join(os.path.dirname(sys.executable), "escort-replay")
    if os.path.exists(exe):
        for name in ("cut200.mcap", "json.mcap", "empty.mcap"):
            p = subprocess.run([exe, "info", str(tmp_path / name)], capture_output=True, text=True,
                               timeout=60)
            assert p.returncode == 2 and "Traceback" not in p.stderr and "error:" in p.stderr


def test_mp4_without_ffmpeg_says_use_gif(synth, tmp_path, capsys):  # noqa: F811
    from escort_sim.render import ffmpeg_available
    from escort_sim.ros.replay_cli import main

    if ffmpeg_available():
        pytest.skip("an ffmpeg encoder is installed here")
    assert main(["render", synth.path, "--out", str(tmp_path / "run.mp4")]) == 2
    assert ".gif" in capsys.readouterr().err
    assert not (tmp_path / "run.mp4").exists()


# --------------------------------------------------------------------------- recover

def _chunks(path):
    """[(end_offset_of_chunk_and_its_indexes, n_messages)] in file order."""
    from mcap.reader import make_reader
    from mcap.records import Message
    from mcap.stream_reader import StreamReader, breakup_chunk
    from mcap.records import Chunk

    with open(path, "rb") as fh:
        idx = make_reader(fh).get_summary().chunk_indexes
    counts = []
    with open(path, "rb") as fh:
        for r in StreamReader(fh, emit_chunks=True).records:
            if isinstance(r, Chunk):
                counts.append(sum(isinstance(x, Message) for x in breakup_chunk(r)))
    return [(ci.chunk_start_offset + ci.chunk_length + ci.message_index_length, n)
            for ci, n in zip(idx, counts)]


def test_recover_keeps_exactly_the_complete_chunks(synth, tmp_path):  # noqa: F811
    from escort_sim.ros.mcap_reader import open_recording
    from escort_sim.ros.mcap_scan import recover

    full = open(synth.path, "rb").read()
    chunks = _chunks(synth.path)
    assert len(chunks) >= 3  # flushes made several chunks
    cum = 0
    for i, (end, n) in enumerate(chunks[:-1]):
        cum += n
        nxt_end = chunks[i + 1][0]
        for cut in (end, (end + nxt_end) // 2):  # at a chunk boundary, inside the next chunk
            src = tmp_path / f"torn_{cut}.mcap"
            src.write_bytes(full[:cut])
            dst = str(tmp_path / f"fixed_{cut}.mcap")
            rep = recover(str(src), dst)
            assert rep.messages == cum and not rep.complete
            rec = open_recording(dst)
            assert rec.message_count == cum
            assert rec.metadata["escort_config"]["payload.goal_distance"] == "1.0"
            got = list(rec.iter_decoded(log_time_order=False))
            for (topic, msg, lt, _p), (etopic, emsg, et) in zip(got, synth.messages[:cum]):
                assert topic == etopic and lt == et
                if emsg is not None:
                    assert ros_equal(msg, emsg) is None
    # a complete file recovers to an equivalent complete file
    rep = recover(synth.path, str(tmp_path / "copy.mcap"))
    assert rep.complete and rep.messages == len(synth.messages)
    with pytest.raises(Exception):
        recover(synth.path, synth.path)


# --------------------------------------------------------------------------- render

def test_render_gif_frame_counts_and_png(synth, tmp_path, capsys):  # noqa: F811
    from PIL import Image

    from escort_sim.ros.replay_cli import main

    g0 = str(tmp_path / "ep0.gif")
    assert main(["render", synth.path, "--out", g0, "--rays", "--size", "240"]) == 0
    im = Image.open(g0)
    assert im.n_frames == EP0_STEPS + 1  # reset state + every step (terminal recorded)
    assert im.size == (240, 240) and im.info["duration"] == 100
    g1 = str(tmp_path / "ep1.gif")
    assert main(["render", synth.path, "--out", g1, "--episode", "1", "--fps", "5",
                 "--size", "160"]) == 0
    im1 = Image.open(g1)
    assert im1.n_frames == EP1_STEPS  # reset + steps 1..7 (terminal state not recorded)
    assert im1.info["duration"] == 200
    png = str(tmp_path / "f.png")
    assert main(["render", synth.path, "--out", png, "--frame", "-1", "--rays"]) == 0
    assert Image.open(png).format == "PNG"
    assert main(["render", synth.path, "--out", png, "--frame", "99"]) == 2
    assert "out of range" in capsys.readouterr().err


def test_frame_indices_documented_subsampling():
    from escort_sim.render import frame_indices

    assert frame_indices(21) == list(range(21))
    assert frame_indices(21, 4) == [0, 4, 8, 12, 16, 20]
    assert frame_indices(22, 4) == [0, 4, 8, 12, 16, 20, 21]
    few = frame_indices(1000, 1, max_frames=100)
    assert len(few) <= 100 and few[0] == 0 and few[-1] == 999
    assert frame_indices(50, 1, max_frames=100) == list(range(50))
    assert frame_indices(0) == []


# --------------------------------------------------------------------------- play

def test_play_publishes_to_an_in_process_subscriber(synth, ros_context):  # noqa: F811
    import rclpy
    from escort_msgs_py import qos, topics as T
    from nav_msgs.msg import Odometry
    from rclpy.executors import SingleThreadedExecutor
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import String

    from escort_sim.ros.mcap_reader import open_recording
    from escort_sim.ros.replay_play import play

    rec = open_recording(synth.path)
    sub_node = rclpy.create_node("sub", context=ros_context)
    play_node = rclpy.create_node("player", context=ros_context)
    got: dict[str, list] = {"odom": [], "clock": [], "events": []}
    sub_node.create_subscription(Odometry, T.PAYLOAD_ODOM, lambda m: got["odom"].append(m),
                                 qos.ODOM_QOS)
    sub_node.create_subscription(Clock, T.CLOCK, lambda m: got["clock"].append(m), qos.CLOCK_QOS)
    sub_node.create_subscription(String, T.EVENTS, lambda m: got["events"].append(m),
                                 qos.EVENTS_QOS)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(sub_node)
    stop = threading.Event()
    result = {}
    rate = 8.0
    th = threading.Thread(target=lambda: result.setdefault("n", play(
        rec, play_node, rate=rate, topics=[T.PAYLOAD_ODOM, T.EVENTS], delay_s=1.0, stop=stop)))
    t_start = time.monotonic()
    th.start()
    deadline = t_start + 30
    try:
        while (th.is_alive() or len(got["odom"]) < synth.n_states or len(got["events"]) < 4) \
                and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
    finally:
        stop.set()
        th.join(timeout=10)
        ex.shutdown()
        sub_node.destroy_node()
        play_node.destroy_node()
    assert result.get("n") == synth.n_states + 4
    assert len(got["odom"]) == synth.n_states
    want = [m for t, m, _ in synth.messages if t == T.PAYLOAD_ODOM]
    assert all(ros_equal(a, b) is None for a, b in zip(got["odom"], want))
    assert [json.loads(m.data)["kind"] for m in got["events"]] == \
        ["episode_start", "episode_end", "episode_start", "episode_end"]
    assert len(got["clock"]) >= 1  # best effort: at least some ticks arrive
    clock_ns = [c.clock.sec * 10**9 + c.clock.nanosec for c in got["clock"]]
    assert clock_ns == sorted(clock_ns) and clock_ns[-1] <= rec.end_ns
    # original timing, scaled: 5.6 s of recording at rate 8 takes ~0.7 s after the 1 s delay
    assert time.monotonic() - t_start >= 1.0 + 5.6 / rate * 0.9


# --------------------------------------------------------------------------- escort-record

def test_escort_record_node_records_the_graph(tmp_path, ros_context, capsys):
    import rclpy
    from escort_msgs_py import convert, qos, topics as T
    from nav_msgs.msg import Odometry
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import String

    from escort_sim.ros.mcap_qos import qos_from_yaml
    from escort_sim.ros.mcap_reader import open_recording
    from escort_sim.ros.record_node import make_record_node
    from escort_sim.ros.recorder import McapRecorder

    path = str(tmp_path / "live.mcap")
    rec = McapRecorder(path, metadata={})
    pub_node = rclpy.create_node("fake_sim", context=ros_context)
    p_odom = pub_node.create_publisher(Odometry, T.PAYLOAD_ODOM, qos.ODOM_QOS)
    p_ev = pub_node.create_publisher(String, T.EVENTS, qos.EVENTS_QOS)
    pub_node.create_publisher(String, "/not_ours", 10)
    node = make_record_node(rec, topics=None, all_topics=True, context=ros_context, poll_s=0.1,
                            log=lambda s: None)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    ex.add_node(pub_node)
    deadline = time.monotonic() + 20
    try:
        while len(node.subs) < 2 and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        assert set(node.subs) == {T.PAYLOAD_ODOM, T.EVENTS}
        while p_odom.get_subscription_count() < 1 and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        for i in range(20):
            p_odom.publish(convert.make_odometry((i, 0.0), (0.0, 0.0), 1.0 + 0.2 * i))
        p_ev.publish(String(data='{"kind":"episode_start","t":1.0,"step":0,"episode":0}'))
        while rec.counts.get(T.PAYLOAD_ODOM, 0) < 20 and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        while rec.counts.get(T.EVENTS, 0) < 1 and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
    finally:
        ex.shutdown()
        node.destroy_node()
        pub_node.destroy_node()
        rec.close()
    r = open_recording(path)
    assert r.topics[T.PAYLOAD_ODOM].count == 20 and r.topics[T.EVENTS].count == 1
    (offer,) = qos_from_yaml(r.topics[T.EVENTS].metadata["offered_qos_profiles"])
    assert offer.durability == qos.EVENTS_QOS.durability
    xs = [m.pose.pose.position.x for _t, m, _l, _p in r.iter_decoded([T.PAYLOAD_ODOM])]
    assert xs == [float(i) for i in range(20)]


# --------------------------------------------------------------------------- bad paths (issue 12)

def test_bad_output_paths_exit_2_before_any_work(synth, tmp_path, capsys, monkeypatch):  # noqa: F811
    """render --out into a missing directory fails before a frame is drawn; recover's OUT too."""
    from escort_sim.ros import replay_cli

    def must_not_run(*a, **k):
        raise AssertionError("work started before the output path was checked")

    (tmp_path / "d.gif").mkdir()
    monkeypatch.setattr(replay_cli, "open_recording", must_not_run)
    monkeypatch.setattr(replay_cli, "recover", must_not_run)
    for argv in (["render", synth.path, "--out", "/nonexistent/x.gif"],
                 ["render", synth.path, "--out", str(tmp_path / "d.gif")],  # a directory

                 ["recover", synth.path, "/nonexistent/fixed.mcap"]):
        assert replay_cli.main(argv) == 2, argv
        err = capsys.readouterr().err
        assert "error:" in err and ("does not exist" in err or "is a directory" in err), err


def test_recover_refuses_non_ros_and_empty_salvage(synth, tmp_path, capsys):  # noqa: F811
    from escort_sim.ros.replay_cli import main

    foreign = tmp_path / "foreign.mcap"
    _foreign_json_mcap(foreign)
    assert main(["recover", str(foreign), str(tmp_path / "out1.mcap")]) == 2
    assert "not a ROS 2" in capsys.readouterr().err and not (tmp_path / "out1.mcap").exists()
    # torn before the first message: only the header and metadata survive
    head = open(synth.path, "rb").read(400)
    torn = tmp_path / "torn.mcap"
    torn.write_bytes(head)
    assert main(["recover", str(torn), str(tmp_path / "out2.mcap")]) == 2
    err = capsys.readouterr().err
    assert "no complete message" in err and not (tmp_path / "out2.mcap").exists()
    assert not (tmp_path / "out2.mcap.partial").exists()


def test_render_scene_marks_the_collision_and_uses_episode_time(synth):  # noqa: F811
    from escort_sim.ros.mcap_reader import load_timeline, open_recording, recording_config
    from escort_sim.ros.replay_render import build_scene, episodes_for_render

    rec = open_recording(synth.path)
    cfg = recording_config(rec)
    ep0, ep1 = episodes_for_render(load_timeline(rec), cfg)
    s0 = build_scene(rec, ep0, cfg, rays=False)
    assert s0.collision is None  # a goal
    assert s0.times[0] == 0.0 and s0.times[-1] == pytest.approx(EP0_STEPS * cfg.world.dt)
    s1 = build_scene(rec, ep1, cfg, rays=False)
    assert s1.times[0] == 0.0  # episode time, not the recording's (episode 1 starts later)
    cm = s1.collision
    assert cm is not None and cm.label == "payload_obstacle" and cm.frame == s1.n_frames - 1
    # the marked pair: the payload and the obstacle it ran into (synthetic obstacle 0)
    assert np.allclose(cm.a, s1.payload[-1])
    assert np.allclose(cm.b, s1.obstacles[-1][0])


def test_rendered_frame_has_a_legend_and_the_collision_rings(synth, tmp_path):  # noqa: F811
    from escort_sim.render import render_frame
    from escort_sim.ros.mcap_reader import load_timeline, open_recording, recording_config
    from escort_sim.ros.replay_render import build_scene, episodes_for_render

    rec = open_recording(synth.path)
    cfg = recording_config(rec)
    ep1 = episodes_for_render(load_timeline(rec), cfg)[1]
    scene = build_scene(rec, ep1, cfg, rays=False)
    magenta = np.array([0xE6, 0x00, 0x7E])

    def n_magenta(img):
        return int((np.abs(img.astype(int) - magenta).sum(-1) < 60).sum())

    first, last = render_frame(scene, 0), render_frame(scene, -1)
    # the legend's collision entry is in every frame; the rings only once the collision happened
    assert n_magenta(first) > 0 and n_magenta(last) > n_magenta(first) + 50
