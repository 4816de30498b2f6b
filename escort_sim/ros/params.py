"""ROS parameters of the escort nodes, derived from the config tree (no second list of names).

Every leaf of :class:`escort_sim.config.SimConfig` is a parameter with its dotted name
(``obstacles.count``, ``escorts.max_count``, ...), so a nested YAML section in a
``--params-file`` (``obstacles: {count: 30}``) and ``-p obstacles.count:=30`` both work.
The simulator adds its own node parameters (:data:`SIM_NODE_PARAMS`), the escort node its own
(:data:`AGENT_NODE_PARAMS`).

Parameters are declared with ``dynamic_typing`` and converted with the config tree's own
coercion, so ``world.size: 50`` (an int in YAML) is accepted for a float leaf, and anything
wrong -- a typo'd name, a string where a number belongs, an out-of-range value -- raises
:class:`ParamError` whose message names the parameter; the entry points turn it into exit
code 2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Mapping

from escort_sim.config import (ConfigError, SimConfig, _suggest, check_task, coerce, flatten, leaf_types,
                               with_overrides)

MODES = ("lockstep", "realtime")


class ParamError(ConfigError):
    """A ROS parameter is unknown, ill-typed or out of range (the message says which)."""


@dataclass(frozen=True)
class NodeParam:
    type: type
    default: Any
    description: str
    check: Callable[[Any], bool] | None = None
    expected: str = ""


def _pos(x: float) -> bool:
    return math.isfinite(x) and x > 0


SIM_NODE_PARAMS: dict[str, NodeParam] = {
    "seed": NodeParam(int, 0, "Run seed: episode j is seeded from (seed, j) exactly as in EscortEnv",
                      lambda v: 0 <= v < 2**63, "an integer >= 0"),
    "episodes": NodeParam(int, 0, "Episodes to run, then exit (0 = forever)",
                          lambda v: v >= 0, "an integer >= 0 (0 = forever)"),
    "mode": NodeParam(str, "lockstep", "lockstep (wait for every escort's reply each step) or "
                      "realtime (fixed-rate timer, latest command)", lambda v: v in MODES,
                      " or ".join(MODES)),
    "rate": NodeParam(float, 1.0, "realtime: real-time factor (1.0 = one step per world.dt of "
                      "wall time, i.e. 5 Hz; 2.0 = twice as fast)", _pos, "a number > 0"),
    "step_timeout": NodeParam(float, 0.5, "lockstep: seconds to wait for an escort's reply "
                              "before it idles for that step", _pos, "a number > 0 (seconds)"),
    "escort_timeout": NodeParam(float, 0.5, "watchdog: an escort that has left a scan triple "
                                "unanswered for this long is suspended (it stays in the world and "
                                "idles; lockstep stops waiting for it); >= step_timeout in lockstep",
                                _pos, "a number > 0 (seconds)"),
    "escort_remove_timeout": NodeParam(float, 2.0, "seconds an escort may stay suspended before "
                                       "it is taken out of the world (it rejoins, spawned anew, "
                                       "when it answers again)", _pos, "a number > 0 (seconds)"),
    "commands_per_step": NodeParam(int, 8, "rate limit: commands accepted per escort and step "
                                   "(more are rejected as 'rate' before any other work)",
                                   lambda v: 1 <= v <= 1000, "an integer in [1, 1000]"),
    "record": NodeParam(str, "", "MCAP path to record this run to (\"\" = no recording)"),
    "record_paused": NodeParam(bool, False, "pause the recording (with record:=); may be set while "
                               "the simulator runs, e.g. ros2 param set /escort_sim record_paused true: "
                               "paused steps are not written, the summary lists the spans"),
    "wait_for_escorts": NodeParam(int, 0, "hold the first episode until escorts 0..K-1 have "
                                  "joined, then spawn them in slot order exactly as EscortEnv does "
                                  "(lockstep parity runs, benchmarks); 0 = start at once",
                                  lambda v: v >= 0, "an integer >= 0"),
    "join_timeout": NodeParam(float, 2.0, "seconds after which an escort whose scan "
                              "subscriptions have not matched is reported (once; it is never "
                              "added without them)", _pos, "a number > 0 (seconds)"),
    "graph_period": NodeParam(float, 0.1, "seconds between polls of the ROS graph for escorts "
                              "joining and leaving", lambda v: _pos(v) and v <= 1.0,
                              "a number in (0, 1] (seconds)"),
    "markers": NodeParam(bool, True, "publish /escort_sim/markers (rate-limited to markers_rate)"),
    "markers_rate": NodeParam(float, 10.0, "maximum marker publications per wall second", _pos,
                              "a number > 0 (Hz)"),
    "steps": NodeParam(int, 0, "stop after this many control steps in total (0 = no limit; "
                       "benchmarks and smoke runs)", lambda v: v >= 0, "an integer >= 0"),
    "summary_file": NodeParam(str, "", "write the run summary (episodes, statistics, timings) as "
                              "JSON to this file at exit (\"\" = don't; its folder must exist "
                              "and be writable, checked at start)"),
    "start_delay": NodeParam(float, 0.0, "seconds to wait before the first step (lets a viewer "
                             "or recorder connect)", lambda v: math.isfinite(v) and v >= 0,
                             "a number >= 0 (seconds)"),
}

AGENT_NODE_PARAMS: dict[str, NodeParam] = {
    "id": NodeParam(int, -1, "escort id K (topics under /escort_<K>/); --id K sets it",
                    lambda v: 0 <= v < 10**6, "an integer >= 0"),
    "policy": NodeParam(str, "", "TorchScript policy file (escort_agent.export format), or "
                        "'untrained' for a freshly exported, untrained network (demo only)",
                        lambda v: v != "", "a path to a .pt file or 'untrained'"),
    "stamped": NodeParam(bool, True, "publish geometry_msgs/TwistStamped on cmd_vel_stamped "
                         "echoing the scan stamp (exact step matching); false = plain Twist on cmd_vel"),
    "arch": NodeParam(str, "compact", "architecture of the 'untrained' policy",
                      lambda v: v in ("compact", "paper"), "compact or paper"),
    "max_bad_outputs": NodeParam(int, 25, "stop (exit 1) after this many consecutive non-finite "
                                 "or over-speed policy outputs (0 = never)", lambda v: v >= 0,
                                 "an integer >= 0 (0 = never stop)"),
    "sim_loss_timeout": NodeParam(float, 5.0, "seconds without scans and without the simulator "
                                  "on the graph before the escort reports it lost", _pos,
                                  "a number > 0 (seconds)"),
    "exit_on_sim_loss": NodeParam(bool, False, "exit (status 1) when the simulator is lost "
                                  "instead of waiting for it to come back"),
    "id_check": NodeParam(float, 1.0, "seconds to listen, before publishing, for another node "
                          "already sending this escort's commands (then exit 2: the id is taken; "
                          "0 = no check)", lambda v: math.isfinite(v) and 0 <= v <= 30,
                          "a number in [0, 30] (seconds)"),
}

# Parameters rclpy declares on every node itself.
_BUILTIN = {"use_sim_time", "start_type_description_service"}


def config_param_defaults(cfg: SimConfig | None = None) -> dict[str, Any]:
    """``{"obstacles.count": 50, ...}``: every config leaf with its value (default tree if None)."""
    return flatten(cfg if cfg is not None else SimConfig())


def _descriptor(description: str):
    from rcl_interfaces.msg import ParameterDescriptor

    return ParameterDescriptor(description=description, dynamic_typing=True)


def declare_config_parameters(node) -> dict[str, Any]:
    """Declare every config leaf on ``node``; returns the raw values (overrides applied)."""
    out = {}
    for key, default in config_param_defaults().items():
        p = node.declare_parameter(key, default, _descriptor(f"config leaf {key} (see escort_sim/config.py)"))
        out[key] = p.value
    return out


def declare_node_parameters(node, spec: Mapping[str, NodeParam],
                            overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Declare ``spec`` on ``node`` and return the validated values.

    ``overrides`` (e.g. from command-line options such as ``--id``) win over the parameter
    values (a params file or ``-p``)."""
    raw = {}
    for key, np_ in spec.items():
        p = node.declare_parameter(key, np_.default, _descriptor(np_.description))
        raw[key] = p.value
    if overrides:
        raw.update({k: v for k, v in overrides.items() if v is not None})
    return validate_node_values(spec, raw)


