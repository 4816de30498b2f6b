"""Value maps: the placed-escort observation equals the env's own; collision mask; critic query."""

from __future__ import annotations

import numpy as np
import pytest

from escort_agent.paper.value_map import (collides, grid_points, observe_at, privileged_at, radial_profile,
                                          value_map)
from escort_sim.baselines import StaticFormation
from escort_sim.config import SimConfig
from escort_sim.eval_hooks import SceneCapture
from escort_sim.evaluation import run_episodes
from escort_sim.privileged import feature_dim

CFG = SimConfig().replace(**{"escorts.count": 3, "obstacles.count": 30})


@pytest.fixture(scope="module")
def scene():
    cap = SceneCapture([10, 11, 12])
    run_episodes(CFG, StaticFormation(), 4, seed=2, num_envs=4, progress=False, hooks=[cap])
    assert cap.snapshots
    return cap.snapshots


def test_observation_at_the_escorts_own_positions_is_the_envs(scene):
    for slot in range(3):
        xy = np.stack([s.state["escort_pos"][slot] for s in scene])[None]  # (1, H, 2)
        obs = observe_at(scene, CFG, slot, xy)
        assert obs.shape == (1, 3, 3 * CFG.lidar.n_beams)
        np.testing.assert_allclose(obs[0], scene[-1].obs[slot], atol=1e-6)


def test_a_placed_escort_sees_the_payload_where_it_is(scene):
    p = scene[-1].state["payload_pos"].astype(np.float64)
    obs = observe_at(scene, CFG, 0, np.array([p + [4.0, 0.0]]))  # 4 m east of the payload
    R = CFG.lidar.n_beams
    payload_row = obs[0, -1, R:2 * R] * CFG.lidar.max_range
    r = float(scene[-1].state["payload_radius"])
    assert payload_row.min() == pytest.approx(4.0 - r, abs=0.02)
    assert abs(int(np.argmin(payload_row)) - 0) <= 1 or abs(int(np.argmin(payload_row)) - R) <= 1  # beam 0 = -pi (west)


def test_collision_mask(scene):
    s = scene[-1].state
    pts = np.array([s["payload_pos"], s["obstacle_pos"][0], s["payload_pos"] + [20.0, 20.0]], np.float64)
    hit = collides(scene[-1], CFG, 0, pts)
    assert hit[0] and hit[1]


def test_value_map_queries_the_critic_at_every_free_grid_point(scene):
    class _Critic:  # value = the observed payload distance at the beam toward it: any function of obs
        extra_dim = 0

        def value(self, obs, extra=None):
            return obs[:, -1].min(axis=1)

    m = value_map(_Critic(), scene, CFG, 0, half_size=5.0, n=11)
    off, pts = grid_points(scene[-1].state["payload_pos"], 5.0, 11)
    assert m["values"].shape == (11, 11) and np.allclose(m["offsets"], off)
    free = ~collides(scene[-1], CFG, 0, pts)
    assert np.array_equal(np.isfinite(m["values"]).ravel(), free)
    want = observe_at(scene, CFG, 0, pts[free])[:, -1].min(axis=1)
    np.testing.assert_allclose(m["values"].ravel()[free], want, atol=1e-6)
    prof = radial_profile(m["offsets"], m["values"])
    assert len(prof["r"]) == len(prof["mean"]) > 5


def test_privileged_features_of_a_placed_escort(scene):
    pts = np.array([scene[-1].state["payload_pos"] + [3.0, 0.0]])
    f = privileged_at(scene[-1], CFG, 1, pts)
    assert f.shape == (1, feature_dim(CFG))
    # self block: position relative to the payload / lidar range, velocity 0
    np.testing.assert_allclose(f[0, 8:10], [3.0 / CFG.lidar.max_range, 0.0], atol=1e-5)
    np.testing.assert_allclose(f[0, 10:12], [0.0, 0.0])
