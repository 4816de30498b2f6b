"""The ROS 2 runtime in one process: the sim node and escort nodes in one executor.

Every test has a private rclpy Context on its own domain with discovery off (the conftest's
``ros_context``) and spins with ``spin_once(timeout)`` loops bounded by wall time.
"""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest

pytestmark = pytest.mark.ros

rclpy = pytest.importorskip("rclpy")
torch = pytest.importorskip("torch")

from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from escort_msgs_py import convert, events, qos, topics  # noqa: E402
from escort_sim.config import SimConfig  # noqa: E402

# A small world that still exercises everything: 20 obstacles, short episodes.
BASE = {"obstacles.count": 20, "episode.max_steps": 60}


def _cfg(**extra) -> SimConfig:
    return SimConfig().replace(**{**BASE, **extra})


def _params(d: dict) -> list:
    return [Parameter(k, value=v) for k, v in d.items()]


@pytest.fixture(scope="module")
def policy_path(tmp_path_factory):
    from escort_agent.export import export_untrained

    path = tmp_path_factory.mktemp("policy") / "untrained.pt"
    export_untrained(path, _cfg(), "compact")
    return str(path)


@pytest.fixture(scope="module")
def policy(policy_path):
    from escort_agent.policy import load_policy

    torch.set_num_threads(1)
    return load_policy(policy_path, _cfg())


def spin_until(ex, cond, timeout: float, step: float = 0.02) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        ex.spin_once(timeout_sec=step)
    return bool(cond())


class Harness:
    """Nodes + one executor; destroys everything at the end."""

    def __init__(self, ctx) -> None:
        self.ctx = ctx
        self.ex = SingleThreadedExecutor(context=ctx)
        self.nodes = []

    def add(self, node):
        self.nodes.append(node)
        self.ex.add_node(node)
        return node

    def remove(self, node) -> None:
        self.ex.remove_node(node)
        self.nodes.remove(node)
        node.destroy_node()

    def close(self) -> None:
        for n in list(self.nodes):
            if hasattr(n, "close"):
                n.close()
            self.ex.remove_node(n)
            n.destroy_node()
        self.nodes.clear()
        self.ex.shutdown(timeout_sec=1.0)


@pytest.fixture
def harness(ros_context):
    h = Harness(ros_context)
    try:
        yield h
    finally:
        h.close()


def make_sim(h: Harness, **params):
    from escort_sim.ros.sim_node import EscortSimNode

    return h.add(EscortSimNode(context=h.ctx, parameter_overrides=_params({**BASE, **params})))


def make_agent(h: Harness, k: int, policy, **kw):
    from escort_agent.ros.agent_node import EscortAgentNode

    return h.add(EscortAgentNode(k, policy, cfg=_cfg(), context=h.ctx, **kw))


class FakeEscort:
    """A hand-written escort: answers each scan triple with ``reply(n, stamp) ->`` ``None`` (stay
    silent), ``(vx, vy)``, or ``(vx, vy, stamp_override)``."""

    def __init__(self, h: Harness, k: int, reply, *, stamped: bool = False, dedupe: bool | None = None) -> None:
        from geometry_msgs.msg import Twist, TwistStamped
        from sensor_msgs.msg import LaserScan

        from escort_agent.ros.agent_node import ExactStampSync

        self.node = h.add(rclpy.create_node(topics.escort_node_name(k), namespace=topics.escort_ns(k),
                                            context=h.ctx))
        self.k, self.reply, self.stamped, self.n = k, reply, stamped, 0
        # a plain-Twist escort must answer each stamp once (re-sent triples are ignored)
        self.dedupe = (not stamped) if dedupe is None else dedupe
        self.sync = ExactStampSync(3)
        self.stamps: list[int] = []
        if stamped:
            self.pub = self.node.create_publisher(TwistStamped, topics.CMD_VEL_STAMPED, qos.CMD_QOS)
        else:
            self.pub = self.node.create_publisher(Twist, topics.CMD_VEL, qos.CMD_QOS)
        self.subs = [self.node.create_subscription(LaserScan, rel, self._cb(i), qos.SCAN_QOS)
                     for i, rel in enumerate(topics.SCAN_TOPICS)]

    def _cb(self, i):
        def cb(msg):
            st = convert.nanoseconds_from_stamp(msg.header.stamp)
            triple = self.sync.add(i, st, msg)
            if triple is None:
                return
            if self.dedupe and self.stamps and self.stamps[-1] == st:
                return
            self.stamps.append(st)
            out = self.reply(self.n, st)
            self.n += 1
            if out is None:
                return
            vx, vy = out[0], out[1]
            stamp = out[2] if len(out) > 2 else st
            if self.stamped:
                self.pub.publish(convert.make_twist_stamped(vx, vy, convert.stamp_from_nanoseconds(stamp)))
            else:
                self.pub.publish(convert.make_twist(vx, vy))
        return cb


