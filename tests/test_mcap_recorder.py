"""McapRecorder: rosbag2 layout, lossless round trip, metadata, flushing, SIGKILL + recover."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from test_mcap_synth import (ESCORTS, build_recording, ros_equal, synth,  # noqa: F401
                             synth_config)

pytestmark = pytest.mark.ros


def _reader(path):
    from mcap.reader import make_reader

    fh = open(path, "rb")
    return fh, make_reader(fh)


def test_round_trip_decoded_fields_equal(synth):  # noqa: F811
    from rclpy.serialization import deserialize_message

    from escort_sim.ros.mcap_layout import COMMAND_LOG_TOPIC
    from escort_sim.ros.mcap_types import message_class

    fh, reader = _reader(synth.path)
    with fh:
        got = [(ch.topic, schema.name, m) for schema, ch, m in
               reader.iter_messages(log_time_order=False)]
    expected = synth.messages
    assert len(got) == len(expected)
    per_topic_seq: dict[str, int] = {}
    for (topic, type_name, m), (etopic, emsg, et) in zip(got, expected):
        assert topic == etopic
        assert m.log_time == et and m.publish_time == et
        per_topic_seq[topic] = per_topic_seq.get(topic, 0) + 1
        assert m.sequence == per_topic_seq[topic]
        msg = deserialize_message(m.data, message_class(type_name))
        if topic == COMMAND_LOG_TOPIC:
            c = json.loads(msg.data)
            assert set(c) == {"escort", "step", "recv_time_ns", "vx", "vy", "status"}
            assert c["recv_time_ns"] == 10**18 + et + 100_000_000  # as given (wall clock here)
            assert c["status"] == "ok" and c["escort"] in ESCORTS
            continue
        assert ros_equal(msg, emsg) is None, topic  # every field, incl. the 512 float32 ranges
    assert type(msg).__name__ == "String"


def test_layout_is_rosbag2s(synth):  # noqa: F811
    from escort_msgs_py import topics as T

    from escort_sim.ros.mcap_layout import DELIMITER

    fh, reader = _reader(synth.path)
    with fh:
        header = reader.get_header()
        summary = reader.get_summary()
    assert header.profile == "ros2"
    schemas = {s.name: s for s in summary.schemas.values()}
    assert set(schemas) >= {"sensor_msgs/msg/LaserScan", "nav_msgs/msg/Odometry",
                            "geometry_msgs/msg/PoseArray", "visualization_msgs/msg/MarkerArray",
                            "std_msgs/msg/String", "rosgraph_msgs/msg/Clock"}
    assert len(schemas) == len(summary.schemas)  # one schema per type, shared by channels
    scan = schemas["sensor_msgs/msg/LaserScan"]
    assert scan.encoding == "ros2msg"
    text = scan.data.decode()
    with open(os.path.join(sys.prefix, "share", "sensor_msgs", "msg", "LaserScan.msg")) as f:
        own = f.read()
    assert text.startswith(own)
    assert len(DELIMITER) == 80 and set(DELIMITER) == {"="}
    assert "\n" + DELIMITER + "\nMSG: std_msgs/Header\n" in text
    assert "\n" + DELIMITER + "\nMSG: builtin_interfaces/Time\n" in text
    assert text.count("MSG: ") == 2
    for ch in summary.channels.values():
        assert ch.message_encoding == "cdr"
        assert re.fullmatch(r"RIHS01_[0-9a-f]{64}", ch.metadata["topic_type_hash"])
    # the recorded hash is the installed type description's
    with open(os.path.join(sys.prefix, "share", "sensor_msgs", "msg", "LaserScan.json")) as f:
        want = [h["hash_string"] for h in json.load(f)["type_hashes"]
                if h["type_name"] == "sensor_msgs/msg/LaserScan"][0]
    scan_ch = [c for c in summary.channels.values() if c.topic == T.escort_topic(0, T.SCAN_PAYLOAD)][0]
    assert scan_ch.metadata["topic_type_hash"] == want
    # no incomplete "rosbag2" metadata record
    assert "rosbag2" not in {m.name for m in _reader(synth.path)[1].iter_metadata()}


def test_offered_qos_profiles_parse_back(synth):  # noqa: F811
    import yaml
    from escort_msgs_py import qos, topics as T

    from escort_sim.ros.mcap_qos import playback_qos, qos_from_yaml

    fh, reader = _reader(synth.path)
    with fh:
        chans = {c.topic: c for c in reader.get_summary().channels.values()}
    for topic, ch in chans.items():
        raw = ch.metadata["offered_qos_profiles"]
        data = yaml.safe_load(raw)
        assert isinstance(data, list) and len(data) == 1
        assert set(data[0]) == {"history", "depth", "reliability", "durability", "deadline",
                                "lifespan", "liveliness", "liveliness_lease_duration",
                                "avoid_ros_namespace_conventions"}
        (p,) = qos_from_yaml(raw)
        want = qos.qos_for_topic(topic)
        if want is None:  # the recorder-only command log
            continue
        assert (p.reliability, p.durability, p.history, p.depth) == \
            (want.reliability, want.durability, want.history, want.depth)
    ev = playback_qos(chans[T.EVENTS].metadata)
    assert ev.durability == qos.EVENTS_QOS.durability and ev.depth == 100
    clock = playback_qos(chans[T.CLOCK].metadata)
    assert clock.reliability == qos.CLOCK_QOS.reliability
    # the string form (rosbag2 metadata version 9) parses too
    p9 = qos_from_yaml(qos.qos_to_rosbag2_yaml(qos.MARKERS_QOS, version=9))[0]
    assert p9.durability == qos.MARKERS_QOS.durability and p9.depth == 1


def test_readable_with_make_reader_and_decoders(synth):  # noqa: F811
    from mcap.reader import make_reader
    from rclpy.serialization import deserialize_message

    from escort_sim.ros.mcap_types import message_class

    try:
        from mcap_ros2.decoder import DecoderFactory  # type: ignore
    except ImportError:
        DecoderFactory = None
    with open(synth.path, "rb") as fh:
        reader = make_reader(fh, validate_crcs=True)
        n = 0
        for schema, ch, m in reader.iter_messages():
            deserialize_message(m.data, message_class(schema.name))
            n += 1
    assert n == len(synth.messages)
    if DecoderFactory is not None:  # pragma: no cover - not installed in this venv
        with open(synth.path, "rb") as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            assert sum(1 for _ in reader.iter_decoded_messages()) == n


def test_metadata_records(synth):  # noqa: F811
    from escort_sim.config import flatten

    fh, reader = _reader(synth.path)
    with fh:
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    cfg = synth_config()
    conf = meta["escort_config"]
    for key, value in flatten(cfg).items():
        assert key in conf
        assert type(value)(conf[key]) == value if not isinstance(value, bool) else \
            conf[key] == str(value)
    assert conf["payload.goal_distance"] == "1.0" and conf["config_hash"]
    v = meta["escort_versions"]
    for key in ("python", "numpy", "numba", "rclpy", "mcap"):
        assert v[key], key


def test_recorder_api_errors_and_idempotent_close(tmp_path):
    from sensor_msgs.msg import LaserScan
    from std_msgs.msg import String

    from escort_sim.ros.recorder import McapRecorder, RecorderError

    path = str(tmp_path / "a.mcap")
    with McapRecorder(path, metadata={}) as rec:
        with pytest.raises(RecorderError, match="not registered"):
            rec.write("/nope", String(data="x"), 1)
        rec.register("/s", String, None)
        assert rec.register("/s", String, None) == rec.register("/s", String, None)
        with pytest.raises(RecorderError, match="already registered"):
            rec.register("/s", LaserScan, None)
        rec.write("/s", String(data="x"), 5)
        rec.record_command(1, 2, 7, float("nan"), 0.5, "nonfinite")
    rec.close()
    rec.close()
    with pytest.raises(RecorderError, match="closed"):
        rec.write("/s", String(data="y"), 6)
    with pytest.raises(RecorderError, match="compression"):
        McapRecorder(str(tmp_path / "b.mcap"), metadata={}, compression="bz2")
    with pytest.raises(RecorderError, match="does not exist"):
        McapRecorder(str(tmp_path / "no" / "c.mcap"), metadata={})
    from escort_sim.ros.mcap_layout import COMMAND_LOG_TOPIC
    from escort_sim.ros.mcap_reader import open_recording

    r = open_recording(path, require_escort=False)
    cmds = [(json.loads(m.data), lt) for _t, m, lt, _p in r.iter_decoded([COMMAND_LOG_TOPIC])]
    assert cmds == [({"escort": 1, "step": 2, "recv_time_ns": 7, "vx": None, "vy": 0.5,
                      "status": "nonfinite"}, 5)]  # log time: the recording's clock


def test_command_json_is_json_dumps_of_the_entry():
    from escort_sim.ros.mcap_layout import command_json

    cases = [(0, 0, 0, 0.0, -0.0, "ok"), (7, 123456, 1_765_000_000_123_456_789, 1e-7, -2.5e300, "stale"),
             (1, 2, 3, float("nan"), float("inf"), "nonfinite"),
             (2, 9, -5, -float("inf"), 0.1 + 0.2, 'we"ird\\ \u00e9'),
             (3, 4, 5, np.float32(0.3), np.float64(-1.25), "ok")]
    for e, st, t, vx, vy, status in cases:
        want = json.dumps({"escort": e, "step": st, "recv_time_ns": t,
                           "vx": float(vx) if np.isfinite(vx) else None,
                           "vy": float(vy) if np.isfinite(vy) else None, "status": status}, separators=(",", ":"))
        assert command_json(e, st, t, vx, vy, status) == want


@pytest.mark.parametrize("process", [False, True])
def test_write_many_records_what_write_serialized_would(tmp_path, process):
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String

    from escort_sim.ros.mcap_reader import open_recording
    from escort_sim.ros.recorder import McapRecorder, RecorderError

    files = {}
    for how in ("one", "many"):
        path = files[how] = str(tmp_path / f"{how}.mcap")
        with McapRecorder(path, metadata={}, process=process) as rec:
            for topic in ("/a", "/b"):
                rec.register(topic, String, None)
            for i in range(5):
                items = [("/a", serialize_message(String(data=f"a{i}"))),
                         ("/b", serialize_message(String(data=f"b{i}"))),
                         ("/a", serialize_message(String(data=f"A{i}")))]
                if how == "one":
                    for topic, data in items:
                        rec.write_serialized(topic, data, 100 * i)
                else:
                    rec.write_many(items, 100 * i)
                    rec.commit()
            assert rec.counts == {"/a": 10, "/b": 5} and rec.now_ns == 400
            if how == "many":
                with pytest.raises(RecorderError, match="not registered"):
                    rec.write_many([("/a", b"x"), ("/nope", b"x")], 500)
                assert rec.counts == {"/a": 10, "/b": 5}  # refused as a whole

    def rows(path):
        r = open_recording(path, require_escort=False)
        return [(ch.topic, m.data, m.log_time, m.publish_time, m.sequence)
                for ch, m in r.iter_raw(["/a", "/b"], log_time_order=False)]  # write order

    assert rows(files["many"]) == rows(files["one"]) and len(rows(files["one"])) == 15


def test_maybe_flush_closes_a_chunk_per_period(tmp_path):
    from std_msgs.msg import String

    from escort_sim.ros.recorder import McapRecorder

    path = str(tmp_path / "f.mcap")
    rec = McapRecorder(path, metadata={}, flush_period_ns=1_000_000_000)
    rec.register("/s", String, None)
    flushed_at = []
    for i in range(50):  # 10 s of sim time at 5 Hz
        t = i * 200_000_000
        rec.write("/s", String(data=str(i)), t)
        size_before = os.path.getsize(path)
        if rec.maybe_flush(t):
            flushed_at.append(i)
            assert os.path.getsize(path) > size_before  # the chunk reached the file
    rec.close()
    assert flushed_at == list(range(5, 50, 5))
    fh, reader = _reader(path)
    with fh:
        assert reader.get_summary().statistics.chunk_count == len(flushed_at) + 1


@pytest.mark.parametrize("compression", ["lz4", "none"])
def test_other_compressions_round_trip(tmp_path, compression):
    s = build_recording(str(tmp_path / f"{compression}.mcap"), compression=compression)
    from escort_sim.ros.mcap_reader import open_recording

    rec = open_recording(s.path)
    assert rec.message_count == len(s.messages)
    fh, reader = _reader(s.path)
    with fh:
        comps = {c.compression for c in reader.get_summary().chunk_indexes}
    assert comps == {"" if compression == "none" else compression}


_KILL_SCRIPT = textwrap.dedent("""
    import os, sys
    os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    from escort_sim.ros.recorder import McapRecorder
    from sensor_msgs.msg import LaserScan
    from escort_msgs_py import convert, qos, topics as T
    import numpy as np
    threaded = sys.argv[2] != "sync"
    rec = McapRecorder(sys.argv[1], metadata={"escort_config": {"world.size": "50.0"}},
                       flush_period_ns=1_000_000_000, threaded=threaded, process=sys.argv[2].startswith("process"))
    if rec._sink is not None:
        print("SINK", rec._sink.pid, flush=True)
    durable = 0  # messages sure to be on disk after a flush (threaded: the previous marker's)
    topic = T.escort_topic(0, T.SCAN_OBSTACLES)
    rec.register(topic, LaserScan, qos.SCAN_QOS)
    r = np.linspace(0.5, 7.5, 512).astype(np.float32)
    n = 0
    step = 0
    while True:
        step += 1
        t = step * 200_000_000
        msg = convert.make_scan(r, convert.stamp_from_nanoseconds(t), "escort_0/base_link")
        rec.write(topic, msg, t)
        n += 1
        before = n
        if rec.maybe_flush(t):
            if threaded:  # maybe_flush waited for the previous marker, and queued this one
                print("FLUSHED", durable, flush=True)
                durable = before
            else:
                print("FLUSHED", n, flush=True)
