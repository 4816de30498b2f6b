#!/usr/bin/env python
"""Stop an escort with SIGINT, again and again, in a running team: does any stop hang?

    .venv/bin/python bench/sigint_stops.py --stops 100            # the issue-11 acceptance run
    .venv/bin/python bench/sigint_stops.py --stops 10 --json out.json --gdb

A simulator (lockstep, a quiet world, episodes forever) and escorts 0 and 1 run throughout; escort
2 is started, waits until the simulator logs that it joined, runs ``--dwell`` seconds and gets
SIGINT -- what Ctrl-C does. The time from the signal to the process's exit is measured (waitpid
in this process); a stop that takes longer than ``--linger`` (3 s) counts as lingering, one not
over after ``--hang`` (20 s) as a hang (with ``--gdb`` every thread's stack is saved first), and
it is then SIGKILLed so the series goes on. Exit status 0 when no stop lingered and every stop
exited 0, else 1.

Every process runs on its own ROS domain with LOCALHOST discovery, so parallel runs do not meet.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from escort_agent.ros.captured import CapturedProcess  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
QUIET = {"obstacles.count": 0, "payload.speed": 0.001, "episode.max_steps": 1000000}


class Child(CapturedProcess):
    """A ROS child of these benches (run from the repository root)."""

    def __init__(self, name: str, argv: list[str], env: dict) -> None:
        super().__init__(name, argv, env, cwd=ROOT)


def isolated_env(domain_id: int | None, base: int) -> dict:
    """The children's environment: the project's ROS setup, loopback discovery only, and a DDS
    domain of their own (``domain_id``, or ``base + pid % 50``)."""
    from escort_sim.ros.runtime import prepare_environment

    env = prepare_environment(dict(os.environ))
    env.update(ROS_DOMAIN_ID=str(domain_id if domain_id is not None else base + os.getpid() % 50),
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")
    env.pop("ROS_STATIC_PEERS", None)
    return env


def _params(d: dict) -> list[str]:
    out: list[str] = []
    for k, v in d.items():
        out += ["-p", f"{k}:={str(v).lower() if isinstance(v, bool) else v}"]
    return out


def write_zero_policy(path: str) -> str:
    """A valid exported policy that always answers (0, 0) (cheap; the stop is what is measured)."""
    import torch

    from escort_agent.export import META_FILE, make_metadata, quiet_jit
    from escort_sim.config import SimConfig

    class Zero(torch.nn.Module):
        def forward(self, obs: torch.Tensor) -> torch.Tensor:
            if obs.dim() == 2:
                return torch.zeros(2)
            return torch.zeros(obs.size(0), 2)

    meta = make_metadata(SimConfig().replace(**QUIET), "compact", trained=False, train_steps=0,
                         extra={"note": "bench: zero policy"})
    with quiet_jit():
        torch.jit.save(torch.jit.script(Zero()), path, _extra_files={META_FILE: json.dumps(meta)})
    return path


def gdb_stacks(pid: int) -> str:
    try:
        out = subprocess.run(["gdb", "-p", str(pid), "-batch", "-ex", "thread apply all bt"],
                             capture_output=True, text=True, timeout=60)
        return out.stdout[-20000:]
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"gdb failed: {exc}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--stops", type=int, default=100)
    ap.add_argument("--dwell", type=float, default=0.5, help="seconds escort 2 runs after joining")
    ap.add_argument("--linger", type=float, default=3.0, help="a stop slower than this lingers")
    ap.add_argument("--hang", type=float, default=20.0, help="a stop not over after this is a hang")
    ap.add_argument("--domain-id", type=int, default=None)
    ap.add_argument("--gdb", action="store_true", help="save every thread's stack of a hung process")
    ap.add_argument("--json", default="", help="write the results here")
    args = ap.parse_args(argv)

    env = isolated_env(args.domain_id, base=150)
    py = sys.executable
    tmp = tempfile.mkdtemp(prefix="escort-stops-")
    policy = write_zero_policy(os.path.join(tmp, "zero.pt"))
    agent_argv = lambda k: [py, "-m", "escort_agent.ros.agent_node", "--id", str(k), "--policy", policy,  # noqa: E731
                            "--ros-args"] + _params({**QUIET, "use_sim_time": True})
    team: list[Child] = []
    results: list[dict] = []
    hung_stacks: list[str] = []
    load0 = os.getloadavg()[0]
    try:
        sim = Child("sim", [py, "-m", "escort_sim.ros.sim_node", "--ros-args"]
                    + _params({**QUIET, "mode": "lockstep", "escort_timeout": 2.0}), env)
        team.append(sim)
        if sim.wait_line("escort_sim: mode=", 60) is None:
            raise SystemExit("the simulator did not start:\n" + sim.tail())
        for k in (0, 1):
            team.append(Child(f"escort_{k}", agent_argv(k), env))
        for k in (0, 1):
            if sim.wait_line(f"escort {k} joined", 60) is None:
                raise SystemExit(f"escort {k} did not join:\n" + sim.tail())
        for i in range(args.stops):
            t_start = time.monotonic()
            a = Child("escort_2", agent_argv(2), env)
            joined = sim.wait_line("escort 2 joined", 60, after=t_start)
            if joined is None:
                a.signal(signal.SIGKILL)
                a.p.wait()
                raise SystemExit(f"stop {i}: escort 2 did not join:\n{sim.tail()}\n{a.tail()}")
            time.sleep(args.dwell)
            t_sig = time.monotonic()
            a.signal(signal.SIGINT)
            rc, hung = None, False
            try:
                rc = a.p.wait(timeout=args.hang)
            except subprocess.TimeoutExpired:
                hung = True
                if args.gdb:
                    hung_stacks.append(gdb_stacks(a.p.pid))
                a.signal(signal.SIGKILL)
                rc = a.p.wait()
            dt = time.monotonic() - t_sig
            a._t.join(timeout=2)
            watchdog = any("shutdown watchdog" in line for _, line in a.lines)
            results.append({"stop": i, "exit_s": round(dt, 3), "rc": rc, "hung": hung, "watchdog": watchdog,
                            "start_to_join_s": round(joined - t_start, 3)})
            print(f"stop {i:3d}: exit after {dt:6.3f} s, rc {rc}{' HUNG' if hung else ''}"
                  f"{' (watchdog)' if watchdog else ''}", flush=True)
            # let the simulator see it leave before the next one starts
            sim.wait_line("escort 2 left", 10, after=t_sig)
        alive = all(c.p.poll() is None for c in team)
    finally:
        for c in team:
            c.signal(signal.SIGINT)
        for c in team:
            try:
                c.p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                c.signal(signal.SIGKILL)
                c.p.wait()
    times = sorted(r["exit_s"] for r in results)
    n = len(times)
    summary = {
        "stops": n,
        "hangs": sum(r["hung"] for r in results),
        "lingered_over_s": args.linger,
        "lingered": sum(r["exit_s"] > args.linger for r in results),
        "nonzero_exit": sum(r["rc"] != 0 for r in results),
        "watchdog_exits": sum(r["watchdog"] for r in results),
        "exit_s_p50": times[n // 2] if n else None,
        "exit_s_p99": times[min(n - 1, int(0.99 * n))] if n else None,
        "exit_s_max": times[-1] if n else None,
        "team_alive_throughout": alive,
        "load_average_start": load0,
        "load_average_end": os.getloadavg()[0],
    }
    print(json.dumps(summary, indent=1))
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump({"summary": summary, "stops": results, "hung_stacks": hung_stacks}, fh, indent=1)
    ok = summary["lingered"] == 0 and summary["nonzero_exit"] == 0 and alive
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