class StateTap:
    """A tools node: records /payload/odom, /obstacles, /escort_k/odom and events by stamp."""

    def __init__(self, h: Harness, escorts=range(3)) -> None:
        from geometry_msgs.msg import PoseArray
        from nav_msgs.msg import Odometry
        from std_msgs.msg import String

        self.node = h.add(rclpy.create_node("tap", context=h.ctx))
        self.payload: dict[int, np.ndarray] = {}
        self.obstacles: dict[int, np.ndarray] = {}
        self.escort: dict[int, dict[int, np.ndarray]] = {k: {} for k in escorts}
        self.events: list[dict] = []
        n = self.node
        n.create_subscription(Odometry, topics.PAYLOAD_ODOM, self._odom(self.payload), qos.ODOM_QOS)
        n.create_subscription(PoseArray, topics.OBSTACLES,
                              lambda m: self.obstacles.__setitem__(convert.nanoseconds_from_stamp(m.header.stamp),
                                                                   convert.pose_array_xy(m)), qos.OBSTACLES_QOS)
        for k in escorts:
            n.create_subscription(Odometry, topics.escort_topic(k, topics.ODOM), self._odom(self.escort[k]),
                                  qos.ODOM_QOS)
        n.create_subscription(String, topics.EVENTS, lambda m: self.events.append(events.parse_event(m)),
                              qos.EVENTS_QOS)

    @staticmethod
    def _odom(store):
        def cb(m):
            store[convert.nanoseconds_from_stamp(m.header.stamp)] = convert.odometry_xy(m)[0]
        return cb

    def kinds(self, kind: str) -> list[dict]:
        return [e for e in self.events if e["kind"] == kind]


# ====================================================================== the whole loop


def test_sim_and_three_agents_run_episodes(harness, policy):
    sim = make_sim(harness, episodes=2, wait_for_escorts=3)
    agents = [make_agent(harness, k, policy) for k in range(3)]
    tap = StateTap(harness)
    assert spin_until(harness.ex, lambda: sim.finished, 60.0), "two short episodes did not finish in 60 s"
    s = sim.summary()
    assert len(s["episodes"]) == 2 and s["step_timeouts"] == 0
    assert all(a.triples > 0 for a in agents)
    # every agent answered every step of its team (stamped, exact matching): nothing rejected
    assert s["rejected"] == {}
    spin_until(harness.ex, lambda: len(tap.kinds("episode_end")) == 2, 5.0)
    joined = tap.kinds("escort_joined")
    assert sorted(e["escort"] for e in joined) == [0, 1, 2]
    for e in joined:
        assert 2.5 - 1e-3 <= e["payload_distance"] <= 3.5 + 1e-3
    ends = tap.kinds("episode_end")
    assert [e["episode"] for e in ends] == [0, 1]
    assert [e["outcome"] for e in ends] == [r["outcome"] for r in s["episodes"]]
    # at every reset the stamps skip one period and the agents restarted their history
    assert all(a.resets == 2 for a in agents)
    text = sim.summary_text()
    assert "success rate" in text and "episode" in text