""")


def _run_until_flushed_then_kill(proc, flushes: int, *, kill_sink: bool) -> tuple[int, int | None]:
    """Read the kill script's output until ``flushes`` FLUSHED lines, SIGKILL it (and its
    writer process with ``kill_sink``); returns (messages sure to be flushed, writer pid)."""
    flushed, sink, n_lines = 0, None, 0
    deadline = time.monotonic() + 60
    try:
        while n_lines < flushes and time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            if line.startswith("SINK"):
                sink = int(line.split()[1])
            if line.startswith("FLUSHED"):
                flushed = int(line.split()[1])
                n_lines += 1
        if sink is not None and kill_sink:
            os.kill(sink, signal.SIGKILL)
        proc.send_signal(signal.SIGKILL)  # mid-write: it keeps writing between flushes
    finally:
        proc.kill()
        proc.wait(timeout=10)
    assert n_lines == flushes, proc.stderr.read()
    return flushed, sink


@pytest.mark.parametrize("mode", ["sync", "threaded", "process_both_killed"])
def test_sigkill_during_recording_then_recover(tmp_path, mode):
    from escort_sim.ros.mcap_layout import RecordingError
    from escort_sim.ros.mcap_reader import open_recording
    from escort_sim.ros.mcap_scan import recover
    from escort_sim.ros.replay_cli import main

    path = str(tmp_path / "killed.mcap")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ, PYTHONPATH=root + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-c", _KILL_SCRIPT, path, mode], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    flushed, sink = _run_until_flushed_then_kill(proc, 4, kill_sink=True)
    assert proc.returncode == -signal.SIGKILL
    assert (sink is not None) == mode.startswith("process")
    with pytest.raises(RecordingError, match="recover"):
        open_recording(path)
    assert main(["info", path]) == 2
    out = str(tmp_path / "fixed.mcap")
    rep = recover(path, out)
    assert not rep.complete and rep.torn_at is not None
    rec = open_recording(out)
    assert rec.message_count >= flushed > 0, (rec.message_count, flushed)
    assert rec.metadata["escort_config"] == {"world.size": "50.0"}
    assert "escort_versions" in rec.metadata
    # the recovered messages are the first ones written, in order, none missing
    times = [lt for _t, _m, lt, _p in rec.iter_decoded()]
    assert times == [200_000_000 * (i + 1) for i in range(len(times))]
    assert main(["recover", path, str(tmp_path / "fixed2.mcap")]) == 0


def test_sigkill_of_the_recorder_leaves_a_complete_file_with_the_writer_process(tmp_path):
    """process=True: the writer process sees its input end and finishes the file itself, so a
    SIGKILLed owner leaves a readable recording (no recover) with everything flushed and more."""
    from escort_sim.ros.mcap_reader import open_recording

    path = str(tmp_path / "killed.mcap")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ, PYTHONPATH=root + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-c", _KILL_SCRIPT, path, "process"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    flushed, sink = _run_until_flushed_then_kill(proc, 3, kill_sink=False)
    assert sink is not None
    deadline = time.monotonic() + 20
    while os.path.exists(f"/proc/{sink}") and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not os.path.exists(f"/proc/{sink}"), "the writer process outlived its input"
    rec = open_recording(path)  # a footer: no recover needed
    assert rec.message_count >= flushed > 0
    assert rec.metadata["escort_config"] == {"world.size": "50.0"}
    times = [lt for _t, _m, lt, _p in rec.iter_decoded()]
    assert times == [200_000_000 * (i + 1) for i in range(len(times))]


def test_threaded_writer_records_the_same_messages_and_reports_a_full_queue(tmp_path):
    """threaded=True: the same file content as the synchronous writer; a full queue makes the
    caller wait (counted, on_full called), never drops; close() writes what is queued or not yet
    committed; a failing writer thread is raised to the next caller."""
    import threading

    from escort_sim.ros.mcap_reader import open_recording
    from escort_sim.ros.recorder import McapRecorder, RecorderError
    from sensor_msgs.msg import LaserScan

    from escort_msgs_py import convert, qos, topics

    topic = topics.escort_topic(0, topics.SCAN_OBSTACLES)
    r = np.linspace(0.5, 7.5, 512).astype(np.float32)
    sync = McapRecorder(str(tmp_path / "sync.mcap"))
    fulls = []
    thr = McapRecorder(str(tmp_path / "thr.mcap"), threaded=True, queue_size=4, on_full=fulls.append)
    gate = threading.Event()
    real_add = thr._add_batch

    def slow_add(batch):
        gate.wait()
        real_add(batch)

    thr._add_batch = slow_add  # the writer thread blocks until the gate opens: the queue fills
    for rec in (sync, thr):
        rec.register(topic, LaserScan, qos.SCAN_QOS)
    opener = threading.Timer(0.3, gate.set)
    opener.start()
    for i in range(40):
        t = (i + 1) * 200_000_000
        msg = convert.make_scan(r + i, convert.stamp_from_nanoseconds(t), "escort_0/base_link")
        for rec in (sync, thr):
            rec.write(topic, msg, t)
            rec.commit()  # one batch a message here (the simulator commits once a flush period)
            rec.maybe_flush(t)
    opener.join()
    assert thr.queue_full >= 1 and fulls and thr.queue_wait_s > 0.1
    for rec in (sync, thr):  # written but never committed: close() still writes it
        rec.write(topic, msg, 41 * 200_000_000)
    sync.close()
    thr.close()
    a, b = open_recording(sync.path), open_recording(thr.path)
    assert a.message_count == b.message_count == 41
    da = [(lt, list(m.ranges)) for _t, m, lt, _p in a.iter_decoded()]
    db = [(lt, list(m.ranges)) for _t, m, lt, _p in b.iter_decoded()]
    assert da == db
    with pytest.raises(RecorderError, match="closed"):
        thr.write(topic, msg, 10**10)

    bad = McapRecorder(str(tmp_path / "bad.mcap"), threaded=True)
    bad.register(topic, LaserScan, qos.SCAN_QOS)

    def broken(*a):
        raise OSError(28, "No space left on device")

    bad._add_batch = broken
    bad.write(topic, msg, 1)
    bad.commit()
    with pytest.raises(RecorderError, match="No space left"):
        bad.flush()
    with pytest.raises(RecorderError, match="writer thread"):
        bad.write(topic, msg, 2)
    with pytest.raises(RecorderError, match="writer thread"):
        bad.close()


def test_a_full_pipe_to_the_writer_process_waits_and_is_reported(tmp_path):
    """process=True: the pipe is the queue. With the child stopped (SIGSTOP) the batches fill its
    pipe; the hand-over that finds no room is counted, reported to on_full with the unread bytes,
    and waits -- nothing is dropped -- until the child runs again (SIGCONT); the file then holds
    every message in order, the same as the synchronous writer's. A flush whose answer is late
    makes the next maybe_flush wait, counted in flush_wait_s."""
    import threading

    from escort_sim.ros.mcap_reader import open_recording
    from escort_sim.ros.recorder import McapRecorder
    from sensor_msgs.msg import LaserScan

    from escort_msgs_py import convert, qos, topics

    topic = topics.escort_topic(0, topics.SCAN_OBSTACLES)
    sync = McapRecorder(str(tmp_path / "sync.mcap"))
    fulls = []
    rec = McapRecorder(str(tmp_path / "proc.mcap"), process=True, on_full=fulls.append)
    for r in (sync, rec):
        r.register(topic, LaserScan, qos.SCAN_QOS)
    n = 3 * rec._sink.capacity // 2100 + 10  # scans of ~2.1 KB: more than the pipe holds
    child = rec._sink.pid
    os.kill(child, signal.SIGSTOP)
    opener = threading.Timer(0.4, os.kill, (child, signal.SIGCONT))
    opener.start()
    try:
        for i in range(n):
            t = (i + 1) * 200_000_000
            msg = convert.make_scan(np.full(512, 1.0 + i % 7, np.float32), convert.stamp_from_nanoseconds(t),
                                    "escort_0/base_link")
            for r in (sync, rec):
                r.write(topic, msg, t)
            rec.commit()
    finally:
        opener.join()
        os.kill(child, signal.SIGCONT)
    assert rec.queue_full >= 1 and fulls and all(u > 0 for u in fulls) and rec.queue_wait_s > 0.2
    os.kill(child, signal.SIGSTOP)  # the flush's answer is late: the next maybe_flush waits for it
    threading.Timer(0.3, os.kill, (child, signal.SIGCONT)).start()
    rec.flush(wait=False)
    assert rec.maybe_flush(n * 200_000_000 + 1) is False and rec.flush_wait_s > 0.2
    sync.close()
    rec.close()
    a, b = open_recording(sync.path), open_recording(rec.path)
    assert a.message_count == b.message_count == n
    assert [(lt, list(m.ranges)) for _t, m, lt, _p in a.iter_decoded()] == \
        [(lt, list(m.ranges)) for _t, m, lt, _p in b.iter_decoded()]


def test_waiting_for_a_slow_flush_is_counted(tmp_path):
    """A flush still on its way to the disk when the next maybe_flush comes makes that call wait
    (the crash bound): the wait is counted in flush_wait_s, which the simulator's summary shows."""
    import time

    from escort_sim.ros.recorder import McapRecorder
    from sensor_msgs.msg import LaserScan

    from escort_msgs_py import convert, qos, topics

    topic = topics.escort_topic(0, topics.SCAN_OBSTACLES)
    rec = McapRecorder(str(tmp_path / "slow.mcap"), threaded=True, flush_period_ns=1_000_000_000)
    rec.register(topic, LaserScan, qos.SCAN_QOS)
    real = rec._flush_now

    def slow_flush(batch=None):
        time.sleep(0.3)
        real(batch)

    rec._flush_now = slow_flush
    msg = convert.make_scan(np.ones(512, np.float32), convert.stamp_from_nanoseconds(1), "escort_0/base_link")
    for i, t in enumerate((0, 1_000_000_000, 1_200_000_000)):  # the second call flushes, the third waits
        rec.write(topic, msg, t)
        assert rec.maybe_flush(t) == (i == 1)
    assert 0.2 < rec.flush_wait_s < 5.0
    rec.close()

    from escort_sim.ros.summary import summary_text

    s = {"episodes": [], "stats": {}, "steps": 3, "run_s": 1.0, "step_timeouts": 0, "resends": 0,
         "latency_ms": {}, "recording": {"messages": 3, "flushes": 1, "queue_full": 0, "queue_wait_s": 0.0,
                                         "flush_wait_s": round(rec.flush_wait_s, 3)}}
    assert f"{rec.flush_wait_s:.2f} s waited for flushes" in summary_text(s)