def validate_node_values(spec: Mapping[str, NodeParam], raw: Mapping[str, Any]) -> dict[str, Any]:
    out = {}
    for key, np_ in spec.items():
        value = raw.get(key, np_.default)
        if value is None:
            value = np_.default
        try:
            value = coerce(key, value, np_.type)
        except ConfigError as exc:
            raise ParamError(f"parameter {exc}") from None
        if np_.check is not None and not np_.check(value):
            raise ParamError(f"parameter {key}={value!r} is invalid: expected {np_.expected}")
        out[key] = value
    return out


def build_config(raw: Mapping[str, Any]) -> SimConfig:
    """Config tree from the (possibly partial) dotted parameter values, checked to be a task an
    episode can succeed at (:func:`escort_sim.config.check_task`); errors -> ParamError."""
    try:
        return check_task(with_overrides(SimConfig(), dict(raw)))
    except ParamError:
        raise
    except ConfigError as exc:
        raise ParamError(f"parameter {exc}") from None


def check_unknown_overrides(node, known: set[str], tolerated: set[str] = frozenset()) -> None:
    """Raise ParamError if a params file / ``-p`` set a parameter this node does not know.

    rclpy ignores overrides of undeclared parameters silently; a typo such as
    ``obstacles.cuont`` must not run the default instead. ``tolerated`` names parameters meant
    for the other node kind (one ``/**`` params file serves both)."""
    overrides = getattr(node, "_parameter_overrides", {}) or {}
    for name in overrides:
        if name in known or name in tolerated or name in _BUILTIN or name.startswith("qos_overrides."):
            continue
        raise ParamError(f"unknown parameter {name!r}{_suggest(name, sorted(known))} for node "
                         f"{node.get_fully_qualified_name()}")


