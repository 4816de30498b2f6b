"""Static checks of the install / CI / packaging skeleton (no Docker engine, no network)."""

from __future__ import annotations

import os
import re
import shlex
import shutil
import stat
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]

EXPECTED_SCRIPTS = {
    "escort-eval": "escort_agent.eval_cli:main",
    "escort-compare": "escort_sim.compare_cli:main",
    "escort-sim": "escort_sim.ros.sim_node:main",
    "escort-launch": "escort_agent.ros.launcher:main",
    "escort-replay": "escort_sim.ros.replay_cli:main",
    "escort-record": "escort_sim.ros.record_node:main",
    "escort-agent": "escort_agent.ros.agent_node:main",
    "escort-train": "escort_agent.train:main",
    "escort-paper": "escort_agent.paper.cli:main",
}
EXPECTED_PACKAGES = ["escort_sim", "escort_sim.ros", "escort_agent", "escort_agent.ros", "escort_agent.paper",
                     "escort_msgs_py", "escort_rl"]
ENTRY_POINT_RE = re.compile(r"^[A-Za-z_]\w*(\.[A-Za-z_]\w*)*:[A-Za-z_]\w*(\.[A-Za-z_]\w*)*$")


@pytest.fixture(scope="module")
def pyproject() -> dict:
    with open(REPO / "pyproject.toml", "rb") as f:
        return tomllib.load(f)


@pytest.fixture(scope="module")
def console_scripts(pyproject) -> dict[str, str]:
    return pyproject["project"]["scripts"]


# --------------------------------------------------------------------------- pyproject.toml

def test_pyproject_basics(pyproject):
    proj = pyproject["project"]
    assert "3.11" in proj["requires-python"]
    deps = proj.get("dependencies", [])
    # installs come from requirements.txt; a torch here would let pip pull a CUDA build
    assert not any(re.match(r"\s*torch\b", d) for d in deps), deps
    find = pyproject["tool"]["setuptools"]["packages"]["find"]
    assert sorted(find["include"]) == sorted(EXPECTED_PACKAGES)
    readme = proj.get("readme")
    if readme:
        assert (REPO / readme).is_file()


def test_declared_packages_exist():
    for pkg in EXPECTED_PACKAGES:
        init = REPO / pkg.replace(".", "/") / "__init__.py"
        assert init.is_file(), f"package {pkg} has no {init.relative_to(REPO)}"


def test_console_scripts(console_scripts):
    assert console_scripts == EXPECTED_SCRIPTS


@pytest.mark.parametrize("name", sorted(EXPECTED_SCRIPTS))
def test_console_script_targets_are_well_formed(console_scripts, name):
    target = console_scripts[name]
    assert ENTRY_POINT_RE.match(target), f"{name} = {target!r} is not 'pkg.module:function'"
    module = target.split(":")[0]
    pkg_dir = REPO / Path(*module.split(".")[:-1])
    assert (pkg_dir / "__init__.py").is_file(), f"{name}: package directory {pkg_dir} missing"
    assert module.split(".")[0] in {p.split(".")[0] for p in EXPECTED_PACKAGES}


def test_pytest_configuration(pyproject):
    ini = pyproject["tool"]["pytest"]["ini_options"]
    assert ini["testpaths"] == ["tests"]
    assert int(ini["timeout"]) == 300
    marker_names = {m.split(":")[0].strip() for m in ini["markers"]}
    assert {"slow", "ros", "multiproc"} <= marker_names
    assert any("sre_parse" in w or "lark" in w for w in ini["filterwarnings"])


# --------------------------------------------------------------------------- scripts