def test_a_dead_writer_process_is_reported_with_its_reason(tmp_path):
    """process=True: the writer process's death reaches the next call as a RecorderError, never a
    silent loss; a child that fails reports its own one-line reason."""
    from escort_sim.ros.recorder import McapRecorder, RecorderError
    from sensor_msgs.msg import LaserScan

    from escort_msgs_py import convert, qos, topics

    topic = topics.escort_topic(0, topics.SCAN_OBSTACLES)
    msg = convert.make_scan(np.ones(512, np.float32), convert.stamp_from_nanoseconds(1), "escort_0/base_link")
    rec = McapRecorder(str(tmp_path / "dead.mcap"), process=True)
    rec.register(topic, LaserScan, qos.SCAN_QOS)
    rec._sink.proc.kill()
    rec._sink.proc.wait(timeout=10)
    with pytest.raises(RecorderError, match="writer process .* died: exit code -9"):
        for i in range(1, 50):  # the registration or the first batch meets the dead pipe
            rec.write(topic, msg, i)
            rec.commit()
            rec.flush()
    with pytest.raises(RecorderError, match="writer"):
        rec.close()

    from escort_sim.ros import mcap_sink

    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"")
    proc = subprocess.run([sys.executable, mcap_sink.__file__, str(bad)],
                          input=mcap_sink.frame(mcap_sink.MESSAGES, b""), capture_output=True, timeout=60)
    assert proc.returncode == 1 and b"the first frame must be START" in proc.stderr


