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

from escort_agent.ros.captured import CapturedProcess  # noqa: E402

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


class Proc(CapturedProcess):
    """A child of these tests: waiting for a line that does not come is a test failure."""

    def __init__(self, name: str, argv: list[str], env: dict) -> None:
        super().__init__(name, argv, env, cwd=ROOT)

    def wait_line(self, text: str, timeout: float, after: float = 0.0) -> float:
        t = super().wait_line(text, timeout, after)
        if t is not None:
            return t
        state = f"exited ({self.p.returncode}) before printing" if self.p.poll() is not None else \
            f"did not print within {timeout} s"
        raise AssertionError(f"{self.name} {state} {text!r}:\n" + self.output())

    def output(self) -> str:
        return self.tail(60)

    def kill(self, sig=signal.SIGKILL) -> None:
        self.signal(sig)

    def stop(self, timeout: float = 10.0) -> int:
        rc = super().stop(timeout)
        self._t.join(timeout=2)
        return rc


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


def _sim(env, **params) -> Proc:
    return Proc("sim", [sys.executable, "-m", "escort_sim.ros.sim_node", "--ros-args"]
                + _p({**QUIET, "mode": "lockstep", **params}), env)


def _agent(env, k: int, policy: str, *extra: str, **params) -> Proc:
    return Proc(f"escort_{k}", [sys.executable, "-m", "escort_agent.ros.agent_node", "--id", str(k), "--policy",
                                policy, *extra, "--ros-args"] + _p({**QUIET, "use_sim_time": True, **params}), env)


def _kill_all(procs, listener=None) -> None:
    for pr in procs:
        pr.kill(signal.SIGKILL)
        try:
            pr.p.wait(timeout=5)
        except subprocess.TimeoutExpired:
            pass
    if listener is not None:
        listener.close()


@pytest.mark.timeout(120)
def test_join_kill_restart(ros_subprocess_env, ros_domain_id, zero_policy):
    """2 escorts, add a third, SIGKILL one (suspended in place at once), restart it (the new
    instance takes the id over and rejoins), stop another with SIGINT: events, <= 1 s timings,
    the episode goes on."""
    env = ros_subprocess_env
    procs: list[Proc] = []
    listener = EventListener(ros_domain_id)

    def agent(k: int) -> Proc:
        pr = _agent(env, k, zero_policy)
        procs.append(pr)
        return pr

    try:
        sim = _sim(env, escort_timeout=0.5, step_timeout=0.5)
        procs.append(sim)
        sim.wait_line("escort_sim: mode=lockstep", 40)
        listener.wait("episode_start", 20)
        a0, a1 = agent(0), agent(1)
        timings = {}
        for k, a in ((0, a0), (1, a1)):
            ready = a.wait_line(f"escort {k} ready", 60)
            t, _ = listener.wait("escort_joined", 10, escort=k)
            timings[f"join_{k}"] = t - ready
        a2 = agent(2)
        ready = a2.wait_line("escort 2 ready", 60)
        t, _ = listener.wait("escort_joined", 10, escort=2)
        timings["join_2_mid_episode"] = t - ready
        time.sleep(0.5)
        # SIGKILL escort 1: no clean exit, its DDS participant lingers in the graph (~20 s)
        t_kill = time.monotonic()
        a1.kill(signal.SIGKILL)
        a1.p.wait(timeout=5)
        t_sus, ev = listener.wait("escort_suspended", 5, after=t_kill, escort=1)
        timings["suspended_after_sigkill"] = t_sus - t_kill
        assert ev["reason"] == "timeout"
        steps_at_kill = ev["step"]
        t_left, ev = listener.wait("escort_left", 5, after=t_sus, escort=1)
        assert ev["reason"] == "timeout"  # escort_remove_timeout (2 s) later: out of the world
        # restart it with the same id while the dead instance is still in the graph
        a1b = agent(1)
        ready = a1b.wait_line("escort 1 ready", 60)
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
        # the one episode went on throughout: no episode_end, escort 0 never left (on two loaded
        # cores it may be suspended for a slow answer and resume at once: not checked here)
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
        _kill_all(procs, listener)


