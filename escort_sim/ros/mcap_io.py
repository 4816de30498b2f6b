"""MCAP helpers shared by the recorder, ``escort-record`` and ``escort-replay``.

* rosbag2-compatible layout pieces: the ``ros2msg`` schema text (the type's ``.msg`` text plus
  every dependency after an 80-``=`` delimiter and a ``MSG: pkg/Type`` line, exactly as
  rosbag2's ``LocalMessageDefinitionSource`` builds it), the ``offered_qos_profiles`` YAML
  (rosbag2's version-9 form) and the ``RIHS01`` type hash from the installed type description.
* Reading: :func:`open_recording` validates a file (MCAP magic, summary, ``ros2`` profile, escort
  topics) and raises :class:`RecordingError` with a clear message; :func:`scan_records` walks the
  records linearly and stops cleanly at a torn tail (used by ``recover`` and for diagnostics).

Only ``rclpy.serialization`` / message classes need ROS; nothing here creates a node.
"""

from __future__ import annotations

import dataclasses
import importlib
import io
import json
import os
import re
import struct
import sys
import zlib
from functools import lru_cache
from typing import Any, BinaryIO, Callable, Iterable, Iterator

MCAP_MAGIC = b"\x89MCAP0\r\n"
PROFILE = "ros2"
SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"
DELIMITER = "=" * 80

#: Topic of the recorder-only command log (std_msgs/String, one JSON object per received command).
COMMAND_LOG_TOPIC = "/escort_sim/command_log"

#: Metadata record names.
META_CONFIG = "escort_config"
META_VERSIONS = "escort_versions"


class RecordingError(Exception):
    """A file is not a usable escort recording (the message says why and what to do)."""


# --------------------------------------------------------------------------- types

def type_name_of(msg_class: type) -> str:
    """``sensor_msgs.msg.LaserScan`` class -> ``"sensor_msgs/msg/LaserScan"``."""
    module = msg_class.__module__.split(".")
    if len(module) < 2:
        raise ValueError(f"{msg_class!r} is not a ROS 2 message class")
    return f"{module[0]}/{module[1]}/{msg_class.__name__}"


def _split_type(name: str, package_context: str | None = None) -> tuple[str, str, str]:
    parts = name.split("/")
    if len(parts) == 1 and package_context:
        return package_context, "msg", parts[0]
    if len(parts) == 2:
        return parts[0], "msg", parts[1]
    if len(parts) == 3:
        return parts[0], parts[1], parts[2]
    raise ValueError(f"invalid ROS type name {name!r}")


@lru_cache(maxsize=None)
def message_class(type_name: str) -> type:
    """``"sensor_msgs/msg/LaserScan"`` (or ``sensor_msgs/LaserScan``) -> the message class."""
    pkg, ns, name = _split_type(type_name)
    try:
        module = importlib.import_module(f"{pkg}.{ns}")
        return getattr(module, name)
    except (ImportError, AttributeError) as exc:
        raise RecordingError(f"message type {type_name!r} is not installed in this Python "
                             f"environment ({exc})") from exc


@lru_cache(maxsize=None)
def _share_dir(package: str) -> str:
    try:
        from ament_index_python.packages import get_package_share_directory

        return get_package_share_directory(package)
    except Exception:
        for prefix in filter(None, os.environ.get("AMENT_PREFIX_PATH", sys.prefix).split(os.pathsep)):
            cand = os.path.join(prefix, "share", package)
            if os.path.isdir(cand):
                return cand
    raise FileNotFoundError(f"share directory of ROS package {package!r} not found")


def _msg_file(type_name: str, ext: str) -> str:
    pkg, ns, name = _split_type(type_name)
    return os.path.join(_share_dir(pkg), ns, name + ext)


_MSG_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_PRIMITIVES = frozenset({"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16",
                         "uint16", "int32", "uint32", "int64", "uint64", "string"})


def _msg_dependencies(text: str, package: str) -> list[str]:
    deps: set[str] = set()
    for match in _MSG_FIELD_TYPE.finditer(text):
        tp = match.group(1)
        if tp in _PRIMITIVES:
            continue
        deps.add(tp if "/" in tp else f"{package}/{tp}")
    return sorted(deps)  # std::set order, as rosbag2