@pytest.mark.parametrize("compression", ["ZSTD", "NONE"])
def test_the_writer_process_fast_path_writes_the_same_file_as_add_message(tmp_path, monkeypatch, compression):
    """mcap_sink.fast_adder (mcap 1.6.0's internals, one packed head per record) against
    Writer.add_message per message: the same bytes, over several chunks (a 4 KiB chunk size),
    many channels and log times out of order."""
    import io
    import random

    from escort_sim.ros import mcap_sink as S

    rng = random.Random(7)
    frames = [S.json_frame(S.START, {"profile": "ros2", "library": "test", "compression": compression,
                                     "chunk_size": 4096, "metadata": {"m": {"k": "v"}}}),
              S.json_frame(S.SCHEMA, {"id": 1, "name": "pkg/msg/T", "encoding": "ros2msg", "data": "int32 x"})]
    frames += [S.json_frame(S.CHANNEL, {"id": c, "topic": f"/t{c}", "message_encoding": "cdr", "schema_id": 1,
                                        "metadata": {}}) for c in range(1, 8)]
    for step in range(120):
        rows = []
        for _ in range(rng.randrange(1, 12)):
            c, t = rng.randrange(1, 8), step * 1000 + rng.randrange(-1500, 1500)  # not monotonic
            rows.append((c, max(t, 0), rng.randbytes(rng.randrange(0, 900)), t + 5 if t > 0 else 0, step))
        frames.append(S.messages_frame(rows))
        if step % 50 == 49:
            frames.append(S.frame(S.FLUSH, b""))
    frames.append(S.frame(S.CLOSE, b""))
    stream = b"".join(frames)

    def write(name: str) -> bytes:
        path = tmp_path / name
        path.write_bytes(b"")
        assert S.serve(str(path), io.BytesIO(stream), io.BytesIO()) == 0
        return path.read_bytes()

    import mcap.writer

    probe = mcap.writer.Writer(io.BytesIO())
    assert S.fast_adder(probe) is not None, \
        f"the fast path is off (mcap is not {S.FAST_MCAP_VERSION}): check its internals, then FAST_MCAP_VERSION"
    fast_adder = S.fast_adder
    fast = write("fast.mcap")
    monkeypatch.setattr(S, "fast_adder", lambda writer: None)
    slow = write("slow.mcap")
    assert len(fast) > 3 * 4096 and fast == slow

    # both branches: a payload that fits goes in as it is; one that crosses the 4 KiB limit goes
    # record by record, and the chunk is finalized right after the record that crossed it
    import mcap.writer as W

    probe = W.Writer(io.BytesIO(), chunk_size=4096)
    probe.start(profile="ros2", library="test")
    probe.register_schema(name="pkg/msg/T", encoding="ros2msg", data=b"int32 x")
    probe.register_channel(topic="/t1", message_encoding="cdr", schema_id=1)
    add = fast_adder(probe)
    buf = lambda: probe._Writer__chunk_builder.record_writer._buffer  # noqa: E731
    small = S.messages_frame([(1, 10, b"x" * 100, 10, 1)])[S.FRAME.size:]
    before = buf().tell()  # the chunk opens with the schema and channel records
    add(memoryview(small), len(small))
    assert buf().tell() == before + S.MESSAGE.size + 100  # the record, appended as it is
    big = S.messages_frame([(1, 20 + i, b"y" * 1000, 20, 2 + i) for i in range(5)])[S.FRAME.size:]
    add(memoryview(big), len(big))
    assert probe._Writer__statistics.chunk_count == 1
    assert buf().tell() == S.MESSAGE.size + 1000  # the fifth record opens the next chunk


