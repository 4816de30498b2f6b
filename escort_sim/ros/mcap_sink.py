"""The MCAP writer process of :class:`escort_sim.ros.recorder.McapRecorder` (``process=True``).

    python -m escort_sim.ros.mcap_sink PATH        (started by the recorder, not by hand)

It owns the ``mcap.writer.Writer`` of PATH and does the recorder's per-message work (records,
message indexes, statistics, compression; messages through :func:`fast_adder`) in its own interpreter, so none of it takes the
simulator's GIL: the simulator's writer thread only frames the bytes and writes them to this
process's stdin (the pipe write releases the GIL). Imports neither ROS nor numpy.

Protocol, in order on stdin (little-endian). A frame is ``<B kind><I length>`` then ``length``
bytes of payload:

* ``START`` json ``{"profile", "library", "compression", "chunk_size", "metadata": {name: {k: v}}}``
  -- must come first; the file is created by the parent (so a bad path fails there), opened
  here for writing;
* ``SCHEMA`` json ``{"id", "name", "encoding", "data"}`` and ``CHANNEL`` json ``{"id", "topic",
  "message_encoding", "schema_id", "metadata"}``: ``id`` is the id the parent computed (mcap's
  rule: registration order from 1); a mismatch is an error;
* ``MESSAGES``: messages one after another, each ``<H channel><Q log_time><Q publish_time>
  <I sequence><I size>`` and ``size`` bytes of CDR;
* ``FLUSH``: finish the chunk, flush the file; answered on stdout with ``F<Q file position>``;
* ``CLOSE``: write the summary and footer, close; answered with ``C<Q file size>``, then exit 0.

End of input without ``CLOSE`` (the parent died, e.g. SIGKILL) also finishes the file, so the
recording keeps everything that reached the pipe. Any error: one line on stderr, exit 1 (the
parent reports it at its next call).
"""

from __future__ import annotations

import json
import struct
import sys
from typing import BinaryIO

START, SCHEMA, CHANNEL, MESSAGES, FLUSH, CLOSE = range(1, 7)
FRAME = struct.Struct("<BI")
MESSAGE = struct.Struct("<HQQII")
REPLY = struct.Struct("<cQ")

FAST_MCAP_VERSION = "1.6.0"
"""The mcap release whose writer internals :func:`fast_adder` relies on (requirements.txt pins it)."""
_RECORD_HEAD = struct.Struct("<BQHIQQ")  # a Message record: opcode, length, channel, sequence, log, publish
_RECORD_FIXED = 2 + 4 + 8 + 8            # its length without the data


def frame(kind: int, payload: bytes) -> bytes:
    """One frame of the protocol."""
    return FRAME.pack(kind, len(payload)) + payload


def json_frame(kind: int, obj: dict) -> bytes:
    return frame(kind, json.dumps(obj, separators=(",", ":")).encode("utf-8"))


def _read_exact(src: BinaryIO, n: int) -> bytes | None:
    """n bytes, or None at a clean end of input (an end inside a frame is an error)."""
    buf = bytearray()
    while len(buf) < n:
        part = src.read(n - len(buf))
        if not part:
            if buf:
                raise EOFError(f"input ended inside a frame ({len(buf)} of {n} bytes)")
            return None
        buf += part
    return bytes(buf)


def messages(view: memoryview, n: int):
    """The messages of a MESSAGES payload (``n`` bytes in ``view``), in order:
    ``(channel, log_time, publish_time, sequence, data view)``."""
    unpack_from, msg_size = MESSAGE.unpack_from, MESSAGE.size
    pos = 0
    while pos < n:
        cid, t, pub_t, seq, size = unpack_from(view, pos)
        pos += msg_size
        yield cid, t, pub_t, seq, view[pos:pos + size]
        pos += size


