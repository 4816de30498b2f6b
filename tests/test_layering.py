"""Layering rules from docs/architecture.md, checked on the source with ``ast``.

The project's packages form layers; each may import only the layers below it (:data:`ALLOWED`):

    escort_agent.ros   (escort node, escort-launch)    -> escort_agent, escort_sim.ros, escort_sim, escort_msgs_py
    escort_agent       (torch: networks, PPO, policies) -> escort_sim
    escort_sim.ros     (ROS adapters: sim node, MCAP)   -> escort_sim, escort_msgs_py
    escort_rl          (Gymnasium / PettingZoo adapters) -> escort_sim
    escort_sim         (numerical core)                 -> (nothing of ours)
    escort_msgs_py     (the ROS contract)               -> (nothing of ours)

Every import counts -- module level or lazily inside a function -- and so does a spawned
``[..., "-m", "pkg.module", ...]`` argv literal (a process started from our code depends on that
module as much as an import). On top of the graph, third-party rules: the core imports no ROS,
no ``mcap``, no ``torch`` and no RL library (gymnasium, pettingzoo); ``escort_sim.ros`` no ``torch``
and no RL library; ``escort_msgs_py`` neither ``torch`` nor ``numba``; ``escort_agent`` outside
``ros/`` no ROS; ``escort_rl`` no ``torch`` and no ROS.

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

TORCH = ("torch",)
ROS = ROS_RUNTIME + ROS_MESSAGE_PACKAGES + ("mcap",)
RL_LIBRARIES = ("gymnasium", "pettingzoo")

OURS = ("escort_sim", "escort_agent", "escort_msgs_py", "escort_rl")
ALLOWED: dict[str, frozenset[str]] = {
    "escort_msgs_py": frozenset(),
    "escort_sim": frozenset(),
    "escort_sim.ros": frozenset({"escort_sim", "escort_msgs_py"}),
    "escort_agent": frozenset({"escort_sim"}),
    "escort_agent.ros": frozenset({"escort_agent", "escort_sim.ros", "escort_sim", "escort_msgs_py"}),
    "escort_rl": frozenset({"escort_sim"}),
}
"""layer -> the layers it may import (besides itself)."""
THIRD_PARTY_FORBIDDEN: dict[str, tuple[str, ...]] = {
    "escort_msgs_py": TORCH + ("numba",),
    "escort_sim": ROS + TORCH + RL_LIBRARIES,
    "escort_sim.ros": TORCH + RL_LIBRARIES,
    "escort_agent": ROS,
    "escort_agent.ros": (),
    "escort_rl": ROS + TORCH,
}
CORE_FORBIDDEN = ROS + TORCH + RL_LIBRARIES + ("escort_sim.ros", "escort_agent", "escort_msgs_py", "escort_rl")
MSGS_FORBIDDEN = ("torch", "numba")


def layer_of(module: str) -> str | None:
    """The layer a dotted module name belongs to (the longest matching prefix), None if not ours."""
    best = None
    for layer in ALLOWED:
        if _matches(module, layer) and (best is None or len(layer) > len(best)):
            best = layer
    return best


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
            if isinstance(child, (ast.List, ast.Tuple)):  # [..., "-m", "pkg.module", ...]: a spawn
                elts = child.elts
                for flag, target in zip(elts, elts[1:]):
                    if isinstance(flag, ast.Constant) and flag.value == "-m" \
                            and isinstance(target, ast.Constant) and isinstance(target.value, str):
                        refs.append(ImportRef(target.value, child.lineno, not in_function))
            visit(child, nested)

    visit(tree, False)
    return refs


def _matches(module: str, prefix: str) -> bool:
    return module == prefix or module.startswith(prefix + ".")


def violations(source: str, forbidden, package: str = "") -> list[str]:
    """Human-readable list of forbidden imports in ``source`` (empty if clean)."""
    out = []
    for ref in collect_imports(source, package):
        for prefix in forbidden:
            if _matches(ref.module, prefix):
                out.append(f"line {ref.lineno}: imports {ref.module} (forbidden: {prefix})")
    return sorted(set(out))


def layer_violations(source: str, module: str) -> list[str]:
    """Imports in the source of ``module`` (dotted name) that break :data:`ALLOWED` or
    :data:`THIRD_PARTY_FORBIDDEN` (empty if clean)."""
    layer = layer_of(module)
    assert layer is not None, module
    package = module if module.rsplit(".", 1)[-1] == "__init__" else module.rsplit(".", 1)[0]
    package = package.removesuffix(".__init__")
    out = violations(source, THIRD_PARTY_FORBIDDEN[layer], package)
    for ref in collect_imports(source, package):
        target = layer_of(ref.module)
        if target is not None and target != layer and target not in ALLOWED[layer]:
            out.append(f"line {ref.lineno}: {layer} imports {ref.module} (layer {target}; "
                       f"{layer} may import only {sorted(ALLOWED[layer]) or 'nothing of ours'})")
    return sorted(set(out))


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """A cycle ``[a, b, ..., a]`` in a directed graph, or None (depth-first search)."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def dfs(n: str) -> list[str] | None:
        state[n] = 1
        stack.append(n)
        for m in sorted(graph.get(n, ())):
            if state.get(m) == 1:
                return stack[stack.index(m):] + [m]
            if m not in state:
                found = dfs(m)
                if found:
                    return found
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state:
            found = dfs(n)
            if found:
                return found
    return None


