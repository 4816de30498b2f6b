"""Load and validate an exported escort policy; run it as an env controller.

``load_policy(path, cfg)`` raises :class:`PolicyError` with a message that names the file and
the problem: missing, not a TorchScript archive (corrupt), no ``escort_policy.json`` metadata,
metadata incompatible with the observation/action contract of ``cfg`` (``lidar.n_beams``,
``lidar.max_range``, ``lidar.history``, the channel order, the agent -- escort or payload,
``payload.control`` -- and its speed cap ``SimConfig.agent_max_speed``), or a module
that does not map a probe input to the documented output shape. A differing ``config_hash``
(other physics, e.g. a different obstacle count) is *not* an error: it is reported in
``LoadedPolicy.warnings`` with the differing keys. CLIs turn PolicyError into exit code 2.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from typing import Any, Union

import numpy as np
import torch

from escort_sim.config import LidarConfig, SimConfig, config_hash, flatten, flatten_mapping
from escort_sim.observation import CHANNELS, OBS_LAYOUT

from .export import FORMAT, META_FILE, quiet_jit

REQUIRED_KEYS = ("format", "channels", "n_beams", "max_range", "history", "max_speed",
                 "config_hash", "arch", "trained")


class PolicyError(Exception):
    """An exported policy cannot be used (the message says which file and why)."""


@dataclass
class LoadedPolicy:
    path: str
    meta: dict[str, Any]
    module: torch.jit.ScriptModule
    warnings: list[str] = field(default_factory=list)

    @property
    def obs_shape(self) -> tuple[int, int]:
        return int(self.meta["history"]), len(CHANNELS) * int(self.meta["n_beams"])

    @property
    def max_speed(self) -> float:
        return float(self.meta["max_speed"])

    @property
    def trained(self) -> bool:
        return bool(self.meta.get("trained", False))

    def act(self, obs: np.ndarray) -> np.ndarray:
        """``(N, H, C)`` (or ``(H, C)``) float32 observations -> ``(N, 2)`` (or ``(2,)``) m/s."""
        obs = np.ascontiguousarray(obs, dtype=np.float32)
        if obs.shape[-2:] != self.obs_shape or obs.ndim not in (2, 3):
            raise ValueError(f"policy {self.path}: obs must have shape (N, {self.obs_shape[0]}, "
                             f"{self.obs_shape[1]}) or ({self.obs_shape[0]}, {self.obs_shape[1]}), "
                             f"got {obs.shape}")
        if obs.ndim == 3 and obs.shape[0] == 0:
            return np.zeros((0, 2), np.float32)
        with torch.inference_mode():
            out = self.module(torch.from_numpy(obs))
        return out.numpy().astype(np.float32, copy=False)


def _read_meta(path: str, raw: Union[str, bytes]) -> dict[str, Any]:
    if not raw:
        raise PolicyError(f"policy {path} has no {META_FILE} metadata: it was not written by "
                          f"escort_agent.export.export_policy (re-export it)")
    try:
        meta = json.loads(raw)
    except (ValueError, UnicodeDecodeError) as exc:
        raise PolicyError(f"policy {path}: {META_FILE} metadata is not valid JSON: {exc}") from exc
    if not isinstance(meta, dict):
        raise PolicyError(f"policy {path}: {META_FILE} metadata is not a JSON object")
    missing = [k for k in REQUIRED_KEYS if k not in meta]
    if missing:
        raise PolicyError(f"policy {path}: {META_FILE} metadata lacks {', '.join(missing)}")
    if meta["format"] != FORMAT:
        raise PolicyError(f"policy {path}: metadata format {meta['format']!r} is not supported "
                          f"(this code reads format {FORMAT})")
    return meta


TEAM_KEYS = frozenset({"escorts.count", "escorts.count_min", "escorts.max_count", "escorts.churn_prob"})
"""How many escorts run, and in which slots, is a deployment choice: an escort's observation and
action do not depend on it, so these keys never make a policy's config 'differ'."""