def _two_escorts_then_stop_one(env, procs: list, listener, policy: str, *, escort_remove_timeout: float):
    """A lockstep sim (1 s escort and step timeouts) with escorts 0 and 1; SIGSTOP escort 1 once
    both have joined. Returns (sim, escort 1's Proc, time of its escort_suspended event)."""
    sim = _sim(env, wait_for_escorts=2, escort_timeout=1.0, step_timeout=1.0,
               escort_remove_timeout=escort_remove_timeout)
    procs.append(sim)
    sim.wait_line("escort_sim: mode=lockstep", 40)
    procs += [_agent(env, 0, policy), _agent(env, 1, policy)]
    a1 = procs[-1]
    listener.wait("escort_joined", 60, escort=1)
    listener.wait("escort_joined", 10, escort=0)
    time.sleep(1.0)
    t_stop = time.monotonic()
    a1.kill(signal.SIGSTOP)
    t_sus, _ = listener.wait("escort_suspended", 5, after=t_stop, escort=1)
    return sim, a1, t_sus


@pytest.mark.timeout(120)
def test_sigstop_sigcont_resumes_in_place(ros_subprocess_env, ros_domain_id, zero_policy):
    """A hung-then-resumed escort (SIGSTOP, SIGCONT) is suspended and resumes once it answers a
    triple sent since its suspension: within 1.5 s of SIGCONT (0.02-0.11 s measured), without the
    2 s join fallback, without a respawn (no second escort_joined), and without flapping (no second
    suspension once it runs again: its first answers are its backlog, and resuming on those
    stalled the lockstep on it while DDS still held its newer scans back)."""
    env = ros_subprocess_env
    procs: list[Proc] = []
    listener = EventListener(ros_domain_id)
    try:
        # 1 s timeouts: on two loaded cores a 0.5 s answer is not a hang (the flapping check below)
        sim, a1, _ = _two_escorts_then_stop_one(env, procs, listener, zero_policy, escort_remove_timeout=5.0)
        time.sleep(1.0)  # hung for ~2 s in all: well within escort_timeout + escort_remove_timeout
        t_cont = time.monotonic()
        a1.kill(signal.SIGCONT)
        try:
            t_res, _ = listener.wait("escort_resumed", 5, after=t_cont, escort=1)
        except AssertionError as exc:  # seen once in a full-suite run (it left instead), never alone
            raise AssertionError(f"{exc}\n--- escort 1:\n{a1.output()}\n--- simulator:\n{sim.output()}") from None
        time.sleep(3.0)
        # Scans sent while it was stopped are lost; the reliable reader delivers nothing past them
        # until the writer's heartbeat repairs the gap: 2.8-3.0 s at Fast DDS's 3 s heartbeat
        # period, 0.02-0.11 s at the 0.1 s of the project's DDS profile (runtime.FASTDDS_PROFILE_XML)
        assert t_res - t_cont <= 1.5, f"resumed {t_res - t_cont:.2f} s after SIGCONT"
        rejected = listener.find("command_rejected", after=t_cont, escort=1)
        assert rejected and rejected[0][1]["reason"] == "late", "its backlog answer must not be applied"
        assert len(listener.find("escort_joined", escort=1)) == 1, "respawned instead of resumed"
        assert len(listener.find("escort_suspended", escort=1)) == 1, "it flapped"
        assert not listener.find("escort_left", escort=1)
        assert "adding it anyway" not in sim.output() and "did not match" not in sim.output()
        print(f"resumed {t_res - t_cont:.3f} s after SIGCONT")
    finally:
        for pr in procs:
            pr.kill(signal.SIGCONT)
        _kill_all(procs, listener)


@pytest.mark.timeout(120)
def test_sigstop_past_the_remove_timeout_rejoins_without_flapping(ros_subprocess_env, ros_domain_id,
                                                                   zero_policy):
    """An escort hung for longer than escort_timeout + escort_remove_timeout leaves the world; on
    SIGCONT the same instance rejoins (spawned anew) on its first answer -- a backlog one, as
    nothing is sent to an evicted escort -- and then keeps answering: no second suspension (the
    flapping the 0.1 s heartbeat of the project's DDS profile prevents: a newer scan held back
    behind a lost one would otherwise arrive up to 3 s late)."""
    env = ros_subprocess_env
    procs: list[Proc] = []
    listener = EventListener(ros_domain_id)
    try:
        sim, a1, t_sus = _two_escorts_then_stop_one(env, procs, listener, zero_policy, escort_remove_timeout=1.0)
        t_left, ev = listener.wait("escort_left", 5, after=t_sus, escort=1)
        assert ev["reason"] == "timeout"
        time.sleep(0.5)
        t_cont = time.monotonic()
        a1.kill(signal.SIGCONT)
        try:
            t_join, _ = listener.wait("escort_joined", 5, after=t_cont, escort=1)
        except AssertionError as exc:  # seen once in a full-suite run, not alone: keep what both processes said
            raise AssertionError(f"{exc}\n--- escort 1:\n{a1.output()}\n--- simulator:\n{sim.output()}") from None
        time.sleep(3.0)
        assert t_join - t_cont <= 1.5, f"rejoined {t_join - t_cont:.2f} s after SIGCONT"
        assert not listener.find("escort_suspended", after=t_join, escort=1), "it flapped"
        assert len(listener.find("escort_left", escort=1)) == 1
        assert a1.p.poll() is None and a1.first("scan triples") is None
        print(f"rejoined {t_join - t_cont:.3f} s after SIGCONT")
    finally:
        for pr in procs:
            pr.kill(signal.SIGCONT)
        _kill_all(procs, listener)


