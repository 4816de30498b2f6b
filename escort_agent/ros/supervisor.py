"""Process supervision for ``escort-launch``: start children in their own process groups, prefix
their output lines, stop them with SIGINT -> SIGTERM -> SIGKILL, and collect exit statuses.

The launch lives as long as the simulator (the first child, ``sim``). A child that exits with
status 2 (a configuration error: every restart would fail the same way) stops the launch; any
other child that dies is reported and the team goes on without it, or, with ``respawn``, it is
started again after ``respawn_delay`` (at most ``max_respawns`` times per child). The exit status
is 0 only if no child died unexpectedly.

Each child runs in a new process group with ``PR_SET_PDEATHSIG`` (SIGTERM when the launcher
dies, Linux), so even a SIGKILLed launcher leaves no orphans. Lines between the simulator's
summary markers (:data:`escort_sim.ros.summary.SUMMARY_BEGIN` / ``SUMMARY_END``) are kept apart
and printed last, unprefixed. Nothing here knows about ROS.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import IO, Sequence

from escort_sim.ros.summary import SUMMARY_BEGIN, SUMMARY_END

_PR_SET_PDEATHSIG = 1


def _child_preexec() -> None:  # pragma: no cover - runs in the child
    """New process group, and SIGTERM if the launcher dies (Linux)."""
    os.setpgrp()
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except Exception:
        pass


@dataclass
class Child:
    name: str
    argv: list[str]
    proc: subprocess.Popen | None = None
    reader: threading.Thread | None = None
    signalled: bool = False  # we asked it to stop
    summary: list[str] = field(default_factory=list)
    started: float = 0.0
    respawns: int = 0
    reported: bool = False         # its unexpected exit has been logged
    respawn_at: float | None = None
    last_line: str = ""            # its last non-empty output line (outside the summary)


@dataclass(frozen=True)
class Failure:
    """A child that exited unexpectedly: its name, exit code and last output line (the reason,
    repeated at the end of the launch's output, after everything the other children printed)."""

    name: str
    rc: int
    last_line: str


class Launcher:
    def __init__(self, children: list[Child], env: dict[str, str], *, grace: float = 5.0,
                 out: IO[str] | None = None, respawn: bool = False, max_respawns: int = 5,
                 respawn_delay: float = 1.0) -> None:
        self.children = children
        self.env = env
        self.grace = grace
        self.respawn = respawn
        self.max_respawns = max_respawns
        self.respawn_delay = respawn_delay
        self.out = out or sys.stdout
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.failed: list[Failure] = []

    # ---------------------------------------------------------------- output
    def log(self, name: str, line: str) -> None:
        with self._lock:
            self.out.write(f"[{name}] {line}\n")
            self.out.flush()

    def _pump(self, child: Child) -> None:
        in_summary = False
        assert child.proc is not None and child.proc.stdout is not None
        for raw in child.proc.stdout:
            line = raw.rstrip("\n")
            if line.strip() == SUMMARY_BEGIN:
                in_summary = True
                continue
            if line.strip() == SUMMARY_END:
                in_summary = False
                continue
            if in_summary:
                child.summary.append(line)
            else:
                if line.strip():
                    child.last_line = line.strip()
                self.log(child.name, line)

    # ---------------------------------------------------------------- lifecycle
    def start(self) -> None:
        for child in self.children:
            self._spawn(child)

    def _spawn(self, child: Child) -> None:
        if child.reader is not None:
            child.reader.join(timeout=2.0)  # the previous instance's output is drained
        child.proc = subprocess.Popen(
            child.argv, env=self.env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True, bufsize=1, preexec_fn=_child_preexec)
        child.started = time.monotonic()
        child.signalled = child.reported = False
        child.last_line = ""
        child.respawn_at = None
        self.log("launch", f"started {child.name} (pid {child.proc.pid})")
        child.reader = threading.Thread(target=self._pump, args=(child,), daemon=True)
        child.reader.start()

    def request_stop(self, *_a) -> None:
        self._stop.set()

    def _signal(self, child: Child, sig: int) -> None:
        if child.proc is None or child.proc.poll() is not None:
            return
        child.signalled = True
        try:
            os.killpg(child.proc.pid, sig)
        except ProcessLookupError:
            pass

    def stop_all(self, children: Sequence[Child] | None = None) -> None:
        """SIGINT, then SIGTERM, then SIGKILL (each after ``grace``); waits for every child."""
        children = list(children if children is not None else self.children)
        for sig, wait in ((signal.SIGINT, self.grace), (signal.SIGTERM, self.grace / 2),
                          (signal.SIGKILL, 5.0)):
            alive = [c for c in children if c.proc is not None and c.proc.poll() is None]
            if not alive:
                break
            if sig != signal.SIGINT:
                for c in alive:
                    self.log("launch", f"{c.name} still running; sending {signal.Signals(sig).name}")
            for c in alive:
                self._signal(c, sig)
            deadline = time.monotonic() + wait
            while time.monotonic() < deadline and any(c.proc.poll() is None for c in alive):
                time.sleep(0.02)
        for c in children:
            if c.proc is not None:
                try:
                    c.proc.wait(timeout=5.0)
                except subprocess.TimeoutExpired:  # pragma: no cover
                    pass
                # Also reap anything left in the child's group (grandchildren).
                try:
                    os.killpg(c.proc.pid, signal.SIGKILL)
                except (ProcessLookupError, PermissionError):
                    pass
            if c.reader is not None:
                c.reader.join(timeout=2.0)

    def _record_exit(self, child: Child) -> None:
        rc = child.proc.returncode
        ok = rc == 0 or (child.signalled and rc in (-signal.SIGINT, -signal.SIGTERM, 130, 143))
        if not ok and not child.reported:
            self.failed.append(self._failure(child))

    def _failure(self, child: Child) -> Failure:
        if child.reader is not None:
            child.reader.join(timeout=1.0)  # its last lines are read before it is named
        return Failure(child.name, child.proc.returncode, child.last_line)

    @staticmethod
    def _status(rc: int) -> str:
        return f"signal {signal.Signals(-rc).name}" if rc < 0 else f"status {rc}"

    def _died(self, child: Child, now: float) -> bool:
        """A child other than the simulator exited unexpectedly: log it and decide. Returns True
        if the launch must stop (a configuration error)."""
        rc = child.proc.returncode
        child.reported = True
        self.failed.append(self._failure(child))
        if rc == 2:
            self.log("launch", f"{child.name} exited with status 2 (a configuration error); stopping the launch")
            return True
        if self.respawn and child.respawns < self.max_respawns:
            child.respawns += 1
            child.respawn_at = now + self.respawn_delay
            self.log("launch", f"{child.name} exited ({self._status(rc)}); respawning it in "
                               f"{self.respawn_delay:g} s ({child.respawns}/{self.max_respawns}); the team goes on")
        else:
            why = "" if not self.respawn else f" (respawned {child.respawns} times already)"
            self.log("launch", f"{child.name} exited ({self._status(rc)}){why}; the team goes on without it")
        return False

    def run(self, sim_name: str = "sim") -> int:
        """Run until the simulator finishes, a child fails with a configuration error, or a stop
        is requested; escorts that die are reported and (``respawn``) started again."""
        self.start()
        sim = next(c for c in self.children if c.name == sim_name)
        while not self._stop.is_set():
            if sim.proc.poll() is not None:
                break
            now = time.monotonic()
            stop = False
            for c in self.children:
                if c is sim or c.proc.poll() is None:
                    continue
                if c.respawn_at is not None:
                    if now >= c.respawn_at:
                        self._spawn(c)
                elif not c.reported and c.proc.returncode != 0:
                    stop = self._died(c, now) or stop
            if stop:
                break
            self._stop.wait(0.05)
        if self._stop.is_set():
            self.log("launch", "stopping (signal received)")
        self.stop_all()
        for c in self.children:
            self._record_exit(c)
        for f in self.failed:
            said = f": {f.last_line}" if f.last_line else ""
            self.log("launch", f"{f.name} failed (exit {self._status(f.rc)}){said}")
        if sim.summary:
            with self._lock:
                self.out.write("\n".join(sim.summary) + "\n")
                self.out.flush()
        if not self.failed:
            return 0
        codes = [f.rc for f in self.failed]
        return 2 if 2 in codes else 1
