"""The config tree: paper defaults, dotted overrides, strict keys, YAML, hashing."""

from __future__ import annotations

import dataclasses

import pytest

from escort_sim.config import (ConfigError, SimConfig, config_hash, flatten, from_dict, from_flat, leaf_types,
                               load_yaml, parse_set_args, to_dict, with_overrides)


def test_paper_defaults():
    c = SimConfig()
    assert (c.world.size, c.world.dt) == (50.0, 0.2)
    assert (c.payload.radius, c.payload.speed, c.payload.goal_distance) == (1.5, 0.25, 20.0)
    assert not c.payload.social_force and not c.payload.transform
    o = c.obstacles
    assert (o.count, o.radius, o.max_speed, o.relaxation_time, o.potential_strength, o.cutoff,
            o.vision_angle_deg, o.fluctuation_std, o.spawn_min_payload_distance) == (
        50, 0.5, 1.0, 0.7, 7.8, 5.0, 200.0, 0.0, 4.6)
    e = c.escorts
    assert (e.radius, e.max_speed, e.spawn_min_distance, e.spawn_max_distance) == (0.5, 3.0, 2.5, 3.5)
    assert e.max_count >= 6
    assert (c.lidar.n_beams, c.lidar.max_range, c.lidar.history) == (512, 8.0, 3)
    r = c.reward
    assert (r.step, r.goal, r.collision, r.cordon_coef, r.cordon_radius) == (0.01, 1.0, -1.0, 0.05, 5.0)
    assert c.episode.max_steps == 500 and c.steps_to_goal == 400


def test_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        SimConfig().world.size = 10.0  # type: ignore[misc]


def test_overrides_coerce_strings_and_round_trip():
    c = with_overrides(SimConfig(), {"obstacles.count": "30", "payload.transform": "true",
                                     "obstacles.fluctuation_std": "2"})
    assert c.obstacles.count == 30 and c.payload.transform is True and c.obstacles.fluctuation_std == 2.0
    assert from_dict(to_dict(c)) == c
    assert from_flat(flatten(c)) == c
    assert set(flatten(c)) == set(leaf_types())


@pytest.mark.parametrize("key,value,match", [
    ("obstacles.cuont", 3, "unknown config key 'obstacles.cuont'.*did you mean obstacles.count"),
    ("obstacles.count", "many", "expected an integer"),
    ("obstacles.count", 500, r"obstacles.count=500 is invalid: expected an integer in \[0, 200\]"),
    ("payload.transform", "maybe", "expected a boolean"),
    ("world.dt", "nan", "finite"),
    ("escorts.count", 9, "escorts.count=9 is invalid"),
    ("obstacles.potential_range", 0, "potential_range"),
])
def test_bad_values_raise_clear_errors(key, value, match):
    with pytest.raises(ConfigError, match=match):
        with_overrides(SimConfig(), {key: value})


def test_unknown_nested_key_in_dict():
    with pytest.raises(ConfigError, match="unknown config key 'world.sise'"):
        from_dict({"world": {"sise": 3}})
    with pytest.raises(ConfigError, match="expected a mapping"):
        from_dict({"world": 3})


def test_parse_set_args():
    assert parse_set_args(["a.b=1", "c.d= x=y"]) == {"a.b": "1", "c.d": " x=y"}
    with pytest.raises(ConfigError, match="expected key=value"):
        parse_set_args(["oops"])


def test_yaml(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("obstacles:\n  count: 20\nescorts:\n  count: 2\n")
    c = load_yaml(str(p))
    assert c.obstacles.count == 20 and c.escorts.count == 2
    p.write_text("obstacles: [1, 2\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_yaml(str(p))
    with pytest.raises(ConfigError, match="cannot read"):
        load_yaml(str(tmp_path / "missing.yaml"))


def test_hash_is_stable_and_sensitive():
    assert config_hash(SimConfig()) == config_hash(SimConfig())
    assert config_hash(SimConfig()) != config_hash(SimConfig().replace(**{"obstacles.count": 49}))