def _sleeper_policy(path: str) -> str:
    """Passes the load probe (random inputs), then emits NaN as soon as its obstacle channel sees
    nothing at all -- always, in the quiet world."""
    from escort_agent.export import META_FILE, make_metadata, quiet_jit
    from escort_sim.config import SimConfig

    cfg = SimConfig().replace(**QUIET)
    r = cfg.lidar.n_beams

    class Sleeper(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.first_obstacle_beam = 2 * r

        def forward(self, obs: torch.Tensor) -> torch.Tensor:
            x = obs if obs.dim() == 3 else obs.unsqueeze(0)
            quiet = (x[:, -1, self.first_obstacle_beam:] >= 1.0).all(dim=-1)
            out = torch.zeros(x.size(0), 2)
            out[quiet] = float("nan")
            return out if obs.dim() == 3 else out[0]

    meta = make_metadata(cfg, "compact", trained=False, train_steps=0, extra={"note": "test: NaN sleeper"})
    with quiet_jit():
        torch.jit.save(torch.jit.script(Sleeper()), path, _extra_files={META_FILE: json.dumps(meta)})
    return path


@pytest.mark.timeout(120)
def test_a_policy_that_turns_bad_is_loud_and_stops_the_escort(ros_subprocess_env, ros_domain_id, tmp_path):
    """It passes the load probe, then outputs NaN: the escort logs the first, publishes
    policy_fault events (relayed by the simulator) and exits with status 1 after max_bad_outputs."""
    env = ros_subprocess_env
    procs: list[Proc] = []
    listener = EventListener(ros_domain_id)
    try:
        sim = _sim(env)
        procs.append(sim)
        sim.wait_line("escort_sim: mode=lockstep", 40)
        a = _agent(env, 0, _sleeper_policy(str(tmp_path / "sleeper.pt")), max_bad_outputs=5)
        procs.append(a)
        assert a.p.wait(timeout=60) == 1, a.output()
        out = a.output()
        assert "policy output (nan, nan) is non-finite" in out
        assert "the policy produced 5 bad outputs in a row (last: nonfinite" in out
        _, ev = listener.wait("policy_fault", 10, escort=0, count=5)
        assert ev["reason"] == "nonfinite" and ev["fatal"] is True and ev["consecutive"] == 5
        assert len(listener.find("policy_fault", escort=0)) == 5
    finally:
        _kill_all(procs, listener)


@pytest.mark.timeout(150)
def test_escorts_notice_a_lost_simulator(ros_subprocess_env, ros_domain_id, zero_policy):
    """The simulator stops: an escort with --exit-on-sim-loss says so and exits (status 1); one
    without says so and waits, and joins the next simulator."""
    env = ros_subprocess_env
    procs: list[Proc] = []
    listener = EventListener(ros_domain_id)
    try:
        sim = _sim(env)
        procs.append(sim)
        sim.wait_line("escort_sim: mode=lockstep", 40)
        quitter = _agent(env, 0, zero_policy, "--exit-on-sim-loss", sim_loss_timeout=1.0)
        waiter = _agent(env, 1, zero_policy, sim_loss_timeout=1.0)
        procs += [quitter, waiter]
        listener.wait("escort_joined", 60, escort=0)
        listener.wait("escort_joined", 60, escort=1)
        t_stop = time.monotonic()
        assert sim.stop() == 0
        assert quitter.p.wait(timeout=20) == 1, quitter.output()
        assert time.monotonic() - t_stop < 10
        assert "simulator lost" in quitter.output() and "exiting (--exit-on-sim-loss)" in quitter.output()
        waiter.wait_line("simulator lost", 20)
        assert waiter.p.poll() is None and "waiting for it to come back" in waiter.output()
        t_new = time.monotonic()
        sim2 = _sim(env)
        procs.append(sim2)
        listener.wait("escort_joined", 60, after=t_new, escort=1)
        waiter.wait_line("simulator is back", 20)
    finally:
        _kill_all(procs, listener)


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
                         "--localhost", "--set", "episode.max_steps=30", "--set", "payload.goal_distance=1.5"], env)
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


