"""The spaces and config helpers shared by the Gymnasium and PettingZoo adapters."""

from __future__ import annotations

import operator
from typing import Any, Mapping

import numpy as np
from gymnasium import spaces

from escort_sim.config import SimConfig, with_overrides


def make_config(escorts: int | None = None, obstacles: int | None = None, *,
                overrides: Mapping[str, Any] | None = None, base: SimConfig | None = None) -> SimConfig:
    """A :class:`SimConfig` for an adapter: ``escorts`` sets ``escorts.count`` (and shrinks
    ``escorts.max_count`` to it when the team is fixed, so no sub-environment is an empty slot),
    ``obstacles`` sets ``obstacles.count``; ``overrides`` are dotted keys (``--set`` style)."""
    cfg = base if base is not None else SimConfig()
    flags: dict[str, Any] = {}
    if escorts is not None:
        flags["escorts.count"] = escorts
    if obstacles is not None:
        flags["obstacles.count"] = obstacles
    flags.update(overrides or {})
    count = int(flags.get("escorts.count", cfg.escorts.count))
    variable = float(flags.get("escorts.churn_prob", cfg.escorts.churn_prob)) > 0 \
        or int(flags.get("escorts.count_min", cfg.escorts.count_min)) > 0
    if "escorts.max_count" not in flags and not variable and count >= 1:
        flags["escorts.max_count"] = count
    elif count > int(flags.get("escorts.max_count", cfg.escorts.max_count)):
        flags["escorts.max_count"] = count
    return with_overrides(cfg, flags)


def observation_space(cfg: SimConfig) -> spaces.Box:
    """One escort's observation: ``Box(0, 1, (H, 3 R), float32)`` -- (3, 1536) by default."""
    return spaces.Box(0.0, 1.0, (cfg.lidar.history, 3 * cfg.lidar.n_beams), np.float32)


def action_space(cfg: SimConfig) -> spaces.Box:
    """One escort's action: world-frame ``(vx, vy)`` in m/s, ``Box(-v, v, (2,))`` with
    ``v = escorts.max_speed`` (3 by default); the engine also clips the norm to ``v``."""
    v = float(cfg.escorts.max_speed)
    return spaces.Box(-v, v, (2,), np.float32)


def check_seed(seed: Any, what: str = "seed") -> int:
    """A seed the engine accepts: an integer in [0, 2**63) (bools refused)."""
    if isinstance(seed, bool):
        raise ValueError(f"{what} must be an integer in [0, 2**63), got {seed!r}")
    try:
        value = operator.index(seed)
    except TypeError:
        raise ValueError(f"{what} must be an integer in [0, 2**63), got {seed!r}") from None
    if not 0 <= value < 2**63:
        raise ValueError(f"{what} must be an integer in [0, 2**63), got {seed!r}")
    return value


def check_config(cfg: Any) -> SimConfig:
    if not isinstance(cfg, SimConfig):
        raise TypeError(f"cfg must be an escort_sim.config.SimConfig, got {type(cfg).__name__}")
    return cfg


def episode_info(record) -> dict[str, Any]:
    """An :class:`escort_sim.metrics.EpisodeRecord` as plain values (for info dicts)."""
    return {"episode_id": record.episode_id, "success": record.success, "outcome": record.outcome,
            "length": record.length, "breach_time": record.breach_time, "return": record.return_,
            "n_escorts": record.n_escorts}