def test_parity_with_vectorized_env(harness, policy):
    """Lockstep through ROS == EscortEnv with the same seed and policy (positions within 1e-5 m)."""
    from escort_sim.env import EscortEnv

    seed, episodes = 3, 2
    sim = make_sim(harness, episodes=episodes, wait_for_escorts=3, seed=seed)
    for k in range(3):
        make_agent(harness, k, policy)
    tap = StateTap(harness)
    assert spin_until(harness.ex, lambda: sim.finished, 60.0)
    n_states = sim.steps + episodes
    spin_until(harness.ex, lambda: min([len(tap.payload), len(tap.obstacles)]
                                       + [len(tap.escort[k]) for k in range(3)]) >= n_states, 5.0)

    cfg = _cfg(**{"escorts.count": 3})
    # spawn_escorts=True: the team 0..2 at every reset; auto_reset=False to see each final state
    env = EscortEnv(cfg, 1, seed=seed, auto_reset=False)
    obs = env.reset()
    ref_states, ref_records = [], []

    def snap():
        st = env.state
        ref_states.append((st.payload_pos[0].copy(), st.obstacle_pos[0].copy(), st.escort_pos[0, :3].copy()))

    snap()
    while len(ref_records) < episodes:
        a = np.zeros((1, cfg.escorts.max_count, 2), np.float32)
        for k in range(3):  # one escort at a time, as each ROS node does
            a[0, k] = policy.act(obs[0, k])
        obs, _r, _te, _tr, info = env.step(a)
        snap()  # after the last step of an episode: its final state (the sim publishes it too)
        ref_records += info["episodes"]
        if info["done"][0] and len(ref_records) < episodes:
            env.start_next_episode(0)
            snap()
    ros_stamps = sorted(tap.payload)
    # every step's state, plus each episode's reset state (the final state of the last step is
    # published, the reset of the episode that would follow the run is not)
    assert len(ros_stamps) == len(ref_states) == sim.steps + episodes
    worst = 0.0
    for i, stamp in enumerate(ros_stamps):
        p, o, e = ref_states[i]
        worst = max(worst, float(np.abs(tap.payload[stamp] - p).max()),
                    float(np.abs(tap.obstacles[stamp] - o).max()),
                    max(float(np.abs(tap.escort[k][stamp] - e[k]).max()) for k in range(3)))
    print(f"parity: max position difference {worst} m over {len(ros_stamps)} states")
    assert worst <= 1e-5, f"trajectories differ by {worst} m"
    ros = sim.summary()["episodes"]
    assert [(r["outcome"], r["length"], r["success"]) for r in ros] == \
        [(r.outcome, r.length, r.success) for r in ref_records]
    assert [round(r["breach_time"], 4) for r in ros] == [round(r.breach_time, 4) for r in ref_records]


def test_graph_isolation(harness, policy):
    """Each escort node subscribes and publishes only its own topics (plus ROS infrastructure)."""
    sim = make_sim(harness, wait_for_escorts=3)
    agents = [make_agent(harness, k, policy) for k in range(2)] + [make_agent(harness, 2, policy, stamped=False)]
    assert spin_until(harness.ex, lambda: sim.started and sim.steps > 5, 30.0)
    infra = {"/parameter_events", "/rosout", topics.CLOCK}
    for a in agents:
        k = a.escort_id
        own = set(topics.escort_topics(k))
        subs = {n for n, _ in sim.get_subscriber_names_and_types_by_node(a.get_name(), a.get_namespace())}
        pubs = {n for n, _ in sim.get_publisher_names_and_types_by_node(a.get_name(), a.get_namespace())}
        assert subs - infra == {topics.escort_topic(k, rel) for rel in topics.SCAN_TOPICS}, subs
        assert pubs - infra == {topics.escort_topic(k, topics.CMD_VEL_STAMPED if a.stamped else topics.CMD_VEL)}
        assert (subs | pubs) - infra <= own
        for other in range(3):
            if other != k:
                assert not ((subs | pubs) & set(topics.escort_topics(other)))


