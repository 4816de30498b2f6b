"""Layering rules from docs/architecture.md, checked on the source with ``ast``.

* ``escort_sim`` outside ``escort_sim/ros/`` is the numerical core: it imports no ROS module
  (rclpy, message packages, ...), no ``mcap`` and no ``torch`` -- not even lazily inside a
  function -- and never ``escort_sim.ros``. It may reach ``escort_agent`` (which pulls torch)
  only lazily, inside a function, e.g. to load a trained policy on request.
* ``escort_msgs_py`` (the ROS contract) imports neither ``torch`` nor ``numba``.

Only real import statements count (``import x``, ``from x import y``, relative imports resolved)
plus ``importlib.import_module("x")`` / ``__import__("x")`` with a literal name; comments and
strings do not.
"""

from __future__ import annotations

import ast
import subprocess
import sys
import textwrap
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

ROS_MESSAGE_PACKAGES = (
    "std_msgs", "geometry_msgs", "sensor_msgs", "nav_msgs", "visualization_msgs",
    "rosgraph_msgs", "builtin_interfaces", "std_srvs", "rcl_interfaces",
)
ROS_RUNTIME = (
    "rclpy", "rosidl_runtime_py", "rosidl_parser", "rpyutils", "ament_index_python",
    "rosbag2_py", "launch", "launch_ros", "action_msgs", "lifecycle_msgs",
    "type_description_interfaces", "service_msgs", "unique_identifier_msgs",
)

# escort_sim core: forbidden anywhere in the file (module level or inside functions).
CORE_FORBIDDEN = ROS_RUNTIME + ROS_MESSAGE_PACKAGES + ("mcap", "torch", "escort_sim.ros")
# escort_sim core: allowed only inside a function body (a lazy import), never at import time.
CORE_FORBIDDEN_AT_MODULE_LEVEL = ("escort_agent",)
MSGS_FORBIDDEN = ("torch", "numba")
# escort_rl (Gymnasium / PettingZoo adapters over EscortEnv): no torch, no ROS, no mcap.
RL_FORBIDDEN = ROS_RUNTIME + ROS_MESSAGE_PACKAGES + ("mcap", "torch", "escort_sim.ros", "escort_agent",
                                                     "escort_msgs_py")


@dataclass(frozen=True)
class ImportRef:
    module: str  # absolute dotted name
    lineno: int
    module_level: bool  # executed at import time (not inside a def/lambda)


def _resolve_relative(module: str | None, level: int, package: str) -> str:
    if level == 0:
        return module or ""
    parts = package.split(".") if package else []
    if level - 1 > len(parts):
        return module or ""  # beyond the top package: leave as written (python would fail)
    base = parts[: len(parts) - (level - 1)]
    if module:
        base.append(module)
    return ".".join(base)