def _package_of(path: Path) -> str:
    # escort_sim/env.py -> escort_sim; escort_sim/__init__.py -> escort_sim (its own package)
    return ".".join(path.relative_to(REPO).parts[:-1])


def _core_files() -> list[Path]:
    root = REPO / "escort_sim"
    return sorted(p for p in root.rglob("*.py")
                  if "ros" not in p.relative_to(root).parts[:-1] and "__pycache__" not in p.parts)


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    return ".".join(parts)


def _all_files() -> list[Path]:
    return sorted(p for top in OURS for p in (REPO / top).rglob("*.py") if "__pycache__" not in p.parts)


def _ros_adapter_files() -> list[Path]:
    return sorted(p for p in (REPO / "escort_sim" / "ros").rglob("*.py") if "__pycache__" not in p.parts)


def _msgs_files() -> list[Path]:
    return sorted(p for p in (REPO / "escort_msgs_py").rglob("*.py") if "__pycache__" not in p.parts)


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


def test_checker_graph_rules():
    """Lazy imports count; so does a spawned ``-m module`` argv; downward imports are fine."""
    lazy = "def f():\n    from escort_agent.policy import load_policy\n"
    assert layer_violations(lazy, "escort_sim.eval_cli")
    assert layer_violations("import escort_agent\n", "escort_sim.ros.launcher")
    spawn = "def f(py):\n    return [py, '-u', '-m', 'escort_agent.ros.agent_node', '--id', '0']\n"
    assert layer_violations(spawn, "escort_sim.ros.launcher")
    assert layer_violations(spawn, "escort_agent.ros.launcher") == []
    assert layer_violations("from escort_sim.ros.params import ParamError\n", "escort_agent.ros.agent_node") == []
    assert layer_violations("from escort_sim.ros import params\n", "escort_agent.policy")
    assert layer_violations("from escort_msgs_py import topics\n", "escort_sim.render")
    assert layer_violations("from escort_sim.config import SimConfig\n", "escort_msgs_py.convert")
    assert layer_violations("import torch\n", "escort_sim.ros.sim_node")
    assert layer_violations("import rclpy\n", "escort_agent.train")
    assert layer_violations("from .ros import sim_node\n", "escort_sim.metrics")
    assert layer_violations("from . import config\n", "escort_sim.metrics") == []
    assert layer_violations("import gymnasium\n", "escort_sim.env")
    assert layer_violations("from escort_rl import vector\n", "escort_sim.ros.sim_node")
    assert layer_violations("import torch\n", "escort_rl.vector")
    assert layer_violations("from escort_sim.env import EscortEnv\n", "escort_rl.vector") == []
    assert layer_of("escort_sim.ros.sim_node") == "escort_sim.ros" and layer_of("escort_simx") is None


def test_find_cycle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None
    assert find_cycle({"a": {"b"}, "b": {"a"}}) == ["a", "b", "a"]


def test_checker_msgs_rules():
    assert violations("import numba\n", MSGS_FORBIDDEN)
    assert violations("from torch import Tensor\n", MSGS_FORBIDDEN)
    assert violations("import numpy\nfrom std_msgs.msg import Header\n", MSGS_FORBIDDEN) == []


