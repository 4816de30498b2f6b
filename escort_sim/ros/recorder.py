"""Lossless MCAP recorder in rosbag2's layout (used by ``escort-sim record:=PATH`` and
``escort-record``).

Layout (what ``ros2 bag record -s mcap`` writes, minus the optional ``rosbag2`` metadata
record): profile ``ros2``; one schema per type, encoding ``ros2msg`` with the full ``.msg`` text
and its dependencies; message encoding ``cdr`` (``rclpy.serialization.serialize_message``);
channel metadata ``offered_qos_profiles`` (rosbag2 YAML) and ``topic_type_hash`` (RIHS01).
Chunked and compressed (zstd or lz4). :meth:`McapRecorder.maybe_flush` closes the current chunk
and flushes the file once ``flush_period_ns`` of (sim) time has passed, so a SIGKILL loses at
most that much; ``escort-replay recover`` salvages such a file.

``threaded=True`` (the simulator's recorder): calls only check, count and collect the bytes (no
copy: they are the published ``bytes``); :meth:`McapRecorder.commit` hands the collected batch to
a writer thread in one queue item, and the thread adds the messages to the MCAP writer,
compresses and flushes while the simulator waits for its escorts' answers. The queue is bounded
(``queue_size`` batches): when it is full the caller waits -- nothing is dropped -- and
``on_full(queued)`` reports it (the simulator logs a warning and counts it in its summary). A
flush is a marker in the queue that carries the batch written since the last commit (one item,
one wake-up of the thread; the simulator hands its messages over only so, once per flush period,
which costs fewer hand-overs than a commit a step), and every later
:meth:`McapRecorder.maybe_flush` call first waits until that marker has reached the disk (normally
long done): a SIGKILL loses at most ``flush_period_ns`` plus the time between two
``maybe_flush`` calls. The simulator calls it once a step with a period of 1 s minus one step
(``world.dt``), so it loses at most 1 s of sim time, as without the thread. A failure of the
writer thread (disk full, ...) is raised by the next call.

``process=True`` (the simulator's recorder): the MCAP work itself (records, indexes,
compression) runs in a child process, :mod:`escort_sim.ros.mcap_sink`, fed through a pipe (its
parent's end: :class:`escort_sim.ros.mcap_sink_client.SinkProcess`), and there is no writer
thread: the calls collect the bytes as above, and :meth:`McapRecorder.commit` and
:meth:`McapRecorder.flush` frame the batch and write it to the pipe from the caller's thread (the
write releases the GIL; the pipe, grown to 1 MiB, holds about ten flush periods of a 3-escort
run; on Linux a flush's batch goes through a shared buffer instead, the pipe carrying a small
SHARED frame, :mod:`escort_sim.ros.mcap_sink`). The pipe is the queue: a hand-over that finds it full is counted in ``queue_full``, reported
to ``on_full`` and waits -- nothing is dropped. A flush writes the batch and a FLUSH frame in one
write; the child answers once its chunk is written and the file flushed, and the next
:meth:`McapRecorder.maybe_flush` reads the answer (a wait there counts in ``flush_wait_s``), so
the crash bound is the threaded one. The child runs in its own session (a Ctrl-C or a group
signal meant for the simulator does not cut the file short) and finishes the file when its
input ends, so a SIGKILLed simulator leaves a complete recording of everything that reached the
pipe; if the child is killed too, the file is the same as the threaded recorder's (flushed
chunks, ``escort-replay recover``). A failure of the child (disk full, killed) is raised by the
call that meets it, or the next one.

Extra recorder-only channel: :data:`COMMAND_LOG_TOPIC` (std_msgs/String, one JSON object per
received command: ``{"escort", "step", "recv_time_ns", "vx", "vy", "status"}``).
Metadata records: ``escort_config`` (dotted config keys -> str) and ``escort_versions``
(:mod:`escort_sim.ros.mcap_metadata`).
"""

from __future__ import annotations

import os
import queue
import threading
import time
from typing import Any, Mapping

import numpy as np

from escort_msgs_py.ros_env import ensure_ros_environment
from escort_msgs_py.wire import string_cdr
from escort_sim.ros.mcap_layout import (COMMAND_LOG_TOPIC, META_VERSIONS, MESSAGE_ENCODING, PROFILE, SCHEMA_ENCODING,
                                        command_json)
