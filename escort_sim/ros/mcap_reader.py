"""Reading escort recordings: :func:`open_recording` validates a file (MCAP magic, summary,
``ros2`` profile, escort topics) and raises :class:`RecordingError` with a clear message;
:class:`Recording` iterates raw or decoded messages; :func:`recorded_states` turns the pose
topics into the plain samples the numpy-only :mod:`escort_sim.timeline` rebuilds episodes
from; :func:`recording_config` is the recording's :class:`~escort_sim.config.SimConfig`."""

from __future__ import annotations

import dataclasses
import json
import os
from typing import Any, Iterable, Iterator

from escort_sim.ros.mcap_layout import (COMMAND_LOG_TOPIC, MCAP_MAGIC, MESSAGE_ENCODING, META_CONFIG,
                                        PROFILE, RecordingError)
from escort_sim.ros.mcap_types import message_class


@dataclasses.dataclass
class ChannelInfo:
    id: int
    topic: str
    type_name: str
    message_encoding: str
    metadata: dict[str, str]
    count: int = 0


@dataclasses.dataclass
class Recording:
    """A validated, complete escort recording (summary present)."""

    path: str
    profile: str
    library: str
    channels: dict[int, ChannelInfo]
    metadata: dict[str, dict[str, str]]
    message_count: int
    start_ns: int
    end_ns: int

    @property
    def topics(self) -> dict[str, ChannelInfo]:
        return {c.topic: c for c in self.channels.values()}

    @property
    def config(self) -> dict[str, str]:
        return self.metadata.get(META_CONFIG, {})

    def iter_raw(self, topics: Iterable[str] | None = None, *, log_time_order: bool = True,
                 start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[tuple[ChannelInfo, Any]]:
        """(channel, mcap Message) pairs; ``topics`` filters, ``[start_ns, end_ns]`` (inclusive)
        bounds the log time. ``log_time_order=False`` gives file (= write) order. Raises
        RecordingError if the data section turns out to be corrupt."""
        from mcap.reader import make_reader

        wanted = set(topics) if topics is not None else None
        if wanted is not None and not (wanted & set(self.topics)):
            return
        try:
            with open(self.path, "rb") as fh:
                reader = make_reader(fh, validate_crcs=True)
                for _schema, channel, message in reader.iter_messages(
                        topics=list(wanted) if wanted is not None else None,
                        starting_at=start_ns, ending_at=end_ns,
                        log_time_order=log_time_order):
                    yield self.channels[channel.id], message
        except RecordingError:
            raise
        except Exception as exc:
            raise RecordingError(f"{self.path!r}: corrupt data ({type(exc).__name__}: {exc}); "
                                 f"try `escort-replay recover`") from exc

    def iter_decoded(self, topics: Iterable[str] | None = None, *, log_time_order: bool = True,
                     start_ns: int | None = None,
                     end_ns: int | None = None) -> Iterator[tuple[str, Any, int, int]]:
        """(topic, decoded message, log_time_ns, publish_time_ns)."""
        from rclpy.serialization import deserialize_message

        classes: dict[int, type] = {}
        for ch, m in self.iter_raw(topics, log_time_order=log_time_order, start_ns=start_ns,
                                   end_ns=end_ns):
            cls = classes.get(ch.id)
            if cls is None:
                cls = classes[ch.id] = message_class(ch.type_name)
            try:
                msg = deserialize_message(m.data, cls)
            except Exception as exc:
                raise RecordingError(f"{self.path!r}: message on {ch.topic} at {m.log_time} ns "
                                     f"does not decode as {ch.type_name} ({exc})") from exc
            yield ch.topic, msg, m.log_time, m.publish_time


def open_recording(path: str, *, require_escort: bool = True) -> Recording:
    """Validate ``path`` and read its summary. Raises :class:`RecordingError` for a missing,
    empty, non-MCAP, torn, non-``ros2`` or (with ``require_escort``) foreign file."""
    from mcap.reader import make_reader

    if not os.path.exists(path):
        raise RecordingError(f"{path!r} does not exist")
    if os.path.isdir(path):
        raise RecordingError(f"{path!r} is a directory; give the .mcap file inside it")
    try:
        size = os.path.getsize(path)
        with open(path, "rb") as fh:
            head = fh.read(8)
            fh.seek(max(0, size - 8))
            tail = fh.read(8)
    except OSError as exc:
        raise RecordingError(f"cannot read {path!r}: {exc.strerror or exc}") from None
    if size == 0:
        raise RecordingError(f"{path!r} is empty (0 bytes): not an MCAP recording")
    if head != MCAP_MAGIC:
        raise RecordingError(f"{path!r} is not an MCAP file (bad magic bytes)")
    if size < 16 or tail != MCAP_MAGIC:
        raise RecordingError(f"{path!r} is truncated or torn (no MCAP footer: the writer was killed "
                             f"or the copy is incomplete); salvage it with "
                             f"`escort-replay recover {path} FIXED.mcap`")
    try:
        with open(path, "rb") as fh:
            reader = make_reader(fh)
            header = reader.get_header()
            summary = reader.get_summary()
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    except Exception as exc:
        raise RecordingError(f"{path!r} is a corrupt MCAP file ({type(exc).__name__}: {exc}); "
                             f"try `escort-replay recover {path} FIXED.mcap`") from exc
    if summary is None:
        raise RecordingError(f"{path!r} has no MCAP summary section; "
                             f"try `escort-replay recover {path} FIXED.mcap`")
    if header.profile != PROFILE:
        raise RecordingError(f"{path!r} is an MCAP file with profile {header.profile!r}, not a "
                             f"ROS 2 ('ros2') recording")
    channels: dict[int, ChannelInfo] = {}
    counts = summary.statistics.channel_message_counts if summary.statistics else {}
    for cid, ch in summary.channels.items():
        schema = summary.schemas.get(ch.schema_id)
        channels[cid] = ChannelInfo(id=cid, topic=ch.topic,
                                    type_name=schema.name if schema else "",
                                    message_encoding=ch.message_encoding,
                                    metadata=dict(ch.metadata), count=int(counts.get(cid, 0)))
    stats = summary.statistics
    rec = Recording(path=path, profile=header.profile, library=header.library, channels=channels,
                    metadata=metadata,
                    message_count=int(stats.message_count) if stats else 0,
                    start_ns=int(stats.message_start_time) if stats else 0,
                    end_ns=int(stats.message_end_time) if stats else 0)
    if require_escort:
        check_escort(rec)
    return rec


def check_escort(rec: Recording) -> None:
    """Raise RecordingError unless ``rec`` looks like an escort recording: it has the
    ``escort_config`` metadata or at least one of the project's topics (escort-record files)."""
    from escort_msgs_py import topics as T

    topics = set(rec.topics)
    ours = {t for t in topics if T.topic_type(t) is not None or t == COMMAND_LOG_TOPIC}
    if META_CONFIG not in rec.metadata and not ours:
        raise RecordingError(
            f"{rec.path!r} is a ROS 2 MCAP file but not an escort recording (no "
            f"{META_CONFIG!r} metadata and none of the escort topics such as {T.PAYLOAD_ODOM}; "
            f"it has {len(topics)} topic(s)"
            f"{': ' + ', '.join(sorted(topics)[:5]) if topics else ''})")
    for ch in rec.channels.values():
        if ch.message_encoding != MESSAGE_ENCODING:
            raise RecordingError(f"{rec.path!r}: channel {ch.topic} has message encoding "
                                 f"{ch.message_encoding!r}; only 'cdr' (ROS 2) is supported")


def json_events(rec: Recording) -> list[tuple[int, dict[str, Any]]]:
    """(log_time_ns, event dict) for every parseable event on the events topic, in log order."""
    from escort_msgs_py import topics as T

    out = []
    topic = T.EVENTS
    if topic not in rec.topics:
        return out
    for _t, msg, log_ns, _p in rec.iter_decoded([topic]):
        try:
            ev = json.loads(msg.data)
        except ValueError:
            continue
        if isinstance(ev, dict):
            out.append((log_ns, ev))
    return out


# --------------------------------------------------------------------------- states and config

def stamp_ns(msg: Any, fallback: int) -> int:
    """``msg.header.stamp`` in ns (0 is a valid stamp: the sim's first step), or ``fallback``
    when the message has no header."""
    header = getattr(msg, "header", None)
    if header is None:
        return fallback
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _xy(pose: Any) -> tuple[float, float]:
    return float(pose.position.x), float(pose.position.y)


def recorded_states(rec: Recording) -> Any:
    """The payload, obstacle and escort poses and the events of ``rec`` as plain samples
    (:class:`escort_sim.timeline.RecordedStates`), in log order."""
    import numpy as np

    from escort_msgs_py import topics as T
    from escort_sim.timeline import EventSample, ObstacleSample, PoseSample, RecordedStates

    escort_odom: dict[str, int] = {}
    for topic in rec.topics:
        parsed = T.parse_escort_topic(topic)
        if parsed is not None and parsed[1] == T.ODOM:
            escort_odom[topic] = parsed[0]
    out = RecordedStates(payload=[], obstacles=[], escorts=[], events=[],
                         escort_ids=sorted(set(escort_odom.values())))
    wanted = [T.PAYLOAD_ODOM, T.OBSTACLES, T.EVENTS, *escort_odom]
    for order, (topic, msg, log_ns, _pub) in enumerate(rec.iter_decoded(wanted, log_time_order=True), 1):
        if topic == T.EVENTS:
            try:
                ev = json.loads(msg.data)
            except ValueError:
                continue
            if isinstance(ev, dict):
                out.events.append(EventSample(log_ns, ev))
            continue
        t = stamp_ns(msg, log_ns)
        if topic == T.PAYLOAD_ODOM:
            out.payload.append(PoseSample(t, log_ns, order, _xy(msg.pose.pose)))
        elif topic == T.OBSTACLES:
            xy = np.array([_xy(p) for p in msg.poses], dtype=np.float64).reshape(-1, 2)
            out.obstacles.append(ObstacleSample(t, log_ns, xy))
        else:
            out.escorts.append(PoseSample(t, log_ns, order, _xy(msg.pose.pose), escort_odom[topic]))
    return out


def load_timeline(rec: Recording) -> Any:
    """:func:`escort_sim.timeline.build_timeline` of the recording's states."""
    from escort_sim.timeline import build_timeline

    return build_timeline(recorded_states(rec))


def recording_config(rec: Recording) -> Any:
    """The :class:`~escort_sim.config.SimConfig` the recording was made with: its
    ``escort_config`` metadata over the defaults (keys this version does not know are ignored:
    recordings of older versions). Raises RecordingError naming a key whose value is invalid."""
    from escort_sim.config import ConfigError, SimConfig, leaf_types, with_overrides

    leaves = leaf_types(SimConfig)
    known = {k: v for k, v in rec.config.items() if k in leaves}
    try:
        return with_overrides(SimConfig(), known)
    except ConfigError as exc:
        raise RecordingError(f"{rec.path!r}: the recorded {META_CONFIG!r} metadata is not a valid "
                             f"configuration: {exc}") from None
