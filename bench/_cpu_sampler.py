"""CPU time per lockstep step of each ROS process of a benchmark run, from ``/proc`` (Linux).

``CpuSampler(domain)`` polls, every ``period`` s in a thread, the cumulative CPU time (user +
system, all threads) of every process whose command line runs the simulator or an escort node
and whose environment has ``ROS_DOMAIN_ID=domain`` (so a run beside other runs is not mixed
in). ``rates()`` turns each process's samples into cores in use over the middle of its busy span
(40 % to 90 % of the samples in which its CPU time grew: start-up and teardown left out), and
``per_step(steps_per_s)`` into µs of CPU a step: ``{"sim": .., "escorts": [..], "escort_mean": ..}``.
Elsewhere (no ``/proc``) it samples nothing and ``per_step`` returns ``None``.
"""

from __future__ import annotations

import os
import threading
import time

SIM_MODULE = "escort_sim.ros.sim_node"
AGENT_MODULE = "escort_agent.ros.agent_node"


def _cpu_s(pid: str, tick: float) -> float | None:
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return (int(fields[11]) + int(fields[12])) / tick  # utime + stime


class CpuSampler:
    def __init__(self, domain: int, period: float = 0.25) -> None:
        self.domain = str(int(domain))
        self.period = float(period)
        self.series: dict[str, dict] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._tick = float(os.sysconf("SC_CLK_TCK")) if hasattr(os, "sysconf") else 100.0

    def __enter__(self) -> "CpuSampler":
        if os.path.isdir("/proc"):
            self._thread = threading.Thread(target=self._run, daemon=True)
            self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()

    def _kind(self, pid: str) -> str | None:
        """"sim", "escort", None (not one of this run's nodes) or "" (not yet: ask again)."""
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as fh:
                cmd = fh.read().split(b"\0")
            if not any(SIM_MODULE.encode() == c or AGENT_MODULE.encode() == c for c in cmd):
                # a Python process may still be the launcher between its fork and the node's exec
                return "" if any(b"python" in c for c in cmd[:1]) else None
            with open(f"/proc/{pid}/environ", "rb") as fh:
                env = fh.read().split(b"\0")
        except OSError:
            return None
        if f"ROS_DOMAIN_ID={self.domain}".encode() not in env:
            return None
        return "sim" if SIM_MODULE.encode() in cmd else "escort"

    def _run(self) -> None:
        kinds: dict[str, str | None] = {}  # pid -> what _kind said ("": ask again)
        while not self._stop.is_set():
            now = time.monotonic()
            for pid in os.listdir("/proc"):
                if not pid.isdigit():
                    continue
                kind = kinds.get(pid, "")
                if kind == "":
                    kind = kinds[pid] = self._kind(pid)
                if not kind:
                    continue
                cpu = _cpu_s(pid, self._tick)
                if cpu is not None:
                    self.series.setdefault(pid, {"kind": kind, "samples": []})["samples"].append((now, cpu))
            self._stop.wait(self.period)

    def rates(self) -> dict[str, tuple[str, float]]:
        """pid -> (kind, cores in use over the middle of its busy span); too few samples: left out."""
        out = {}
        for pid, s in self.series.items():
            x = s["samples"]
            busy = [b for a, b in zip(x, x[1:]) if b[1] > a[1]]
            if len(busy) < 8:
                continue
            a, b = busy[len(busy) * 4 // 10], busy[len(busy) * 9 // 10]
            if b[0] > a[0]:
                out[pid] = (s["kind"], (b[1] - a[1]) / (b[0] - a[0]))
        return out

    def per_step(self, steps_per_s: float) -> dict | None:
        r = self.rates()
        if not r or steps_per_s <= 0:
            return None
        us = lambda cores: round(cores / steps_per_s * 1e6)  # noqa: E731
        escorts = sorted(us(c) for kind, c in r.values() if kind == "escort")
        sims = [us(c) for kind, c in r.values() if kind == "sim"]
        return {"sim": sims[0] if sims else None, "escorts": escorts,
                "escort_mean": round(sum(escorts) / len(escorts)) if escorts else None}