@lru_cache(maxsize=None)
def schema_text(type_name: str) -> str:
    """Full ``ros2msg`` definition of ``type_name`` as rosbag2 writes it into MCAP schemas."""
    seen: set[str] = set()

    def load(name: str) -> tuple[str, str]:
        pkg, ns, tname = _split_type(name)
        path = os.path.join(_share_dir(pkg), ns, tname + ".msg")
        with open(path, encoding="utf-8") as fh:
            return fh.read(), pkg

    def rec(name: str, depth: int) -> str:
        if depth <= 0:
            raise RecursionError(f"definition of {type_name} nests too deeply")
        text, pkg = load(name)
        out = text
        for dep in _msg_dependencies(text, pkg):
            if dep not in seen:
                seen.add(dep)
                out += "\n" + DELIMITER + "\nMSG: " + dep + "\n" + rec(dep, depth - 1)
        return out

    return rec(type_name, 50)


@lru_cache(maxsize=None)
def type_hash(type_name: str) -> str | None:
    """The ``RIHS01_...`` hash of ``type_name`` from its installed type description (or None)."""
    try:
        with open(_msg_file(type_name, ".json"), encoding="utf-8") as fh:
            data = json.load(fh)
        pkg, ns, name = _split_type(type_name)
        full = f"{pkg}/{ns}/{name}"
        for entry in data.get("type_hashes", []):
            if entry.get("type_name") == full:
                return str(entry["hash_string"])
    except Exception:
        return None
    return None


# --------------------------------------------------------------------------- QoS <-> YAML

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


# --------------------------------------------------------------------------- linear reading

_OPCODE_NAMES = {0x01: "Header", 0x02: "Footer", 0x03: "Schema", 0x04: "Channel", 0x05: "Message",
                 0x06: "Chunk", 0x07: "MessageIndex", 0x08: "ChunkIndex", 0x09: "Attachment",
                 0x0A: "AttachmentIndex", 0x0B: "Statistics", 0x0C: "Metadata",
                 0x0D: "MetadataIndex", 0x0E: "SummaryOffset", 0x0F: "DataEnd"}

_MAX_RECORD = 4 * 2**30


@dataclasses.dataclass
class ScanResult:
    """What :func:`scan_records` found (filled while iterating)."""

    complete: bool = False        # footer and trailing magic present
    torn_at: int | None = None    # file offset of the first incomplete/corrupt record
    reason: str = ""
    n_records: int = 0
    file_size: int = 0


def _parse_record(opcode: int, body: bytes) -> Any:
    from mcap import records as R
    from mcap.data_stream import ReadDataStream

    stream = ReadDataStream(io.BytesIO(body))
    table: dict[int, Callable[[Any], Any]] = {
        0x01: R.Header.read, 0x02: R.Footer.read, 0x03: R.Schema.read, 0x04: R.Channel.read,
        0x06: R.Chunk.read, 0x07: R.MessageIndex.read, 0x08: R.ChunkIndex.read,
        0x09: R.Attachment.read, 0x0A: R.AttachmentIndex.read, 0x0B: R.Statistics.read,
        0x0C: R.Metadata.read, 0x0D: R.MetadataIndex.read, 0x0E: R.SummaryOffset.read,
        0x0F: R.DataEnd.read,
    }
    if opcode == 0x05:
        rec = R.Message.read(stream, len(body))
    elif opcode in table:
        rec = table[opcode](stream)
    else:
        return None  # unknown record types are skipped (the spec allows them)
    if stream.count > len(body):
        raise ValueError("record body shorter than its fields")
    return rec


def _chunk_records(chunk: Any) -> list[Any]:
    from mcap.stream_reader import breakup_chunk

    if chunk.compression not in ("", "zstd", "lz4"):
        raise ValueError(f"unsupported chunk compression {chunk.compression!r}")
    return breakup_chunk(chunk, validate_crc=True)


