"""The MCAP writer process of :class:`escort_sim.ros.recorder.McapRecorder` (``process=True``).

    python -m escort_sim.ros.mcap_sink PATH        (started by the recorder, not by hand)

It owns the ``mcap.writer.Writer`` of PATH and does the recorder's per-message work (records,
message indexes, statistics, compression; messages through :func:`fast_adder`) in its own
interpreter, so none of it takes the simulator's GIL: the simulator only frames the bytes, once
per flush period, and writes them to this process's stdin (the pipe write releases the GIL).
Imports neither ROS nor numpy.

Protocol, in order on stdin (little-endian). A frame is ``<B kind><I length>`` then ``length``
bytes of payload:

* ``START`` json ``{"profile", "library", "compression", "chunk_size", "metadata": {name: {k: v}}}``
  -- must come first; the file is created by the parent (so a bad path fails there), opened
  here for writing;
* ``SCHEMA`` json ``{"id", "name", "encoding", "data"}`` and ``CHANNEL`` json ``{"id", "topic",
  "message_encoding", "schema_id", "metadata"}``: ``id`` is the id the parent computed (mcap's
  rule: registration order from 1); a mismatch is an error;
* ``MESSAGES``: ``<I count>``, a table of ``count`` entries ``<H channel><Q log_time><I record
  size>``, then the ``count`` MCAP Message records exactly as they go into a chunk (``<B opcode
  0x05><Q length><H channel><I sequence><Q log_time><Q publish_time>`` and ``length - 22`` bytes
  of CDR); :func:`messages_frame` builds it. The fast path appends the records to the chunk with
  one write and takes the message index from the table;
* ``SHARED``: ``<I n>``: a MESSAGES payload of ``n`` bytes at the start of the shared buffer
  (below) instead of inline: the simulator's flush-period batches come this way, so ~100 KB a
  flush is copied once into shared memory instead of through the pipe (a write and a read);
* ``FLUSH``: finish the chunk, flush the file; answered on stdout with ``F<Q file position>``;
* ``CLOSE``: write the summary and footer, close; answered with ``C<Q file size>``, then exit 0.

The shared buffer: START's ``"shared": {"fd", "size"}`` names a file descriptor the child
inherited (a ``memfd``, Linux; absent elsewhere, and then every batch is inline). The parent
writes it only when every SHARED frame before has been answered -- each is followed by a FLUSH,
whose answer it reads before it writes the buffer again -- so one region at offset 0 is enough
and the child never reads a batch that is being overwritten. A parent that dies leaves the
buffer as it last wrote it: the frames still in the pipe find their batch there.

End of input without ``CLOSE`` (the parent died, e.g. SIGKILL) also finishes the file, so the
recording keeps everything that reached the pipe. Any error: one line on stderr, exit 1 (the
parent reports it at its next call).
"""

from __future__ import annotations

import json
import struct
import sys
from itertools import chain
from typing import BinaryIO, NamedTuple

START, SCHEMA, CHANNEL, MESSAGES, FLUSH, CLOSE, SHARED = range(1, 8)
FRAME = struct.Struct("<BI")
MESSAGE = struct.Struct("<BQHIQQ")
"""An MCAP Message record's head: opcode, record length, channel, sequence, log time, publish time."""
REPLY = struct.Struct("<cQ")
SHARED_REF = struct.Struct("<I")
"""A SHARED frame's payload: the byte length of the MESSAGES payload at the shared buffer's start."""

FAST_MCAP_VERSION = "1.6.0"
"""The mcap release whose writer internals :func:`fast_adder` relies on (requirements.txt pins it)."""
OP_MESSAGE = 0x05        # MCAP's Message opcode (mcap.opcode.Opcode.MESSAGE; the fast path checks)
OP_MESSAGE_INDEX = 0x07  # MCAP's MessageIndex opcode (mcap.opcode.Opcode.MESSAGE_INDEX)
_RECORD_FIXED = 2 + 4 + 8 + 8  # a Message record's length without the data
_INDEX_HEAD = struct.Struct("<BQHI")  # a MessageIndex record: opcode, length, channel, entries' byte length
_COUNT = struct.Struct("<I")
_OPLEN = struct.Struct("<BQ")  # a record's opcode and length
ENTRY = struct.Struct("<HQI")
"""A MESSAGES frame's table entry: channel, log time, the record's size (head included)."""


def frame(kind: int, payload: bytes, then: bytes = b"") -> bytes:
    """One frame of the protocol, followed by the frame(s) ``then`` in the same bytes (one pipe
    write for both; one copy of ``payload``)."""
    return b"".join([FRAME.pack(kind, len(payload)), payload, then])