def _compare(path: str, meta: dict[str, Any], cfg: Union[SimConfig, LidarConfig, None]) -> list[str]:
    """Raise on contract mismatches; return warnings for physics differences."""
    warns: list[str] = []
    if list(meta["channels"]) != list(CHANNELS):
        raise PolicyError(f"policy {path} was trained on channels {meta['channels']} but the "
                          f"observation has {list(CHANNELS)}")
    if meta.get("obs_layout") not in (None, OBS_LAYOUT):
        warns.append(f"observation layout text differs: policy {meta['obs_layout']!r}, code {OBS_LAYOUT!r}")
    if cfg is None:
        return warns
    lidar = cfg.lidar if isinstance(cfg, SimConfig) else cfg
    if not isinstance(lidar, LidarConfig):
        raise TypeError(f"cfg must be a SimConfig or LidarConfig, got {type(cfg).__name__}")
    checks: list[tuple[str, Any, Any]] = [("lidar.n_beams", meta["n_beams"], lidar.n_beams),
                                          ("lidar.max_range", meta["max_range"], lidar.max_range),
                                          ("lidar.history", meta["history"], lidar.history)]
    if isinstance(cfg, SimConfig):
        theirs = ((meta.get("config") or {}).get("payload") or {}).get("control", "line")
        if theirs != cfg.payload.control:
            what = {"policy": "the payload's own policy (payload.control='policy'; escort-eval --controller "
                              "payload:PATH)", "line": "an escort policy"}
            raise PolicyError(f"policy {path} is {what.get(theirs, repr(theirs))}, but the configuration runs "
                              f"{what.get(cfg.payload.control, repr(cfg.payload.control))}")
        key = "payload.speed" if cfg.payload.control == "policy" else "escorts.max_speed"
        checks.append((key, meta["max_speed"], cfg.agent_max_speed))
    bad = []
    for key, theirs, ours in checks:
        same = (math.isclose(float(theirs), float(ours), rel_tol=1e-9, abs_tol=1e-12)
                if isinstance(ours, float) else theirs == ours)
        if not same:
            bad.append(f"{key}: policy {theirs!r}, config {ours!r}")
    if bad:
        raise PolicyError(f"policy {path} does not match the configuration: " + "; ".join(bad))
    if isinstance(cfg, SimConfig) and meta["config_hash"] != config_hash(cfg):
        diffs: list[str] | None = None
        if isinstance(meta.get("config"), dict):
            diffs = []
            try:
                mine = flatten(cfg)
                defaults = flatten(SimConfig())
                theirs_cfg = flatten_mapping(meta["config"])
                for key in sorted(set(mine) | set(theirs_cfg)):
                    if key in TEAM_KEYS:
                        continue
                    if key not in theirs_cfg and mine.get(key) == defaults.get(key):
                        continue  # a key added after the policy was trained, at its default
                    if mine.get(key, "<absent>") != theirs_cfg.get(key, "<absent>"):
                        diffs.append(f"{key}: trained with {theirs_cfg.get(key, '<absent>')!r}, "
                                     f"now {mine.get(key, '<absent>')!r}")
            except Exception:  # pragma: no cover - metadata from another version
                diffs = None
            if diffs == []:
                return warns  # only the team composition differs: not a physics difference
        detail = ("; ".join(diffs[:12]) + (f"; ... ({len(diffs)} keys)" if len(diffs) > 12 else "")) \
            if diffs else "details unavailable"
        warns.append(f"config differs from the training config (hash {meta['config_hash']} vs "
                     f"{config_hash(cfg)}): {detail}")
    return warns


