"""escort_sim.timeline + escort_sim.episode_check: rebuilding and re-checking recorded episodes
from plain samples (numpy only, no ROS, no file)."""

from __future__ import annotations

import numpy as np
import pytest

from escort_sim.config import SimConfig
from escort_sim.env import EscortEnv
from escort_sim.episode_check import check_episode, payload_radius
from escort_sim.timeline import (EventSample, ObstacleSample, PoseSample, RecordedStates, build_timeline,
                                 split_episodes)
from test_mcap_synth import DT_NS, EP0_STEPS, _episode_states, independent_breach_steps, synth_config


def _states(*, stamped: bool = True, receive_delay_ns: int = 0) -> RecordedStates:
    """Episode 0 of the synthetic recording as the ROS reader would hand it over."""
    pay, obs, esc = _episode_states(0)
    out = RecordedStates(payload=[], obstacles=[], escorts=[], events=[], escort_ids=[0, 1, 2])
    order = 0
    for s, (p, o, e) in enumerate(zip(pay, obs, esc)):
        t = s * DT_NS
        log = t + receive_delay_ns
        st = t if stamped else 0
        order += 1
        out.payload.append(PoseSample(st, log, order, (float(p[0]), float(p[1]))))
        out.obstacles.append(ObstacleSample(st, log, o))
        for k in range(3):
            order += 1
            out.escorts.append(PoseSample(st, log, order, (float(e[k, 0]), float(e[k, 1])), k))
    L = EP0_STEPS
    out.events.append(EventSample(receive_delay_ns, {"kind": "episode_start", "episode": 0, "t": 0.0}))
    out.events.append(EventSample(L * DT_NS + receive_delay_ns, {
        "kind": "episode_end", "episode": 0, "outcome": "goal", "success": True, "length": L,
        "breach_time": 100.0 * independent_breach_steps(0) / L, "t": L * DT_NS / 1e9}))
    return out


@pytest.mark.parametrize("kw", [{}, {"receive_delay_ns": 3_000_000}, {"stamped": False}],
                         ids=["sim", "escort-record", "unstamped"])
def test_rebuilt_episode_checks_ok(kw):
    cfg = synth_config()
    tl = build_timeline(_states(**kw))
    assert tl.time_base == ("t" if kw.get("receive_delay_ns") else "log")
    (ep,) = split_episodes(tl, cfg)
    assert ep.has_reset and ep.has_terminal and len(ep.frames) == EP0_STEPS + 1
    row = check_episode(ep, cfg)
    assert row["check"] == "OK", row["problems"]
    assert row["outcome_recomputed"] == "goal"
    assert row["breach_time_recomputed"] == pytest.approx(100.0 * independent_breach_steps(0) / EP0_STEPS)


def test_the_check_uses_the_recorded_config():
    """The config decides (no second set of physics constants): a larger cordon breaches more."""
    cfg = synth_config().replace(**{"reward.cordon_radius": 9.0})
    (ep,) = split_episodes(build_timeline(_states()), cfg)
    row = check_episode(ep, cfg)
    assert row["check"] == "MISMATCH" and any("breach_time" in p for p in row["problems"])
    short = synth_config().replace(**{"payload.goal_distance": 2.0})  # steps_to_goal 40, not 20
    (ep,) = split_episodes(build_timeline(_states()), short)
    assert check_episode(ep, short)["outcome_recomputed"] == "running"


def test_payload_radius_is_the_envs():
    cfg = SimConfig().replace(**{"payload.transform": True, "payload.transform_freq": 0.5,
                                 "escorts.count": 0, "obstacles.count": 3})
    env = EscortEnv(cfg, 1, seed=0)
    env.reset()
    radii = [float(env.state.payload_radius[0])]
    for _ in range(12):
        env.step(np.zeros((1, cfg.escorts.max_count, 2), np.float32))
        radii.append(float(env.state.payload_radius[0]))
    want = [payload_radius(cfg, s * cfg.world.dt) for s in range(13)]
    assert np.allclose(radii, want, atol=1e-6), (radii, want)
    assert max(want) > min(want) + 0.1  # it does transform
