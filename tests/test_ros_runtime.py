"""escort_sim.ros.runtime: every ROS entry point starts the same way (environment, DDS profile,
--ros-args, signals, shutdown, exit codes)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from test_mcap_synth import synth  # noqa: F401

pytestmark = pytest.mark.ros

rclpy = pytest.importorskip("rclpy")

from escort_sim.ros import runtime  # noqa: E402

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _entry_points(recording: str):
    """(prog, main, arguments before --ros-args) of the four ROS entry points."""
    from escort_agent.ros import agent_node
    from escort_sim.ros import record_node, replay_cli, sim_node

    return [
        ("escort-sim", sim_node.main, []),
        ("escort-agent", agent_node.main, ["--id", "0", "--policy", "untrained"]),
        ("escort-record", record_node.main, ["--all", "--duration", "1", "-o", recording + ".rec.mcap"]),
        ("escort-replay", replay_cli.main, ["play", recording]),
    ]


def test_every_entry_point_starts_through_runtime_run(synth, monkeypatch):  # noqa: F811
    """sim, agent, record and replay play all hand their --ros-args to runtime.run."""
    calls = []

    def fake_run(prog, ros_argv, body, *, bad_input=(), exit_process=False):
        calls.append((prog, list(ros_argv)))
        return 0

    monkeypatch.setattr(runtime, "run", fake_run)
    for prog, main, args in _entry_points(synth.path):
        assert main([*args, "--ros-args", "-r", "__node:=renamed"]) == 0, prog
    assert [c[0] for c in calls] == ["escort-sim", "escort-agent", "escort-record", "escort-replay"]
    for prog, argv in calls:
        assert argv[-3:] == ["--ros-args", "-r", "__node:=renamed"], (prog, argv)


def test_malformed_ros_args_exit_2(synth, capsys):  # noqa: F811
    for prog, main, args in _entry_points(synth.path):
        assert main([*args, "--ros-args", "-p"]) == 2, prog
        err = capsys.readouterr().err
        assert f"{prog}: error:" in err and "-p" in err, (prog, err)


def test_run_prepares_the_process_and_cleans_up(monkeypatch, isolated_ros_env):
    monkeypatch.delenv("FASTRTPS_DEFAULT_PROFILES_FILE", raising=False)
    monkeypatch.delenv("FASTDDS_DEFAULT_PROFILES_FILE", raising=False)
    monkeypatch.delenv("ESCORT_DDS_PROFILE", raising=False)
    seen = {}
    before = signal.getsignal(signal.SIGTERM)

    def body(session):
        seen["profile"] = os.environ.get("FASTRTPS_DEFAULT_PROFILES_FILE")
        seen["ok"] = rclpy.ok()
        node = session.add(rclpy.create_node("runtime_probe"))
        seen["node"] = node.get_fully_qualified_name()
        os.kill(os.getpid(), signal.SIGTERM)  # becomes a stop request, not a dead test process
        t0 = time.monotonic()
        reason = session.spin(node, until=lambda: time.monotonic() - t0 > 5.0)
        seen["reason"], seen["signal"] = reason, session.signal_name
        return 7

    rc = runtime.run("probe", ["probe", "--ros-args", "-r", "__ns:=/probe_ns"], body)
    assert rc == 7
    assert seen["profile"] and os.path.isfile(seen["profile"]) and seen["ok"]
    assert seen["node"] == "/probe_ns/runtime_probe"  # --ros-args reached rclpy.init
    assert (seen["reason"], seen["signal"]) == ("signal", "SIGTERM")
    assert signal.getsignal(signal.SIGTERM) is before and not rclpy.ok()


def test_a_session_spins_its_nodes_in_one_executor(isolated_ros_env):
    """escort-agent spins twice (the id check, then the run): the node must stay in one executor.
    In two EventsExecutors the idle one kept queueing its events: +3 MB/min in a soak."""
    seen = {}

    def body(session):
        node = session.add(rclpy.create_node("spin_twice"))
        for _ in range(2):
            t0 = time.monotonic()
            session.spin(node, until=lambda: time.monotonic() - t0 > 0.2)
            seen.setdefault("executors", []).append(session.executor)
        seen["nodes"] = list(session.executor.get_nodes())
        return 0

    assert runtime.run("probe", ["probe"], body) == 0
    first, second = seen["executors"]
    assert first is second and len(seen["nodes"]) == 1


def test_run_turns_bad_input_into_exit_2(capsys, isolated_ros_env):
    class Bad(Exception):
        pass

    def body(session):
        raise Bad("parameter x=1 is invalid: expected y")

    assert runtime.run("probe", ["probe"], body, bad_input=(Bad,)) == 2
    assert "probe: error: parameter x=1 is invalid" in capsys.readouterr().err
    assert not rclpy.ok()


def test_prepare_environment_for_children():
    env = runtime.prepare_environment({"PATH": "/bin"})
    assert env["RMW_IMPLEMENTATION"] == "rmw_fastrtps_cpp" and sys.prefix in env["AMENT_PREFIX_PATH"]
    assert os.path.isfile(env["FASTRTPS_DEFAULT_PROFILES_FILE"])
    mine = runtime.prepare_environment({"FASTRTPS_DEFAULT_PROFILES_FILE": "/my.xml"})
    assert mine["FASTRTPS_DEFAULT_PROFILES_FILE"] == "/my.xml"


@pytest.mark.multiproc
def test_escort_record_honours_ros_args(tmp_path, ros_domain_id):
    """A real escort-record process renamed with --ros-args -r __node:=... shows up under that
    name (before, escort-record passed no arguments to rclpy.init)."""
    from rclpy.context import Context

    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    out = tmp_path / "r.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "escort_sim.ros.record_node", "--all", "--duration", "20",
                             "-o", str(out), "--ros-args", "-r", "__node:=renamed_recorder"],
                            cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    ctx = Context()
    try:
        rclpy.init(context=ctx, domain_id=ros_domain_id)
        node = rclpy.create_node("watcher", context=ctx)
        deadline = time.monotonic() + 30.0
        names = []
        while time.monotonic() < deadline and "renamed_recorder" not in names:
            time.sleep(0.1)
            names = node.get_node_names()
        assert "renamed_recorder" in names, names
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=20)
        assert proc.returncode == 0, err
        assert "wrote" in err and out.is_file()
        node.destroy_node()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        rclpy.try_shutdown(context=ctx)


@pytest.mark.parametrize("hold_gil", [False, True])
def test_a_hung_teardown_is_cut_short(hold_gil):
    """The Fast DDS teardown deadlock, simulated: a teardown that never returns. The watchdog
    ends the process with the exit code it was going to return, one line on stderr; when the hang
    holds the GIL (a C call that never returns), faulthandler's C timer ends it half a second
    later (exit code 1, every thread's stack)."""
    import textwrap

    script = textwrap.dedent(f"""
        import ctypes, threading
        from escort_sim.ros import runtime

        def hang():
            print("tearing down", flush=True)
            if {hold_gil}:
                ctypes.PyDLL(None).sleep(30)    # blocks in C, GIL held
            else:
                threading.Event().wait(30)      # blocks, GIL released
        runtime.bounded_teardown("prog", hang, 0, timeout_s=1.0)
        print("not reached", flush=True)
    """)
    t0 = time.monotonic()
    p = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=30)
    took = time.monotonic() - t0
    assert "tearing down" in p.stdout and "not reached" not in p.stdout
    if hold_gil:
        assert p.returncode == 1 and "Timeout (0:00:01.500000)!" in p.stderr, p.stderr
    else:
        assert p.returncode == 0, p.stderr
        assert "prog: shutdown watchdog: the ROS teardown did not finish within 1 s" in p.stderr
    assert took < 1.5 + 3.0, f"took {took:.1f} s (interpreter start included)"
