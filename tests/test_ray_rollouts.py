"""``escort-train --ray``: env blocks in Ray actors collect exactly the single-process episodes.

The Ray part starts its own local Ray (``ray.init(num_cpus=2)``), as CI does; the env-block
arithmetic is tested without Ray.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from escort_agent.model import build_model
from escort_agent.ppo import RunningNorm
from escort_agent.ray_rollouts import worker_envs
from escort_agent.rollout import LocalRollouts, RolloutBuffer
from escort_agent.train_config import TrainConfig
from escort_sim.config import ConfigError, SimConfig
from escort_sim.env import EscortEnv

SMALL = SimConfig().replace(**{"escorts.count": 2, "escorts.max_count": 2, "obstacles.count": 5,
                               "episode.max_steps": 12})


def test_worker_envs_split_contiguously():
    assert worker_envs(5, 1) == [(0, 5)]
    assert worker_envs(5, 2) == [(0, 3), (3, 2)]
    assert worker_envs(4, 4) == [(0, 1), (1, 1), (2, 1), (3, 1)]
    for bad in (0, 6):
        with pytest.raises(ConfigError, match="train.ray_workers"):
            worker_envs(5, bad)


def test_env_blocks_run_the_episodes_of_one_env():
    """Blocks with ``first_episode``/``episode_stride`` == the rows of one B-env run, through auto-resets."""
    full = EscortEnv(SMALL, 5, seed=3)
    blocks = [EscortEnv(SMALL, n, seed=3, first_episode=f, episode_stride=5) for f, n in worker_envs(5, 2)]
    obs = [full.reset().copy()] + [b.reset().copy() for b in blocks]
    np.testing.assert_array_equal(obs[0], np.concatenate(obs[1:]))
    rng = np.random.default_rng(0)
    for _ in range(30):                                       # > 2 episodes of 12 steps
        a = rng.uniform(-2, 2, (5, 2, 2)).astype(np.float32)
        full.step(a)
        parts = [b.step(a[f:f + n]) for b, (f, n) in zip(blocks, worker_envs(5, 2))]
        np.testing.assert_array_equal(full.obs, np.concatenate([b.obs for b in blocks]))
        np.testing.assert_array_equal(full.episode_ids, np.concatenate([b.episode_ids for b in blocks]))
        assert parts
    assert full.episode_ids.min() >= 5                       # every env auto-reset at least once


def test_env_block_arguments_are_checked():
    with pytest.raises(ValueError, match="first_episode"):
        EscortEnv(SMALL, 2, first_episode=-1)
    with pytest.raises(ValueError, match="episode_stride"):
        EscortEnv(SMALL, 2, episode_stride=1)                  # two envs would share episodes


def _collect(rollouts, tc: TrainConfig, model) -> RolloutBuffer:
    buf = RolloutBuffer.allocate(tc.rollout_steps, rollouts.N, model.input_shape)
    rollouts.collect(buf, "distill", 1.0)                     # beta=1: the teacher acts, deterministic
    return buf


def test_ray_workers_collect_the_single_process_rollout():
    ray = pytest.importorskip("ray")
    from escort_agent.ray_rollouts import RayRollouts

    tc = TrainConfig(num_envs=4, rollout_steps=16, bf16=False, teacher="interceptor", ray_workers=1)
    torch.manual_seed(0)
    model = build_model("compact", SMALL)
    local = LocalRollouts(EscortEnv(SMALL, 4, seed=7), model, teacher="interceptor", central_critic=False,
                          gen=torch.Generator().manual_seed(0), bf16=False, ret_norm=None)
    ref = _collect(local, tc, model)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    try:
        for workers in (1, 2):
            tcw = TrainConfig(**{**tc.__dict__, "ray_workers": workers})
            remote = RayRollouts(SMALL, tcw, model, 7, RunningNorm() if tcw.norm_value else None)
            try:
                got = _collect(remote, tcw, model)
            finally:
                remote.close()
            for name in ("inputs", "actions", "rewards", "valid", "dones", "truncs"):
                torch.testing.assert_close(getattr(got, name), getattr(ref, name), rtol=0, atol=0,
                                           msg=lambda m, n=name, w=workers: f"{n} with {w} workers: {m}")
            torch.testing.assert_close(got.values, ref.values, rtol=1e-5, atol=1e-5)
    finally:
        ray.shutdown()