# ====================================================================== bad input and late answers


def test_bad_twist_never_reaches_physics(harness, policy):
    bad = [(math.nan, 0.0), (math.inf, 1.0), (1e300, -1e300), (50.0, 0.0), (-math.inf, math.nan)]
    sim = make_sim(harness, wait_for_escorts=2, escort_timeout=5.0)
    make_agent(harness, 0, policy)
    FakeEscort(harness, 1, lambda n, st: bad[n % len(bad)])
    tap = StateTap(harness, escorts=[1])
    assert spin_until(harness.ex, lambda: sim.started and sim.steps >= 20, 30.0)
    st = sim.env.state
    assert np.isfinite(st.escort_pos).all() and np.isfinite(st.escort_vel).all()
    assert float(np.hypot(*st.escort_vel[0, 1])) <= sim.cfg.escorts.max_speed * (1 + 1e-5)
    assert sim.env.rejected_actions == 0  # sanitized before the env, not by it
    rej = sim.links[1].rejected
    assert rej.get("nonfinite", 0) >= 5 and rej.get("clipped", 0) >= 3
    assert sim.links[0].rejected == {}
    spin_until(harness.ex, lambda: len(tap.kinds("command_rejected")) >= 8, 3.0)
    reasons = {e["reason"] for e in tap.kinds("command_rejected") if e["escort"] == 1}
    assert reasons == {"nonfinite", "clipped"}
    # the physics went on with the sanitized commands: still one episode, escort 1 still in it
    assert sim.env.active[0, 1] and sim.summary()["step_timeouts"] == 0
    pos = np.array([tap.escort[1][s] for s in sorted(tap.escort[1])])
    assert np.isfinite(pos).all()


def test_plain_twist_owed_reply_after_timeout(harness):
    """A plain-Twist escort skips step 3 (timeout), then answers it late: that late Twist is
    discarded with an event, and its next Twist is applied to the right step."""
    late = {}

    def reply(n, st):
        if n == 3:
            late["stamp"] = st
            return None  # silent this step -> step timeout
        return (0.1, 0.0)

    sim = make_sim(harness, wait_for_escorts=1, step_timeout=0.3, escort_timeout=5.0)
    fake = FakeEscort(harness, 0, reply)
    # after the timeout, send the owed (late) reply by hand before the next one
    assert spin_until(harness.ex, lambda: sim.step_timeouts >= 1, 20.0)
    fake.pub.publish(convert.make_twist(2.0, 2.0))  # the late answer to step 3
    steps_before = sim.steps
    assert spin_until(harness.ex, lambda: sim.steps >= steps_before + 5, 10.0)
    link = sim.links[0]
    assert link.rejected.get("late", 0) == 1 and sim.arbiter.owed(0) == 0
    kinds = [e["kind"] for e in sim.event_log]
    assert events.STEP_TIMEOUT in kinds
    to = next(e for e in sim.event_log if e["kind"] == events.STEP_TIMEOUT)
    assert to["missing"] == [0]
    # the late (2, 2) command was never applied: speed stays at the 0.1 m/s of the fake escort
    assert abs(float(sim.env.state.escort_vel[0, 0, 0]) - 0.1) < 1e-4
    assert sim.summary()["step_timeouts"] == 1


def test_stamped_late_and_stale_answers_rejected(harness):
    """A TwistStamped echoing an older step is 'late', one naming no published step is 'stale';
    neither is applied; the sim re-sends the triple and the right answer follows."""
    def reply(n, st):
        if n == 4:
            return (3.0, 0.0, st - sim.dt_ns)  # the previous step's stamp
        if n == 6:
            return (3.0, 0.0, st + 7 * sim.dt_ns)  # a future step
        return (0.2, 0.0)

    sim = make_sim(harness, wait_for_escorts=1, step_timeout=0.3, escort_timeout=5.0)
    FakeEscort(harness, 0, reply, stamped=True)
    assert spin_until(harness.ex, lambda: sim.steps >= 10, 20.0)
    link = sim.links[0]
    assert link.rejected.get("late") == 1 and link.rejected.get("stale") == 1
    assert sim.step_timeouts == 0 and sim.resends == 2  # each bad answer: one re-sent triple
    assert float(np.abs(sim.env.state.escort_vel[0, 0]).max()) < 0.2 + 1e-4


