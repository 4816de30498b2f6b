"""Tolerant linear reading of MCAP files and recovery of torn ones (``escort-replay recover``).

:func:`scan_records` walks the records in file order and stops cleanly at a torn tail (a record
cut short, a chunk whose CRC or decompression fails); :func:`recover` copies every complete
record into a new, valid file.
"""

from __future__ import annotations

import dataclasses
import io
import os
import struct
from typing import Any, BinaryIO, Callable, Iterator

from escort_sim.ros.mcap_layout import MCAP_MAGIC, PROFILE, RecordingError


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


# --------------------------------------------------------------------------- recovery

@dataclasses.dataclass
class RecoverReport:
    messages: int = 0
    schemas: int = 0
    channels: int = 0
    metadata: int = 0
    attachments: int = 0
    complete: bool = False
    torn_at: int | None = None
    reason: str = ""
    dropped: int = 0


def recover(src: str, dst: str) -> RecoverReport:
    """Copy every complete record of ``src`` (read linearly, up to the first torn or corrupt
    record) into a new, valid MCAP file ``dst``. Raises RecordingError (and writes nothing) when
    ``src`` is not a ROS 2 MCAP file or holds no complete message."""
    from mcap import records as R
    from mcap.writer import CompressionType, Writer

    if os.path.abspath(src) == os.path.abspath(dst):
        raise RecordingError("recover: OUT must be a different file than IN")
    res = ScanResult()
    rep = RecoverReport()
    # first pass only to validate the start and pick the compression (cheap: stops early)
    comp = "zstd"
    header = None
    for r in scan_records(src, res, expand_chunks=False):
        if isinstance(r, R.Header):
            header = r
        if isinstance(r, R.Chunk):
            comp = r.compression or "none"
            break
    if header is None:
        raise RecordingError(f"{src!r} has no MCAP header record: nothing to recover")
    if header.profile != PROFILE:
        raise RecordingError(f"{src!r} is an MCAP file with profile {header.profile!r}, not a ROS 2 "
                             f"({PROFILE!r}) recording: nothing to recover")
    ctype = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4}.get(comp, CompressionType.NONE)
    tmp = dst + ".partial"
    res = ScanResult()
    schema_map: dict[int, int] = {}
    channel_map: dict[int, int] = {}
    try:
        with open(tmp, "wb") as fh:
            w = Writer(fh, compression=ctype)
            in_data = True
            for r in scan_records(src, res):
                if isinstance(r, R.Header):
                    w.start(profile=r.profile, library=r.library)
                elif isinstance(r, R.DataEnd):
                    in_data = False
                elif isinstance(r, R.Schema):
                    if r.id not in schema_map:
                        schema_map[r.id] = w.register_schema(r.name, r.encoding, r.data)
                        rep.schemas += 1
                elif isinstance(r, R.Channel):
                    if r.id not in channel_map:
                        if r.schema_id != 0 and r.schema_id not in schema_map:
                            continue  # its schema was lost: so are its messages
                        channel_map[r.id] = w.register_channel(
                            r.topic, r.message_encoding,
                            schema_map.get(r.schema_id, 0), dict(r.metadata))
                        rep.channels += 1
                elif isinstance(r, R.Message) and in_data:
                    cid = channel_map.get(r.channel_id)
                    if cid is None:
                        rep.dropped += 1
                        continue
                    w.add_message(cid, r.log_time, r.data, r.publish_time, r.sequence)
                    rep.messages += 1
                elif isinstance(r, R.Metadata) and in_data:
                    w.add_metadata(r.name, dict(r.metadata))
                    rep.metadata += 1
                elif isinstance(r, R.Attachment) and in_data:
                    w.add_attachment(r.create_time, r.log_time, r.name, r.media_type, r.data)
                    rep.attachments += 1
            w.finish()
        if rep.messages == 0:
            raise RecordingError(f"{src!r}: no complete message to salvage ({res.reason or 'no messages'}); "
                                 f"nothing was written to {dst!r}")
        os.replace(tmp, dst)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    rep.complete, rep.torn_at, rep.reason = res.complete, res.torn_at, res.reason
    return rep