def test_the_writer_process_refuses_a_malformed_message_record(tmp_path):
    """A MESSAGES payload whose record has a wrong opcode, a length its table entry does not
    give, or a table that does not add up to the records: exit 1 with the reason on stderr, and
    the file keeps what came before (it is finished)."""
    from escort_sim.ros import mcap_sink as S

    start = [S.json_frame(S.START, {"profile": "ros2", "library": "test", "compression": "ZSTD",
                                    "chunk_size": 4096, "metadata": {}}),
             S.json_frame(S.SCHEMA, {"id": 1, "name": "std_msgs/msg/String", "encoding": "ros2msg",
                                     "data": "string data"}),
             S.json_frame(S.CHANNEL, {"id": 1, "topic": "/s", "message_encoding": "cdr", "schema_id": 1,
                                      "metadata": {}})]
    good = S.messages_frame([(1, 5, b"\x00\x01\x00\x00\x02\x00\x00\x00a\x00", 5, 1)])
    rec_at = S.FRAME.size + 4 + S.ENTRY.size  # the record, after the count and the table
    wrong_op = bytearray(good)
    wrong_op[rec_at] = 0x06
    too_long = bytearray(good)
    S.MESSAGE.pack_into(too_long, rec_at, S.OP_MESSAGE, 500, 1, 2, 6, 6)
    short_table = bytearray(good)
    S.ENTRY.pack_into(short_table, S.FRAME.size + 4, 1, 6, S.MESSAGE.size)
    for name, bad, want in (("op", wrong_op, b"opcode 0x6"), ("long", too_long, b"length 500"),
                            ("table", short_table, b"table gives 31 bytes")):
        path = tmp_path / f"{name}.mcap"
        path.write_bytes(b"")
        proc = subprocess.run([sys.executable, S.__file__, str(path)], input=b"".join(start) + good + bytes(bad),
                              capture_output=True, timeout=60)
        assert proc.returncode == 1 and b"malformed" in proc.stderr and want in proc.stderr, proc.stderr
        fh, reader = _reader(str(path))
        with fh:
            assert [m.log_time for _s, _c, m in reader.iter_messages()] == [5]

