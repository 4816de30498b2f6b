"""A child process whose output lines are kept, with their arrival times (benches and tests).

``bench/sigint_stops.py``, ``bench/ros_soak.py`` and ``tests/test_ros_multiproc.py`` start
``escort-sim`` / ``escort-agent`` processes and wait for log lines; this is their one helper.
The child runs in its own session (``start_new_session``), so :meth:`CapturedProcess.signal`
reaches its whole process group.
"""

from __future__ import annotations

import os
import signal as _signal
import subprocess
import threading
import time


class CapturedProcess:
    """``argv`` started with stdout and stderr merged into :attr:`lines` (``(monotonic time, text)``)."""

    def __init__(self, name: str, argv: list[str], env: dict, cwd: str | None = None) -> None:
        self.name = name
        self.lines: list[tuple[float, str]] = []
        self.p = subprocess.Popen(argv, env=env, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                  text=True, start_new_session=True)
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()

    def _read(self) -> None:
        for line in self.p.stdout:
            self.lines.append((time.monotonic(), line.rstrip("\n")))

    def first(self, text: str, after: float = 0.0) -> float | None:
        """Arrival time of the first line at or after ``after`` that contains ``text``."""
        for t, line in list(self.lines):
            if t >= after and text in line:
                return t
        return None

    def wait_line(self, text: str, timeout: float, after: float = 0.0) -> float | None:
        """Wait up to ``timeout`` s for such a line; None if it did not come (or the process
        exited without printing it: its last lines are read before giving up)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            t = self.first(text, after)
            if t is not None:
                return t
            if self.p.poll() is not None:
                self._t.join(timeout=1.0)
                return self.first(text, after)
            time.sleep(0.02)
        return None

    def signal(self, sig: int) -> None:
        """Send ``sig`` to the child's process group (nothing if it has exited)."""
        if self.p.poll() is None:
            try:
                os.killpg(self.p.pid, sig)
            except ProcessLookupError:
                pass

    def stop(self, timeout: float = 10.0) -> int:
        """SIGINT, then SIGKILL after ``timeout`` s; returns the exit code."""
        if self.p.poll() is None:
            self.signal(_signal.SIGINT)
            try:
                self.p.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.signal(_signal.SIGKILL)
                self.p.wait(timeout=5)
        return self.p.returncode

    def tail(self, n: int = 30) -> str:
        return "\n".join(line for _, line in self.lines[-n:])
