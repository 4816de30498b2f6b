"""The parent's end of the MCAP writer process (:mod:`escort_sim.ros.mcap_sink`), for
``McapRecorder(process=True)``: start the child on a file, send it frames, read its answers to
FLUSH and CLOSE, and say why it died when it did. Knows the protocol's framing, nothing of
ROS or of the recorder's channels and queue."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from typing import Iterable

from escort_sim.ros import mcap_sink

__all__ = ["SinkProcess", "SinkDied", "schema_frame", "channel_frame"]


def schema_frame(sid: int, name: str, encoding: str, text: str) -> bytes:
    """A SCHEMA frame: ``sid`` is mcap's id for it (registration order from 1; the child checks)."""
    return mcap_sink.json_frame(mcap_sink.SCHEMA, {"id": sid, "name": name, "encoding": encoding, "data": text})


def channel_frame(cid: int, topic: str, message_encoding: str, sid: int, metadata: dict) -> bytes:
    """A CHANNEL frame: ``cid`` is mcap's id for it (registration order from 1; the child checks)."""
    return mcap_sink.json_frame(mcap_sink.CHANNEL, {"id": cid, "topic": topic, "message_encoding": message_encoding,
                                                    "schema_id": sid, "metadata": metadata})


PIPE_SIZE = 1 << 20
"""The pipe to the child is grown to this (Linux's default ``pipe-max-size``): a flush period's
batch (~100 KB at 3 escorts) then goes through in one write and one read instead of a ping-pong
of 64 KiB fills."""


def _grow_pipe(fd: int) -> None:
    """``F_SETPIPE_SZ`` to :data:`PIPE_SIZE` where the platform has it; left as it is otherwise."""
    try:
        import fcntl

        fcntl.fcntl(fd, getattr(fcntl, "F_SETPIPE_SZ", 1031), PIPE_SIZE)
    except (ImportError, OSError):
        pass


class SinkDied(RuntimeError):
    """The writer process is gone or failed; the message carries its own reason where it gave one."""


class SinkProcess:
    """One writer process on ``path`` (the file exists: the parent created it, so a bad path
    fails there). ``start`` is the START frame's JSON (profile, library, compression,
    chunk_size, metadata). The child runs in its own session, so a Ctrl-C or a group signal
    meant for the parent does not cut the file short."""

    def __init__(self, path: str, start: dict) -> None:
        self.path = path
        # stderr to a file: a chatty child can never block on a full pipe
        self._stderr = tempfile.TemporaryFile()
        try:
            self.proc = subprocess.Popen([sys.executable, os.path.abspath(mcap_sink.__file__), path],
                                         stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self._stderr,
                                         start_new_session=True)
        except OSError as exc:
            self._stderr.close()
            raise SinkDied(f"cannot start the MCAP writer process for {path!r}: {exc}") from exc
        _grow_pipe(self.proc.stdin.fileno())
        self.send(mcap_sink.json_frame(mcap_sink.START, start))

    @property
    def pid(self) -> int:
        return self.proc.pid

    def send(self, data: bytes) -> None:
        """Write ``data`` (whole frames) to the child's stdin; the write releases the GIL."""
        try:
            self.proc.stdin.write(data)
            self.proc.stdin.flush()
        except (BrokenPipeError, OSError) as exc:
            raise SinkDied(f"the MCAP writer process for {self.path!r} died: {self.reason(exc)}") from None

    def send_messages(self, rows: Iterable[tuple]) -> None:
        """One MESSAGES frame of ``(channel id, log time, data, publish time, sequence)`` rows."""
        self.send(mcap_sink.messages_frame(rows))

    def flush(self, rows: Iterable[tuple] = ()) -> int:
        """The MESSAGES frame of ``rows`` (if any) and FLUSH in one write, then wait for the child's
        answer (its chunk written, the file flushed): the file position."""
        rows = list(rows)
        flush = mcap_sink.frame(mcap_sink.FLUSH, b"")
        self.send(mcap_sink.messages_frame(rows, then=flush) if rows else flush)
        return self._reply(b"F")

    def close(self) -> int:
        """CLOSE and the child's answer: the file's size (raises :class:`SinkDied`). Call
        :meth:`release` afterwards in every case."""
        self.send(mcap_sink.frame(mcap_sink.CLOSE, b""))
        return self._reply(b"C")

    def release(self) -> str | None:
        """Close the pipes and reap the child (killed after 30 s); its failure reason, or None
        when it exited cleanly."""
        for f in (self.proc.stdin, self.proc.stdout):
            try:
                f.close()
            except OSError:
                pass
        try:
            self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        failure = self.reason(None) if self.proc.returncode != 0 else None
        self._stderr.close()
        return failure

    def _reply(self, want: bytes) -> int:
        reply = self.proc.stdout.read(mcap_sink.REPLY.size)
        if len(reply) != mcap_sink.REPLY.size or reply[:1] != want:
            raise SinkDied(f"the MCAP writer process for {self.path!r} died: {self.reason(None)}")
        return mcap_sink.REPLY.unpack(reply)[1]

    def reason(self, exc: BaseException | None) -> str:
        """The child's last stderr line, else its exit code, else ``repr(exc)``."""
        try:
            self.proc.wait(timeout=5)
            self._stderr.seek(0)
            err = self._stderr.read().decode("utf-8", "replace").strip().splitlines()[-1:]
            err = err[0] if err else ""
        except (subprocess.TimeoutExpired, OSError, ValueError):
            err = ""
        code = self.proc.returncode
        return err or (f"exit code {code}" if code is not None else repr(exc))
