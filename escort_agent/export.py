"""Export the actor as a self-describing TorchScript archive (``docs/architecture.md``).

The archive's ``forward(obs)`` maps ``(H, C) -> (2,)`` or ``(N, H, C) -> (N, 2)`` float32: the
deterministic (mean) world-frame velocity in m/s with its norm clipped to ``max_speed``. Only the
actor is exported (no critic, no ``log_std``). The metadata JSON is the archive's extra file
``escort_policy.json`` (:data:`META_FILE`); :func:`escort_agent.policy.load_policy` validates it.

TorchScript (``torch.jit``) is deprecated upstream as of torch 2.x but still supported; its
DeprecationWarnings are silenced here and in :mod:`escort_agent.policy`.
"""

from __future__ import annotations

import contextlib
import copy
import datetime as _dt
import json
import os
import tempfile
import warnings
from typing import Any, Iterator, Optional

import torch
from torch import Tensor, nn

from escort_sim.config import SimConfig, config_hash, to_dict
from escort_sim.observation import CHANNELS, OBS_LAYOUT

from .model import ARCHS, ActorCriticBase, build_model

META_FILE = "escort_policy.json"
FORMAT = 1
ACTION_DOC = "world-frame velocity (vx, vy) in m/s, deterministic mean, norm clipped to max_speed"


@contextlib.contextmanager
def quiet_jit() -> Iterator[None]:
    """Silence torch.jit's deprecation warnings (and only those)."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r".*torch\.jit.*deprecated", category=DeprecationWarning)
        warnings.filterwarnings("ignore", message=r".*TorchScript.*deprecated", category=DeprecationWarning)
        yield


class ExportedPolicy(nn.Module):
    """The scripted wrapper: shape checks, batch/single input, norm clip."""

    def __init__(self, actor: nn.Module, history: int, width: int, max_speed: float) -> None:
        super().__init__()
        self.actor = actor
        self.history = int(history)
        self.width = int(width)
        self.max_speed = float(max_speed)

    def forward(self, obs: Tensor) -> Tensor:
        single = obs.dim() == 2
        if single:
            obs = obs.unsqueeze(0)
        if obs.dim() != 3 or obs.size(1) != self.history or obs.size(2) != self.width:
            raise ValueError("escort policy: obs must have shape (H, C) or (N, H, C) with H="
                             + str(self.history) + ", C=" + str(self.width)
                             + ", got " + str(obs.shape))
        mean = self.actor(obs.to(torch.float32))
        norm = torch.linalg.vector_norm(mean, dim=-1, keepdim=True)
        act = mean * torch.clamp(self.max_speed / torch.clamp(norm, min=1e-12), max=1.0)
        if single:
            act = act.squeeze(0)
        return act


def make_metadata(cfg: SimConfig, arch: str, *, trained: bool, train_steps: int,
                  model_kwargs: Optional[dict[str, Any]] = None,
                  extra: Optional[dict[str, Any]] = None) -> dict[str, Any]:
    """The ``escort_policy.json`` dict (see docs/architecture.md)."""
    meta: dict[str, Any] = {
        "format": FORMAT,
        "obs_layout": OBS_LAYOUT,
        "channels": list(CHANNELS),
        "n_beams": cfg.lidar.n_beams,
        "max_range": cfg.lidar.max_range,
        "history": cfg.lidar.history,
        "obs_shape": [cfg.lidar.history, len(CHANNELS) * cfg.lidar.n_beams],
        "action": ACTION_DOC,
        "max_speed": cfg.agent_max_speed,
        "config_hash": config_hash(cfg),
        "config": to_dict(cfg),
        "arch": arch,
        "model_kwargs": dict(model_kwargs or {}),
        "trained": bool(trained),
        "train_steps": int(train_steps),
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "torch_version": torch.__version__,
    }
    if extra:
        meta["extra"] = extra
    return meta


def _script(model: ActorCriticBase) -> torch.jit.ScriptModule:
    actor = copy.deepcopy(model.actor_module()).to("cpu", torch.float32).eval()
    for p in actor.parameters():
        p.requires_grad_(False)
    wrapper = ExportedPolicy(actor, model.history, 3 * model.n_beams, model.max_speed).eval()
    with quiet_jit():
        return torch.jit.script(wrapper)


def export_policy(model: ActorCriticBase, path: str | os.PathLike[str], *, cfg: SimConfig, arch: str,
                  trained: bool, train_steps: int, extra: Optional[dict[str, Any]] = None) -> dict[str, Any]:
    """Write the actor of ``model`` as a TorchScript archive at ``path``; returns the metadata.

    ``cfg`` is the training config (observation geometry and speed limit must match the model).
    The file is written atomically (temporary file + rename) and parent folders are created.
    """
    if arch not in ARCHS:
        raise ValueError(f"unknown arch {arch!r}: expected one of {', '.join(ARCHS)}")
    if model.arch and model.arch != arch:
        raise ValueError(f"arch={arch!r} but the model is {model.arch!r}")
    want = (cfg.lidar.history, 3 * cfg.lidar.n_beams)
    if tuple(model.obs_shape) != want:
        raise ValueError(f"model observation shape {tuple(model.obs_shape)} does not match the config's {want}")
    if abs(model.max_speed - cfg.agent_max_speed) > 1e-9:
        raise ValueError(f"model max_speed {model.max_speed} != the agents' speed cap {cfg.agent_max_speed} "
                         f"(escorts.max_speed, or payload.speed with payload.control='policy')")
    meta = make_metadata(cfg, arch, trained=trained, train_steps=train_steps,
                         model_kwargs=getattr(model, "kwargs", None), extra=extra)
    scripted = _script(model)
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".tmp_policy_", suffix=".pt", dir=folder)
    os.close(fd)
    try:
        with quiet_jit():
            torch.jit.save(scripted, tmp, _extra_files={META_FILE: json.dumps(meta, indent=1, sort_keys=True)})
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    return meta


def export_untrained(path: str | os.PathLike[str], cfg: SimConfig, arch: str = "compact", *,
                     seed: int = 0, extra: Optional[dict[str, Any]] = None, **model_kw: Any) -> dict[str, Any]:
    """Export a freshly initialised (``trained=false``, ``train_steps=0``) policy: a placeholder
    for wiring tests and demos; it is labelled untrained in its metadata (``extra.note`` too)."""
    with torch.random.fork_rng(devices=[]):  # leave the caller's global RNG alone
        torch.manual_seed(seed)
        model = build_model(arch, cfg=cfg, **model_kw)
    note = {"note": f"UNTRAINED: randomly initialised {arch} network (seed {seed}), not a trained policy",
            "seed": seed}
    return export_policy(model, path, cfg=cfg, arch=arch, trained=False, train_steps=0,
                         extra={**note, **(extra or {})})