# --------------------------------------------------------------------------- the repository

def test_allowed_layers_form_a_dag():
    assert find_cycle({k: set(v) for k, v in ALLOWED.items()}) is None
    for layer, below in ALLOWED.items():
        assert below <= set(ALLOWED), (layer, below)


def test_files_found():
    files = _all_files()
    core = _core_files()
    assert REPO / "escort_sim" / "config.py" in core
    assert not any("ros" in p.relative_to(REPO / "escort_sim").parts[:-1] for p in core)
    layers = {layer_of(_module_name(p)) for p in files}
    assert layers == set(ALLOWED), layers


@pytest.mark.parametrize("path", _all_files(), ids=_ids(_all_files()))
def test_module_respects_the_layers(path: Path):
    found = layer_violations(path.read_text(encoding="utf-8"), _module_name(path))
    assert not found, f"{path.relative_to(REPO)} breaks the layering (docs/architecture.md):\n  " \
                      + "\n  ".join(found)


def test_package_import_graph_is_acyclic():
    """The graph actually present in the source (layer -> layers it imports) has no cycle, and
    neither has the graph of the three top-level packages."""
    graph: dict[str, set[str]] = {layer: set() for layer in ALLOWED}
    tops: dict[str, set[str]] = {t: set() for t in OURS}
    for path in _all_files():
        module = _module_name(path)
        src_layer = layer_of(module)
        package = module.rsplit(".", 1)[0]
        for ref in collect_imports(path.read_text(encoding="utf-8"), package):
            dst = layer_of(ref.module)
            if dst is not None and dst != src_layer:
                graph[src_layer].add(dst)
                if dst.split(".")[0] != src_layer.split(".")[0]:
                    tops[src_layer.split(".")[0]].add(dst.split(".")[0])
    assert find_cycle(graph) is None, graph
    assert find_cycle(tops) is None, tops
    assert "escort_agent" not in tops["escort_sim"] and not tops["escort_msgs_py"], tops
    assert tops["escort_rl"] <= {"escort_sim"}, tops


@pytest.mark.parametrize("path", _msgs_files(), ids=_ids(_msgs_files()))
def test_escort_msgs_py_imports_no_torch_or_numba(path: Path):
    found = violations(path.read_text(encoding="utf-8"), MSGS_FORBIDDEN, package=_package_of(path))
    assert not found, f"{path.relative_to(REPO)} breaks the layering:\n  " + "\n  ".join(found)


def _loaded_after_importing(files: list[Path], forbidden_tops: tuple[str, ...],
                            forbidden_prefixes: tuple[str, ...]) -> tuple[list[str], str]:
    mods = []
    for p in files:
        name = _module_name(p)
        mods.append(name.removesuffix(".__init__"))
    code = textwrap.dedent(f"""
        import importlib, sys
        for m in {mods!r}:
            importlib.import_module(m)
        bad = sorted(m for m in sys.modules
                     if m.split(".")[0] in {forbidden_tops!r}
                     or any(m == p or m.startswith(p + ".") for p in {forbidden_prefixes!r}))
        print(",".join(bad))
        """)
    res = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                         timeout=240)
    assert res.returncode == 0, res.stderr
    return [m for m in res.stdout.strip().split(",") if m], res.stderr


def test_importing_core_loads_no_ros_or_torch():
    """Dynamic cross-check: import every core module in a fresh interpreter and look at
    sys.modules (catches indirect imports through third-party code)."""
    tops = tuple(sorted({x.split(".")[0] for x in ROS + TORCH + RL_LIBRARIES}))
    loaded, err = _loaded_after_importing(_core_files(), tops,
                                          ("escort_sim.ros", "escort_agent", "escort_msgs_py", "escort_rl"))
    assert not loaded, f"importing escort_sim core loaded {loaded}\n{err}"


def test_importing_ros_adapters_loads_no_torch_or_escort_agent():
    pytest.importorskip("rclpy")
    loaded, err = _loaded_after_importing(_ros_adapter_files(), ("torch",), ("escort_agent",))
    assert not loaded, f"importing escort_sim.ros loaded {loaded}\n{err}"