def collect_imports(source: str, package: str = "") -> list[ImportRef]:
    """Every module a source text imports. ``package`` is the importing module's package
    (e.g. ``escort_sim`` for ``escort_sim/env.py``), used to resolve relative imports."""
    tree = ast.parse(source)
    refs: list[ImportRef] = []

    def visit(node: ast.AST, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            nested = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            if isinstance(child, ast.Import):
                for alias in child.names:
                    refs.append(ImportRef(alias.name, child.lineno, not in_function))
            elif isinstance(child, ast.ImportFrom):
                base = _resolve_relative(child.module, child.level, package)
                refs.append(ImportRef(base, child.lineno, not in_function))
                # `from pkg import sub` may import the submodule pkg.sub
                for alias in child.names:
                    if alias.name != "*":
                        refs.append(ImportRef(f"{base}.{alias.name}" if base else alias.name,
                                              child.lineno, not in_function))
            elif isinstance(child, ast.Call) and child.args:
                fn = child.func
                name = fn.attr if isinstance(fn, ast.Attribute) else getattr(fn, "id", None)
                arg = child.args[0]
                if name in ("import_module", "__import__") and isinstance(arg, ast.Constant) \
                        and isinstance(arg.value, str):
                    refs.append(ImportRef(arg.value, child.lineno, not in_function))
            visit(child, nested)

    visit(tree, False)
    return refs


def _matches(module: str, prefix: str) -> bool:
    return module == prefix or module.startswith(prefix + ".")


def violations(source: str, forbidden, package: str = "", forbidden_at_module_level=()) -> list[str]:
    """Human-readable list of forbidden imports in ``source`` (empty if clean)."""
    out = []
    for ref in collect_imports(source, package):
        for prefix in forbidden:
            if _matches(ref.module, prefix):
                out.append(f"line {ref.lineno}: imports {ref.module} (forbidden: {prefix})")
        if ref.module_level:
            for prefix in forbidden_at_module_level:
                if _matches(ref.module, prefix):
                    out.append(f"line {ref.lineno}: imports {ref.module} at module level "
                               f"(only a lazy import inside a function is allowed)")
    return sorted(set(out))


def _package_of(path: Path) -> str:
    # escort_sim/env.py -> escort_sim; escort_sim/__init__.py -> escort_sim (its own package)
    return ".".join(path.relative_to(REPO).parts[:-1])


def _core_files() -> list[Path]:
    root = REPO / "escort_sim"
    return sorted(p for p in root.rglob("*.py")
                  if "ros" not in p.relative_to(root).parts[:-1] and "__pycache__" not in p.parts)


def _msgs_files() -> list[Path]:
    return sorted(p for p in (REPO / "escort_msgs_py").rglob("*.py") if "__pycache__" not in p.parts)


def _rl_files() -> list[Path]:
    return sorted(p for p in (REPO / "escort_rl").rglob("*.py") if "__pycache__" not in p.parts)


def _ids(paths):
    return [str(p.relative_to(REPO)) for p in paths]


# --------------------------------------------------------------------------- the checker itself

def test_checker_flags_forbidden_imports():
    src = textwrap.dedent("""
        import numpy as np
        import rclpy.node
        from std_msgs.msg import Header
        from mcap.writer import Writer
        def f():
            import torch
        import importlib
        m = importlib.import_module("geometry_msgs.msg")
        """)
    found = violations(src, CORE_FORBIDDEN, package="escort_sim")
    text = "\n".join(found)
    for name in ("rclpy.node", "std_msgs.msg", "mcap.writer", "torch", "geometry_msgs.msg"):
        assert name in text, (name, found)
    assert "numpy" not in text


def test_checker_ignores_comments_strings_and_lookalikes():
    src = textwrap.dedent('''
        """This module does not import rclpy or torch."""
        # import rclpy
        import numpy  # not torch
        import torchvision_like_name_is_fine
        import rclpyx
        s = "from std_msgs.msg import String"
        ''')
    assert violations(src, CORE_FORBIDDEN, package="escort_sim") == []


def test_checker_resolves_relative_imports():
    assert violations("from .ros import sim_node\n", CORE_FORBIDDEN, package="escort_sim")
    assert violations("from . import ros\n", CORE_FORBIDDEN, package="escort_sim")
    assert violations("from ..ros.sim_node import main\n", CORE_FORBIDDEN, package="escort_sim.sub")
    assert violations("from .geometry import wrap\n", CORE_FORBIDDEN, package="escort_sim") == []


def test_checker_lazy_escort_agent_only():
    top = "from escort_agent.policy import load_policy\n"
    lazy = "def f():\n    from escort_agent.policy import load_policy\n"
    kw = dict(package="escort_sim", forbidden_at_module_level=CORE_FORBIDDEN_AT_MODULE_LEVEL)
    assert violations(top, CORE_FORBIDDEN, **kw)
    assert violations(lazy, CORE_FORBIDDEN, **kw) == []


def test_checker_msgs_rules():
    assert violations("import numba\n", MSGS_FORBIDDEN)
    assert violations("from torch import Tensor\n", MSGS_FORBIDDEN)
    assert violations("import numpy\nfrom std_msgs.msg import Header\n", MSGS_FORBIDDEN) == []


# --------------------------------------------------------------------------- the repository

def test_core_files_found():
    files = _core_files()
    assert REPO / "escort_sim" / "config.py" in files
    assert not any("ros" in p.relative_to(REPO / "escort_sim").parts[:-1] for p in files)


@pytest.mark.parametrize("path", _core_files(), ids=_ids(_core_files()))
def test_escort_sim_core_imports_no_ros_mcap_or_torch(path: Path):
    found = violations(path.read_text(encoding="utf-8"), CORE_FORBIDDEN, package=_package_of(path),
                       forbidden_at_module_level=CORE_FORBIDDEN_AT_MODULE_LEVEL)
    assert not found, f"{path.relative_to(REPO)} breaks the layering (docs/architecture.md):\n  " \
                      + "\n  ".join(found)


@pytest.mark.parametrize("path", _msgs_files(), ids=_ids(_msgs_files()))
def test_escort_msgs_py_imports_no_torch_or_numba(path: Path):
    found = violations(path.read_text(encoding="utf-8"), MSGS_FORBIDDEN, package=_package_of(path))
    assert not found, f"{path.relative_to(REPO)} breaks the layering:\n  " + "\n  ".join(found)


@pytest.mark.parametrize("path", _rl_files(), ids=_ids(_rl_files()))
def test_escort_rl_imports_no_torch_or_ros(path: Path):
    found = violations(path.read_text(encoding="utf-8"), RL_FORBIDDEN, package=_package_of(path))
    assert not found, f"{path.relative_to(REPO)} breaks the layering:\n  " + "\n  ".join(found)


def test_core_imports_no_rl_library():
    """escort_sim (core and ros/) never needs gymnasium or pettingzoo: those stay in escort_rl."""
    for p in sorted((REPO / "escort_sim").rglob("*.py")):
        found = violations(p.read_text(encoding="utf-8"), ("gymnasium", "pettingzoo", "escort_rl"),
                           package=_package_of(p))
        assert not found, f"{p.relative_to(REPO)}: {found}"


def test_importing_core_loads_no_ros_or_torch():
    """Dynamic cross-check: import every core module in a fresh interpreter and look at
    sys.modules (catches indirect imports through third-party code). Modules that fail to import
    are not this test's business and are skipped here."""
    mods = []
    for p in _core_files():
        rel = p.relative_to(REPO).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        mods.append(".".join(parts))
    tops = tuple(sorted({x.split(".")[0] for x in CORE_FORBIDDEN if not _matches(x, "escort_sim")}))
    code = textwrap.dedent(f"""
        import importlib, sys
        for m in {mods!r}:
            try:
                importlib.import_module(m)
            except Exception as e:  # noqa: BLE001
                print("could not import", m, type(e).__name__, e, file=sys.stderr)
        bad = sorted(m for m in sys.modules
                     if m.split(".")[0] in {tops!r}
                     or m.startswith("escort_sim.ros") or m.split(".")[0] == "escort_agent")
        print(",".join(bad))
        """)
    res = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                         timeout=240)
    assert res.returncode == 0, res.stderr
    loaded = [m for m in res.stdout.strip().split(",") if m]
    assert not loaded, f"importing escort_sim core loaded {loaded}\n{res.stderr}"
