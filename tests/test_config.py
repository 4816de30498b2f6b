"""The config tree: paper defaults, dotted overrides, strict keys, YAML, hashing."""

from __future__ import annotations

import dataclasses

import pytest

from escort_sim.config import (
    ConfigError,
    SimConfig,
    config_hash,
    flatten,
    from_dict,
    from_flat,
    leaf_types,
    load_yaml,
    parse_set_args,
    to_dict,
    with_overrides,
)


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


# --------------------------------------------------------------------------- physical bounds

@pytest.mark.parametrize("over,key,match", [
    # the broken worlds, each with the key it names
    ({"escorts.spawn_min_distance": 0.5}, "escorts.spawn_min_distance", r">= payload.radius \+ escorts.radius = 2 m"),
    ({"obstacles.radius": 20.0}, "obstacles.radius", r"< world.size/2 - lidar.max_range = 17 m"),
    ({"world.dt": 5.0, "world.substeps": 1}, "world.dt", r"<= obstacles.relaxation_time = 0.7 s"),
    ({"escorts.max_speed": 1e6}, "escorts.max_speed", r"escorts.max_speed \+ obstacles.max_speed <= 20 m/s"),
    ({"obstacles.spawn_min_payload_distance": 1.0}, "obstacles.spawn_min_payload_distance", r">= .* = 2 m"),
    ({"obstacles.max_speed": 60.0, "obstacles.desired_speed": 0.5}, "obstacles.max_speed", r"<= "),
])
def test_physically_broken_worlds_are_rejected(over, key, match):
    with pytest.raises(ConfigError, match=match) as err:
        SimConfig().replace(**over)
    assert str(err.value).startswith(f"{key}=")


def test_each_physical_bound_is_tight():
    """Just inside each bound passes, just outside fails (the bounds are the documented ones)."""
    from escort_sim.config import substep

    c = SimConfig()
    h = substep(c)  # 0.05 s
    ok = [{"escorts.spawn_min_distance": 2.0},                        # = r_p + r_e
          {"obstacles.radius": 16.99, "obstacles.spawn_min_payload_distance": 18.5,
           "obstacles.max_speed": 1.0},                               # < 50/2 - 8
          {"world.dt": 0.7, "world.substeps": 1, "escorts.max_speed": 0.4},  # h = tau
          {"escorts.max_speed": 1.0 / h - 1.0}]                       # (v_e + v_o) h = r_e + r_o
    bad = [{"escorts.spawn_min_distance": 1.99},
           {"obstacles.radius": 17.0, "obstacles.spawn_min_payload_distance": 18.5},
           {"world.dt": 0.71, "world.substeps": 1, "escorts.max_speed": 0.4},
           {"escorts.max_speed": 1.0 / h - 1.0 + 0.01}]
    for over in ok:
        SimConfig().replace(**over)
    for over in bad:
        with pytest.raises(ConfigError):
            SimConfig().replace(**over)


def test_task_check_rejects_a_goal_beyond_the_time_limit():
    from escort_sim.config import check_task

    c = SimConfig().replace(**{"payload.speed": 0.1})  # a valid world ...
    with pytest.raises(ConfigError, match=r"payload.speed=0.1 is invalid: expected >= 0.2 m/s.*1000 steps"):
        check_task(c)                                  # ... but every episode would time out
    assert check_task(SimConfig()) == SimConfig()
    check_task(SimConfig().replace(**{"episode.max_steps": 400}))  # exactly reachable
    with pytest.raises(ConfigError):
        check_task(SimConfig().replace(**{"episode.max_steps": 399}))


def test_shipped_configs_pass_every_check():
    """The bringup params file, the shipped policies' embedded configs and docker's compose file."""
    import json
    import pathlib
    import zipfile

    import yaml

    from escort_sim.config import check_task

    root = pathlib.Path(__file__).resolve().parents[1]
    params = yaml.safe_load((root / "ros_ws/src/escort_bringup/config/escort.yaml").read_text())
    check_task(from_dict(params["/**"]["ros__parameters"]))
    policies = sorted(p for p in (root / "models").glob("*.pt") if not p.name.endswith(".critic.pt"))
    assert policies
    for pt in policies:
        with zipfile.ZipFile(pt) as z:
            name = next(n for n in z.namelist() if n.endswith("extra/escort_policy.json"))
            meta = json.loads(z.read(name))
        check_task(from_dict(meta["config"]))
