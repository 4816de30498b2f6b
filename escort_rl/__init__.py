"""RL-library adapters over :class:`escort_sim.env.EscortEnv` (the engine; no physics here).

* :class:`~escort_rl.vector.EscortVectorEnv` -- a ``gymnasium.vector.VectorEnv`` of ``B`` worlds
  x ``E`` escort slots (one sub-environment per escort: shared-parameter training, CleanRL, SB3
  VecEnv adapters, TorchRL's GymWrapper), batched in one numba call per step.
* :class:`~escort_rl.team_env.EscortTeamEnv` -- a ``gymnasium.Env`` of one world, the whole team
  as one agent (passes ``gymnasium.utils.env_checker.check_env``).
* :class:`~escort_rl.parallel.EscortParallelEnv` -- a PettingZoo ``ParallelEnv`` (agents
  ``escort_0 ...``, joining and leaving live; passes ``parallel_api_test`` and the seed test).

Imports gymnasium / pettingzoo, never torch or ROS (``tests/test_layering.py``); ``import
escort_sim`` never needs them. The classes are imported on first use.
"""

from __future__ import annotations

from typing import Any

_EXPORTS = {
    "EscortVectorEnv": "escort_rl.vector",
    "EscortTeamEnv": "escort_rl.team_env",
    "EscortParallelEnv": "escort_rl.parallel",
    "make_config": "escort_rl.spaces",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        import importlib

        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'escort_rl' has no attribute {name!r}")