def test_flush_batches_go_through_the_shared_buffer_and_larger_ones_inline(tmp_path, monkeypatch):
    """process=True on Linux: a flush period's batch is copied into the shared buffer (a memfd)
    and the pipe carries only a SHARED frame; a batch larger than the buffer goes inline. Either
    way the file holds every message in order, as the synchronous writer's does."""
    if not hasattr(os, "memfd_create"):
        pytest.skip("no memfd_create: every batch goes inline")
    from escort_sim.ros import mcap_sink_client as C
    from escort_sim.ros.mcap_reader import open_recording
    from escort_sim.ros.recorder import McapRecorder
    from sensor_msgs.msg import LaserScan

    from escort_msgs_py import convert, qos, topics

    monkeypatch.setattr(C, "SHARED_SIZE", 64 * 1024)
    topic = topics.escort_topic(0, topics.SCAN_OBSTACLES)
    sync = McapRecorder(str(tmp_path / "sync.mcap"))
    rec = McapRecorder(str(tmp_path / "proc.mcap"), process=True)
    assert rec._sink.shared_size == 64 * 1024
    shared = []
    real = rec._sink.send_shared
    monkeypatch.setattr(rec._sink, "send_shared", lambda payload, then, on_block=None:
                        shared.append(len(payload)) or real(payload, then, on_block))
    for r in (sync, rec):
        r.register(topic, LaserScan, qos.SCAN_QOS)
    t = 0
    for batch in (3, 5, 40, 2, 60, 1):  # scans of ~2.1 KB: 40 and 60 do not fit in 64 KiB
        for _ in range(batch):
            t += 200_000_000
            msg = convert.make_scan(np.full(512, 1.0 + t % 7, np.float32), convert.stamp_from_nanoseconds(t),
                                    "escort_0/base_link")
            for r in (sync, rec):
                r.write(topic, msg, t)
        rec.flush(wait=batch % 2 == 0)
    assert len(shared) == 4 and max(shared) <= 64 * 1024 and rec.n_flushes >= 5
    sync.close()
    rec.close()
    a, b = open_recording(sync.path), open_recording(rec.path)
    assert a.message_count == b.message_count == 111
    assert [(lt, list(m.ranges)) for _t, m, lt, _p in a.iter_decoded()] == \
        [(lt, list(m.ranges)) for _t, m, lt, _p in b.iter_decoded()]