def scan_records(path: str, result: ScanResult | None = None, *,
                 expand_chunks: bool = True) -> Iterator[Any]:
    """Yield the records of ``path`` in file order, chunks expanded into their schema, channel and
    message records, stopping at the first record that is incomplete or corrupt (a torn tail:
    a record cut short, a chunk whose CRC or decompression fails). Never yields a partial
    record. Fills ``result`` (see :class:`ScanResult`). Raises :class:`RecordingError` only if
    the file is missing or does not start with the MCAP magic."""
    res = result if result is not None else ScanResult()
    try:
        fh: BinaryIO = open(path, "rb")
    except OSError as exc:
        raise RecordingError(f"cannot open {path!r}: {exc.strerror or exc}") from exc
    with fh:
        fh.seek(0, os.SEEK_END)
        res.file_size = size = fh.tell()
        fh.seek(0)
        magic = fh.read(8)
        if size == 0:
            raise RecordingError(f"{path!r} is empty (0 bytes): not an MCAP recording")
        if magic != MCAP_MAGIC:
            raise RecordingError(f"{path!r} is not an MCAP file (bad magic bytes)")
        pos = 8
        while True:
            head = fh.read(9)
            if len(head) == 0:
                res.torn_at, res.reason = pos, "file ends without a footer (writer did not finish)"
                return
            if len(head) < 9:
                res.torn_at, res.reason = pos, "file ends inside a record header"
                return
            opcode, length = struct.unpack("<BQ", head)
            if length > _MAX_RECORD or pos + 9 + length > size:
                res.torn_at = pos
                res.reason = (f"{_OPCODE_NAMES.get(opcode, f'opcode {opcode:#x}')} record at offset "
                              f"{pos} is cut short (file torn)")
                return
            body = fh.read(length)
            try:
                rec = _parse_record(opcode, body)
                inner = _chunk_records(rec) if (opcode == 0x06 and expand_chunks) else None
            except Exception as exc:  # corrupt body: treat as the torn tail
                res.torn_at = pos
                res.reason = (f"{_OPCODE_NAMES.get(opcode, f'opcode {opcode:#x}')} record at offset "
                              f"{pos} is corrupt ({type(exc).__name__}: {exc})")
                return
            pos += 9 + length
            res.n_records += 1
            if inner is not None:
                yield from inner
            elif rec is not None:
                yield rec
            if opcode == 0x02:  # footer
                tail = fh.read(8)
                res.complete = tail == MCAP_MAGIC
                if not res.complete:
                    res.torn_at, res.reason = pos, "footer not followed by the closing magic"
                return


# --------------------------------------------------------------------------- recordings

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
    size = os.path.getsize(path)
    if size == 0:
        raise RecordingError(f"{path!r} is empty (0 bytes): not an MCAP recording")
    with open(path, "rb") as fh:
        if fh.read(8) != MCAP_MAGIC:
            raise RecordingError(f"{path!r} is not an MCAP file (bad magic bytes)")
        fh.seek(max(0, size - 8))
        tail = fh.read(8)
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


def crc_ok(data: bytes, crc: int) -> bool:
    return crc == 0 or zlib.crc32(data) == crc


# --------------------------------------------------------------------------- timeline of states

def cfg_value(config: dict[str, str], key: str, default: float) -> float:
    """A numeric value of the ``escort_config`` metadata record (``default`` if absent/bad)."""
    raw = config.get(key)
    if raw is None:
        return float(default)
    try:
        if raw.strip().lower() in ("true", "false"):
            return float(raw.strip().lower() == "true")
        return float(raw)
    except ValueError:
        return float(default)


@dataclasses.dataclass
class Frame:
    """The recorded world state at one instant (one ``/payload/odom`` message)."""

    t_ns: int                     # the state's time: header.stamp (log time if the stamp is 0)
    payload: Any                  # (2,) float64
    obstacles: Any                # (N, 2) float64 (N = 0 if no /obstacles message at t_ns)
    escorts: dict[int, Any]       # escort id -> (2,) float64, escorts with an odom at t_ns
    order: int                    # position in log order (ties keep write order)
    rank: int = 0                 # index among the payload states that share t_ns


@dataclasses.dataclass
class Timeline:
    frames: list[Frame]
    events: list[tuple[int, dict[str, Any]]]   # (time_ns in the frames' time base, event)
    escort_ids: list[int]
    max_obstacles: int
    time_base: str = "log"        # how event times were placed: "log" time or the event's "t"


def _xy(pose: Any) -> tuple[float, float]:
    return float(pose.position.x), float(pose.position.y)