@pytest.mark.timeout(150)
@pytest.mark.parametrize("respawn", [False, True])
def test_launcher_keeps_the_team_when_an_escort_dies(ros_subprocess_env, ros_domain_id, zero_policy, respawn):
    """SIGKILL one escort of a running launch: the team goes on (the simulator suspends it and
    takes it out); with --respawn the launcher restarts it and it rejoins <= 1 s after it is ready.
    The launch's exit status says that a child died (1)."""
    env = ros_subprocess_env
    listener = EventListener(ros_domain_id)
    argv = [sys.executable, "-m", "escort_agent.ros.launcher", "--escorts", "2", "--episodes", "0",
            "--policy", zero_policy, "--domain-id", str(ros_domain_id), "--localhost",
            # generous timeouts: on two loaded cores escort 0 must not be suspended for a slow answer
            "--sim-arg", "escort_timeout:=2.0", "--sim-arg", "step_timeout:=2.0"]
    argv += sum((["--set", f"{k}={v}"] for k, v in QUIET.items()), []) + (["--respawn"] if respawn else [])
    la = Proc("launch", argv, env)
    try:
        listener.wait("escort_joined", 90, escort=0)
        listener.wait("escort_joined", 30, escort=1)
        pid = _launch_pids(la.lines)["escort_1"]
        t_kill = time.monotonic()
        os.kill(pid, signal.SIGKILL)
        listener.wait("escort_suspended", 15, after=t_kill, escort=1)
        t_left, _ = listener.wait("escort_left", 15, after=t_kill, escort=1)
        time.sleep(1.0)
        assert la.p.poll() is None, "the launch stopped:\n" + la.output()
        assert not listener.find("escort_left", escort=0) and not listener.find("escort_suspended", escort=0)
        if respawn:
            ready = la.wait_line("escort 1 ready", 60, after=t_kill)
            t_join, _ = listener.wait("escort_joined", 10, after=t_left, escort=1)
            print(f"respawned escort 1 rejoined {t_join - ready:.3f} s after it was ready")
            assert t_join - ready <= 1.0
            assert "respawning it in 1 s (1/5)" in la.output()
        else:
            assert "the team goes on without it" in la.output()
            time.sleep(2.0)
            # one join in the whole output: the first (a line's read time says little: the sim's
            # lines reach us through the launcher's relay, late on loaded cores)
            assert la.p.poll() is None and sum("escort 1 joined" in line for _, line in la.lines) == 1
        os.killpg(la.p.pid, signal.SIGINT)
        rc = la.p.wait(timeout=30)
    finally:
        la.kill(signal.SIGKILL)
        listener.close()
    la._t.join(timeout=2)
    assert rc == 1, la.output()
    assert "escort_1 failed (exit signal SIGKILL)" in la.output()
    assert not any(_alive(p) for p in _launch_pids(la.lines).values()), "orphan processes left"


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
    # the reason is repeated last, after whatever the stopped escorts printed on their way out
    assert "[launch] sim failed (exit status 2): escort-sim: error: parameter obstacles.count=-3 is invalid" \
        in la.tail(3), la.output()
    pids = _launch_pids(la.lines)
    assert not any(_alive(p) for p in pids.values())


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_sigint_stops_of_an_escort_in_a_running_team_are_quick(ros_domain_id):
    """bench/sigint_stops.py with 10 stops: every escort exits 0 within 3 s of SIGINT, none hangs,
    the team runs on (the issue's acceptance run is 100 stops: docs/ros.md, shutdown)."""
    r = subprocess.run([sys.executable, os.path.join(ROOT, "bench", "sigint_stops.py"), "--stops", "10",
                        "--hang", "15", "--domain-id", str(ros_domain_id)], cwd=ROOT, capture_output=True, text=True, timeout=580)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    summary = json.loads(r.stdout[r.stdout.index("{"):])
    assert summary["stops"] == 10 and summary["hangs"] == 0 and summary["lingered"] == 0
    assert summary["exit_s_max"] < 3.0

