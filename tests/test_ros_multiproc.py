"""The ROS 2 runtime as separate OS processes: live join/leave, SIGKILL, restart, the launcher.

Each test runs on its own ROS domain with LOCALHOST discovery (conftest ``ros_subprocess_env``);
every wait is bounded, every process is killed at the end whatever happens.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

import pytest

pytestmark = [pytest.mark.ros, pytest.mark.multiproc]

rclpy = pytest.importorskip("rclpy")
torch = pytest.importorskip("torch")

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# A quiet world: no obstacles, a crawling payload, a very long episode -- nothing ends the
# episode during the test, so "the episode goes on" is exact.
QUIET = {"obstacles.count": 0, "payload.speed": 0.001, "episode.max_steps": 1000000}


def write_zero_policy(path: str, cfg) -> str:
    """A valid exported policy that always answers (0, 0): escorts hold still."""
    from escort_agent.export import META_FILE, make_metadata, quiet_jit

    class Zero(torch.nn.Module):
        def forward(self, obs: torch.Tensor) -> torch.Tensor:
            if obs.dim() == 2:
                return torch.zeros(2)
            return torch.zeros(obs.size(0), 2)

    meta = make_metadata(cfg, "compact", trained=False, train_steps=0, extra={"note": "test: zero policy"})
    with quiet_jit():
        torch.jit.save(torch.jit.script(Zero()), path, _extra_files={META_FILE: json.dumps(meta)})
    return path


class Proc:
    """A child process whose output lines are collected with their arrival time."""

    def __init__(self, name: str, argv: list[str], env: dict) -> None:
        self.name = name
        self.lines: list[tuple[float, str]] = []
        self.p = subprocess.Popen(argv, env=env, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                  text=True, start_new_session=True)
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()

    def _read(self) -> None:
        for line in self.p.stdout:
            self.lines.append((time.monotonic(), line.rstrip("\n")))

    def first(self, text: str) -> float | None:
        for t, line in list(self.lines):
            if text in line:
                return t
        return None

    def wait_line(self, text: str, timeout: float) -> float:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            t = self.first(text)
            if t is not None:
                return t
            if self.p.poll() is not None:
                time.sleep(0.2)
                t = self.first(text)
                if t is not None:
                    return t
                raise AssertionError(f"{self.name} exited ({self.p.returncode}) before printing {text!r}:\n"
                                     + self.output())
            time.sleep(0.02)
        raise AssertionError(f"{self.name} did not print {text!r} within {timeout} s:\n" + self.output())

    def output(self) -> str:
        return "\n".join(line for _, line in self.lines[-60:])

    def kill(self, sig=signal.SIGKILL) -> None:
        if self.p.poll() is None:
            try:
                os.killpg(self.p.pid, sig)
            except ProcessLookupError:
                pass

    def stop(self, timeout: float = 10.0) -> int:
        if self.p.poll() is None:
            self.kill(signal.SIGINT)
            try:
                self.p.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.kill(signal.SIGKILL)
                self.p.wait(timeout=5)
        self._t.join(timeout=2)
        return self.p.returncode


def _p(d: dict) -> list[str]:
    out = []
    for k, v in d.items():
        out += ["-p", f"{k}:={str(v).lower() if isinstance(v, bool) else v}"]
    return out


class EventListener:
    """A node in the test process on the children's domain: /escort_sim/events with arrival times."""

    def __init__(self, domain_id: int) -> None:
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from std_msgs.msg import String

        from escort_msgs_py import events, qos, topics

        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=domain_id)
        self.node = rclpy.create_node("event_listener", context=self.ctx)
        self.events: list[tuple[float, dict]] = []
        self.node.create_subscription(String, topics.EVENTS,
                                      lambda m: self.events.append((time.monotonic(), events.parse_event(m))),
                                      qos.EVENTS_QOS)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop.is_set():
            self.ex.spin_once(timeout_sec=0.02)

    def find(self, kind: str, after: float = 0.0, **fields) -> list[tuple[float, dict]]:
        return [(t, e) for t, e in list(self.events)
                if e["kind"] == kind and t >= after and all(e.get(k) == v for k, v in fields.items())]

    def wait(self, kind: str, timeout: float, after: float = 0.0, **fields) -> tuple[float, dict]:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            found = self.find(kind, after, **fields)
            if found:
                return found[0]
            time.sleep(0.01)
        raise AssertionError(f"no {kind} event {fields} within {timeout} s; got "
                             f"{[e for _, e in self.events][-15:]}")

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.ex.shutdown(timeout_sec=1)
        self.node.destroy_node()
        self.ctx.try_shutdown()