def stamp_ns(msg: Any, fallback: int) -> int:
    """``msg.header.stamp`` in ns (0 is a valid stamp: the sim's first step), or ``fallback``
    when the message has no header."""
    header = getattr(msg, "header", None)
    if header is None:
        return fallback
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def load_timeline(rec: Recording, *, use_log_time: bool = False) -> Timeline:
    """Frames (payload, obstacles, escorts) and events of a recording, in time order.

    States are keyed by their ``header.stamp`` (the sim stamps every message of one step alike),
    so recordings made by the sim (log time = stamp) and by ``escort-record`` (log time =
    receive time) pair the same way (``use_log_time``, or a publisher that never stamps: key by
    log time). Several payload states with one stamp (a terminal state and the next episode's
    reset state) pair by rank in write/receive order: payload #i with obstacles #i. Events are
    placed at their log time when log times are the stamps, else at their ``"t"`` (seconds)."""
    import numpy as np
    from escort_msgs_py import topics as T

    escort_odom: dict[str, int] = {}
    for topic in rec.topics:
        parsed = T.parse_escort_topic(topic)
        if parsed is not None and parsed[1] == T.ODOM:
            escort_odom[topic] = parsed[0]
    wanted = [T.PAYLOAD_ODOM, T.OBSTACLES, T.EVENTS, *escort_odom]
    payload: list[tuple[int, int, tuple[float, float]]] = []
    obstacles: dict[int, list[Any]] = {}
    escorts: dict[int, dict[int, list[tuple[float, float]]]] = {}
    raw_events: list[tuple[int, dict[str, Any]]] = []
    order = 0
    same = total = 0
    for topic, msg, log_ns, _pub in rec.iter_decoded(wanted, log_time_order=True):
        order += 1
        if topic == T.EVENTS:
            try:
                ev = json.loads(msg.data)
            except ValueError:
                continue
            if isinstance(ev, dict):
                raw_events.append((log_ns, ev))
            continue
        t = log_ns if use_log_time else stamp_ns(msg, log_ns)
        if topic == T.PAYLOAD_ODOM:
            payload.append((t, order, _xy(msg.pose.pose)))
            total += 1
            same += t == log_ns
        elif topic == T.OBSTACLES:
            arr = np.array([_xy(p) for p in msg.poses], dtype=np.float64).reshape(-1, 2)
            obstacles.setdefault(t, []).append(arr)
        else:
            k = escort_odom[topic]
            escorts.setdefault(t, {}).setdefault(k, []).append(_xy(msg.pose.pose))
    if not use_log_time and len(payload) > 1 and all(t == 0 for t, _o, _xy in payload):
        # a publisher that does not stamp: fall back to log times for everything
        return load_timeline(rec, use_log_time=True)
    payload.sort(key=lambda x: (x[0], x[1]))
    frames: list[Frame] = []
    rank: dict[int, int] = {}
    empty = np.zeros((0, 2), np.float64)
    max_n = 0
    for t, o, xy in payload:
        i = rank.get(t, 0)
        rank[t] = i + 1
        obs_list = obstacles.get(t, [])
        obs = obs_list[min(i, len(obs_list) - 1)] if obs_list else empty
        max_n = max(max_n, len(obs))
        esc = {}
        for k, samples in escorts.get(t, {}).items():
            esc[k] = np.array(samples[min(i, len(samples) - 1)], np.float64)
        frames.append(Frame(t_ns=t, payload=np.array(xy, np.float64), obstacles=obs, escorts=esc,
                            order=o, rank=i))
    base = "log"
    events = raw_events
    if total and same < total / 2:  # log times are receive times: use the events' own "t"
        base = "t"
        events = []
        for log_ns, ev in raw_events:
            try:
                t_ev = int(round(float(ev["t"]) * 1e9))
            except (KeyError, TypeError, ValueError):
                t_ev = log_ns
            events.append((t_ev, ev))
    # snap event times onto state stamps within 1 ms (float seconds -> ns rounding)
    if frames and events:
        times = np.array(sorted({f.t_ns for f in frames}), np.int64)
        snapped = []
        for t_ev, ev in events:
            j = int(np.searchsorted(times, t_ev))
            best = t_ev
            for c in (j - 1, j):
                if 0 <= c < len(times) and abs(int(times[c]) - t_ev) <= 1_000_000:
                    best = int(times[c])
            snapped.append((best, ev))
        events = snapped
    return Timeline(frames=frames, events=events, escort_ids=sorted(set(escort_odom.values())),
                    max_obstacles=max_n, time_base=base)