def fast_adder(writer):
    """``add(view, n)``: every message of a MESSAGES payload (``n`` bytes in ``view``) into the
    chunked ``writer``, exactly as one ``writer.add_message`` call each would -- the same
    records, message indexes, statistics and chunk boundaries, so the same file
    (``tests/test_mcap_recorder.py`` compares them byte for byte) -- at half the CPU:
    mcap-python's per-message path packs each field with its own ``struct.pack`` and seeks back to
    patch the record length, ~4 us a message, ~90 us for the simulator's ~22 messages a step.

    Reads mcap 1.6.0's private writer state; returns None (use ``add_message``) for any other
    version or an unchunked writer."""
    import mcap
    from mcap.opcode import Opcode
    from mcap.records import MessageIndex

    if getattr(mcap, "__version__", "") != FAST_MCAP_VERSION:
        return None
    try:
        stats = writer._Writer__statistics
        builder = writer._Writer__chunk_builder
        limit = writer._Writer__chunk_size
        finalize = writer._Writer__maybe_finalize_chunk
    except AttributeError:
        return None
    if builder is None or not hasattr(builder.record_writer, "_buffer"):
        return None
    op = int(Opcode.MESSAGE)
    counts = stats.channel_message_counts
    indices = builder.message_indices
    head = _RECORD_HEAD.pack

    def add(view: memoryview, n: int) -> None:
        for cid, t, pub_t, seq, data in messages(view, n):
            # Writer.add_message: the file's statistics
            if stats.message_count == 0 or t < stats.message_start_time:
                stats.message_start_time = t
            if t > stats.message_end_time:
                stats.message_end_time = t
            counts[cid] += 1
            stats.message_count += 1
            # ChunkBuilder.add_message: the chunk's times, its message index, the record
            if builder.num_messages == 0 or t < builder.message_start_time:
                builder.message_start_time = t
            if t > builder.message_end_time:
                builder.message_end_time = t
            buf = builder.record_writer._buffer  # a new buffer after each chunk
            index = indices.get(cid)
            if not index:
                index = indices[cid] = MessageIndex(channel_id=cid, records=[])
            index.records.append((t, buf.tell()))
            builder.num_messages += 1
            buf.write(head(op, _RECORD_FIXED + len(data), cid, seq, t, pub_t))
            buf.write(data)
            if buf.tell() > limit:
                finalize()

    return add


def _adder(writer):
    """``add(view, n)`` through ``writer.add_message``, one call per message (any mcap version)."""
    add = writer.add_message

    def add_frame(view: memoryview, n: int) -> None:
        for cid, t, pub_t, seq, data in messages(view, n):
            add(channel_id=cid, log_time=t, data=bytes(data), publish_time=pub_t, sequence=seq)

    return add_frame


def serve(path: str, src: BinaryIO, out: BinaryIO) -> int:
    """Run the protocol from ``src`` until CLOSE or end of input; returns the exit code."""
    from mcap.writer import CompressionType, Writer

    head = _read_exact(src, FRAME.size)
    if head is None:
        return 0
    kind, n = FRAME.unpack(head)
    if kind != START:
        raise ValueError(f"the first frame must be START, got kind {kind}")
    cfg = json.loads(_read_exact(src, n) or b"{}")
    fh = open(path, "r+b")
    fh.seek(0, 2)
    writer = Writer(fh, chunk_size=int(cfg["chunk_size"]), compression=getattr(CompressionType, cfg["compression"]))
    writer.start(profile=cfg["profile"], library=cfg["library"])
    for name, data in cfg.get("metadata", {}).items():
        writer.add_metadata(name, data)
    fh.flush()
    add_frame = fast_adder(writer) or _adder(writer)
    done = False
    try:
        while True:
            head = _read_exact(src, FRAME.size)
            if head is None:  # the parent is gone: keep what arrived
                break
            kind, n = FRAME.unpack(head)
            payload = _read_exact(src, n) if n else b""
            if payload is None:
                raise EOFError("input ended inside a frame")
            if kind == MESSAGES:
                add_frame(memoryview(payload), n)
            elif kind == FLUSH:
                writer.flush()
                out.write(REPLY.pack(b"F", fh.tell()))
                out.flush()
            elif kind == SCHEMA:
                d = json.loads(payload)
                got = writer.register_schema(name=d["name"], encoding=d["encoding"], data=d["data"].encode("utf-8"))
                if got != d["id"]:
                    raise ValueError(f"schema {d['name']!r}: id {got}, the recorder expected {d['id']}")
            elif kind == CHANNEL:
                d = json.loads(payload)
                got = writer.register_channel(topic=d["topic"], message_encoding=d["message_encoding"],
                                              schema_id=d["schema_id"], metadata=d["metadata"])
                if got != d["id"]:
                    raise ValueError(f"channel {d['topic']!r}: id {got}, the recorder expected {d['id']}")
            elif kind == CLOSE:
                break
            else:
                raise ValueError(f"unknown frame kind {kind}")
        writer.finish()
        done = True
        size = fh.tell()
        fh.close()
        if kind == CLOSE:
            out.write(REPLY.pack(b"C", size))
            out.flush()
        return 0
    finally:
        if not done:  # an error: still try to leave a readable file with what arrived
            try:
                writer.finish()
            except Exception:  # noqa: BLE001 - the first error is the one reported
                pass
            fh.close()


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m escort_sim.ros.mcap_sink PATH (started by McapRecorder(process=True))",
              file=sys.stderr)
        return 2
    import signal

    # Ctrl-C in a terminal reaches the whole process group: the recorder's owner decides when
    # the file ends (CLOSE), or its death does (end of input).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        return serve(args[0], sys.stdin.buffer, sys.stdout.buffer)
    except Exception as exc:  # noqa: BLE001 - one line for the parent, which reports it
        print(f"mcap_sink: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
