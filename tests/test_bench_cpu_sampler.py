"""bench/_cpu_sampler.py: CPU per step from /proc samples, only the run's own ROS processes."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
from _cpu_sampler import AGENT_MODULE, SIM_MODULE, CpuSampler  # noqa: E402


def test_per_step_uses_the_middle_of_each_busy_span():
    s = CpuSampler(domain=7)
    # start-up burst (2 s of CPU in 0.1 s of samples), then 0.5 cores for 10 s, then idle
    ramp = [(0.1 * i, 0.2 * i) for i in range(11)]
    busy = [(1.0 + 0.25 * i, 2.0 + 0.125 * i) for i in range(1, 41)]
    idle = [(11.0 + 0.25 * i, 7.0) for i in range(1, 9)]
    s.series = {"1": {"kind": "sim", "samples": ramp + busy + idle},
                "2": {"kind": "escort", "samples": [(0.25 * i, 0.25 * i) for i in range(40)]},  # 1 core
                "3": {"kind": "escort", "samples": [(0.0, 1.0), (1.0, 1.0)]}}                  # too few: left out
    r = s.rates()
    assert set(r) == {"1", "2"}
    assert r["1"][1] == pytest.approx(0.5) and r["2"][1] == pytest.approx(1.0)
    assert s.per_step(500.0) == {"sim": 1000, "escorts": [2000], "escort_mean": 2000}
    assert CpuSampler(domain=7).per_step(500.0) is None and s.per_step(0.0) is None


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="needs /proc")
def test_samples_only_the_processes_of_its_domain():
    spin = "import sys, time\nend = time.time() + float(sys.argv[1])\nwhile time.time() < end: pass"
    procs = [subprocess.Popen([sys.executable, "-c", spin, "2.5", module], env=dict(os.environ, ROS_DOMAIN_ID=dom))
             for module, dom in ((AGENT_MODULE, "201"), (SIM_MODULE, "201"), (AGENT_MODULE, "202"))]
    # a launcher's child is a Python process without the node's module until it execs the node
    later = ("import os, sys, time\ntime.sleep(0.4)\n"
             f"os.execv(sys.executable, [sys.executable, '-c', {spin!r}, '2.0', {AGENT_MODULE!r}])")
    procs.append(subprocess.Popen([sys.executable, "-c", later], env=dict(os.environ, ROS_DOMAIN_ID="201")))
    try:
        with CpuSampler(domain=201, period=0.05) as s:
            time.sleep(2.0)
    finally:
        for p in procs:
            p.wait()
    kinds = {pid: v["kind"] for pid, v in s.series.items()}
    assert sorted(kinds.values()) == ["escort", "escort", "sim"]
    assert str(procs[2].pid) not in kinds  # another domain: another run
    for kind, cores in s.rates().values():
        assert 0.15 < cores < 1.2, (kind, cores)  # a busy loop: about one core (three share 2 cores)