def all_sim_param_names() -> set[str]:
    return set(config_param_defaults()) | set(SIM_NODE_PARAMS)


def all_agent_param_names() -> set[str]:
    return set(config_param_defaults()) | set(AGENT_NODE_PARAMS)


@dataclass(frozen=True)
class SimSettings:
    cfg: SimConfig
    seed: int
    episodes: int
    mode: str
    rate: float
    step_timeout: float
    escort_timeout: float
    escort_remove_timeout: float
    commands_per_step: int
    record: str
    record_paused: bool
    wait_for_escorts: int
    join_timeout: float
    graph_period: float
    markers: bool
    markers_rate: float
    steps: int
    summary_file: str
    start_delay: float


def declare_sim_parameters(node, overrides: Mapping[str, Any] | None = None) -> SimSettings:
    """Declare and validate every parameter of the simulator node."""
    check_unknown_overrides(node, all_sim_param_names(), tolerated=set(AGENT_NODE_PARAMS))
    raw_cfg = declare_config_parameters(node)
    if overrides:
        raw_cfg.update({k: v for k, v in overrides.items() if k in raw_cfg and v is not None})
    cfg = build_config(raw_cfg)
    vals = declare_node_parameters(node, SIM_NODE_PARAMS,
                                   {k: v for k, v in (overrides or {}).items() if k in SIM_NODE_PARAMS})
    if vals["wait_for_escorts"] > cfg.escorts.max_count:
        raise ParamError(f"parameter wait_for_escorts={vals['wait_for_escorts']} is invalid: expected "
                         f"an integer in [0, escorts.max_count={cfg.escorts.max_count}]")
    if vals["mode"] == "lockstep" and vals["escort_timeout"] < vals["step_timeout"]:
        raise ParamError(f"parameter escort_timeout={vals['escort_timeout']!r} is invalid: expected >= "
                         f"step_timeout={vals['step_timeout']!r} in lockstep (an escort slower than one "
                         f"step must be idled for that step, not suspended before the step times out)")
    check_writable_file("summary_file", vals["summary_file"])
    return SimSettings(cfg=cfg, **vals)