from escort_sim.ros.mcap_metadata import config_metadata, versions_metadata
from escort_sim.ros.mcap_qos import qos_to_yaml
from escort_sim.ros.mcap_sink import FLUSH, MESSAGES, Framed, messages_frame, messages_payload
from escort_sim.ros.mcap_sink import frame as sink_frame
from escort_sim.ros.mcap_sink_client import SinkDied, SinkProcess, channel_frame, schema_frame
from escort_sim.ros.mcap_types import schema_text, type_hash, type_name_of

__all__ = ["McapRecorder", "COMMAND_LOG_TOPIC", "config_metadata", "versions_metadata",
           "RecorderError"]

BATCH_MAX = 1024
"""Items (rows or framed steps) batched before a commit hands them on, whatever the flush period."""

_COMPRESSION = {"zstd": "ZSTD", "lz4": "LZ4", "none": "NONE", "": "NONE"}


class RecorderError(RuntimeError):
    """Misuse of the recorder (unregistered topic, write after close, bad option)."""


class McapRecorder:
    """Write ROS 2 messages to an MCAP file in rosbag2's layout.

    ``metadata`` maps record names to ``{key: str}``; ``escort_versions`` is added if absent.
    Times are nanoseconds (the simulator passes sim time). Thread-safe (one lock).
    ``threaded``, ``queue_size``, ``on_full``: see the module docstring.
    """

    def __init__(self, path: str, *, metadata: Mapping[str, Mapping[str, Any]] | None = None,
                 flush_period_ns: int = 1_000_000_000, compression: str = "zstd",
                 chunk_size: int = 1 << 20, threaded: bool = False, queue_size: int = 256,
                 on_full: Any = None, process: bool = False) -> None:
        ensure_ros_environment()
        from mcap.writer import CompressionType, Writer
        from rclpy.serialization import serialize_message

        threaded = threaded and not process  # the writer process is fed from the caller's thread

        key = _COMPRESSION.get(str(compression).lower())
        if key is None:
            raise RecorderError(f"compression={compression!r} is invalid: expected zstd, lz4 or none")
        if flush_period_ns <= 0:
            raise RecorderError(f"flush_period_ns={flush_period_ns!r} is invalid: expected > 0")
        if threaded and int(queue_size) < 1:
            raise RecorderError(f"queue_size={queue_size!r} is invalid: expected >= 1")
        self.path = str(path)
        self._serialize = serialize_message
        self._lock = threading.Lock()
        self._handover = threading.Lock()
        """Held while a batch is taken and handed on (taken before ``_lock``): batches reach the
        writer in the order they were taken, whatever thread commits or flushes."""
        parent = os.path.dirname(os.path.abspath(self.path))
        if not os.path.isdir(parent):
            raise RecorderError(f"cannot record to {self.path!r}: directory {parent!r} does not exist")
        try:
            self._fh = open(self.path, "wb")
        except OSError as exc:
            raise RecorderError(f"cannot record to {self.path!r}: {exc.strerror or exc}") from exc
        self._sink: SinkProcess | None = None
        self._writer = None
        if process:
            self._fh.close()  # created (a bad path fails here); the child writes it
        else:
            self._writer = Writer(self._fh, chunk_size=int(chunk_size),
                                  compression=getattr(CompressionType, key))
            self._writer.start(profile=PROFILE, library="escort_sim.ros.recorder (mcap-python)")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, tuple[int, str]] = {}  # topic -> (channel id, type name)
        self._seq = np.zeros(64, np.int64)
        """Each channel's last sequence number (= its message count), by channel id (int64, so
        that :func:`escort_sim.wire_kernels.frame_step` numbers the messages it frames)."""
        self._now_ns = 0  # latest log time written (the recording's clock)
        self.flush_period_ns = int(flush_period_ns)
        self._last_flush_ns: int | None = None
        self._closed = False
        self._closing = False
        self.bytes_flushed = 0
        self.n_flushes = 0
        records: dict[str, dict[str, str]] = {}
        for name, data in (metadata or {}).items():
            records[str(name)] = {str(k): str(v) for k, v in data.items()}
        if META_VERSIONS not in records:
            records[META_VERSIONS] = versions_metadata()
        if process:
            self._start_sink(records, key, int(chunk_size))
        else:
            for name, data in records.items():
                self._writer.add_metadata(name, data)
            # make the header and metadata durable right away
            self._fh.flush()
        self.queue_full = 0
        """How many times a hand-over found the writer thread's queue (the writer process's pipe) full and waited."""
        self.queue_wait_s = 0.0
        """Total time writes waited for room in the queue."""
        self.flush_wait_s = 0.0
        """Total time :meth:`maybe_flush` and :meth:`flush` waited for the previous flush to reach
        the disk (normally nothing: it is done a step later)."""
        self._on_full = on_full
        self._queue: queue.Queue | None = None
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self._pending_marker: threading.Event | None = None
        self._flush_pending = False  # the writer process: a FLUSH sent, its answer not yet read
        self._batch: list[tuple] = []
        if threaded:
            self._queue = queue.Queue(maxsize=int(queue_size))
            self._thread = threading.Thread(target=self._drain, name="mcap-writer", daemon=True)
            self._thread.start()

    # ------------------------------------------------------------------ the writer process
    def _start_sink(self, records: dict, compression: str, chunk_size: int) -> None:
        """Start :mod:`escort_sim.ros.mcap_sink` on the file (:class:`SinkProcess`)."""
        try:
            self._sink = SinkProcess(self.path, {
                "profile": PROFILE, "library": "escort_sim.ros.recorder (mcap-python, writer process)",
                "compression": compression, "chunk_size": chunk_size, "metadata": records})
        except SinkDied as exc:
            raise RecorderError(str(exc)) from None

    # ------------------------------------------------------------------ the writer thread
    def _drain(self) -> None:
        q = self._queue
        while True:
            item = q.get()
            try:
                if item is None:
                    return
                if self._error is not None:  # keep draining so no caller blocks; they get the error
                    if item[0] == "f":
                        item[1].set()
                    continue
                if item[0] == "b":
                    self._add_batch(item[1])
                else:  # a flush marker, with the batch written since the last commit
                    self._flush_now(item[2])
                    item[1].set()
            except BaseException as exc:  # noqa: BLE001 - reported to the next caller
                self._error = exc
                if item is not None and item[0] == "f":
                    item[1].set()
            finally:
                q.task_done()

    def _put(self, item: tuple) -> None:
        self._raise_writer_error()
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            self.queue_full += 1
            if self._on_full is not None:
                self._on_full(self._queue.qsize())
            t0 = time.monotonic()
            self._queue.put(item)
            self.queue_wait_s += time.monotonic() - t0

    # ------------------------------------------------------------------ channels
    def register(self, topic: str, msg_type_class: type, qos_profile: Any = None,
                 *, qos_profiles: list[Any] | None = None) -> int:
        """Declare ``topic`` with its message class and offered QoS (one profile, or several in
        ``qos_profiles`` for several publishers). Re-registering the same type is a no-op."""
        type_name = type_name_of(msg_type_class)
        with self._handover:  # the writer process gets the pending batch, then the registration
            return self._register(topic, type_name, qos_profile, qos_profiles)

    def _register(self, topic: str, type_name: str, qos_profile: Any, qos_profiles: list[Any] | None) -> int:
        with self._lock:
            self._check_open()
            if topic in self._channels:
                cid, tname = self._channels[topic]
                if tname != type_name:
                    raise RecorderError(f"topic {topic} is already registered with type {tname}, "
                                        f"not {type_name}")
                return cid
            frames = []
            sid = self._schemas.get(type_name)
            if sid is None:
                if self._sink is None:
                    sid = self._writer.register_schema(name=type_name, encoding=SCHEMA_ENCODING,
                                                       data=schema_text(type_name).encode("utf-8"))
                else:  # mcap's ids: registration order from 1 (the child checks)
                    sid = len(self._schemas) + 1
                    frames.append(schema_frame(sid, type_name, SCHEMA_ENCODING, schema_text(type_name)))
                self._schemas[type_name] = sid
            profiles = list(qos_profiles) if qos_profiles else ([qos_profile] if qos_profile else [])
            meta = {"offered_qos_profiles": qos_to_yaml(profiles)}
            th = type_hash(type_name)
            if th:
                meta["topic_type_hash"] = th
            if self._sink is None:
                cid = self._writer.register_channel(topic=topic, message_encoding=MESSAGE_ENCODING,
                                                    schema_id=sid, metadata=meta)
            else:
                cid = len(self._channels) + 1
                frames.append(channel_frame(cid, topic, MESSAGE_ENCODING, sid, meta))
                # in order with the messages: what was written before goes first
                batch, self._batch = self._batch, []
            self._channels[topic] = (cid, type_name)
            if cid >= len(self._seq):
                self._seq = np.concatenate([self._seq, np.zeros(len(self._seq), np.int64)])
        if self._sink is not None:
            if batch:
                self._send(messages_frame(batch))
            self._send(b"".join(frames))
        return cid

    def is_registered(self, topic: str) -> bool:
        return topic in self._channels

    @property
    def counts(self) -> dict[str, int]:
        """Messages written per topic so far."""
        return {topic: int(self._seq[cid]) for topic, (cid, _type) in self._channels.items()}

    def channel_id(self, topic: str) -> int:
        """``topic``'s channel id (registered)."""
        try:
            return self._channels[topic][0]
        except KeyError:
            raise RecorderError(f"topic {topic!r} is not registered with the recorder") from None

    @property
    def takes_framed(self) -> bool:
        """Whether :meth:`write_framed` is worth it: the writer process takes a batch's payload
        as it is (the synchronous and threaded writers would unpack it again)."""
        return self._sink is not None

    # ------------------------------------------------------------------ writing
    def write(self, topic: str, msg: Any, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """Serialize ``msg`` (CDR) and append it to ``topic``'s channel."""
        self.write_serialized(topic, self._serialize(msg), log_time_ns, publish_time_ns)

    def write_serialized(self, topic: str, data: bytes, log_time_ns: int,
                         publish_time_ns: int | None = None) -> None:
        """Append already-serialized CDR bytes (e.g. from a raw subscription). ``data`` must
        not change afterwards (``bytes`` cannot)."""
        t = int(log_time_ns)
        self._append([(topic, data)], t, t if publish_time_ns is None else int(publish_time_ns))

    def write_many(self, items: list[tuple[str, bytes]], log_time_ns: int) -> None:
        """:meth:`write_serialized` for several ``(topic, data)`` at one log time (a simulator
        step): one lock hold and one set of checks instead of one per message."""
        t = int(log_time_ns)
        self._append(items, t, t)

    def _append(self, items: list[tuple[str, bytes]], t: int, pub_t: int) -> None:
        """The writes' one path: all or nothing (an unregistered topic refuses the whole call
        before any sequence number is used), then to the writer or the pending batch."""
        with self._lock:
            self._check_open()
            self._raise_writer_error()
            channels, seqs = self._channels, self._seq
            try:
                cids = [channels[topic][0] for topic, _ in items]
            except KeyError as exc:
                raise RecorderError(f"topic {exc.args[0]!r} is not registered with the recorder "
                                    f"(call register(topic, type, qos) first)") from None
            rows = []
            for cid, (_topic, data) in zip(cids, items):
                seqs[cid] += 1
                rows.append((cid, t, data, pub_t, int(seqs[cid]) & 0xFFFFFFFF))
            if t > self._now_ns:
                self._now_ns = t
            if self._queue is None and self._sink is None:  # the synchronous writer
                for cid, _, data, _, seq in rows:
                    self._writer.add_message(channel_id=cid, log_time=t, data=data, publish_time=pub_t,
                                             sequence=seq)
                return
            self._batch.extend(rows)
            full = len(self._batch) >= BATCH_MAX
        if full:
            self.commit()

    def write_framed(self, make, log_time_ns: int) -> bool:
        """Append messages framed by ``make(seqs)``, all at ``log_time_ns``: ``make`` gets the
        sequence counters by channel id (int64; it takes each message's number from them and
        stores it: ``escort_sim.wire_kernels.frame_step``) and returns a :class:`Framed` of
        registered channels' messages, or None to write nothing. Called under the recorder's
        lock, so the numbering is the one the messages are written in. The writer process only
        (:attr:`takes_framed`). Returns whether anything was written."""
        if self._sink is None:
            raise RecorderError("write_framed needs the writer process (process=True)")
        t = int(log_time_ns)
        with self._lock:
            self._check_open()
            self._raise_writer_error()
            framed = make(self._seq)
            if framed is None:
                return False
            if t > self._now_ns:
                self._now_ns = t
            self._batch.append(framed)
            full = len(self._batch) >= BATCH_MAX
        if full:
            self.commit()
        return True

    def commit(self) -> None:
        """Hand the messages written since the last commit on: to the writer thread (one queue
        item) or to the writer process (one frame). A no-op for the synchronous recorder."""
        if self._queue is None and self._sink is None:
            return
        with self._handover:
            with self._lock:
                batch, self._batch = self._batch, []
            if batch:
                if self._sink is not None:
                    self._send(messages_frame(batch))
                else:
                    self._put(("b", batch))

    def _send(self, data: bytes, *, then: bytes | None = None) -> None:
        """The writer process: ``data`` (whole frames) to its pipe, from the caller's thread (the
        write releases the GIL); with ``then``, ``data`` is a MESSAGES payload that goes through
        the shared buffer, followed by the frames ``then``. A pipe without room is the full
        queue: counted in :attr:`queue_full`, reported to ``on_full`` with the bytes still
        unread, and waited for."""
        self._raise_writer_error()
        try:
            if then is None:
                waited = self._sink.send(data, on_block=self._on_full)
            else:
                waited = self._sink.send_shared(data, then, on_block=self._on_full)
        except SinkDied as exc:
            self._error = exc
            self._raise_writer_error()
        if waited:
            self.queue_full += 1
            self.queue_wait_s += waited

    def _add_batch(self, batch: list[tuple]) -> None:
        """The writer thread: one step's messages under one lock hold (handing the GIL over
        after every message cost the lockstep more than the batch's ~0.3 ms)."""
        with self._lock:
            for cid, t, data, pub_t, seq in batch:
                self._writer.add_message(channel_id=cid, log_time=t, data=data, publish_time=pub_t, sequence=seq)

    def record_command(self, escort_id: int, step_applied: int, recv_time_ns: int, vx: float,
                       vy: float, status: str) -> None:
        """Log one received command on :data:`COMMAND_LOG_TOPIC`.

        The JSON keeps ``recv_time_ns`` as given (any clock, e.g. wall time); the message's log
        time is the recording's current time (the latest log time written so far, i.e. the sim
        time of the last published step), so playback timing and the file's duration stay in
        one time base."""
        if COMMAND_LOG_TOPIC not in self._channels:
            from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
            from std_msgs.msg import String

            self.register(COMMAND_LOG_TOPIC, String,
                          QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=0,
                                     reliability=ReliabilityPolicy.RELIABLE,
                                     durability=DurabilityPolicy.VOLATILE))
        self.write_serialized(COMMAND_LOG_TOPIC, string_cdr(command_json(escort_id, step_applied, recv_time_ns,
                                                                         vx, vy, status)), self._now_ns)

    @property
    def now_ns(self) -> int:
        """The latest log time written so far."""
        return self._now_ns

    # ------------------------------------------------------------------ durability
    def maybe_flush(self, now_ns: int) -> bool:
        """Flush (close the chunk, write it, flush the file) if ``flush_period_ns`` has passed
        since the last flush (or time went backwards). Returns True if it flushed."""
        now = int(now_ns)
        with self._handover:
            self._previous_flush_done()  # the previous flush is on disk before we go on
        last = self._last_flush_ns
        if last is None:
            self._last_flush_ns = now
            return False
        if now - last < self.flush_period_ns and now >= last:
            return False
        self.flush(wait=False)
        self._last_flush_ns = now
        return True

    def flush(self, wait: bool = True) -> None:
        """Finish the current chunk and push everything to the OS (survives a SIGKILL).
        Threaded: queue a flush marker after the messages written so far (after waiting for the
        previous one); ``wait`` waits for this one too, else the next :meth:`maybe_flush` does."""
        if self._queue is None and self._sink is None:
            self._flush_now()
            return
        if self._closed or self._closing:
            return
        with self._handover:
            with self._lock:
                batch, self._batch = self._batch, []
            self._previous_flush_done()
            if self._sink is not None:  # the batch and FLUSH in one write; the child answers when on disk
                flush = sink_frame(FLUSH, b"")
                payload = messages_payload(batch) if batch else b""
                if payload and len(payload) <= self._sink.shared_size:
                    # through the shared buffer: the previous flush is answered (just above),
                    # so the child is done with it (mcap_sink, "The shared buffer")
                    self._send(payload, then=flush)
                else:  # inline: the payload built above, framed
                    self._send(sink_frame(MESSAGES, payload, flush) if payload else flush)
                self._flush_pending = True
                if wait:
                    self._previous_flush_done()
                return
            done = threading.Event()
            self._pending_marker = done
            self._put(("f", done, batch))  # the batch so far and the marker: one hand-over, one wake-up
            if wait:
                done.wait()
                self._pending_marker = None
        self._raise_writer_error()

    def _previous_flush_done(self) -> None:
        """Wait until the last flush is on disk (the writer thread's marker, or the writer
        process's answer), counting any wait in :attr:`flush_wait_s`; raise a writer failure."""
        if self._pending_marker is not None:
            if not self._pending_marker.is_set():
                t0 = time.monotonic()
                self._pending_marker.wait()
                self.flush_wait_s += time.monotonic() - t0
            self._pending_marker = None
        elif self._flush_pending:
            self._flush_pending = False
            ready = self._sink.reply_ready()
            t0 = time.monotonic()
            try:
                self.bytes_flushed = self._sink.flush_reply()
            except SinkDied as exc:
                self._error = exc
            if not ready:
                self.flush_wait_s += time.monotonic() - t0
            if self._error is None:
                self.n_flushes += 1
        self._raise_writer_error()

    def _raise_writer_error(self) -> None:
        if self._error is not None:
            who = "process" if self._sink is not None else "thread"
            raise RecorderError(f"the MCAP writer {who} for {self.path!r} failed: {self._error!r}")

    def _flush_now(self, batch: list | None = None) -> None:
        """Write ``batch`` (the writer thread's flush item), finish the chunk, flush the file."""
        if batch:
            self._add_batch(batch)
        with self._lock:
            if self._closed:
                return
            self._writer.flush()  # finalizes the chunk in progress, flushes the stream
            self.n_flushes += 1
            self.bytes_flushed = self._fh.tell()

    def close(self) -> None:
        """Write everything still queued, then the summary and footer, and close the file;
        idempotent. Raises RecorderError if the writer thread had failed."""
        with self._lock:
            if self._closed or self._closing:
                return
            self._closing = True  # no write is accepted from here on
        if self._thread is not None and self._thread.is_alive():
            with self._lock:
                batch, self._batch = self._batch, []
            if batch:
                self._queue.put(("b", batch))
            self._queue.put(None)
            self._thread.join()
        elif self._sink is not None:  # what is not yet handed over, and the last flush's answer
            with self._handover:
                with self._lock:
                    batch, self._batch = self._batch, []
                try:
                    if batch:
                        self._send(messages_frame(batch))
                    self._previous_flush_done()
                except RecorderError:
                    pass  # kept in self._error: raised below, after the child is released
        with self._lock:
            self._closed = True
            if self._sink is not None:
                self._close_sink()
            else:
                try:
                    self._writer.finish()
                finally:
                    self._fh.close()
        self._raise_writer_error()

    def _close_sink(self) -> None:
        """CLOSE to the writer process, its answer, its exit (errors go to the next raise)."""
        try:
            if self._error is None:
                self.bytes_flushed = self._sink.close()
        except SinkDied as exc:
            self._error = exc
        finally:
            failure = self._sink.release()
            if failure is not None and self._error is None:
                self._error = RuntimeError(failure)

    @property
    def closed(self) -> bool:
        return self._closed

    def _check_open(self) -> None:
        if self._closed or self._closing:
            raise RecorderError(f"recorder for {self.path!r} is closed")

    def __enter__(self) -> "McapRecorder":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __del__(self) -> None:  # best effort: an abandoned recorder still gets a footer
        try:
            if not self._closed:
                self.close()
        except Exception:
            pass
