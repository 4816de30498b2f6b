"""ROS parameters of the escort nodes, the bringup params file, the launcher's plumbing and the
exact-stamp synchronizer (no running ROS graph needed except where a node is constructed)."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
import time
import xml.etree.ElementTree as ET

import pytest

yaml = pytest.importorskip("yaml")

from escort_sim.config import SimConfig, flatten, flatten_mapping  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BRINGUP = os.path.join(ROOT, "ros_ws", "src", "escort_bringup")
PARAMS_YAML = os.path.join(BRINGUP, "config", "escort.yaml")


# ====================================================================== the params file


def test_params_yaml_matches_config_tree():
    from escort_sim.ros.params import AGENT_NODE_PARAMS, SIM_NODE_PARAMS

    with open(PARAMS_YAML, encoding="utf-8") as fh:
        data = yaml.safe_load(fh)
    assert set(data) == {"/**", "escort_sim", "/*/*"}
    shared = flatten_mapping(data["/**"]["ros__parameters"])
    defaults = flatten(SimConfig())
    assert list(shared) == list(defaults), "config leaves missing or extra in escort.yaml"
    for key, value in defaults.items():
        assert shared[key] == value and type(shared[key]) is type(value), \
            f"escort.yaml {key}: {shared[key]!r}, config tree default {value!r}"
    sim = data["escort_sim"]["ros__parameters"]
    assert set(sim) == set(SIM_NODE_PARAMS)
    for key, p in SIM_NODE_PARAMS.items():
        assert sim[key] == p.default, key
    agent = data["/*/*"]["ros__parameters"]
    assert set(agent) <= set(AGENT_NODE_PARAMS) | {"use_sim_time"}
    assert agent["use_sim_time"] is False and agent["stamped"] is True  # escorts read no clock (docs/ros.md)


def test_bringup_package_files():
    for rel in ("package.xml", "setup.py", "setup.cfg", "resource/escort_bringup", "config/escort.yaml",
                "launch/escort.launch.py"):
        assert os.path.exists(os.path.join(BRINGUP, rel)), rel
    pkg = ET.parse(os.path.join(BRINGUP, "package.xml")).getroot()
    assert pkg.findtext("name") == "escort_bringup"
    assert pkg.find("export").findtext("build_type") == "ament_python"
    with open(os.path.join(BRINGUP, "setup.cfg")) as fh:
        assert "lib/escort_bringup" in fh.read()
    for rel in ("setup.py", "launch/escort.launch.py"):
        with open(os.path.join(BRINGUP, rel)) as fh:
            ast.parse(fh.read(), rel)
    with open(os.path.join(BRINGUP, "setup.py")) as fh:
        text = fh.read()
    assert "escort_sim.ros.sim_node:main" in text and "escort_agent.ros.agent_node:main" in text


@pytest.mark.ros
def test_rcl_parses_params_file_for_both_node_kinds(ros_context, tmp_path):
    """The real rcl YAML parser applies the sections as documented (nested keys -> dotted)."""
    rclpy = pytest.importorskip("rclpy")
    from rclpy.context import Context

    path = tmp_path / "p.yaml"
    with open(PARAMS_YAML, encoding="utf-8") as fh:
        data = yaml.safe_load(fh)
    data["/**"]["ros__parameters"]["obstacles"]["count"] = 30
    data["/**"]["ros__parameters"]["world"]["size"] = 60  # an int for a float leaf
    data["escort_sim"]["ros__parameters"]["seed"] = 7
    path.write_text(yaml.safe_dump(data))
    ctx = Context()
    rclpy.init(context=ctx, args=["x", "--ros-args", "--params-file", str(path)],
               domain_id=ros_context.get_domain_id())
    try:
        from escort_sim.ros.params import declare_sim_parameters

        sim = rclpy.create_node("escort_sim", context=ctx)
        s = declare_sim_parameters(sim)
        assert s.cfg.obstacles.count == 30 and s.cfg.world.size == 60.0 and s.seed == 7
        assert s.mode == "lockstep" and s.cfg.lidar.n_beams == 512
        agent = rclpy.create_node("escort_3", namespace="/escort_3", context=ctx)
        over = {k: p.value for k, p in agent._parameter_overrides.items()}
        assert over["obstacles.count"] == 30 and over["use_sim_time"] is False and "seed" not in over
        sim.destroy_node()
        agent.destroy_node()
    finally:
        ctx.try_shutdown()


# ====================================================================== parameter validation


@pytest.mark.ros
@pytest.mark.parametrize("params, fragment", [
    ({"obstacles.count": "abc"}, "obstacles.count='abc' is invalid: expected an integer"),
    ({"obstacles.count": 500}, "obstacles.count"),
    ({"mode": "fast"}, "expected lockstep or realtime"),
    ({"episodes": -1}, "episodes=-1"),
    ({"obstacles.cuont": 3}, "did you mean obstacles.count"),
    ({"wait_for_escorts": 9}, "wait_for_escorts"),
    ({"step_timeout": 0.0}, "step_timeout"),
])
def test_bad_sim_parameters_raise_param_error(ros_context, params, fragment):
    rclpy = pytest.importorskip("rclpy")
    from rclpy.parameter import Parameter

    from escort_sim.ros.params import ParamError, declare_sim_parameters

    node = rclpy.create_node("escort_sim", context=ros_context,
                             parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
    try:
        with pytest.raises(ParamError) as err:
            declare_sim_parameters(node)
        assert fragment in str(err.value)
    finally:
        node.destroy_node()


@pytest.mark.ros
def test_int_given_for_float_leaf_is_accepted(ros_context):
    rclpy = pytest.importorskip("rclpy")
    from rclpy.parameter import Parameter

    from escort_sim.ros.params import declare_sim_parameters

    node = rclpy.create_node("escort_sim", context=ros_context, parameter_overrides=[
        Parameter("world.size", value=60), Parameter("rate", value=2), Parameter("payload.transform", value=True)])
    try:
        s = declare_sim_parameters(node)
        assert s.cfg.world.size == 60.0 and isinstance(s.cfg.world.size, float) and s.rate == 2.0
        assert s.cfg.payload.transform is True
    finally:
        node.destroy_node()


def _run(argv, env_extra=None, timeout=60):
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="OFF", PYTHONUNBUFFERED="1", **(env_extra or {}))
    return subprocess.run([sys.executable, "-m", *argv], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.ros
@pytest.mark.multiproc
def test_sim_cli_bad_parameters_exit_2():
    for args, fragment in ((["-p", "obstacles.count:=abc"], "obstacles.count"),
                           (["--params-file", "/nonexistent/escort.yaml"], "params file")):
        r = _run(["escort_sim.ros.sim_node", "--ros-args", *args])
        assert r.returncode == 2, r.stderr
        assert fragment in r.stderr and "Traceback" not in r.stderr


@pytest.mark.ros
@pytest.mark.multiproc
def test_sim_refuses_bad_runs_at_start(tmp_path):
    """An unwritable summary_file, a params-file section for no node of ours, a physically broken
    world, a goal beyond the time limit and escort_timeout < step_timeout: exit 2 at start, before
    any step (they used to fail at exit with status 0, or run silently)."""
    typo = tmp_path / "typo.yaml"
    typo.write_text("escort_simm:\n  ros__parameters:\n    episodes: 3\n")
    cases = [
        (["-p", "summary_file:=/nonexistent/x.json"], "summary_file='/nonexistent/x.json' is invalid: folder"),
        (["-p", f"summary_file:={tmp_path}"], "is a folder"),
        (["--params-file", str(typo)], "section 'escort_simm' names no node of this system (did you mean escort_sim?)"),
        (["-p", "payload.speed:=0.1"], "payload.speed=0.1 is invalid: expected >= 0.2 m/s"),
        (["-p", "escorts.max_speed:=1000000.0"], "escorts.max_speed=1000000.0 is invalid"),
        (["-p", "escort_timeout:=0.2", "-p", "step_timeout:=1.0"], "escort_timeout=0.2 is invalid: expected >= step_timeout"),
    ]
    for args, fragment in cases:
        t0 = time.monotonic()
        r = _run(["escort_sim.ros.sim_node", "--ros-args", *args])
        assert r.returncode == 2, (args, r.stdout[-2000:], r.stderr[-2000:])
        assert fragment in r.stderr and "Traceback" not in r.stderr, (args, r.stderr)
        assert "escort_sim: mode=" not in r.stderr + r.stdout  # refused before the node ran
        assert time.monotonic() - t0 < 60


@pytest.mark.ros
@pytest.mark.multiproc
def test_agent_cli_bad_policy_exit_2(tmp_path):
    from escort_agent.export import export_untrained

    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"not a zip archive")
    good = tmp_path / "p.pt"
    export_untrained(good, SimConfig(), "compact")
    cases = [
        (["--policy", str(tmp_path / "missing.pt")], "not found"),
        (["--policy", str(corrupt)], "not a TorchScript policy archive"),
        (["--policy", str(good), "--ros-args", "-p", "lidar.n_beams:=256"], "lidar.n_beams"),
    ]
    for args, fragment in cases:
        r = _run(["escort_agent.ros.agent_node", "--id", "0", *args])
        assert r.returncode == 2, (args, r.stdout, r.stderr)
        assert fragment in r.stderr and "Traceback" not in r.stderr, r.stderr


# ====================================================================== helpers without a graph


def test_exact_stamp_sync():
    pytest.importorskip("rclpy")
    from escort_agent.ros.agent_node import ExactStampSync

    s = ExactStampSync(3, max_pending=4)
    assert s.add(0, 10, "a0") is None
    assert s.add(2, 10, "c0") is None
    assert s.add(0, 20, "a1") is None
    assert s.add(1, 10, "b0") == ["a0", "b0", "c0"]
    # out of order across stamps: 20 completes; nothing older is left pending
    assert s.add(2, 20, "c1") is None and s.add(1, 20, "b1") == ["a1", "b1", "c1"]
    # an incomplete older set is dropped when a newer one completes
    s.add(0, 30, "x")
    for c in range(3):
        out = s.add(c, 40, c)
    assert out == [0, 1, 2] and s.dropped == 1 and not s._pending
    # bounded memory
    for t in range(100, 110):
        s.add(0, t, t)
    assert len(s._pending) <= 4


def test_launcher_builds_children(tmp_path):
    from escort_agent.ros import launcher

    args = launcher.build_parser().parse_args(
        ["--escorts", "2", "--obstacles", "30", "--episodes", "3", "--seed", "5", "--record", "run.mcap",
         "--set", "payload.transform=true", "--plain-twist"])
    kids = launcher.build_children(args, "/p.pt")
    assert [c.name for c in kids] == ["sim", "escort_0", "escort_1"]
    sim = " ".join(kids[0].argv)
    for frag in ("-m escort_sim.ros.sim_node --ros-args", "obstacles.count:=30", "episodes:=3", "seed:=5",
                 "wait_for_escorts:=2", "payload.transform:=true", f"record:={os.path.abspath('run.mcap')}"):
        assert frag in sim
    agent = " ".join(kids[2].argv)
    for frag in ("-m escort_agent.ros.agent_node --id 1 --policy /p.pt --ros-args",
                 "stamped:=false", "obstacles.count:=30"):
        assert frag in agent
    assert "use_sim_time" not in agent  # escorts on wall time unless --sim-time (a params file may set it)
    timed = launcher.build_children(launcher.build_parser().parse_args(["--escorts", "1", "--sim-time"]), "/p.pt")
    assert "use_sim_time:=true" in " ".join(timed[1].argv) and "use_sim_time" not in " ".join(timed[0].argv)
    cfg = launcher.launch_config(args)
    assert cfg.obstacles.count == 30 and cfg.escorts.count == 2 and cfg.payload.transform


def test_launcher_reads_params_file_config():
    from escort_agent.ros import launcher

    cfg = launcher._config_from_params_file(PARAMS_YAML)
    assert cfg == SimConfig()


def test_supervisor_prefixes_lines_and_prints_the_summary_last():
    """A child printing the simulator's summary markers (escort_sim.ros.summary, the one
    definition print_summary writes) gets its other lines prefixed and the summary printed last."""
    import io

    from escort_agent.ros.supervisor import Child, Launcher
    from escort_sim.ros.summary import SUMMARY_BEGIN, SUMMARY_END

    code = (f"print('hello'); print({SUMMARY_BEGIN!r}); print('the table'); print({SUMMARY_END!r}); "
            f"print('bye')")
    out = io.StringIO()
    rc = Launcher([Child("sim", [sys.executable, "-c", code])], dict(os.environ), out=out).run()
    text = out.getvalue()
    assert rc == 0
    assert "[sim] hello" in text and "[sim] bye" in text
    assert "the table" in text and "[sim] the table" not in text
    assert text.rstrip().endswith("the table")


def test_launcher_rejects_bad_options(capsys, tmp_path):
    from escort_agent.ros import launcher

    assert launcher.main(["--set", "obstacles.cnt=3"]) == 2
    assert "did you mean obstacles.count" in capsys.readouterr().err
    assert launcher.main(["--policy", "/nonexistent.pt"]) == 2
    assert launcher.main(["--episodes", "-1"]) == 2
    assert launcher.main(["--domain-id", "999"]) == 2
    assert launcher.main(["--max-respawns", "-1"]) == 2
    capsys.readouterr()
    assert launcher.main(["--set", "payload.speed=0.1"]) == 2
    assert "every episode would time out" in capsys.readouterr().err
    typo = tmp_path / "typo.yaml"
    typo.write_text("/escort_sim:\n  ros__parameters: {}\nescort_simm:\n  ros__parameters:\n    seed: 3\n")
    assert launcher.main(["--params-file", str(typo)]) == 2
    assert "section 'escort_simm' names no node of this system" in capsys.readouterr().err


def test_dds_profile(tmp_path):
    from escort_sim.ros.runtime import FASTDDS_PROFILE_XML, ensure_dds_profile

    ET.fromstring(FASTDDS_PROFILE_XML.split("?>", 1)[1])
    env = {"RMW_IMPLEMENTATION": "rmw_fastrtps_cpp"}
    path = ensure_dds_profile(env)
    assert path and os.path.isfile(path) and env["FASTRTPS_DEFAULT_PROFILES_FILE"] == path
    mine = {"FASTRTPS_DEFAULT_PROFILES_FILE": "/my/profile.xml"}
    assert ensure_dds_profile(mine) is None and mine["FASTRTPS_DEFAULT_PROFILES_FILE"] == "/my/profile.xml"
    assert ensure_dds_profile({"ESCORT_DDS_PROFILE": "0"}) is None
    assert ensure_dds_profile({"RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"}) is None


def test_default_policy_is_the_shipped_one_for_the_team(tmp_path):
    from escort_agent.ros.launcher import default_policy

    for name in ("escorts3_obs50.pt", "escorts3_obs20.pt", "escorts1-6_obs50.pt", "escorts2_obs50.eval.json",
                 "notes.pt"):
        (tmp_path / name).write_bytes(b"")
    assert default_policy(3, 50, tmp_path).path.name == "escorts3_obs50.pt"
    assert default_policy(3, 25, tmp_path).path.name == "escorts3_obs20.pt"  # nearest obstacle count
    pick = default_policy(5, 50, tmp_path)
    assert pick.path.name == "escorts1-6_obs50.pt" and "teams of 1-6" in pick.describe()
    assert default_policy(7, 50, tmp_path) is None
    # the repository's models/ has one for the demo's team
    assert default_policy(3, 50).path.name == "escorts3_obs50.pt"


def test_launcher_without_policy_uses_the_shipped_one_or_says_why(tmp_path, monkeypatch, capsys):
    from escort_agent.ros import launcher

    seen = {}

    def fake_run(self, sim_name="sim"):
        seen["argv"] = [c.argv for c in self.children]
        return 0

    monkeypatch.setattr(launcher.Launcher, "run", fake_run)
    assert launcher.main(["--escorts", "3", "--obstacles", "50"]) == 0
    out = capsys.readouterr().out
    assert "no --policy given: using models/escorts3_obs50.pt" in out or "escorts3_obs50.pt (the shipped" in out
    agents = [a for a in seen["argv"] if "escort_agent.ros.agent_node" in a]
    assert len(agents) == 3 and all(a[a.index("--policy") + 1].endswith("models/escorts3_obs50.pt") for a in agents)
    monkeypatch.setattr(launcher, "MODELS_DIR", tmp_path)  # nothing shipped
    assert launcher.main(["--escorts", "3"]) == 2
    err = capsys.readouterr().err
    assert "no shipped policy for 3 escorts" in err and "--policy untrained" in err