def check_writable_file(name: str, path: str) -> None:
    """ParamError unless ``path`` ("" = none) can be created or replaced: its folder exists and is
    writable, and the path is not a folder. Checked at start, before a long run."""
    import os

    if not path:
        return
    folder = os.path.dirname(os.path.abspath(path))
    if os.path.isdir(path):
        raise ParamError(f"parameter {name}={path!r} is invalid: it is a folder; expected a file path")
    if not os.path.isdir(folder):
        raise ParamError(f"parameter {name}={path!r} is invalid: folder {folder!r} does not exist")
    if not os.access(folder, os.W_OK) or (os.path.exists(path) and not os.access(path, os.W_OK)):
        raise ParamError(f"parameter {name}={path!r} is invalid: not writable")


def config_leaf_types() -> dict[str, type]:
    return leaf_types(SimConfig)


# --------------------------------------------------------------------------- params-file sections

TOOL_NODE_NAMES = ("escort_record", "escort_replay")


def system_node_fqns(max_escorts: int = 64) -> list[str]:
    """Every node name this system runs: the simulator, the tools, escorts 0..max_escorts-1."""
    from escort_msgs_py import topics

    return ([f"/{topics.SIM_NODE_NAME}"] + [f"/{n}" for n in TOOL_NODE_NAMES]
            + [topics.escort_node_fqn(k) for k in range(max_escorts)])


def _section_regex(section: str):
    """rcl's node-name pattern of a params-file section: ``/**`` any namespaces, ``*`` one token."""
    import re

    key = section if section.startswith("/") else "/" + section
    out = ""
    for token in key.strip("/").split("/"):
        if token == "**":
            out += r"(?:/[^/]+)*"
        else:
            out += "/" + re.escape(token).replace(r"\*", "[^/]+")
    return re.compile(out + "$")


def params_files(ros_argv) -> list[str]:
    """The ``--params-file`` arguments inside ``--ros-args ... --`` of ``ros_argv``."""
    out, inside, it = [], False, iter(list(ros_argv))
    for a in it:
        if a == "--ros-args":
            inside = True
        elif a == "--":
            inside = False
        elif inside and a == "--params-file":
            out.append(next(it, ""))
    return out


def check_params_file_sections(paths, extra_fqns=()) -> None:
    """ParamError when a section of a params file names no node of this system (a misspelled
    ``escort_simm:`` would otherwise be ignored silently: rcl applies a section only to the node
    it names). ``extra_fqns``: node names given by remapping (``-r __node:=...``)."""
    import yaml

    known = system_node_fqns() + list(extra_fqns)
    for path in paths:
        try:
            with open(path, encoding="utf-8") as fh:
                data = yaml.safe_load(fh) or {}
        except (OSError, yaml.YAMLError) as exc:
            raise ParamError(f"cannot read params file {path!r}: {exc}") from None
        if not isinstance(data, dict):
            raise ParamError(f"params file {path!r}: expected a mapping of node names to sections")
        for section in data:
            if not any(_section_regex(str(section)).match(fqn) for fqn in known):
                names = [f"/{n}" for n in ("escort_sim",) + TOOL_NODE_NAMES] + ["/escort_<k>/escort_<k>"]
                raise ParamError(
                    f"params file {path!r}: section {section!r} names no node of this system"
                    f"{_suggest(str(section).lstrip('/'), [n.lstrip('/') for n in known[:3]])}; "
                    f"expected one of {', '.join(names)} or a wildcard such as /** or /*/*")