# ====================================================================== join / leave


def test_hung_escort_removed_by_watchdog_and_rejoins(harness, policy):
    state = {"hung": False}
    sim = make_sim(harness, wait_for_escorts=2, escort_timeout=0.4, step_timeout=2.0)
    make_agent(harness, 0, policy)
    fake = FakeEscort(harness, 1, lambda n, st: None if state["hung"] else (0.0, 0.0))
    assert spin_until(harness.ex, lambda: sim.started and sim.steps >= 10, 30.0)
    episode = int(sim.env.episode_ids[0])
    state["hung"] = True
    t0 = time.monotonic()
    assert spin_until(harness.ex, lambda: not sim.env.active[0, 1], 3.0)
    dt_left = time.monotonic() - t0
    assert dt_left < 1.0, f"hung escort removed after {dt_left:.2f} s"
    left = [e for e in sim.event_log if e["kind"] == events.ESCORT_LEFT]
    assert left and left[-1]["escort"] == 1 and left[-1]["reason"] == "timeout"
    steps = sim.steps
    assert spin_until(harness.ex, lambda: sim.steps >= steps + 10, 10.0), "the others did not go on"
    assert sim.env.active[0, 0]
    if int(sim.env.episode_ids[0]) == episode:
        assert not [e for e in sim.event_log if e["kind"] == events.EPISODE_END]
    # it comes back to life: its next answer makes it rejoin (a fresh spawn)
    assert sim.links[1].state == "evicted"
    state["hung"] = False
    fake.pub.publish(convert.make_twist(0.0, 0.0))
    assert spin_until(harness.ex, lambda: bool(sim.env.active[0, 1]), 3.0)
    joined = [e for e in sim.event_log if e["kind"] == events.ESCORT_JOINED and e["escort"] == 1]
    assert len(joined) == 2


def test_clean_leave_and_join_mid_episode(harness, policy):
    sim = make_sim(harness, wait_for_escorts=1, escort_timeout=5.0, **{"episode.max_steps": 400,
                                                                       "obstacles.count": 0})
    make_agent(harness, 0, policy)
    assert spin_until(harness.ex, lambda: sim.started and sim.steps >= 3, 30.0)
    a1 = make_agent(harness, 1, policy)
    assert spin_until(harness.ex, lambda: bool(sim.env.active[0, 1]), 3.0)
    assert a1.triples >= 0
    assert spin_until(harness.ex, lambda: a1.triples >= 3, 3.0)
    harness.remove(a1)  # clean exit: its publisher leaves the graph
    t0 = time.monotonic()
    assert spin_until(harness.ex, lambda: not sim.env.active[0, 1], 3.0)
    assert time.monotonic() - t0 < 1.0
    left = [e for e in sim.event_log if e["kind"] == events.ESCORT_LEFT]
    assert left[-1]["escort"] == 1 and left[-1]["reason"] == "shutdown"
    assert 1 not in sim.links
    steps = sim.steps
    assert spin_until(harness.ex, lambda: sim.steps >= steps + 5, 10.0)


def test_refuses_ids_beyond_max_count(harness, policy):
    sim = make_sim(harness, **{"escorts.max_count": 4})
    FakeEscort(harness, 6, lambda n, st: (0.0, 0.0))
    assert spin_until(harness.ex, lambda: any(e["kind"] == events.ESCORT_REFUSED for e in sim.event_log), 5.0)
    ev = next(e for e in sim.event_log if e["kind"] == events.ESCORT_REFUSED)
    assert ev["escort"] == 6 and "max_count" in ev["reason"]
    assert 6 not in sim.links
    # reported once, not on every poll
    spin_until(harness.ex, lambda: False, 0.5)
    assert sum(e["kind"] == events.ESCORT_REFUSED for e in sim.event_log) == 1


