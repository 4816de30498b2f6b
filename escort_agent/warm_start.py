"""Fine-tuning's starting point (``train.init``): weights from a training checkpoint or from an
exported policy, copied into a freshly built network where they fit; a bad file is bad input."""

from __future__ import annotations

import json
from pathlib import Path
from typing import NamedTuple, Optional

from escort_sim.config import ConfigError

__all__ = ["check_init", "load_weights_from", "warm_start"]


class InitSource(NamedTuple):
    """What ``train.init`` holds."""
    state: dict
    """The state dict in the model's names."""
    source: str
    """``'checkpoint'`` or ``'policy'``."""
    samples: int
    """Samples it was trained on."""
    canonical: Optional[bool]
    """Whether it reads the scans in the payload's frame (``train.canonical``); None when unknown."""


def check_init(model, path: str) -> None:
    """Fail fast (ConfigError) if ``train.init`` = ``path`` is missing or does not fit ``model``
    (a network built as the run would build it; it is only written to)."""
    if not Path(path).is_file():
        raise ConfigError(f"train.init={path!r} is invalid: expected an existing checkpoint file")
    try:
        warm_start(model, path)
    except ConfigError:
        raise
    except Exception as exc:  # not a torch checkpoint, truncated, ...
        raise ConfigError(f"train.init={path!r} is not a readable checkpoint ({exc})") from None


def warm_start(model, path: str) -> dict:
    """Copy weights into ``model`` (``train.init``) from a training checkpoint (``checkpoint.pt``:
    actor and critic) or from an exported policy (a TorchScript ``*.pt`` from ``models/``: the
    actor only; the critic then starts fresh or as a copy of the actor's trunk -- give it a
    ``critic_warmup_steps``). Every actor tensor must fit. Returns the load report (which
    tensors were copied, which start fresh, the source and its samples)."""
    src = _init_state(path)
    canonical = bool(getattr(model.actor_encoder, "canonical", False))
    if src.canonical is not None and src.canonical != canonical:
        raise ConfigError(f"train.init={path!r} was trained with train.canonical={str(src.canonical).lower()}; "
                          f"this run has train.canonical={str(canonical).lower()} (the weights read the scans in "
                          f"a different frame): set it to match")
    report = load_weights_from(model, src.state)
    missing = [k for k in report["fresh"] if k.startswith("actor_") or (k == "log_std" and src.source == "checkpoint")]
    if missing:
        raise ConfigError(f"train.init={path!r} does not fit this network: actor tensors {missing[:4]} "
                          f"differ (expected a checkpoint or policy of the same arch and observation size)")
    report.update(path=str(path), source=src.source, source_samples=src.samples)
    return report


def _init_state(path: str) -> InitSource:
    """Read ``train.init``. A checkpoint's frame comes from the ``config.json`` of its run
    folder, when there is one."""
    import torch

    from .export import quiet_jit

    try:
        with quiet_jit():
            scripted = torch.jit.load(path, map_location="cpu")
    except Exception:
        scripted = None
    if scripted is not None:  # an exported policy: ExportedPolicy.actor = ActorMean(encoder, head)
        names = {"actor.encoder.": "actor_encoder.", "actor.head.": "actor_head."}
        state = {}
        for k, v in scripted.state_dict().items():
            for a, b in names.items():
                if k.startswith(a):
                    state[b + k[len(a):]] = v
        meta = {}
        try:
            from .policy import load_policy

            meta = load_policy(path).meta
        except Exception:
            pass
        canonical = bool(meta.get("model_kwargs", {}).get("canonical", False)) if meta else None
        return InitSource(state, "policy", int(meta.get("train_steps", 0) or 0), canonical)
    state = torch.load(path, weights_only=False, map_location="cpu")
    if not isinstance(state, dict):
        raise ConfigError(f"train.init={path!r} is not a checkpoint (expected a dict of tensors)")
    canonical = None
    config = Path(path).with_name("config.json")
    if config.is_file():
        try:
            canonical = bool(json.loads(config.read_text()).get("train", {}).get("canonical", False))
        except (ValueError, AttributeError):
            canonical = None
    return InitSource(state["model"] if "model" in state else state, "checkpoint", int(state.get("global_step", 0)),
                      canonical)


def load_weights_from(model, state: dict) -> dict[str, list[str]]:
    """Copy a checkpoint's weights into ``model`` where they fit; returns what happened.

    Made for fine-tuning a distilled policy with a different critic: every tensor whose name and
    shape match is copied (the whole actor, ``log_std``); a ``critic_encoder`` missing from
    ``state`` (the checkpoint shared its trunk) starts as a copy of the checkpoint's actor
    encoder; a critic head whose first layer is wider here (privileged features appended) gets
    the checkpoint's columns and zeros for the new ones, so its initial value is the old critic's.
    The rest keeps its fresh initialisation. Keys: ``copied``, ``from_actor``, ``widened``, ``fresh``.
    """
    import torch

    own = model.state_dict()
    report: dict[str, list[str]] = {"copied": [], "from_actor": [], "widened": [], "fresh": []}
    new: dict = {}
    for name, tensor in own.items():
        src = state.get(name)
        if src is None and name.startswith("critic_encoder."):
            alt = "actor_encoder." + name[len("critic_encoder."):]
            if alt in state and state[alt].shape == tensor.shape:
                new[name] = state[alt].clone()
                report["from_actor"].append(name)
                continue
        if src is not None and src.shape == tensor.shape:
            new[name] = src.clone()
            report["copied"].append(name)
        elif (src is not None and name.startswith("critic_head.") and name.endswith("weight")
              and src.dim() == 2 and tensor.dim() == 2 and src.shape[0] == tensor.shape[0]
              and src.shape[1] < tensor.shape[1]):
            w = torch.zeros_like(tensor)
            w[:, : src.shape[1]] = src
            new[name] = w
            report["widened"].append(name)
        else:
            report["fresh"].append(name)
    model.load_state_dict({**own, **new})
    return report