@pytest.mark.parametrize("rel", ["setup.sh", "scripts/run_tests.sh", ".ci/run"])
def test_shell_scripts_are_executable_bash(rel):
    path = REPO / rel
    assert path.is_file()
    assert path.stat().st_mode & stat.S_IXUSR, f"{rel} is not executable"
    text = path.read_text()
    assert text.startswith("#!/usr/bin/env bash") or text.startswith("#!/bin/bash")
    res = subprocess.run(["bash", "-n", str(path)], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr


def test_strict_mode():
    for rel in ("setup.sh", ".ci/run"):
        assert "set -euo pipefail" in (REPO / rel).read_text(), rel


def test_ci_runs_exactly_the_readme_commands():
    ci = (REPO / ".ci/run").read_text()
    readme = (REPO / "README.md").read_text()
    ran = re.findall(r"^\s*step\s+\w+\s+(make \w+)\s*$", ci, flags=re.M)
    assert ran == ["make demo", "make test"], ran
    for cmd in ran:
        assert cmd in readme


def _make_targets() -> set[str]:
    text = (REPO / "Makefile").read_text()
    return set(re.findall(r"^([A-Za-z][\w-]*)\s*:(?!=)", text, flags=re.M))


def test_makefile_targets_and_demo_cmd():
    assert {"setup", "demo", "test", "bench", "demo-only"} <= _make_targets()
    text = (REPO / "Makefile").read_text()
    assert len(re.findall(r"^DEMO_CMD\s*\??=", text, flags=re.M)) == 1
    if shutil.which("make"):
        # under `make test` the parent make's MAKEFLAGS/MAKELEVEL would add "Entering directory" lines
        env = {k: v for k, v in os.environ.items() if k not in ("MAKEFLAGS", "MAKELEVEL", "MFLAGS")}
        res = subprocess.run(["make", "--no-print-directory", "-n", "demo", "test"], cwd=REPO,
                             capture_output=True, text=True, env=env)
        assert res.returncode == 0, res.stderr
        lines = res.stdout.splitlines()
        assert lines[0].strip() == "./setup.sh"
        assert any("scripts/run_tests.sh" in ln for ln in lines)


def _run_tests_sh(*args: str) -> subprocess.CompletedProcess:
    venv = Path(sys.prefix)
    env = dict(os.environ, VENV=str(venv))
    return subprocess.run([str(REPO / "scripts/run_tests.sh"), *args], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=120)


def test_run_tests_no_tests_collected_is_a_failure():
    # select nothing: pytest exits 5, the wrapper must turn that into a failure
    res = _run_tests_sh("-q", "-p", "no:cacheprovider", "tests/test_packaging.py",
                        "-k", "this_matches_no_test_at_all")
    assert res.returncode == 1, (res.returncode, res.stdout, res.stderr)
    assert "no tests" in res.stderr


def test_run_tests_passes_other_exit_codes_through():
    assert _run_tests_sh("--version").returncode == 0
    assert _run_tests_sh("--no-such-pytest-option").returncode == 4  # pytest usage error


# --------------------------------------------------------------------------- docker

def _dockerfile_instructions(path: Path) -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) with line continuations joined and comments dropped."""
    out, buf = [], ""
    for raw in path.read_text().splitlines():
        line = raw.strip()
        if not buf and (not line or line.startswith("#")):
            continue
        if line.endswith("\\"):
            buf += line[:-1] + " "
            continue
        buf += line
        word, _, rest = buf.strip().partition(" ")
        out.append((word.upper(), rest.strip()))
        buf = ""
    return out


def _copy_sources(args: str) -> list[str]:
    if args.startswith("["):
        import json
        parts = json.loads(args)
    else:
        parts = shlex.split(args)
    flags = [p for p in parts if p.startswith("--")]
    paths = [p for p in parts if not p.startswith("--")]
    if any(f.startswith("--from") for f in flags):
        return []  # from another stage / image, not the build context
    return paths[:-1]


def test_dockerfile_copies_existing_files():
    dockerfile = REPO / "docker" / "Dockerfile"
    instr = _dockerfile_instructions(dockerfile)
    assert instr[0][0] in ("FROM", "ARG")
    assert any(k == "FROM" and v.startswith("python:3.11-slim") for k, v in instr)
    copies = [v for k, v in instr if k in ("COPY", "ADD")]
    assert copies, "the Dockerfile copies nothing"
    ignored = set()
    ign = REPO / "docker" / "Dockerfile.dockerignore"
    if ign.is_file():
        ignored = {ln.strip() for ln in ign.read_text().splitlines()
                   if ln.strip() and not ln.startswith("#")}
    for args in copies:
        for src in _copy_sources(args):
            if src in (".", "./"):
                continue
            matches = list(REPO.glob(src))
            assert matches, f"Dockerfile copies {src!r}, which does not exist in the build context (repo root)"
            assert src not in ignored, f"{src} is copied but excluded by Dockerfile.dockerignore"
    assert any("setup.sh" in v for k, v in instr if k == "RUN")
    assert any(k == "CMD" for k, _ in instr)


def test_docker_cmd_is_a_make_target():
    instr = _dockerfile_instructions(REPO / "docker" / "Dockerfile")
    cmd = [v for k, v in instr if k == "CMD"][-1]
    import json
    argv = json.loads(cmd) if cmd.startswith("[") else shlex.split(cmd)
    if argv[0] == "make":
        assert set(argv[1:]) <= _make_targets()


def _service_commands(service: dict) -> list[str]:
    tokens: list[str] = []
    for key in ("entrypoint", "command"):
        value = service.get(key)
        if value is None:
            continue
        items = value if isinstance(value, list) else shlex.split(value)
        for item in items:
            tokens.extend(shlex.split(item.replace("$$", "$")) if " " in item else [item])
    return tokens


def test_compose_services_use_declared_entry_points(console_scripts):
    compose = yaml.safe_load((REPO / "docker" / "compose.yaml").read_text())
    services = compose["services"]
    assert {"sim", "escort"} <= set(services)
    for name, svc in services.items():
        build = svc.get("build")
        if build is not None:
            ctx = (REPO / "docker" / (build["context"] if isinstance(build, dict) else build)).resolve()
            assert ctx == REPO, f"{name}: build context {ctx} is not the repository root"
            if isinstance(build, dict) and "dockerfile" in build:
                assert (ctx / build["dockerfile"]).is_file()
        used = [t for t in _service_commands(svc) if t.startswith("escort-")]
        assert used, f"service {name} runs no escort-* entry point"
        for t in used:
            assert t in console_scripts, f"service {name} runs {t}, not a console script in pyproject.toml"
    assert "ESCORT_ID" in services["escort"].get("environment", {})


# --------------------------------------------------------------------------- README

def test_readme_mentions_commands_entry_points_and_docs(console_scripts):
    readme = (REPO / "README.md").read_text()
    assert "make demo" in readme and "make test" in readme
    for name in console_scripts:
        assert name in readme, f"README does not list {name}"
    for doc in ("architecture.md", "model.md", "performance.md", "training.md", "ros.md"):
        assert f"docs/{doc}" in readme
    assert (REPO / "docs" / "architecture.md").is_file()