def test_realtime_mode_applies_latest_command(harness, policy):
    sim = make_sim(harness, mode="realtime", rate=5.0, escort_timeout=2.0)
    make_agent(harness, 0, policy)
    assert spin_until(harness.ex, lambda: bool(sim.env.active[0, 0]) and sim.steps >= 15, 20.0)
    s = sim.summary()
    assert s["latency_ms"]["n"] >= 5
    assert s["latency_ms"]["p50"] < 100.0
    # 25 steps/s requested: the timer is paced by wall time
    assert sim.steps / max(s["wall_s"], 1e-6) < 40


def test_events_are_valid_json(harness, policy):
    sim = make_sim(harness, episodes=1, wait_for_escorts=1, **{"episode.max_steps": 10})
    make_agent(harness, 0, policy)
    tap = StateTap(harness, escorts=[0])
    assert spin_until(harness.ex, lambda: sim.finished, 30.0)
    spin_until(harness.ex, lambda: tap.kinds("episode_end"), 3.0)
    for e in tap.events:
        events.validate_event(dict(e))
        json.dumps(e)
    end = tap.kinds("episode_end")[0]
    assert end["length"] <= 10 and isinstance(end["success"], bool)


def test_record_parameter_writes_every_step(harness, policy, tmp_path):
    """record:=PATH: every published triple, the commands and the events end up in the MCAP."""
    from escort_sim.ros.mcap_layout import COMMAND_LOG_TOPIC
    from escort_sim.ros.mcap_reader import open_recording

    path = tmp_path / "run.mcap"
    sim = make_sim(harness, episodes=1, wait_for_escorts=2, record=str(path), **{"episode.max_steps": 15})
    for k in range(2):
        make_agent(harness, k, policy)
    assert spin_until(harness.ex, lambda: sim.finished, 30.0)
    published = sim.steps  # triples: the reset state and every step but the last
    sim.close()
    rec = open_recording(str(path))
    counts = {t: c.count for t, c in rec.topics.items()}
    for k in range(2):
        for rel in topics.SCAN_TOPICS:
            assert counts[topics.escort_topic(k, rel)] == published
        assert counts[topics.escort_topic(k, topics.ODOM)] == published + 1  # + the final state
    assert counts[topics.PAYLOAD_ODOM] == counts[topics.OBSTACLES] == counts[topics.CLOCK] == published + 1
    assert counts[COMMAND_LOG_TOPIC] == 2 * sim.steps
    kinds = [json.loads(m.data)["kind"] for _t, m, _l, _p in rec.iter_decoded([topics.EVENTS])]
    assert kinds.count("episode_end") == 1 and kinds.count("escort_joined") == 2
    assert rec.config.get("obstacles.count") == "20"


def test_duplicate_id_refused(harness, policy):
    sim = make_sim(harness, wait_for_escorts=1, escort_timeout=5.0)
    make_agent(harness, 0, policy)
    assert spin_until(harness.ex, lambda: sim.started and sim.steps >= 3, 30.0)
    FakeEscort(harness, 0, lambda n, st: (3.0, 0.0), stamped=True)  # a second node claiming id 0
    assert spin_until(harness.ex, lambda: any(e["kind"] == events.ESCORT_REFUSED for e in sim.event_log), 5.0)
    ev = next(e for e in sim.event_log if e["kind"] == events.ESCORT_REFUSED)
    assert ev["escort"] == 0 and "duplicate" in ev["reason"]
    steps = sim.steps
    assert spin_until(harness.ex, lambda: sim.steps >= steps + 5, 10.0)  # the run goes on
    assert sum(e["kind"] == events.ESCORT_REFUSED for e in sim.event_log) == 1
