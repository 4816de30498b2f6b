"""docker/compose.yaml: every service's command is run for real (``sh -c`` included) with
stand-ins for the console scripts that record their argv, and that argv is checked with the
entry point's own argument parser -- no Docker engine needed.

Compose's own interpolation is applied first (``${VAR:-default}`` with an empty host
environment, ``$$`` -> ``$``), then the command runs with the service's ``environment``, as in
the container. The escort agent's ``--policy`` must name a shipped file that loads.
"""

from __future__ import annotations

import json
import os
import re
import stat
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

yaml = pytest.importorskip("yaml")

REPO = Path(__file__).resolve().parents[1]
COMPOSE = REPO / "docker" / "compose.yaml"
IMAGE_WORKDIR = "/app"  # docker/Dockerfile: WORKDIR /app, COPY . .

_INTERP = re.compile(r"\$\$|\$\{([A-Za-z_][A-Za-z0-9_]*)(?::?-([^}]*))?\}|\$([A-Za-z_][A-Za-z0-9_]*)")


def interpolate(value, host_env: dict[str, str]):
    """Compose-file interpolation of one value (strings inside lists/dicts too)."""
    if isinstance(value, list):
        return [interpolate(v, host_env) for v in value]
    if isinstance(value, dict):
        return {k: interpolate(v, host_env) for k, v in value.items()}
    if not isinstance(value, str):
        return value

    def sub(m: re.Match) -> str:
        if m.group(0) == "$$":
            return "$"
        name = m.group(1) or m.group(3)
        default = m.group(2)
        got = host_env.get(name)
        return got if got else (default or "")

    return _INTERP.sub(sub, value)


def test_interpolation_follows_compose_rules():
    assert interpolate("a $$HOME ${X:-d} ${Y}", {}) == "a $HOME d "
    assert interpolate(["${X:-d}"], {"X": "v"}) == ["v"]


@pytest.fixture(scope="module")
def console_scripts() -> dict[str, str]:
    data = tomllib.loads((REPO / "pyproject.toml").read_text())
    return data["project"]["scripts"]


@pytest.fixture(scope="module")
def services() -> dict:
    compose = yaml.safe_load(COMPOSE.read_text())
    return {name: interpolate(svc, {}) for name, svc in compose["services"].items()}


def _env_dict(env) -> dict[str, str]:
    if env is None:
        return {}
    if isinstance(env, list):
        return dict(item.split("=", 1) for item in env)
    return {k: "" if v is None else str(v) for k, v in env.items()}


def run_with_stand_ins(command: list[str], env: dict[str, str], scripts, tmp: Path) -> tuple[str, list[str]]:
    """Run ``command`` with every console script replaced by a recorder; (script, its argv)."""
    bindir = tmp / "bin"
    bindir.mkdir(exist_ok=True)
    record = tmp / "argv.json"
    for name in scripts:
        stub = bindir / name
        stub.write_text(f"#!{sys.executable}\nimport json, os, sys\n"
                        f"json.dump([os.path.basename(sys.argv[0]), sys.argv[1:]], open({str(record)!r}, 'w'))\n")
        stub.chmod(stub.stat().st_mode | stat.S_IXUSR)
    full_env = {"PATH": f"{bindir}{os.pathsep}/usr/bin:/bin", **env}
    res = subprocess.run(command, env=full_env, capture_output=True, text=True, timeout=30)
    assert res.returncode == 0, f"{command} failed: {res.stderr}"
    assert record.is_file(), f"{command} ran no console script"
    name, argv = json.loads(record.read_text())
    return name, argv


def _image_path_to_repo(path: str) -> Path:
    p = Path(path)
    if p.is_absolute():
        assert p.is_relative_to(IMAGE_WORKDIR), f"{path} is outside the image's {IMAGE_WORKDIR}"
        return REPO / p.relative_to(IMAGE_WORKDIR)
    return REPO / p


def check_escort_agent(argv: list[str]) -> None:
    from escort_agent.ros.agent_node import build_parser

    from escort_sim.ros.runtime import split_ros_args

    _, rest = split_ros_args("escort-agent", argv)
    try:
        ns = build_parser().parse_args(rest)
    except SystemExit as exc:  # argparse: bad arguments
        pytest.fail(f"escort-agent rejects {argv}: exit {exc.code}")
    assert ns.id >= 0
    assert ns.policy, f"escort-agent {argv}: no --policy (the node would exit 2: policy='' is invalid)"
    if ns.policy != "untrained":
        from escort_agent.policy import load_policy

        from escort_sim.config import SimConfig

        path = _image_path_to_repo(ns.policy)
        assert path.is_file(), f"--policy {ns.policy}: {path} is not in the repository (the image copies it)"
        policy = load_policy(str(path), SimConfig())
        assert policy.trained, f"{ns.policy} is an untrained policy"


def check_escort_sim(argv: list[str]) -> None:
    from escort_sim.ros.runtime import split_ros_args

    parsed = split_ros_args("escort-sim", argv)
    assert parsed is not None, f"escort-sim rejects {argv} (malformed --ros-args)"
    # escort-sim takes ROS arguments only: anything else exits 2 (sim_node.main)
    assert parsed[1] == [], f"escort-sim {argv}: arguments outside --ros-args: {parsed[1]}"


CHECKERS = {"escort-agent": check_escort_agent, "escort-sim": check_escort_sim}


def test_every_service_command_passes_its_entry_points_parser(services, console_scripts, tmp_path):
    assert {"sim", "escort"} <= set(services)
    seen = set()
    for name, svc in services.items():
        command = svc["command"]
        assert isinstance(command, list), f"{name}: use the exec (list) form of command"
        env = _env_dict(svc.get("environment"))
        run_dir = tmp_path / name
        run_dir.mkdir()
        script, argv = run_with_stand_ins(command, env, console_scripts, run_dir)
        assert script in CHECKERS, f"service {name} runs {script}: add a checker for it to this test"
        CHECKERS[script](argv)
        seen.add(script)
    assert seen == {"escort-agent", "escort-sim"}


def test_agent_id_comes_from_the_environment(services, console_scripts, tmp_path):
    svc = services["escort"]
    env = {**_env_dict(svc.get("environment")), "ESCORT_ID": "5"}
    _, argv = run_with_stand_ins(svc["command"], env, console_scripts, tmp_path)
    assert argv[argv.index("--id") + 1] == "5"


def test_checker_catches_the_old_command(console_scripts, tmp_path):
    """The command compose.yaml had before (no --policy) must fail the check."""
    old = ["sh", "-c", 'exec escort-agent --id "${ESCORT_ID}"']
    _, argv = run_with_stand_ins(old, {"ESCORT_ID": "0"}, console_scripts, tmp_path)
    with pytest.raises(AssertionError, match="no --policy"):
        check_escort_agent(argv)
