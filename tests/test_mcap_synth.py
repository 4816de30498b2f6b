"""Synthetic escort recordings for the MCAP tests (built with McapRecorder directly, no sim node).

Two episodes with 3 escorts under a config whose goal is 20 steps away:

* episode 0: 20 steps, outcome ``goal``; one obstacle crosses the cordon for some steps; the
  terminal state (after step 20) is recorded, then, at the same sim time, the episode_end event,
  the episode_start event of episode 1 and episode 1's reset state (what an auto-resetting sim
  publishes).
* episode 1: an obstacle runs into the payload at step 8 (``payload_obstacle``); the terminal
  state is *not* recorded (the other convention a sim may follow).

Every step publishes, per escort, three 512-beam LaserScans and an Odometry, plus the payload
Odometry, the obstacles PoseArray, a MarkerArray, /clock, and one command log entry per escort.
This module's own tests check the builder against an independent count.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
from typing import Any

import numpy as np
import pytest

os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)

DT = 0.2
DT_NS = 200_000_000
T0_NS = 1_000_000_000          # sim time of the first state (stamps must not be 0)
N_BEAMS = 512
ESCORTS = (0, 1, 2)
CONFIG_OVERRIDES = {"payload.goal_distance": 1.0, "escorts.count": 3, "obstacles.count": 4}
EP0_STEPS = 20                 # = steps_to_goal: 1.0 m / (0.25 m/s * 0.2 s)
EP1_STEPS = 8                  # collision at step 8


@dataclasses.dataclass
class Synth:
    path: str
    messages: list[tuple[str, Any, int]]        # (topic, msg, log_time_ns) in write order
    episodes: list[dict[str, Any]]               # the episode_end events as written
    n_states: int
    flush_log: list[int]


def synth_config():
    from escort_sim.config import SimConfig

    return SimConfig().replace(**CONFIG_OVERRIDES)


def _episode_states(ep: int, n_escorts: int = 3
                    ) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]]:
    """(payload (2,), obstacles (4,2), escorts (n,2)) for steps 0..L of episode ep."""
    offsets = np.array([[3.0 * math.cos(a), 3.0 * math.sin(a)]
                        for a in np.arange(n_escorts) * 2 * math.pi / max(n_escorts, 1)]).reshape(-1, 2)
    pay, obs, esc = [], [], []
    if ep == 0:
        p0, d = np.array([10.0, 10.0]), np.array([1.0, 0.0])
        o0 = np.array([[12.0, 17.0], [40.0, 40.0], [30.0, 5.0], [5.0, 40.0]])
        ov = np.array([[0.0, -1.0], [0.1, 0.0], [0.0, 0.1], [-0.1, 0.0]])
        L = EP0_STEPS
    else:
        p0, d = np.array([30.0, 30.0]), np.array([0.0, 1.0])
        o0 = np.array([[30.0, 30.0 + 2.0 + 0.25 * 7.5], [45.0, 10.0], [10.0, 45.0], [20.0, 2.0]])
        ov = np.array([[0.0, -1.0], [0.0, 0.1], [0.1, 0.0], [0.0, 0.0]])
        L = EP1_STEPS
    for s in range(L + 1):
        p = p0 + d * 0.25 * DT * s
        pay.append(p)
        obs.append(np.mod(o0 + ov * DT * s, 50.0))
        esc.append(p + offsets)
    return pay, obs, esc


def independent_breach_steps(ep: int) -> int:
    pay, obs, _ = _episode_states(ep)
    L = len(pay) - 1
    count = 0
    for s in range(1, L + 1):
        d = obs[s] - pay[s]
        d -= 50.0 * np.round(d / 50.0)
        count += bool((np.hypot(d[:, 0], d[:, 1]) < 5.0).any())
    return count


def build_recording(path: str, *, flush_period_ns: int = 1_000_000_000,
                    compression: str = "zstd", doctor: dict[int, dict[str, Any]] | None = None,
                    close: bool = True, escorts: tuple[int, ...] = ESCORTS,
                    receive_clock: bool = False) -> Synth:
    """Write the synthetic two-episode recording to ``path``. ``doctor`` overrides fields of
    episode_end events ({episode: {field: value}}). ``receive_clock`` logs every message at a
    jittered wall-clock receive time (as escort-record does) instead of its sim time."""
    from escort_msgs_py import convert, events, markers, qos, topics as T
    from geometry_msgs.msg import PoseArray
    from nav_msgs.msg import Odometry
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import LaserScan
    from std_msgs.msg import String
    from visualization_msgs.msg import MarkerArray

    from escort_sim.ros.recorder import McapRecorder, config_metadata

    cfg = synth_config()
    rng = np.random.default_rng(5)
    rec = McapRecorder(path, metadata={"escort_config": config_metadata(cfg)},
                       flush_period_ns=flush_period_ns, compression=compression)
    ESC = tuple(escorts)
    for k in ESC:
        for rel in T.SCAN_TOPICS:
            rec.register(T.escort_topic(k, rel), LaserScan, qos.SCAN_QOS)
        rec.register(T.escort_topic(k, T.ODOM), Odometry, qos.ODOM_QOS)
    rec.register(T.PAYLOAD_ODOM, Odometry, qos.ODOM_QOS)
    rec.register(T.OBSTACLES, PoseArray, qos.OBSTACLES_QOS)
    rec.register(T.MARKERS, MarkerArray, qos.MARKERS_QOS)
    rec.register(T.EVENTS, String, qos.EVENTS_QOS)
    rec.register(T.CLOCK, Clock, qos.CLOCK_QOS)
    out: list[tuple[str, Any, int]] = []
    ends: list[dict[str, Any]] = []
    flush_log: list[int] = []
    n_states = 0
    doctor = doctor or {}

    jitter = np.random.default_rng(11)
    last_rx: dict[str, int] = {}

    def put(topic: str, msg: Any, t: int) -> None:
        if receive_clock:  # jittered, but in order per topic (DDS keeps a writer's order)
            t = max(1_700_000_000 * 10**9 + t + int(jitter.integers(0, 3_000_000)),
                    last_rx.get(topic, 0) + 1)
            last_rx[topic] = t
        rec.write(topic, msg, t)
        out.append((topic, msg, t))

    def event(kind: str, t: int, step: int, **fields: Any) -> dict[str, Any]:
        ev = json.loads(events.make_event(kind, t=t / 1e9, step=step, **fields))
        put(T.EVENTS, String(data=json.dumps(ev)), t)
        return ev

    def state(t: int, p: np.ndarray, o: np.ndarray, e: np.ndarray, goal: np.ndarray) -> None:
        nonlocal n_states
        stamp = convert.stamp_from_nanoseconds(t)
        c = Clock()
        c.clock = stamp
        put(T.CLOCK, c, t)
        for j, k in enumerate(ESC):
            for rel in T.SCAN_TOPICS:
                r = rng.uniform(0.3, 8.0, N_BEAMS).astype(np.float32)
                r[rng.random(N_BEAMS) < 0.6] = np.inf
                put(T.escort_topic(k, rel), convert.make_scan(r, stamp, T.base_frame(k)), t)
            put(T.escort_topic(k, T.ODOM),
                convert.make_odometry(e[j], (0.05, 0.0), stamp, child_frame_id=T.base_frame(k)), t)
        put(T.PAYLOAD_ODOM, convert.make_odometry(p, (0.25, 0.0), stamp,
                                                  child_frame_id=T.PAYLOAD_FRAME), t)
        put(T.OBSTACLES, convert.make_pose_array(o, stamp), t)
        put(T.MARKERS, markers.make_markers(stamp=stamp, payload_pos=p, payload_radius=1.5,
                                            goal=goal, obstacle_pos=o,
                                            escort_pos={k: e[j] for j, k in enumerate(ESC)}), t)
        n_states += 1

    t = T0_NS
    gstep = 0
    for ep in (0, 1):
        pay, obs, esc = _episode_states(ep, len(ESC))
        L = len(pay) - 1
        d = (pay[1] - pay[0]) / np.linalg.norm(pay[1] - pay[0])
        goal = pay[0] + d * 1.0
        event("episode_start", t, gstep, episode=ep, goal=goal.tolist())
        state(t, pay[0], obs[0], esc[0], goal)
        last = L if ep == 0 else L - 1          # ep 1: terminal state not recorded
        for s in range(1, L + 1):
            t += DT_NS
            gstep += 1
            for k in ESC:  # the commands applied at this step (received between the states)
                rec.record_command(k, gstep, 10**18 + t - DT_NS // 2, 0.05, 0.0, "ok")
                out.append(("/escort_sim/command_log", None, t - DT_NS))  # log time: last state
            if s <= last:
                state(t, pay[s], obs[s], esc[s], goal)
            if rec.maybe_flush(t):
                flush_log.append(len(out))
        bsteps = independent_breach_steps(ep)
        fields = dict(episode=ep, outcome="goal" if ep == 0 else "payload_obstacle",
                      success=ep == 0, length=L, breach_time=100.0 * bsteps / L,
                      n_escorts=len(ESC), **{"return": 0.5})
        fields.update(doctor.get(ep, {}))
        ends.append(event("episode_end", t, gstep, **fields))
    if close:
        rec.close()
    return Synth(path=path, messages=out, episodes=ends, n_states=n_states, flush_log=flush_log)


@pytest.fixture(scope="module")
def synth(tmp_path_factory) -> Synth:
    return build_recording(str(tmp_path_factory.mktemp("mcap") / "synth.mcap"))


def test_synthetic_episodes_are_what_they_claim():
    pay0, obs0, esc0 = _episode_states(0)
    assert len(pay0) == EP0_STEPS + 1
    assert 0 < independent_breach_steps(0) < EP0_STEPS  # the crossing obstacle breaches sometimes
    assert independent_breach_steps(1) == EP1_STEPS
    assert synth_config().steps_to_goal == EP0_STEPS
    # episode 1 collides exactly at step 8 (payload-obstacle overlap), not before
    pay1, obs1, _ = _episode_states(1)
    gap = [float(np.hypot(*(obs1[s][0] - pay1[s]))) - 2.0 for s in range(EP1_STEPS + 1)]
    assert all(g > 0 for g in gap[:EP1_STEPS]) and gap[EP1_STEPS] < 0
    # no collision at all in episode 0
    for s in range(EP0_STEPS + 1):
        for o in obs0[s]:
            assert np.hypot(*(o - pay0[s])) > 2.0
            assert min(np.hypot(*(o - e)) for e in esc0[s]) > 1.0


def test_synth_builder_counts(synth):
    from escort_msgs_py import topics as T

    n_payload = sum(1 for t, _m, _ in synth.messages if t == T.PAYLOAD_ODOM)
    assert n_payload == synth.n_states == (EP0_STEPS + 1) + EP1_STEPS
    assert len(synth.episodes) == 2


def ros_equal(a: Any, b: Any, path: str = "msg") -> str | None:
    """Field-by-field comparison of two ROS messages as the wire sees them (float32 fields
    compared as float32, NaN equal to NaN). Returns None if equal, else the first differing path."""
    if type(a) is not type(b):
        return f"{path}: type {type(a).__name__} != {type(b).__name__}"
    fields = a.get_fields_and_field_types()
    for name, tp in fields.items():
        x, y = getattr(a, name), getattr(b, name)
        p = f"{path}.{name}"
        base = tp.split("<")[-1].rstrip(">").split("[")[0]
        is_seq = tp.startswith("sequence<") or tp.endswith("]")
        if hasattr(x, "get_fields_and_field_types"):
            r = ros_equal(x, y, p)
            if r:
                return r
        elif is_seq and len(x) and hasattr(x[0], "get_fields_and_field_types"):
            if len(x) != len(y):
                return f"{p}: length {len(x)} != {len(y)}"
            for i, (u, v) in enumerate(zip(x, y)):
                r = ros_equal(u, v, f"{p}[{i}]")
                if r:
                    return r
        elif base in ("float", "double"):
            dt = np.float32 if base == "float" else np.float64
            u, v = np.asarray(x, dt), np.asarray(y, dt)
            if u.shape != v.shape or not np.array_equal(u, v, equal_nan=True):
                return f"{p}: {x!r} != {y!r}"
        else:
            if is_seq:
                if list(x) != list(y):
                    return f"{p}: {x!r} != {y!r}"
            elif x != y:
                return f"{p}: {x!r} != {y!r}"
    return None


def test_ros_equal_sees_float32_and_nested_differences():
    from escort_msgs_py import convert

    a = convert.make_scan(np.array([1.0, np.inf, np.nan], np.float32), 1.0, "f")
    b = convert.make_scan(np.array([1.0, np.inf, np.nan], np.float32), 1.0, "f")
    b.angle_min = float(np.float32(b.angle_min))  # what the wire keeps
    assert ros_equal(a, b) is None
    b.ranges[0] = 1.5
    assert ros_equal(a, b) == "msg.ranges: " + f"{a.ranges!r} != {b.ranges!r}"
    c = convert.make_scan(np.ones(3, np.float32), 1.0, "g")
    assert ros_equal(a, c).startswith("msg.header.frame_id")
