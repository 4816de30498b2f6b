"""What a network costs: multiply-accumulates per sample, counted with forward hooks."""

from __future__ import annotations

from typing import Any, Callable

import torch
from torch import Tensor, nn

from .model import ActorCriticBase

__all__ = ["count_macs"]


def _macs_hook(counter: list[int]) -> Callable[[nn.Module, Any, Tensor], None]:
    def hook(mod: nn.Module, inputs: Any, out: Tensor) -> None:
        batch = out.shape[0]
        if isinstance(mod, nn.Conv1d):
            counter[0] += (out.numel() // batch) * (mod.in_channels // mod.groups) * mod.kernel_size[0]
        elif isinstance(mod, nn.Linear):
            counter[0] += (out.numel() // batch) * mod.in_features
    return hook


def count_macs(model: ActorCriticBase) -> dict[str, int]:
    """Multiply-accumulates per sample of the Conv1d and Linear layers (forward hooks, batch 1).

    ``actor``: :meth:`forward_actor`; ``critic``: :meth:`value`; ``total``: :meth:`forward`
    (both, the shared trunk once) -- the cost of one training sample's forward pass.
    """
    counter = [0]
    handles = [m.register_forward_hook(_macs_hook(counter)) for m in model.modules()
               if isinstance(m, (nn.Conv1d, nn.Linear))]
    obs = torch.zeros((1,) + model.obs_shape)
    extra = torch.zeros(1, model.critic_extra_dim) if model.critic_extra_dim else None
    out: dict[str, int] = {}
    try:
        with torch.no_grad():
            for name, fn in (("actor", lambda: model.forward_actor(obs)),
                             ("critic", lambda: model.value(obs, extra)),
                             ("total", lambda: model(obs, extra))):
                counter[0] = 0
                fn()
                out[name] = counter[0]
    finally:
        for h in handles:
            h.remove()
    return out