@pytest.fixture
def zero_policy(tmp_path):
    from escort_sim.config import SimConfig

    return write_zero_policy(str(tmp_path / "zero.pt"), SimConfig().replace(**QUIET))


@pytest.mark.timeout(90)
def test_join_kill_restart(ros_subprocess_env, ros_domain_id, zero_policy):
    """2 escorts, add a third, SIGKILL one, restart it: events, <= 1 s timings, the episode goes on."""
    env = ros_subprocess_env
    py = sys.executable
    procs: list[Proc] = []
    listener = EventListener(ros_domain_id)

    def agent(k: int) -> Proc:
        pr = Proc(f"escort_{k}", [py, "-m", "escort_agent.ros.agent_node", "--id", str(k), "--policy", zero_policy,
                                  "--ros-args"] + _p({**QUIET, "use_sim_time": True}), env)
        procs.append(pr)
        return pr

    try:
        sim = Proc("sim", [py, "-m", "escort_sim.ros.sim_node", "--ros-args"]
                   + _p({**QUIET, "mode": "lockstep", "escort_timeout": 0.5}), env)
        procs.append(sim)
        sim.wait_line("escort_sim: mode=lockstep", 40)
        listener.wait("episode_start", 20)
        a0, a1 = agent(0), agent(1)
        timings = {}
        for k, a in ((0, a0), (1, a1)):
            ready = a.wait_line(f"escort {k} ready", 40)
            t, _ = listener.wait("escort_joined", 10, escort=k)
            timings[f"join_{k}"] = t - ready
        a2 = agent(2)
        ready = a2.wait_line("escort 2 ready", 40)
        t, _ = listener.wait("escort_joined", 10, escort=2)
        timings["join_2_mid_episode"] = t - ready
        time.sleep(0.5)
        # SIGKILL escort 1: no clean exit, its DDS participant lingers in the graph (~20 s)
        t_kill = time.monotonic()
        a1.kill(signal.SIGKILL)
        a1.p.wait(timeout=5)
        t_left, ev = listener.wait("escort_left", 5, after=t_kill, escort=1)
        timings["leave_after_sigkill"] = t_left - t_kill
        assert ev["reason"] == "timeout"
        # the others go on
        steps_at_kill = ev["step"]
        time.sleep(1.0)
        # restart it with the same id while the dead instance is still in the graph
        a1b = agent(1)
        ready = a1b.wait_line("escort 1 ready", 40)
        t, ev_join = listener.wait("escort_joined", 10, after=t_left, escort=1)
        timings["rejoin_after_restart"] = t - ready
        assert ev_join["step"] > steps_at_kill
        time.sleep(1.0)
        assert a1b.first("scan triples") is None and a1b.p.poll() is None
        # a clean exit (SIGINT) of escort 2: left with reason shutdown, quickly
        t_int = time.monotonic()
        a2.kill(signal.SIGINT)
        t_left2, ev2 = listener.wait("escort_left", 5, after=t_int, escort=2)
        timings["leave_after_sigint"] = t_left2 - t_int
        assert ev2["reason"] == "shutdown"
        assert a2.p.wait(timeout=10) == 0
        # the one episode went on throughout: no episode_end, escort 0 never left
        assert not listener.find("episode_end"), listener.find("episode_end")
        assert not listener.find("escort_left", escort=0)
        assert len(listener.find("episode_start")) == 1
        print("timings (s):", {k: round(v, 3) for k, v in timings.items()})
        for name, value in timings.items():
            assert value <= 1.0, f"{name} took {value:.2f} s (> 1 s); all: {timings}\n{sim.output()}"
        assert sim.stop() == 0, sim.output()[-4000:]
        summary = "\n".join(line for _, line in sim.lines)
        assert "=== escort-sim summary ===" in summary
        for pr in (a0, a1b):
            assert pr.stop() == 0, pr.output()
    finally:
        for pr in procs:
            pr.kill(signal.SIGKILL)
            try:
                pr.p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                pass
        listener.close()


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