def torus_delta(a: Any, b: Any, size: float) -> Any:
    """Nearest-image difference a - b (numpy, any shape)."""
    import numpy as np

    d = np.asarray(a, np.float64) - np.asarray(b, np.float64)
    return d - size * np.round(d / size)


@dataclasses.dataclass
class Episode:
    """One recorded episode: its events and the frames that belong to it.

    ``frames[0]`` is the reset state when ``has_reset`` (logged at the start event's time);
    the others are the states after steps 1, 2, ...; ``has_terminal`` says whether the state
    after the last step (``length``) was recorded."""

    number: int
    start: dict[str, Any] | None
    end: dict[str, Any] | None
    start_ns: int
    end_ns: int | None
    frames: list[Frame]
    has_reset: bool = False
    has_terminal: bool = False

    @property
    def complete(self) -> bool:
        return self.end is not None

    @property
    def length(self) -> int | None:
        if self.end is None:
            return None
        try:
            return int(self.end.get("length"))
        except (TypeError, ValueError):
            return None


def _continuous(a: Frame, b: Frame, max_step: float, size: float) -> bool:
    import numpy as np

    return float(np.hypot(*torus_delta(b.payload, a.payload, size))) <= max_step


def split_episodes(tl: Timeline, config: dict[str, str]) -> list[Episode]:
    """Episodes from the ``episode_start`` / ``episode_end`` events and the frames between them.

    A frame logged at an episode boundary time belongs to the episode it is continuous with:
    the payload moves at most ``payload.speed * world.dt`` per step and jumps at a reset."""
    size = cfg_value(config, "world.size", 50.0)
    max_step = 1.5 * cfg_value(config, "payload.speed", 0.25) * cfg_value(config, "world.dt", 0.2) + 1e-3
    starts: dict[int, tuple[int, dict]] = {}
    ends: dict[int, tuple[int, dict]] = {}
    order: list[int] = []
    for t, ev in tl.events:
        kind = ev.get("kind")
        if kind not in ("episode_start", "episode_end"):
            continue
        try:
            num = int(ev.get("episode"))
        except (TypeError, ValueError):
            continue
        if num not in starts and num not in ends:
            order.append(num)
        (starts if kind == "episode_start" else ends).setdefault(num, (t, ev))
    frames = tl.frames
    out: list[Episode] = []
    prev_end: int | None = None
    for num in order:
        s = starts.get(num)
        e = ends.get(num)
        t0 = s[0] if s else (prev_end if prev_end is not None else (frames[0].t_ns if frames else 0))
        t1 = e[0] if e else None
        window = [f for f in frames if f.t_ns >= t0 and (t1 is None or f.t_ns <= t1)]
        ep = Episode(number=num, start=s[1] if s else None, end=e[1] if e else None,
                     start_ns=t0, end_ns=t1, frames=[])
        # Several states at the start time: the reset state is the one the next state continues
        # from (else the last written; an earlier one is the previous episode's end). At the end
        # time: the state continuous with the one before (a later one is the next reset).
        at_start = [f for f in window if f.t_ns == t0]
        rest = [f for f in window if f.t_ns != t0]
        middle = [f for f in rest if t1 is None or f.t_ns < t1]
        chosen: list[Frame] = []
        if at_start:
            pick = at_start[-1]
            if len(at_start) > 1 and middle:
                cont = [f for f in at_start if _continuous(f, middle[0], max_step, size)]
                pick = cont[-1] if cont else pick
            chosen.append(pick)
            ep.has_reset = s is not None
        if t1 is not None and t1 != t0:
            at_end = [f for f in rest if f.t_ns == t1]
            chosen.extend(middle)
            cont = [f for f in at_end if not chosen or _continuous(chosen[-1], f, max_step, size)]
            if cont:
                chosen.append(cont[0])
                ep.has_terminal = True
        else:
            chosen.extend(middle)
        ep.frames = chosen
        if ep.length is not None and ep.has_terminal:
            n_steps = len(chosen) - (1 if ep.has_reset else 0)
            ep.has_terminal = n_steps >= ep.length
        out.append(ep)
        if t1 is not None:
            prev_end = t1
    return out
