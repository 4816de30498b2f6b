"""The parent's end of the MCAP writer process (:mod:`escort_sim.ros.mcap_sink`), for
``McapRecorder(process=True)``: start the child on a file, send it frames, read its answers to
FLUSH and CLOSE, and say why it died when it did. Knows the protocol's framing, nothing of
ROS or of the recorder's channels and queue."""

from __future__ import annotations

import os
import select
import struct
import subprocess
import sys
import tempfile
import time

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


def _grow_pipe(fd: int) -> int:
    """``F_SETPIPE_SZ`` to :data:`PIPE_SIZE` where the platform has it; the pipe's size (Linux's
    64 KiB default where it cannot be read)."""
    try:
        import fcntl

        fcntl.fcntl(fd, getattr(fcntl, "F_SETPIPE_SZ", 1031), PIPE_SIZE)
        return int(fcntl.fcntl(fd, getattr(fcntl, "F_GETPIPE_SZ", 1032)))
    except (ImportError, OSError):
        return 1 << 16


SHARED_SIZE = 4 << 20
"""The shared buffer's size (a ``memfd``: pages exist once touched, so a 3-escort run uses ~128
KiB of it): a flush period's batch up to this goes through it, a larger one inline."""


def _shared_buffer(size: int):
    """``(fd, mmap)`` of a ``memfd`` of ``size`` bytes, or ``(None, None)`` where the platform
    has no ``memfd_create`` (the batches then go inline through the pipe)."""
    if not hasattr(os, "memfd_create"):
        return None, None
    import mmap

    try:
        fd = os.memfd_create("escort-mcap-batch", getattr(os, "MFD_CLOEXEC", 1))
        os.ftruncate(fd, size)
        return fd, mmap.mmap(fd, size)
    except OSError:
        return None, None


class SinkDied(RuntimeError):
    """The writer process is gone or failed; the message carries its own reason where it gave one."""


class SinkProcess:
    """One writer process on ``path`` (the file exists: the parent created it, so a bad path
    fails there). ``start`` is the START frame's JSON (profile, library, compression,
    chunk_size, metadata). The child runs in its own session, so a Ctrl-C or a group signal
    meant for the parent does not cut the file short."""

    def __init__(self, path: str, start: dict, *, shared_size: int | None = None) -> None:
        self.path = path
        shared_size = SHARED_SIZE if shared_size is None else int(shared_size)
        # stderr to a file: a chatty child can never block on a full pipe
        self._stderr = tempfile.TemporaryFile()
        fd, self._shared = _shared_buffer(shared_size) if shared_size > 0 else (None, None)
        if fd is not None:
            start = {**start, "shared": {"fd": fd, "size": shared_size}}
        try:
            self.proc = subprocess.Popen([sys.executable, os.path.abspath(mcap_sink.__file__), path],
                                         stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self._stderr,
                                         start_new_session=True, pass_fds=() if fd is None else (fd,))
        except OSError as exc:
            self._stderr.close()
            raise SinkDied(f"cannot start the MCAP writer process for {path!r}: {exc}") from exc
        finally:
            if fd is not None:
                os.close(fd)  # the mapping stays; the child has its own descriptor
        self._fd = self.proc.stdin.fileno()
        self.capacity = _grow_pipe(self._fd)
        """The pipe's size in bytes."""
        os.set_blocking(self._fd, False)  # a full pipe is seen (send), not just waited on
        self.send(mcap_sink.json_frame(mcap_sink.START, start))

    @property
    def pid(self) -> int:
        return self.proc.pid

    def send(self, data: bytes, on_block=None) -> float:
        """Write ``data`` (whole frames) to the child's pipe (the writes release the GIL); returns
        the seconds spent waiting for room, 0.0 when the pipe took it at once. The pipe is
        non-blocking, so a full one is seen exactly: ``on_block(unread bytes)`` is called once,
        before the first wait."""
        view = memoryview(data)
        waited = 0.0
        try:
            while view:
                try:
                    view = view[os.write(self._fd, view):]
                except BlockingIOError:
                    if on_block is not None and not waited:
                        on_block(self.unread())
                    t0 = time.monotonic()
                    select.select([], [self._fd], [])
                    waited += time.monotonic() - t0 or 1e-9
        except OSError as exc:  # BrokenPipeError among them: the child is gone
            raise SinkDied(f"the MCAP writer process for {self.path!r} died: {self.reason(exc)}") from None
        return waited

    @property
    def shared_size(self) -> int:
        """The shared buffer's size in bytes (0: there is none, every batch goes inline)."""
        return len(self._shared) if self._shared is not None else 0

    def send_shared(self, payload: bytes, then: bytes, on_block=None) -> float:
        """A MESSAGES ``payload`` through the shared buffer, then the frame(s) ``then`` (a FLUSH):
        the caller guarantees that every SHARED frame sent before has been answered (the child
        is done with the buffer) and that ``payload`` fits (:attr:`shared_size`). Returns what
        :meth:`send` returns."""
        n = len(payload)
        self._shared[:n] = payload
        return self.send(mcap_sink.frame(mcap_sink.SHARED, mcap_sink.SHARED_REF.pack(n)) + then, on_block)

    def unread(self) -> int:
        """Bytes written to the child's pipe that it has not read yet (0 where the platform cannot say)."""
        try:
            import fcntl
            import termios

            return struct.unpack("i", fcntl.ioctl(self._fd, termios.FIONREAD, b"\0\0\0\0"))[0]
        except (ImportError, OSError):
            return 0

    def reply_ready(self) -> bool:
        """Whether the child's answer to the last FLUSH is already there (reading it will not wait)."""
        try:
            return bool(select.select([self.proc.stdout], [], [], 0)[0])
        except (OSError, ValueError):
            return False

    def flush_reply(self) -> int:
        """The child's answer to a FLUSH sent earlier (its chunk written, the file flushed): the
        file position. Waits for it; raises :class:`SinkDied`."""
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
        if self._shared is not None:
            self._shared.close()
            self._shared = None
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
