"""The one configuration tree: frozen dataclasses whose defaults are the paper's numbers.

Everything else derives from it: ``--set key=value`` flags, YAML files, ROS parameters
(dotted names such as ``obstacles.count``) and the metadata embedded in exported policies.
Unknown keys and ill-typed or out-of-range values raise :class:`ConfigError` with a message
that names the key, what was given and what is expected.

Where the paper is silent the value and its source are documented in ``docs/model.md``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import typing
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping


class ConfigError(ValueError):
    """A configuration value or key is invalid (the message says which and why)."""


PAYLOAD_CONTROLS = ("line", "policy")
"""Values of ``payload.control``."""


@dataclass(frozen=True)
class WorldConfig:
    size: float = 50.0
    """Side of the square torus world in metres (the paper: 50 m x 50 m, wrapping)."""
    dt: float = 0.2
    """Control period in seconds (5 Hz; the paper's "15 timesteps (3 sec)")."""
    substeps: int = 4
    """Physics sub-steps per control period (h = dt / substeps); see docs/model.md."""


@dataclass(frozen=True)
class PayloadConfig:
    radius: float = 1.5
    speed: float = 0.25
    """Constant speed along the straight line to the goal, m/s."""
    goal_distance: float = 20.0
    """The goal lies exactly this far away in a uniformly random direction."""
    social_force: bool = False
    """If true the payload repels obstacles like an escort does (the paper's extra variant)."""
    transform: bool = False
    """If true the radius follows a triangle wave between ``radius`` and ``transform_max_radius``."""
    transform_freq: float = 0.5
    """Transform frequency f: each ramp (radius -> max or back) lasts 1/f seconds."""
    transform_max_radius: float = 2.5
    control: str = "line"
    """Who drives the payload. ``"line"``: it moves straight to the goal at ``speed`` (the
    paper's task). ``"policy"``: the payload is the env's one agent (the paper's "0 escorts,
    payload (DRL)" baseline): its action is its own velocity, norm clipped to ``speed``, from
    its own LiDAR (docs/model.md); needs ``escorts.count = 0``."""
    goal_tolerance: float = 1.0
    """``control = "policy"``: the goal counts as reached within this distance of its centre, m."""
    beacon_radius: float = 0.5
    """``control = "policy"``: radius of the goal beacon disc in the payload's own scan, m."""


@dataclass(frozen=True)
class ObstacleConfig:
    count: int = 50
    radius: float = 0.5
    max_speed: float = 1.0
    desired_speed: float = 0.77
    """Mean desired speed v0 (HM95's ratio v_max = 1.3 v0 with the paper's 1 m/s cap)."""
    desired_speed_std: float = 0.0
    relaxation_time: float = 0.7
    """tau of the driving term (v0 e - w) / tau (the paper: 0.7 s)."""
    potential_strength: float = 7.8
    """V0 of V(b) = V0 exp(-b / sigma), m^2/s^2 (the paper: 7.8)."""
    potential_range: float = 1.0
    """sigma of the exponential potential, m. HM95 uses 0.3 m, but then the force 5 m away is
    ~1e-6 of its contact value and the paper's 5 m influence radius never binds; 1.0 m makes
    it meaningful (docs/model.md has the measured consequences)."""
    ellipse_step_time: float = 0.4
    """Delta-t in the ellipse's semi-minor axis b, s (svenkreiss/socialforce: 0.4 s)."""
    cutoff: float = 5.0
    """Repulsion is felt only from sources closer than this (the paper: 5 m)."""
    vision_angle_deg: float = 200.0
    """Full opening angle 2*phi of the vision cone (the paper and HM95: 200 degrees)."""
    out_of_view_weight: float = 0.0
    """Weight c of a source outside the cone: 0 = hard cut (the paper's wording), HM95: 0.5."""
    fluctuation_std: float = 0.0
    """Std of the white-noise fluctuation added to dw/dt, m/s^2 per sqrt(s) (paper: 0 when trained)."""
    spawn_min_payload_distance: float = 4.6


@dataclass(frozen=True)
class EscortConfig:
    count: int = 3
    """Team size at the start of each episode (upper bound when ``count_min`` > 0)."""
    count_min: int = 0
    """If > 0, each episode draws a team size uniformly from [count_min, count]."""
    churn_prob: float = 0.0
    """Per-step probability that one escort leaves or joins (only with count_min > 0)."""
    max_count: int = 8
    """Escort slots per environment (ids 0 .. max_count-1)."""
    radius: float = 0.5
    max_speed: float = 3.0
    spawn_min_distance: float = 2.5
    spawn_max_distance: float = 3.5


@dataclass(frozen=True)
class LidarConfig:
    n_beams: int = 512
    max_range: float = 8.0
    history: int = 3
    """Scans stacked into one observation, oldest first."""


@dataclass(frozen=True)
class RewardConfig:
    step: float = 0.01
    goal: float = 1.0
    collision: float = -1.0
    cordon_coef: float = 0.05
    """c in r_cordon = -c * sum(1 - d / S) over obstacles with d < S (0 = no-cordon variant)."""
    cordon_radius: float = 5.0
    progress: float = 1.0
    """``payload.control = "policy"``: reward per ``payload.goal_distance`` of progress toward the
    goal (the payload agent's shaping term; unused for escorts)."""


@dataclass(frozen=True)
class EpisodeConfig:
    max_steps: int = 500
    """Time limit in control periods; reaching it is a truncation (failure, not a termination)."""


@dataclass(frozen=True)
class SimConfig:
    world: WorldConfig = field(default_factory=WorldConfig)
    payload: PayloadConfig = field(default_factory=PayloadConfig)
    obstacles: ObstacleConfig = field(default_factory=ObstacleConfig)
    escorts: EscortConfig = field(default_factory=EscortConfig)
    lidar: LidarConfig = field(default_factory=LidarConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    episode: EpisodeConfig = field(default_factory=EpisodeConfig)

    def __post_init__(self) -> None:
        validate(self)

    # convenience ---------------------------------------------------------------
    def replace(self, **dotted: Any) -> "SimConfig":
        """Copy with dotted-key overrides, e.g. ``cfg.replace(**{"obstacles.count": 30})``."""
        return with_overrides(self, dotted)

    @property
    def agent_max_speed(self) -> float:
        """Speed cap of the env's agents: ``escorts.max_speed``, or ``payload.speed`` when the
        payload drives itself (``payload.control = "policy"``)."""
        return self.payload.speed if self.payload.control == "policy" else self.escorts.max_speed

    @property
    def steps_to_goal(self) -> int:
        return int(round(self.payload.goal_distance / (self.payload.speed * self.world.dt)))


# --------------------------------------------------------------------------- validation

def _check(cond: bool, key: str, value: Any, expected: str) -> None:
    if not cond:
        raise ConfigError(f"{key}={value!r} is invalid: expected {expected}")


def validate(cfg: SimConfig) -> None:
    """Raise ConfigError on any value the physics cannot run with."""
    for key, value in flatten(cfg).items():
        if isinstance(value, float):
            _check(math.isfinite(value), key, value, "a finite number")
    w, p, o, e, l, r = cfg.world, cfg.payload, cfg.obstacles, cfg.escorts, cfg.lidar, cfg.reward
    _check(w.dt > 0, "world.dt", w.dt, "> 0")
    _check(1 <= w.substeps <= 64, "world.substeps", w.substeps, "an integer in [1, 64]")
    _check(p.radius > 0, "payload.radius", p.radius, "> 0")
    _check(p.speed > 0, "payload.speed", p.speed, "> 0")
    _check(0 < p.goal_distance < w.size / 2, "payload.goal_distance", p.goal_distance, "in (0, world.size/2)")
    _check(p.transform_freq > 0, "payload.transform_freq", p.transform_freq, "> 0")
    _check(p.transform_max_radius >= p.radius, "payload.transform_max_radius", p.transform_max_radius,
           ">= payload.radius")
    _check(p.control in PAYLOAD_CONTROLS, "payload.control", p.control, f"one of {PAYLOAD_CONTROLS}")
    if p.control == "policy":
        _check(e.count == 0 and e.count_min == 0, "escorts.count", e.count,
               "0 with payload.control='policy' (the payload is the only agent)")
    _check(p.goal_tolerance > 0, "payload.goal_tolerance", p.goal_tolerance, "> 0")
    _check(p.beacon_radius > 0, "payload.beacon_radius", p.beacon_radius, "> 0")
    _check(0 <= o.count <= 200, "obstacles.count", o.count, "an integer in [0, 200]")
    _check(o.radius > 0, "obstacles.radius", o.radius, "> 0")
    _check(o.max_speed > 0, "obstacles.max_speed", o.max_speed, "> 0")
    _check(0 <= o.desired_speed <= o.max_speed, "obstacles.desired_speed", o.desired_speed,
           "in [0, obstacles.max_speed]")
    _check(o.desired_speed_std >= 0, "obstacles.desired_speed_std", o.desired_speed_std, ">= 0")
    _check(o.relaxation_time > 0, "obstacles.relaxation_time", o.relaxation_time, "> 0")
    _check(o.potential_strength >= 0, "obstacles.potential_strength", o.potential_strength, ">= 0")
    _check(o.potential_range > 0, "obstacles.potential_range", o.potential_range, "> 0")
    _check(o.ellipse_step_time >= 0, "obstacles.ellipse_step_time", o.ellipse_step_time, ">= 0")
    _check(0 <= o.cutoff <= w.size / 2, "obstacles.cutoff", o.cutoff, "in [0, world.size/2]")
    _check(0 < o.vision_angle_deg <= 360, "obstacles.vision_angle_deg", o.vision_angle_deg, "in (0, 360]")
    _check(0 <= o.out_of_view_weight <= 1, "obstacles.out_of_view_weight", o.out_of_view_weight, "in [0, 1]")
    _check(o.fluctuation_std >= 0, "obstacles.fluctuation_std", o.fluctuation_std, ">= 0")
    _check(o.spawn_min_payload_distance >= 0, "obstacles.spawn_min_payload_distance",
           o.spawn_min_payload_distance, ">= 0")
    _check(1 <= e.max_count <= 64, "escorts.max_count", e.max_count, "an integer in [1, 64]")
    _check(0 <= e.count <= e.max_count, "escorts.count", e.count, f"an integer in [0, escorts.max_count={e.max_count}]")
    _check(0 <= e.count_min <= e.count, "escorts.count_min", e.count_min, "an integer in [0, escorts.count]")
    _check(0 <= e.churn_prob <= 1, "escorts.churn_prob", e.churn_prob, "a probability in [0, 1]")
    _check(e.radius > 0, "escorts.radius", e.radius, "> 0")
    _check(e.max_speed > 0, "escorts.max_speed", e.max_speed, "> 0")
    _check(0 <= e.spawn_min_distance <= e.spawn_max_distance, "escorts.spawn_min_distance",
           e.spawn_min_distance, "in [0, escorts.spawn_max_distance]")
    _check(e.spawn_max_distance < w.size / 2, "escorts.spawn_max_distance", e.spawn_max_distance, "< world.size/2")
    _check(8 <= l.n_beams <= 4096, "lidar.n_beams", l.n_beams, "an integer in [8, 4096]")
    _check(l.max_range > 0, "lidar.max_range", l.max_range, "> 0")
    _check(1 <= l.history <= 16, "lidar.history", l.history, "an integer in [1, 16]")
    _check(r.cordon_coef >= 0, "reward.cordon_coef", r.cordon_coef, ">= 0")
    _check(r.cordon_radius > 0, "reward.cordon_radius", r.cordon_radius, "> 0")
    _check(r.progress >= 0, "reward.progress", r.progress, ">= 0")
    _check(1 <= cfg.episode.max_steps <= 10**6, "episode.max_steps", cfg.episode.max_steps, "an integer in [1, 1e6]")
    _check_physics(cfg)


# --------------------------------------------------------------------------- physical bounds
# Each bound follows from the model (docs/model.md, "Physical bounds of a configuration").

def substep(cfg: SimConfig) -> float:
    """h = world.dt / world.substeps: the integration step of the physics, s."""
    return cfg.world.dt / cfg.world.substeps


def payload_max_radius(cfg: SimConfig) -> float:
    """The largest radius the payload takes (``transform_max_radius`` with the transform)."""
    p = cfg.payload
    return p.transform_max_radius if p.transform else p.radius


def _check_physics(cfg: SimConfig) -> None:
    """Bounds without which the simulation is wrong rather than merely hard (ConfigError)."""
    w, p, o, e, l = cfg.world, cfg.payload, cfg.obstacles, cfg.escorts, cfg.lidar
    # 1. LiDAR: the scan of a disc uses its nearest periodic image only; that is the only image
    #    within max_range + radius of the escort iff max_range + radius < world.size / 2.
    radii = {"payload.transform_max_radius" if p.transform else "payload.radius": payload_max_radius(cfg),
             "obstacles.radius": o.radius, "escorts.radius": e.radius}
    key, r = max(radii.items(), key=lambda kv: kv[1])
    limit = w.size / 2 - l.max_range
    _check(r < limit, key, r,
           f"< world.size/2 - lidar.max_range = {limit:g} m: the LiDAR sees the nearest periodic image of "
           f"each disc only, which is the only one in range iff lidar.max_range + radius < world.size/2")
    # 2. Obstacles: explicit Euler on dw/dt = (v0 e - w) / tau multiplies the velocity error by
    #    (1 - h/tau) per sub-step: monotone relaxation for h <= tau, oscillating for tau < h < 2 tau,
    #    divergent for h >= 2 tau.
    h = substep(cfg)
    _check(h <= o.relaxation_time, "world.dt", w.dt,
           f"world.dt / world.substeps <= obstacles.relaxation_time = {o.relaxation_time:g} s (now "
           f"{h:g} s): explicit Euler relaxes the obstacles' velocity monotonically only for h <= tau "
           f"(it oscillates above, diverges from 2 tau); raise world.substeps")
    # 3. Collisions are tested after every sub-step: two discs closing at v_a + v_b may move at
    #    most one contact distance r_a + r_b per sub-step, or a crossing can fall between two tests.
    pairs = ((("escorts.max_speed", e.max_speed), ("obstacles.max_speed", o.max_speed), e.radius + o.radius),
             (("escorts.max_speed", e.max_speed), ("payload.speed", p.speed), e.radius + p.radius),
             (("obstacles.max_speed", o.max_speed), ("payload.speed", p.speed), o.radius + p.radius))
    for (key_a, v_a), (key_b, v_b), contact in pairs:
        if (v_a + v_b) * h <= contact:
            continue
        key, value, other_key, other = (key_a, v_a, key_b, v_b) if v_a >= v_b else (key_b, v_b, key_a, v_a)
        _check(False, key, value,
               f"{key} + {other_key} <= {contact / h:g} m/s (now {other:g} for {other_key}): with sub-step "
               f"h = {h:g} s two discs closing at that speed may move at most their contact distance "
               f"{contact:g} m per sub-step (collisions are tested after each sub-step; faster bodies "
               f"tunnel); raise world.substeps")
    # 4. Spawning: at t = 0 nothing may already overlap the payload (a collision at step 0).
    _check(e.spawn_min_distance >= e.radius + p.radius, "escorts.spawn_min_distance", e.spawn_min_distance,
           f">= payload.radius + escorts.radius = {e.radius + p.radius:g} m: escorts spawn on the annulus "
           f"[spawn_min_distance, spawn_max_distance] around the payload centre and must not overlap it")
    _check(o.spawn_min_payload_distance >= o.radius + p.radius, "obstacles.spawn_min_payload_distance",
           o.spawn_min_payload_distance,
           f">= payload.radius + obstacles.radius = {o.radius + p.radius:g} m: an obstacle spawned closer "
           f"overlaps the payload at step 0")


def check_task(cfg: SimConfig) -> SimConfig:
    """Raise ConfigError when no episode of ``cfg`` can succeed: the payload needs more steps to
    reach its goal than ``episode.max_steps`` (every episode would time out). Called where a user's
    configuration enters a run (the CLIs, ROS parameters), not by :func:`validate`: the core's own
    tests build such worlds on purpose to exercise the time limit. Returns ``cfg``."""
    p, w, ep = cfg.payload, cfg.world, cfg.episode
    if cfg.steps_to_goal > ep.max_steps:
        v_min = p.goal_distance / (ep.max_steps * w.dt)
        raise ConfigError(
            f"payload.speed={p.speed!r} is invalid: expected >= {v_min:g} m/s for payload.goal_distance="
            f"{p.goal_distance:g} m within episode.max_steps={ep.max_steps} steps of {w.dt:g} s (it needs "
            f"{cfg.steps_to_goal} steps: every episode would time out); raise payload.speed or "
            f"episode.max_steps, or shorten payload.goal_distance")
    return cfg


# --------------------------------------------------------------------------- dict / dotted keys

def _field_types(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def to_dict(cfg: Any) -> dict[str, Any]:
    """Nested plain dict (JSON/YAML-ready)."""
    return dataclasses.asdict(cfg)


def flatten_mapping(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"obstacles": {"count": 50}}`` -> ``{"obstacles.count": 50}`` (nested plain mappings, e.g.
    a config as JSON)."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, Mapping):
            out.update(flatten_mapping(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def flatten(cfg: Any, prefix: str = "") -> dict[str, Any]:
    """``{"obstacles.count": 50, ...}`` for every leaf, in declaration order."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        key = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(value):
            out.update(flatten(value, key + "."))
        else:
            out[key] = value
    return out


def leaf_types(cls: type = SimConfig, prefix: str = "") -> dict[str, type]:
    """``{"obstacles.count": int, ...}``: the type of every leaf of a config class."""
    out: dict[str, type] = {}
    for name, tp in _field_types(cls).items():
        key = f"{prefix}{name}"
        if dataclasses.is_dataclass(tp):
            out.update(leaf_types(tp, key + "."))
        else:
            out[key] = tp
    return out


def coerce(key: str, value: Any, tp: type) -> Any:
    """Convert ``value`` (possibly a string from the command line) to the leaf type ``tp``."""
    if tp is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.strip().lower() in ("true", "1", "yes", "on"):
            return True
        if isinstance(value, str) and value.strip().lower() in ("false", "0", "no", "off"):
            return False
        if isinstance(value, int) and value in (0, 1):
            return bool(value)
        raise ConfigError(f"{key}={value!r} is invalid: expected a boolean (true/false)")
    if tp is int:
        if isinstance(value, bool):
            raise ConfigError(f"{key}={value!r} is invalid: expected an integer")
        if isinstance(value, int):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
        if isinstance(value, str):
            try:
                return int(value.strip())
            except ValueError:
                pass
        raise ConfigError(f"{key}={value!r} is invalid: expected an integer")
    if tp is float:
        if isinstance(value, bool):
            raise ConfigError(f"{key}={value!r} is invalid: expected a number")
        if isinstance(value, (int, float)):
            return float(value)
        if isinstance(value, str):
            try:
                return float(value.strip())
            except ValueError:
                pass
        raise ConfigError(f"{key}={value!r} is invalid: expected a number")
    if tp is str:
        return str(value)
    raise ConfigError(f"{key}: unsupported leaf type {tp}")  # pragma: no cover


def _suggest(key: str, known: Iterable[str]) -> str:
    import difflib

    close = difflib.get_close_matches(key, list(known), n=3)
    return f" (did you mean {', '.join(close)}?)" if close else ""


def with_overrides(cfg: Any, overrides: Mapping[str, Any]) -> Any:
    """Copy of ``cfg`` with dotted-key overrides applied; unknown keys are errors."""
    types = leaf_types(type(cfg))
    nested: dict[str, Any] = to_dict(cfg)
    for key, raw in overrides.items():
        if key not in types:
            raise ConfigError(f"unknown config key {key!r}{_suggest(key, types)}; "
                              f"known keys: {', '.join(types)}")
        node = nested
        *parents, leaf = key.split(".")
        for part in parents:
            node = node[part]
        node[leaf] = coerce(key, raw, types[key])
    return from_dict(nested, cls=type(cfg))


def parse_set_args(items: Iterable[str]) -> dict[str, str]:
    """``["obstacles.count=30", ...]`` -> ``{"obstacles.count": "30"}``."""
    out: dict[str, str] = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"--set {item!r} is invalid: expected key=value, e.g. obstacles.count=30")
        key, value = item.split("=", 1)
        out[key.strip()] = value
    return out


def from_dict(data: Mapping[str, Any], cls: type = SimConfig, prefix: str = "") -> Any:
    """Build a config from a (possibly partial) nested dict; unknown keys are errors."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{prefix.rstrip('.') or 'config'}: expected a mapping, got {type(data).__name__}")
    types = _field_types(cls)
    unknown = [k for k in data if k not in types]
    if unknown:
        k = f"{prefix}{unknown[0]}"
        raise ConfigError(f"unknown config key {k!r}{_suggest(unknown[0], types)}; "
                          f"known keys under {prefix.rstrip('.') or 'the root'}: {', '.join(types)}")
    kwargs: dict[str, Any] = {}
    for name, value in data.items():
        tp = types[name]
        key = f"{prefix}{name}"
        if dataclasses.is_dataclass(tp):
            kwargs[name] = from_dict(value, tp, key + ".")
        else:
            kwargs[name] = coerce(key, value, tp)
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except TypeError as exc:  # pragma: no cover - defensive
        raise ConfigError(f"{prefix or 'config'}: {exc}") from exc


def from_flat(flat: Mapping[str, Any], cls: type = SimConfig) -> Any:
    """Build a config from dotted keys (e.g. ROS parameters); unknown keys are errors."""
    return with_overrides(cls(), flat)


def config_hash(cfg: Any) -> str:
    """Short stable hash of the resolved config (embedded in exported policies)."""
    blob = json.dumps(to_dict(cfg), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def load_yaml(path: str, cls: type = SimConfig) -> Any:
    """Load a (partial) nested YAML config; unknown keys are errors."""
    import yaml

    try:
        with open(path, encoding="utf-8") as fh:
            data = yaml.safe_load(fh) or {}
    except OSError as exc:
        raise ConfigError(f"cannot read config file {path!r}: {exc.strerror}") from exc
    except yaml.YAMLError as exc:
        raise ConfigError(f"config file {path!r} is not valid YAML: {exc}") from exc
    return from_dict(data, cls)
