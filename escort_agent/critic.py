"""The trained critic, saved next to each exported policy (``policy.pt`` -> ``policy.critic.pt``).

The deployable artefact is the TorchScript actor (:mod:`escort_agent.export`); the critic is only
needed for analysis -- the paper's value-function heat maps -- so it is stored as a plain
``torch.save`` dict: the network's constructor arguments, its full state dict (actor included: the
shared trunk may feed the critic) and the return normalisation, if the run used one.

    critic = load_critic("models/escorts3_obs50.critic.pt")
    v = critic.value(obs)                    # obs (M, H, C) float32 -> (M,) in return units
    v = critic.value(obs, extra)             # a centralised critic also takes (M, F) features
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, Optional, Union

import numpy as np
import torch

from .model import build_model
from .ppo import RunningNorm

FORMAT = "escort-critic/1"


def critic_path(policy_path: Union[str, os.PathLike[str]]) -> str:
    """``x/policy.pt`` -> ``x/policy.critic.pt``."""
    p = os.fspath(policy_path)
    return (p[:-3] if p.endswith(".pt") else p) + ".critic.pt"


def save_critic(model, path: Union[str, os.PathLike[str]], *, ret_norm: Optional[RunningNorm] = None,
                meta: Optional[dict[str, Any]] = None) -> None:
    tmp = os.fspath(path) + ".tmp"
    torch.save({"format": FORMAT, "arch": model.arch, "kwargs": dict(model.kwargs),
                "state_dict": model.state_dict(),
                "ret_norm": None if ret_norm is None else ret_norm.state_dict(),
                "meta": dict(meta or {})}, tmp)
    os.replace(tmp, path)


@dataclass
class Critic:
    model: Any
    ret_norm: Optional[RunningNorm]
    meta: dict

    @property
    def extra_dim(self) -> int:
        """Privileged features it needs (0 = LiDAR only; see :mod:`escort_sim.privileged`)."""
        return int(self.model.critic_extra_dim)

    @property
    def obs_shape(self) -> tuple[int, int]:
        return tuple(self.model.obs_shape)

    def value(self, obs: np.ndarray, extra: Optional[np.ndarray] = None, chunk: int = 4096) -> np.ndarray:
        """``obs (M, H, C)`` (+ ``extra (M, F)``) -> ``V (M,)`` float32, in return units."""
        obs = np.asarray(obs, np.float32)
        if obs.ndim != 3 or tuple(obs.shape[1:]) != self.obs_shape:
            raise ValueError(f"obs must have shape (M, {self.obs_shape[0]}, {self.obs_shape[1]}), got {obs.shape}")
        if self.extra_dim and extra is None:
            raise ValueError(f"this is a centralised critic: pass extra (M, {self.extra_dim})")
        out = []
        with torch.no_grad():
            for s in range(0, obs.shape[0], chunk):
                o = torch.from_numpy(obs[s:s + chunk])
                e = None if not self.extra_dim else torch.from_numpy(np.asarray(extra[s:s + chunk], np.float32))
                v = self.model.value(o, e).float()
                if self.ret_norm is not None:
                    v = self.ret_norm.denormalize(v)
                out.append(v.numpy())
        return np.concatenate(out) if out else np.zeros(0, np.float32)


def load_critic(path: Union[str, os.PathLike[str]]) -> Critic:
    """Load a ``*.critic.pt`` file; raises ``ValueError`` with the reason if it is not one."""
    try:
        d = torch.load(os.fspath(path), weights_only=False, map_location="cpu")
    except Exception as exc:
        raise ValueError(f"{path}: not a readable critic file ({exc})") from None
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        raise ValueError(f"{path}: not a critic file (expected format {FORMAT!r})")
    model = build_model(d["arch"], **d["kwargs"])
    model.load_state_dict(d["state_dict"])
    model.eval()
    norm = None
    if d.get("ret_norm") is not None:
        norm = RunningNorm()
        norm.load_state_dict(d["ret_norm"])
    return Critic(model, norm, d.get("meta", {}))