def _launch_pids(lines: list[tuple[float, str]]) -> dict[str, int]:
    out = {}
    for _, line in lines:
        if line.startswith("[launch] started ") and "(pid " in line:
            name = line.split("started ", 1)[1].split(" ", 1)[0]
            out[name] = int(line.rsplit("(pid ", 1)[1].rstrip(")"))
    return out


@pytest.mark.timeout(90)
def test_launcher_runs_episodes_and_prints_summary(ros_subprocess_env, ros_domain_id, zero_policy):
    env = ros_subprocess_env
    la = Proc("launch", [sys.executable, "-m", "escort_agent.ros.launcher", "--escorts", "2", "--obstacles", "5",
                         "--episodes", "2", "--policy", zero_policy, "--domain-id", str(ros_domain_id),
                         "--localhost", "--set", "episode.max_steps=30"], env)
    try:
        la.p.wait(timeout=80)
    finally:
        la.kill(signal.SIGKILL)
    la._t.join(timeout=2)
    out = la.output()
    assert la.p.returncode == 0, out
    assert "[sim]" in out and "[escort_0]" in out and "[escort_1]" in out
    text = "\n".join(line for _, line in la.lines)
    assert "success rate" in text and "escort-sim summary" not in text  # the table, unprefixed
    table = [line for _, line in la.lines if line and not line.startswith("[")]
    assert any(line.split()[0] == "1" for line in table if line.split())  # episode 1 row
    pids = _launch_pids(la.lines)
    assert set(pids) == {"sim", "escort_0", "escort_1"}
    assert not any(_alive(p) for p in pids.values())


@pytest.mark.timeout(90)
def test_launcher_ctrl_c_stops_everything(ros_subprocess_env, ros_domain_id, zero_policy):
    env = ros_subprocess_env
    la = Proc("launch", [sys.executable, "-m", "escort_agent.ros.launcher", "--escorts", "2", "--episodes", "0",
                         "--policy", zero_policy, "--domain-id", str(ros_domain_id), "--localhost",
                         "--grace", "5"] + sum((["--set", f"{k}={v}"] for k, v in QUIET.items()), []), env)
    try:
        la.wait_line("escort 0 joined", 60)
        la.wait_line("escort 1 joined", 20)
        pids = _launch_pids(la.lines)
        assert len(pids) == 3 and all(_alive(p) for p in pids.values())
        t0 = time.monotonic()
        os.killpg(la.p.pid, signal.SIGINT)  # what Ctrl-C in a terminal does
        rc = la.p.wait(timeout=30)
        assert time.monotonic() - t0 < 15
    finally:
        la.kill(signal.SIGKILL)
    la._t.join(timeout=2)
    assert rc == 0, la.output()
    assert not any(_alive(p) for p in pids.values()), "orphan processes left"
    assert "steps" in la.output()  # the sim's summary came through


@pytest.mark.timeout(90)
def test_launcher_fails_when_a_child_fails(ros_subprocess_env, ros_domain_id, zero_policy):
    env = ros_subprocess_env
    la = Proc("launch", [sys.executable, "-m", "escort_agent.ros.launcher", "--escorts", "1", "--episodes", "1",
                         "--policy", zero_policy, "--domain-id", str(ros_domain_id), "--localhost",
                         "--sim-arg", "obstacles.count:=-3"], env)
    try:
        rc = la.p.wait(timeout=60)
    finally:
        la.kill(signal.SIGKILL)
    la._t.join(timeout=2)
    assert rc == 2, la.output()
    assert "obstacles.count" in la.output()
    pids = _launch_pids(la.lines)
    assert not any(_alive(p) for p in pids.values())