def json_frame(kind: int, obj: dict) -> bytes:
    return frame(kind, json.dumps(obj, separators=(",", ":")).encode("utf-8"))


def _read_exact(src: BinaryIO, n: int) -> bytes | bytearray | None:
    """n bytes, or None at a clean end of input (an end inside a frame is an error)."""
    first = src.read(n)
    if len(first) == n or not first:
        return first if first else (None if n else b"")
    buf = bytearray(n)  # a short read (a pipe hands over what it holds): fill the rest in place
    view = memoryview(buf)
    view[:len(first)] = first
    got = len(first)
    while got < n:
        k = src.readinto(view[got:])
        if not k:
            raise EOFError(f"input ended inside a frame ({got} of {n} bytes)")
        got += k
    return buf


class Framed(NamedTuple):
    """Messages already in a MESSAGES payload's layout (``escort_sim.wire_kernels.frame_step``):
    ``count`` table entries (``table``, ``ENTRY.size`` bytes each) and their records, in order."""
    count: int
    table: bytes
    records: bytes


def messages_payload(rows) -> bytes:
    """A MESSAGES frame's payload (its table, then its records) for ``(channel id, log time,
    data, publish time, sequence)`` rows and :class:`Framed` items, in order: what follows the
    frame head, or what a SHARED frame points to."""
    pack, entry, fixed, head = MESSAGE.pack, ENTRY.pack, _RECORD_FIXED, MESSAGE.size
    table, records = [], []
    count = 0
    for row in rows:
        if isinstance(row, Framed):
            count += row.count
            table.append(row.table)
            records.append(row.records)
            continue
        cid, t, data, pub_t, seq = row
        n = len(data)
        count += 1
        table.append(entry(cid, t, head + n))
        records.append(pack(OP_MESSAGE, fixed + n, cid, seq, t, pub_t))
        records.append(data)
    return b"".join([_COUNT.pack(count), *table, *records])  # one copy


def messages_frame(rows, then: bytes = b"") -> bytes:
    """One MESSAGES frame of ``(channel id, log time, data, publish time, sequence)`` rows,
    followed by the frame(s) ``then`` in the same bytes (one pipe write for both)."""
    return frame(MESSAGES, messages_payload(rows), then)


def _table(view: memoryview, n: int) -> tuple[list[tuple[int, int, int]], memoryview]:
    """A MESSAGES payload (``n`` bytes in ``view``): its table ``[(channel, log time, record
    size)]`` and its records; a table that does not describe the records raises ValueError."""
    if n < _COUNT.size:
        raise ValueError(f"a MESSAGES frame of {n} bytes has no record count")
    count = _COUNT.unpack_from(view, 0)[0]
    end = _COUNT.size + ENTRY.size * count
    if end > n:
        raise ValueError(f"a MESSAGES frame of {n} bytes cannot hold its table of {count} entries")
    entries = list(ENTRY.iter_unpack(view[_COUNT.size:end]))
    sizes = [e[2] for e in entries]
    records = view[end:n]
    if sum(sizes) != len(records) or (sizes and min(sizes) < MESSAGE.size):
        raise ValueError(f"a malformed MESSAGES frame: its table gives {sum(sizes)} bytes of records "
                         f"(smallest {min(sizes, default=0)}), the frame holds {len(records)}")
    pos, head = 0, _OPLEN.unpack_from
    for size in sizes:  # every record: the Message opcode and the length its table entry gives
        op, length = head(records, pos)
        if op != OP_MESSAGE or length != size - _OPLEN.size:
            raise ValueError(f"a malformed Message record at byte {pos} of a MESSAGES frame "
                             f"(opcode {op:#x}, length {length}; its table entry says {size - _OPLEN.size})")
        pos += size
    return entries, records


def messages(view: memoryview, n: int):
    """The messages of a MESSAGES payload (``n`` bytes in ``view``), in order:
    ``(channel, log_time, publish_time, sequence, data view)``."""
    entries, records = _table(view, n)
    pos = 0
    for _cid, _t, size in entries:
        _op, _length, cid, seq, t, pub_t = MESSAGE.unpack_from(records, pos)
        yield cid, t, pub_t, seq, records[pos + MESSAGE.size:pos + size]
        pos += size