def test_the_writer_process_refuses_a_shared_frame_it_cannot_read(tmp_path):
    """A SHARED frame without a shared buffer, or longer than it: exit 1 with the reason on
    stderr, and the file keeps what came before."""
    from escort_sim.ros import mcap_sink as S

    head = {"profile": "ros2", "library": "test", "compression": "ZSTD", "chunk_size": 4096, "metadata": {}}
    rest = [S.json_frame(S.SCHEMA, {"id": 1, "name": "std_msgs/msg/String", "encoding": "ros2msg",
                                    "data": "string data"}),
            S.json_frame(S.CHANNEL, {"id": 1, "topic": "/s", "message_encoding": "cdr", "schema_id": 1,
                                     "metadata": {}}),
            S.messages_frame([(1, 5, b"\x00\x01\x00\x00\x02\x00\x00\x00a\x00", 5, 1)])]
    for name, shared, n, want in (("none", False, 10, b"holds 0"), ("long", True, 5000, b"5000 bytes")):
        path = tmp_path / f"{name}.mcap"
        path.write_bytes(b"")
        fds, start = (), dict(head)
        if shared:
            fd = os.memfd_create("test-shared") if hasattr(os, "memfd_create") else None
            if fd is None:
                continue
            os.ftruncate(fd, 4096)
            fds, start["shared"] = (fd,), {"fd": fd, "size": 4096}
        stream = b"".join([S.json_frame(S.START, start), *rest, S.frame(S.SHARED, S.SHARED_REF.pack(n))])
        proc = subprocess.run([sys.executable, S.__file__, str(path)], input=stream, capture_output=True,
                              timeout=60, pass_fds=fds)
        for fd in fds:
            os.close(fd)
        assert proc.returncode == 1 and b"SHARED frame" in proc.stderr and want in proc.stderr, proc.stderr
        fh, reader = _reader(str(path))
        with fh:
            assert [m.log_time for _s, _c, m in reader.iter_messages()] == [5]