def _probe(path: str, module: torch.jit.ScriptModule, meta: dict[str, Any]) -> None:
    h, c = int(meta["history"]), len(CHANNELS) * int(meta["n_beams"])
    max_speed = float(meta["max_speed"])
    gen = torch.Generator().manual_seed(0)
    batch = torch.rand((2, h, c), generator=gen)
    try:
        with torch.inference_mode():
            out_b = module(batch)
            out_1 = module(batch[0])
    except Exception as exc:
        raise PolicyError(f"policy {path} failed on a probe input of shape (2, {h}, {c}): "
                          f"{str(exc).strip().splitlines()[-1] if str(exc).strip() else exc!r}") from exc
    for got, want, what in ((out_b, (2, 2), f"(2, {h}, {c})"), (out_1, (2,), f"({h}, {c})")):
        if not isinstance(got, torch.Tensor) or tuple(got.shape) != want:
            shape = tuple(got.shape) if isinstance(got, torch.Tensor) else type(got).__name__
            raise PolicyError(f"policy {path} returns {shape} for an input {what}; expected {want}")
        if not bool(torch.isfinite(got).all()):
            raise PolicyError(f"policy {path} returns non-finite actions on a probe input")
    norms = torch.linalg.vector_norm(out_b.float(), dim=-1)
    if bool((norms > max_speed * (1 + 1e-4) + 1e-6).any()):
        raise PolicyError(f"policy {path} returns speeds up to {float(norms.max()):.3f} m/s, above "
                          f"its max_speed {max_speed}")


def load_policy(path: Union[str, os.PathLike[str]], cfg: Union[SimConfig, LidarConfig, None] = None,
                *, probe: bool = True) -> LoadedPolicy:
    """Load ``path`` and validate it against ``cfg`` (a SimConfig, a LidarConfig, or None)."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise PolicyError(f"policy file not found: {path}")
    if not os.path.isfile(path):
        raise PolicyError(f"policy path is not a file: {path}")
    extra: dict[str, Any] = {META_FILE: ""}
    try:
        with quiet_jit():
            module = torch.jit.load(path, map_location="cpu", _extra_files=extra)
    except Exception as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else repr(exc)
        raise PolicyError(f"policy {path} is not a TorchScript policy archive (corrupt or wrong "
                          f"format): {first}") from exc
    meta = _read_meta(path, extra[META_FILE])
    warns = _compare(path, meta, cfg)
    module.eval()
    if probe:
        _probe(path, module, meta)
    return LoadedPolicy(path=path, meta=meta, module=module, warnings=warns)


def acting_slots(env: Any, b: int, e: int) -> np.ndarray:
    """(B, E) bool: the escort slots a controller acts for -- ``env.active`` minus the envs in
    ``env.idle`` (when the env has it); every slot when ``env`` is None."""
    active = np.ones((b, e), bool) if env is None else np.asarray(env.active, bool)
    idle = getattr(env, "idle", None)
    if idle is not None:
        active = active & ~np.asarray(idle, bool)[:, None]
    return active


class TorchPolicyController:
    """The Controller protocol for a trained policy: ``(obs (B,E,H,C), env) -> (B,E,2)``.

    Runs the policy only on active escorts (``env.active``, minus ``env.idle`` envs if the env
    has that attribute), in chunks of ``chunk_size``, under ``torch.inference_mode``; inactive
    slots get zero velocity. ``env=None`` treats every slot as active.
    """

    def __init__(self, policy: Union[LoadedPolicy, str, os.PathLike[str]], chunk_size: int = 4096,
                 cfg: Union[SimConfig, LidarConfig, None] = None) -> None:
        # anything with .act((N,H,C)) and .obs_shape serves (the trainer passes its live network)
        self.policy = policy if hasattr(policy, "act") else load_policy(policy, cfg)
        if chunk_size < 1:
            raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
        self.chunk_size = int(chunk_size)

    def __call__(self, obs: np.ndarray, env: Any = None) -> np.ndarray:
        obs = np.asarray(obs)
        h, c = self.policy.obs_shape
        if obs.ndim != 4 or obs.shape[2:] != (h, c):
            raise ValueError(f"obs must have shape (B, E, {h}, {c}), got {obs.shape}")
        b, e = obs.shape[:2]
        actions = np.zeros((b, e, 2), np.float32)
        active = acting_slots(env, b, e)
        bi, ei = np.nonzero(active)
        if bi.size == 0:
            return actions
        flat = obs[bi, ei]  # (K, H, C) copy of the active escorts only
        out = np.empty((bi.size, 2), np.float32)
        for start in range(0, bi.size, self.chunk_size):
            stop = min(start + self.chunk_size, bi.size)
            out[start:stop] = self.policy.act(flat[start:stop])
        actions[bi, ei] = out
        return actions