def fast_adder(writer):
    """``add(view, n)``: every message of a MESSAGES payload (``n`` bytes in ``view``) into the
    chunked ``writer``, exactly as one ``writer.add_message`` call each would -- the same
    records, message indexes, statistics and chunk boundaries, so the same file
    (``tests/test_mcap_recorder.py`` compares them byte for byte) -- at a fraction of the CPU.
    mcap-python packs each field of a record with its own ``struct.pack`` and seeks back to patch
    its length (~4 us a message), and writes a message index entry by entry (two ``struct.pack``
    calls each). Here the payload's records, already in their chunk form, go into the chunk with
    one write when the chunk stays within its size limit (else record by record, finalizing
    where ``add_message`` would), and each message index is packed in one call.

    Reads mcap 1.6.0's private writer state; returns None (use ``add_message``) for any other
    version or an unchunked writer."""
    import mcap
    from mcap.opcode import Opcode
    from mcap.records import MessageIndex

    if getattr(mcap, "__version__", "") != FAST_MCAP_VERSION:
        return None
    if int(Opcode.MESSAGE) != OP_MESSAGE or int(Opcode.MESSAGE_INDEX) != OP_MESSAGE_INDEX:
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

    class PackedIndex(MessageIndex):
        """A MessageIndex written in two calls (the same bytes as ``MessageIndex.write``)."""

        def write(self, stream) -> None:
            n = len(self.records)
            stream.write(_INDEX_HEAD.pack(OP_MESSAGE_INDEX, 2 + 4 + 16 * n, self.channel_id, 16 * n))
            stream.write(struct.pack(f"<{2 * n}Q", *chain.from_iterable(self.records)))

    counts = stats.channel_message_counts
    indices = builder.message_indices

    def index_of(cid: int):
        index = indices.get(cid)
        if not index:
            index = indices[cid] = PackedIndex(channel_id=cid, records=[])
        return index

    def times(lo: int, hi: int, k: int) -> None:
        """The file's and the chunk's message times and counts after ``k`` messages whose log
        times span ``lo``..``hi`` (Writer.add_message and ChunkBuilder.add_message, each message
        in turn, give the same)."""
        if stats.message_count == 0 or lo < stats.message_start_time:
            stats.message_start_time = lo
        if hi > stats.message_end_time:
            stats.message_end_time = hi
        stats.message_count += k
        if builder.num_messages == 0 or lo < builder.message_start_time:
            builder.message_start_time = lo
        if hi > builder.message_end_time:
            builder.message_end_time = hi
        builder.num_messages += k

    def add(view: memoryview, n: int) -> None:
        entries, records = _table(view, n)
        if not entries:
            return
        buf = builder.record_writer._buffer  # a new buffer after each chunk
        base = buf.tell()
        if base + len(records) <= limit:  # no record inside can cross the limit: all at once
            pos = base
            for cid, t, size in entries:
                index_of(cid).records.append((t, pos))
                counts[cid] += 1
                pos += size
            ts = [e[1] for e in entries]
            times(min(ts), max(ts), len(entries))
            buf.write(records)
            return
        pos = 0
        for cid, t, size in entries:  # record by record, finalizing where add_message would
            buf = builder.record_writer._buffer
            counts[cid] += 1
            times(t, t, 1)
            index_of(cid).records.append((t, buf.tell()))
            buf.write(records[pos:pos + size])
            pos += size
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


ZSTD_LEVEL = 1
"""The writer process's zstd level: on the simulator's chunks (a flush period's scans and poses,
~100 KB) level 1 with one reused compressor takes ~55 us a chunk against ~85 us for mcap 1.6.0's
``zstandard.compress`` (level 3, a new compressor each call), and its chunks come out no larger."""


def _reuse_zstd_compressor() -> None:
    """Make mcap 1.6.0's chunk compression (``zstandard.compress(data)`` in ``mcap.writer``) use
    one reused :data:`ZSTD_LEVEL` compressor; left alone for any other mcap version."""
    import mcap
    import mcap.writer
    import zstandard

    if getattr(mcap, "__version__", "") != FAST_MCAP_VERSION or getattr(mcap.writer, "zstandard", None) is not zstandard:
        return

    class _Zstd:
        compress = zstandard.ZstdCompressor(level=ZSTD_LEVEL).compress

    mcap.writer.zstandard = _Zstd


def _map_shared(spec: dict | None) -> memoryview | None:
    """The shared buffer START names (read only), or None when it names none."""
    if not spec:
        return None
    import mmap

    return memoryview(mmap.mmap(int(spec["fd"]), int(spec["size"]), access=mmap.ACCESS_READ))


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
    shared = _map_shared(cfg.get("shared"))
    if cfg["compression"] == "ZSTD":
        _reuse_zstd_compressor()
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
            if kind == SHARED:
                m = SHARED_REF.unpack(payload)[0]
                if shared is None or m > len(shared):
                    raise ValueError(f"a SHARED frame of {m} bytes, the shared buffer holds "
                                     f"{0 if shared is None else len(shared)}")
                add_frame(shared[:m], m)
            elif kind == MESSAGES:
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
