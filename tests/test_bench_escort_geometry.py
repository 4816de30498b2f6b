"""bench/escort_geometry.py: its per-step statistics on hand-placed worlds, a short run, bad input."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from bench_scripts import load_bench
from escort_sim.config import SimConfig


def _bench():
    return load_bench("escort_geometry")


def _env(payload, escorts, active, obstacles, obstacle_vel, payload_vel=(0.0, 0.0), size=50.0):
    """One env (B = 1) with the fields the statistics read."""
    f = np.float32
    state = SimpleNamespace(payload_pos=np.array([payload], f), payload_radius=np.array([1.5], f),
                            escort_pos=np.array([escorts], f), active=np.array([active], bool),
                            obstacle_pos=np.array([obstacles], f).reshape(1, -1, 2),
                            obstacle_vel=np.array([obstacle_vel], f).reshape(1, -1, 2))
    cfg = SimConfig().replace(**{"world.size": size})
    return SimpleNamespace(state=state, cfg=cfg, payload_vel=np.array([payload_vel], f))


def test_distances_count_active_escorts_only_and_wrap_the_torus():
    bench = _bench()
    # escorts 3 m east, 4 m north, and one inactive far away; the payload near the world's edge
    env = _env((49.0, 10.0), [(2.0, 10.0), (49.0, 14.0), (20.0, 20.0)], [True, True, False],
               [(5.0, 10.0)], [(0.0, 0.0)])
    assert bench.escort_payload_m(env)[0] == pytest.approx(3.5)  # (3 + 4) / 2, across the wrap
    # payload surface within 8 m: 3 - 1.5 and 4 - 1.5 -> both see it
    assert bench.payload_visible(env)[0] == pytest.approx(1.0)
    far = _env((10.0, 10.0), [(20.0, 10.0), (12.0, 10.0)], [True, True], [(30.0, 30.0)], [(0.0, 0.0)])
    assert bench.payload_visible(far)[0] == pytest.approx(0.5)  # 10 - 1.5 > 8: one of two
    # nearest obstacle per escort: 3 m, and (6, -4) across the wrap = sqrt(52) m
    assert bench.escort_obstacle_m(env)[0] == pytest.approx((3.0 + np.sqrt(52.0)) / 2, abs=1e-5)
    none_active = _env((10.0, 10.0), [(12.0, 10.0)], [False], [(30.0, 30.0)], [(0.0, 0.0)])
    assert np.isnan(bench.escort_payload_m(none_active)[0])


def test_pace_is_the_escort_velocity_along_the_payload_heading():
    bench = _bench()
    env = _env((20.0, 20.0), [(23.0, 20.0), (17.0, 20.0), (0.0, 0.0)], [True, True, False], [(40.0, 40.0)],
               [(0.0, 0.0)])
    env.state.payload_dir = np.array([[0.0, 1.0]], np.float32)
    env.state.escort_vel = np.array([[(1.0, 0.25), (-2.0, 0.15), (9.0, 9.0)]], np.float32)
    assert bench.escort_along_mps(env)[0] == pytest.approx(0.2)  # (0.25 + 0.15) / 2, the inactive slot ignored


def test_screened_counts_closing_threats_within_the_radius():
    bench = _bench()
    fn = bench.screened(threat_radius=5.0, screen_radius=2.0)
    # obstacle A 4 m east closing in (threat, escort 1 m from it), B 4 m west moving away (not a
    # threat), C 3 m north closing in (threat, no escort near), D 7 m south closing (too far)
    env = _env((20.0, 20.0), [(25.0, 20.0)], [True],
               [(24.0, 20.0), (16.0, 20.0), (20.0, 23.0), (20.0, 13.0)],
               [(-1.0, 0.0), (-1.0, 0.0), (0.0, -1.0), (0.0, 1.0)])
    assert fn(env)[0] == pytest.approx(0.5)
    # closing is relative to the payload's motion: a resting obstacle ahead of a moving payload closes
    ahead = _env((20.0, 20.0), [(40.0, 40.0)], [True], [(23.0, 20.0)], [(0.0, 0.0)], payload_vel=(0.25, 0.0))
    assert fn(ahead)[0] == pytest.approx(0.0)
    calm = _env((20.0, 20.0), [(40.0, 40.0)], [True], [(23.0, 20.0)], [(0.0, 0.0)])
    assert np.isnan(fn(calm)[0])  # no threat: the step does not count


def test_a_short_run_writes_json_and_plot(tmp_path, capsys):
    bench = _bench()
    out, png = tmp_path / "g.json", tmp_path / "g.png"
    assert bench.main(["--controller", "teacher=interceptor", "--controller", "static", "--episodes", "3",
                       "--obstacles", "4", "--seed", "5", "--json", str(out), "--plot", str(png)]) == 0
    rows = json.loads(out.read_text())["rows"]
    assert [r["label"] for r in rows] == ["teacher", "static"]
    assert rows[1]["escort_payload_m"] == pytest.approx(3.0, abs=0.2)  # the formation's circle
    assert len(rows[0]["escort_payload_curve"]) == SimConfig().episode.max_steps
    assert png.stat().st_size > 0
    assert "teacher" in capsys.readouterr().out


@pytest.mark.parametrize("args, needle", [
    (["--controller", "static", "--episodes", "0"], "--episodes must be >= 1"),
    (["--controller", "nope.pt"], "escort_geometry:"),
    (["--controller", "static", "--set", "obstacles.nope=1"], "escort_geometry:"),
])
def test_bad_input_exits_2(args, needle, capsys):
    assert _bench().main(args) == 2
    assert needle in capsys.readouterr().err
