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

# A small world that still exercises everything: 20 obstacles, short episodes (the goal 2.5 m
# away, reached after 50 of the 60 steps: a world where every episode times out is refused).
BASE = {"obstacles.count": 20, "episode.max_steps": 60, "payload.goal_distance": 2.5}


def short(steps: int) -> dict:
    """Episodes of at most ``steps`` steps whose goal is reachable in them."""
    return {"episode.max_steps": steps, "payload.goal_distance": steps * 0.25 * 0.2}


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
    # 5 s timeouts: on two cores starved by higher-priority training runs (load average 8) four
    # nodes in one process missed the 0.5 s step timeout 19 times in 75 steps; this test is about
    # exact matching, not speed
    sim = make_sim(harness, episodes=2, wait_for_escorts=3, step_timeout=5.0, escort_timeout=5.0)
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
        assert pubs - infra == {topics.escort_topic(k, topics.CMD_VEL_STAMPED if a.stamped else topics.CMD_VEL),
                                topics.escort_topic(k, topics.ESCORT_EVENTS)}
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
    # each bad answer: a re-sent triple (more on starved cores, where answers wait unread > 0.1 s)
    assert sim.step_timeouts == 0 and sim.resends >= 2
    assert float(np.abs(sim.env.state.escort_vel[0, 0]).max()) < 0.2 + 1e-4


# ====================================================================== join / leave


def test_hung_escort_is_suspended_in_place_and_resumes(harness, policy):
    """A hung escort (SIGSTOP) is suspended after escort_timeout: it stays where it is and idles,
    the others go on; its next command resumes it at once, in place (no respawn). Suspended for
    longer than escort_remove_timeout it leaves the world and rejoins, spawned anew, when it answers."""
    state = {"hung": False}
    sim = make_sim(harness, wait_for_escorts=2, escort_timeout=0.4, step_timeout=0.3, escort_remove_timeout=1.5)
    make_agent(harness, 0, policy)
    fake = FakeEscort(harness, 1, lambda n, st: None if state["hung"] else (0.3, 0.0))
    assert spin_until(harness.ex, lambda: sim.started and sim.steps >= 10, 30.0)
    state["hung"] = True
    t0 = time.monotonic()
    assert spin_until(harness.ex, lambda: sim.roster.get(1).state == "suspended", 3.0)
    assert time.monotonic() - t0 < 1.0
    sus = [e for e in sim.event_log if e["kind"] == events.ESCORT_SUSPENDED]
    assert sus and sus[-1]["escort"] == 1 and sus[-1]["reason"] == "timeout"
    pos = sim.env.state.escort_pos[0, 1].copy()
    steps = sim.steps
    assert spin_until(harness.ex, lambda: sim.steps >= steps + 10, 10.0), "the others did not go on"
    assert sim.env.active[0, 1] and sim.env.active[0, 0]              # still in the world ...
    assert np.allclose(sim.env.state.escort_pos[0, 1], pos, atol=1e-6)  # ... standing still
    # alive again: its next command resumes it, where it was
    state["hung"] = False
    fake.pub.publish(convert.make_twist(0.0, 0.0))
    assert spin_until(harness.ex, lambda: sim.roster.get(1).state == "active", 2.0)
    assert [e["escort"] for e in sim.event_log if e["kind"] == events.ESCORT_RESUMED] == [1]
    assert np.allclose(sim.env.state.escort_pos[0, 1], pos, atol=1e-6)
    n = fake.n
    assert spin_until(harness.ex, lambda: fake.n >= n + 5, 5.0)  # it gets triples and answers again
    assert len([e for e in sim.event_log if e["kind"] == events.ESCORT_JOINED and e["escort"] == 1]) == 1
    assert not [e for e in sim.event_log if e["kind"] == events.ESCORT_LEFT]
    # hung for longer than escort_timeout + escort_remove_timeout: it leaves the world ...
    state["hung"] = True
    assert spin_until(harness.ex, lambda: not sim.env.active[0, 1], 5.0)
    left = [e for e in sim.event_log if e["kind"] == events.ESCORT_LEFT]
    assert left[-1]["escort"] == 1 and left[-1]["reason"] == "timeout" and sim.links[1].state == "evicted"
    # ... and rejoins, spawned anew, when it answers again
    state["hung"] = False
    fake.pub.publish(convert.make_twist(0.0, 0.0))
    assert spin_until(harness.ex, lambda: bool(sim.env.active[0, 1]), 3.0)
    assert len([e for e in sim.event_log if e["kind"] == events.ESCORT_JOINED and e["escort"] == 1]) == 2


def test_a_stamped_escort_resumes_only_once_it_answers_a_current_triple(harness, policy):
    """Hung, then answering again -- but first with its backlog (an old stamp): that answer is
    rejected as late, the escort stays suspended, and the sim sends it the current triple alone (a
    probe); its answer to a probe resumes it (membership, "Liveness")."""
    from escort_sim.ros.membership import PROBE_RETRY_S

    state = {"hung": False}
    sim = make_sim(harness, wait_for_escorts=2, escort_timeout=0.4, step_timeout=0.3, escort_remove_timeout=30.0)
    make_agent(harness, 0, policy)
    fake = FakeEscort(harness, 1, lambda n, st: None if state["hung"] else (0.3, 0.0), stamped=True)
    assert spin_until(harness.ex, lambda: sim.started and sim.steps >= 10, 30.0)
    state["hung"] = True
    assert spin_until(harness.ex, lambda: sim.roster.get(1).state == "suspended", 3.0)
    old = fake.stamps[-1]
    steps = sim.steps
    assert spin_until(harness.ex, lambda: sim.steps >= steps + 10, 10.0)
    assert fake.stamps[-1] == old, "a suspended escort gets no step triples"
    backlog = convert.make_twist_stamped(0.1, 0.0, convert.stamp_from_nanoseconds(old))
    fake.pub.publish(backlog)  # it reads its backlog, but (still deaf) does not answer the probe
    assert spin_until(harness.ex, lambda: fake.stamps[-1] > old, 3.0), "no probe"
    probe = fake.stamps[-1]
    spin_until(harness.ex, lambda: False, 0.3)
    assert sim.roster.get(1).state == "suspended", "resumed on its backlog"
    rejected = [e for e in sim.event_log if e["kind"] == events.COMMAND_REJECTED and e["escort"] == 1]
    assert rejected[0]["reason"] == "late" and rejected[0]["answered"] == old / 1e9
    state["hung"] = False
    time.sleep(PROBE_RETRY_S)
    fake.pub.publish(backlog)  # once more: the next probe is answered
    assert spin_until(harness.ex, lambda: sim.roster.get(1).state == "active", 3.0)
    assert fake.stamps[-1] >= probe
    assert [e["escort"] for e in sim.event_log if e["kind"] == events.ESCORT_RESUMED] == [1]
    n = fake.n
    assert spin_until(harness.ex, lambda: fake.n >= n + 5, 5.0)  # back in the lockstep
    assert len([e for e in sim.event_log if e["kind"] == events.ESCORT_SUSPENDED]) == 1


def test_clean_leave_and_join_mid_episode(harness, policy):
    sim = make_sim(harness, wait_for_escorts=1, escort_timeout=5.0, **{"episode.max_steps": 400,
                                                                       "payload.goal_distance": 20.0,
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
    sim = make_sim(harness, episodes=1, wait_for_escorts=1, **short(10))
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
    sim = make_sim(harness, episodes=1, wait_for_escorts=2, record=str(path), **short(15))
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


def test_record_paused_leaves_a_gap_and_lists_the_spans(harness, policy, tmp_path):
    """record_paused set while the simulator runs (what ``ros2 param set`` does): the steps
    published while paused are not in the file -- no scans, no commands -- the run itself goes
    on, and the summary lists the spans (recorded, paused, recorded). A value that is not a
    bool, or a pause without a recording, is refused with the reason."""
    from escort_sim.ros.mcap_layout import COMMAND_LOG_TOPIC
    from escort_sim.ros.mcap_reader import open_recording

    path = tmp_path / "paused.mcap"
    sim = make_sim(harness, episodes=0, steps=60, wait_for_escorts=1, record=str(path), **short(40))
    make_agent(harness, 0, policy)
    assert spin_until(harness.ex, lambda: sim.steps >= 5, 30.0)
    bad = sim.set_parameters([Parameter("record_paused", value=3)])[0]
    assert not bad.successful and "expected true or false" in bad.reason
    assert sim.set_parameters([Parameter("record_paused", value=True)])[0].successful
    a = sim.g
    assert spin_until(harness.ex, lambda: sim.g >= a + 8, 30.0)
    assert sim.set_parameters([Parameter("record_paused", value=False)])[0].successful
    b = sim.g
    assert spin_until(harness.ex, lambda: sim.finished, 30.0)
    published = sim.steps
    spans = sim.summary()["recording"]["spans"]
    sim.close()
    assert [s["recording"] for s in spans] == [True, False, True]
    assert spans[1]["first_step"] == a and spans[1]["steps"] == b - a >= 8
    assert sum(s["steps"] for s in spans) == sim.g - spans[0]["first_step"]
    assert sim.summary()["recording"]["paused_steps"] == b - a
    assert f"{b - a} steps paused (3 spans)" in sim.summary_text()
    rec = open_recording(str(path))
    topic = topics.escort_topic(0, topics.SCAN_OBSTACLES)
    dt_ns = round(sim.cfg.world.dt * 1e9)
    stamps = [lt // dt_ns for _t, _m, lt, _p in rec.iter_decoded([topic])]
    assert stamps and not [g for g in stamps if a < g <= b]  # nothing in the gap
    # an episode that ends inside the gap takes two stamps for one triple (its final state has no scans)
    ends = len(sim.records)
    assert published - (b - a) <= len(stamps) <= published - (b - a) + ends
    assert published - (b - a) <= rec.topics[COMMAND_LOG_TOPIC].count <= published - (b - a) + ends

    plain = make_sim(harness, episodes=1)
    res = plain.set_parameters([Parameter("record_paused", value=True)])[0]
    assert not res.successful and "record:= is empty" in res.reason


def test_duplicate_id_refused(harness, policy):
    """A second escort node instance with a taken id is refused for real: none of its commands
    drive the escort (while it shares the owner's topic nobody can tell whose a message is, so
    the escort is suspended in place); it resumes, same position, when the duplicate is gone."""
    sim = make_sim(harness, wait_for_escorts=1, escort_timeout=5.0, step_timeout=2.0)
    make_agent(harness, 0, policy)
    assert spin_until(harness.ex, lambda: sim.started and sim.steps >= 3, 30.0)
    dup = FakeEscort(harness, 0, lambda n, st: (3.0, 0.0), stamped=True)  # a second node claiming id 0
    assert spin_until(harness.ex, lambda: any(e["kind"] == events.ESCORT_REFUSED for e in sim.event_log), 5.0)
    ev = next(e for e in sim.event_log if e["kind"] == events.ESCORT_REFUSED)
    assert ev["escort"] == 0 and "duplicate" in ev["reason"]
    assert spin_until(harness.ex, lambda: sim.roster.get(0).state == "suspended", 3.0)
    pos = sim.env.state.escort_pos[0, 0].copy()
    dup.pub.publish(convert.make_twist_stamped(3.0, 0.0, convert.stamp_from_nanoseconds(sim.stamp_ns)))
    steps = sim.steps
    assert spin_until(harness.ex, lambda: sim.steps >= steps + 5, 10.0)  # the run goes on
    assert np.allclose(sim.env.state.escort_pos[0, 0], pos, atol=1e-6)  # nobody drove it
    assert sim.roster.get(0).rejected.get("ambiguous", 0) >= 1
    harness.remove(dup.node)
    assert spin_until(harness.ex, lambda: sim.roster.get(0).state == "active", 3.0)
    assert [e["escort"] for e in sim.event_log if e["kind"] == events.ESCORT_RESUMED] == [0]
    assert sum(e["kind"] == events.ESCORT_REFUSED for e in sim.event_log) == 1
    assert sum(e["kind"] == events.ESCORT_JOINED for e in sim.event_log) == 1


def _foreign_node(h: Harness, name: str = "teleop"):
    return h.add(rclpy.create_node(name, context=h.ctx))


def test_an_escort_starting_on_a_taken_id_hears_the_owner(harness, policy):
    """Before it publishes anything, a starting escort listens ``id_check`` on its command topics:
    silence -> nothing heard (it starts); another node driving the id -> heard (escort-agent then
    exits 2 with IdTaken) and this escort has created no command publisher."""
    from geometry_msgs.msg import TwistStamped

    def spin_for(seconds: float) -> None:
        spin_until(harness.ex, lambda: False, seconds)

    free = make_agent(harness, 1, policy, start=False)
    assert free.listen_for_owner(spin_for) == {}
    owner = _foreign_node(harness, "escort_0_owner")
    pub = owner.create_publisher(TwistStamped, topics.escort_topic(0, topics.CMD_VEL_STAMPED), qos.CMD_QOS)
    owner.create_timer(0.05, lambda: pub.publish(convert.make_twist_stamped(0.1, 0.0,
                                                                              convert.stamp_from_nanoseconds(0))))
    late = make_agent(harness, 0, policy, start=False)
    heard = late.listen_for_owner(spin_for)
    assert set(heard) == {topics.CMD_VEL_STAMPED} and heard[topics.CMD_VEL_STAMPED] >= 3, heard
    assert late._pub is None and late.count_publishers(topics.escort_topic(0, topics.CMD_VEL_STAMPED)) == 1


def test_plain_twist_teleop_cannot_drive_a_stamped_escort(harness, policy):
    """The issue's hijack: any plain-Twist publisher on /escort_0/cmd_vel took escort 0 over. Its
    node is not escort 0's, and escort 0 publishes on cmd_vel_stamped: every such command is
    rejected (foreign, counted, in events) and escort 0 goes on with its own commands."""
    from geometry_msgs.msg import Twist

    sim = make_sim(harness, wait_for_escorts=1, escort_timeout=5.0)
    agent = make_agent(harness, 0, policy)
    assert spin_until(harness.ex, lambda: sim.started and sim.steps >= 3, 30.0)
    node = _foreign_node(harness)
    pub = node.create_publisher(Twist, topics.escort_topic(0, topics.CMD_VEL), qos.CMD_QOS)
    triples = agent.triples
    end = time.monotonic() + 3.0
    while time.monotonic() < end:
        pub.publish(convert.make_twist(3.0, 3.0))
        harness.ex.spin_once(timeout_sec=0.002)
    refused = [e for e in sim.event_log if e["kind"] == events.ESCORT_REFUSED]
    assert refused and refused[0]["escort"] == 0 and "not an escort node (/teleop)" in refused[0]["reason"]
    assert sim.roster.get(0).rejected.get("foreign", 0) > 50 and sim.roster.get(0).state == "active"
    rej = [e for e in sim.event_log if e["kind"] == events.COMMAND_REJECTED and e["reason"] == "foreign"]
    assert rej and rej[-1]["count"] >= len(rej)
    assert agent.triples > triples + 5  # escort 0 kept answering and stepping
    # the teleop's 3 m/s diagonal never reached the physics: escort 0 moves at its policy's speed
    assert float(np.hypot(*sim.env.state.escort_vel[0, 0])) < 1.0


def test_bare_publisher_on_an_unused_id_spawns_nothing(harness, policy):
    """A Twist publisher of a node that is no escort node, on an id nobody uses: refused, never
    a robot (it used to be added after join_timeout and throttle lockstep to its own rate)."""
    from geometry_msgs.msg import Twist

    sim = make_sim(harness, wait_for_escorts=1, join_timeout=0.5)
    make_agent(harness, 0, policy)
    assert spin_until(harness.ex, lambda: sim.started and sim.steps >= 3, 30.0)
    node = _foreign_node(harness, "stray")
    pub = node.create_publisher(Twist, topics.escort_topic(5, topics.CMD_VEL), qos.CMD_QOS)
    end = time.monotonic() + 2.0
    steps = sim.steps
    while time.monotonic() < end:
        pub.publish(convert.make_twist(0.1, 0.0))
        spin_until(harness.ex, lambda: False, 0.2)  # a 5 Hz driver
    assert not sim.env.active[0, 5] and sim.roster.get(5) is None
    assert [e["escort"] for e in sim.event_log if e["kind"] == events.ESCORT_REFUSED] == [5]
    assert sim.roster.foreign[5]["foreign"] >= 5
    assert sim.steps - steps > 20, "lockstep was throttled by the stray publisher"


def test_an_escort_over_its_command_budget_is_rate_limited(harness):
    """An escort node that floods (20 commands per triple): beyond commands_per_step the extra
    ones are rejected as 'rate' before any work; the run goes on. (With the entry points'
    EventsExecutor: rclpy's SingleThreadedExecutor takes one sample per wake-up and leaves a
    burst in the reader's queue, where KEEP_LAST drops it.)"""
    from escort_sim.ros.runtime import make_executor

    harness.ex = make_executor(harness.ctx)
    sim = make_sim(harness, wait_for_escorts=1, commands_per_step=4)
    fake = FakeEscort(harness, 0, lambda n, st: (0.1, 0.0), stamped=True)
    orig = fake.reply

    def flood(n, st):
        for _ in range(19):
            fake.pub.publish(convert.make_twist_stamped(0.1, 0.0, convert.stamp_from_nanoseconds(st)))
        return orig(n, st)

    fake.reply = flood
    assert spin_until(harness.ex, lambda: sim.started and sim.steps >= 20, 30.0)
    rej = sim.roster.get(0).rejected
    assert rej.get("rate", 0) >= 10 * 15, rej
    assert sim.summary()["rejected"][0]["rate"] == rej["rate"]


def test_realtime_rejects_stamps_of_steps_not_published(harness):
    def reply(n, st):
        if n == 3:
            return (2.0, 0.0, st + 50 * sim.dt_ns)  # a future step
        return (0.2, 0.0)

    sim = make_sim(harness, mode="realtime", rate=5.0, escort_timeout=2.0)
    FakeEscort(harness, 0, reply, stamped=True)
    assert spin_until(harness.ex, lambda: sim.roster.get(0) is not None and sim.steps >= 20
                      and sim.roster.get(0).rejected.get("stale", 0) >= 1, 20.0)
    assert float(np.abs(sim.env.state.escort_vel[0, 0]).max()) < 0.2 + 1e-4  # the 2 m/s was never applied


# ====================================================================== TF


def test_tf_places_every_active_escort_at_its_scan_stamp(harness, policy):
    """/tf_static: map -> odom once (transient local: a subscriber created after start gets it);
    /tf every step with the scans' stamp: odom -> escort_k/base_link for each escort in the world
    and odom -> payload/base_link, at the odometry's positions (odometry in frame odom, REP 105)."""
    from escort_msgs_py import tf
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import LaserScan

    sim = make_sim(harness, wait_for_escorts=2, episodes=1, **short(30))
    for k in range(2):
        make_agent(harness, k, policy)
    tap = StateTap(harness, escorts=[0, 1])
    node = harness.add(rclpy.create_node("tf_listener", context=harness.ctx))
    got = {"tf": [], "scan": {}, "odom_frames": set()}
    node.create_subscription(tf.TFMessage, topics.TF, got["tf"].append, qos.TF_QOS)
    node.create_subscription(LaserScan, topics.escort_topic(1, topics.SCAN_PAYLOAD),
                             lambda m: got["scan"].setdefault(convert.nanoseconds_from_stamp(m.header.stamp), m),
                             qos.SCAN_QOS)
    node.create_subscription(Odometry, topics.escort_topic(0, topics.ODOM),
                             lambda m: got["odom_frames"].add((m.header.frame_id, m.child_frame_id)), qos.ODOM_QOS)
    assert spin_until(harness.ex, lambda: sim.finished, 60.0)
    spin_until(harness.ex, lambda: len(got["tf"]) >= sim.steps + 1, 5.0)
    # a late subscriber still gets the static transform
    late = harness.add(rclpy.create_node("late_tf", context=harness.ctx))
    static = []
    late.create_subscription(tf.TFMessage, topics.TF_STATIC, static.append, qos.TF_STATIC_QOS)
    assert spin_until(harness.ex, lambda: static, 5.0)
    (root,) = tf.decode(static[0]).values()
    assert (root.parent, root.child, root.translation) == (topics.MAP_FRAME, topics.ODOM_FRAME, (0.0, 0.0, 0.0))
    assert got["odom_frames"] == {(topics.ODOM_FRAME, topics.base_frame(0))}
    assert len(got["tf"]) == sim.steps + 1  # the reset state, then every step (the last: final state)
    for msg in got["tf"]:
        frames = tf.decode(msg)
        stamps = {ft.stamp_ns for ft in frames.values()}
        assert len(stamps) == 1
        (stamp,) = stamps
        assert set(frames) == {topics.base_frame(0), topics.base_frame(1), topics.PAYLOAD_FRAME}
        assert all(ft.parent == topics.ODOM_FRAME and ft.rotation == (0.0, 0.0, 0.0, 1.0) for ft in frames.values())
        for k in range(2):
            assert np.allclose(frames[topics.base_frame(k)].translation[:2], tap.escort[k][stamp], atol=1e-5)
        assert np.allclose(frames[topics.PAYLOAD_FRAME].translation[:2], tap.payload[stamp], atol=1e-5)
    # every scan has a transform with its exact stamp in its own frame
    tf_stamps = {next(iter(tf.decode(m).values())).stamp_ns for m in got["tf"]}
    assert got["scan"] and set(got["scan"]) <= tf_stamps
    assert {m.header.frame_id for m in got["scan"].values()} == {topics.base_frame(1)}


def test_recording_holds_tf_and_tf_static(harness, policy, tmp_path):
    """record:=PATH: /tf at every published state, /tf_static once with its transient-local QoS in
    offered_qos_profiles; both decode; the recorded transforms are the recorded odometry."""
    from escort_msgs_py import tf
    from escort_sim.ros.mcap_qos import qos_from_yaml
    from escort_sim.ros.mcap_reader import open_recording
    from rclpy.qos import DurabilityPolicy

    path = tmp_path / "tf.mcap"
    sim = make_sim(harness, episodes=1, wait_for_escorts=1, record=str(path), **short(15))
    make_agent(harness, 0, policy)
    assert spin_until(harness.ex, lambda: sim.finished, 30.0)
    sim.close()
    rec = open_recording(str(path))
    assert rec.topics[topics.TF].type_name == topics.TF_MESSAGE == rec.topics[topics.TF_STATIC].type_name
    assert rec.topics[topics.TF].count == rec.topics[topics.PAYLOAD_ODOM].count == sim.steps + 1
    assert rec.topics[topics.TF_STATIC].count == 1
    (offer,) = qos_from_yaml(rec.topics[topics.TF_STATIC].metadata["offered_qos_profiles"])
    assert offer.durability == DurabilityPolicy.TRANSIENT_LOCAL and offer.depth == 1
    assert rec.topics[topics.TF].metadata["topic_type_hash"] == tf.TF_MESSAGE_TYPE_HASH
    odom = {convert.nanoseconds_from_stamp(m.header.stamp): convert.odometry_xy(m)[0]
            for _t, m, _l, _p in rec.iter_decoded([topics.escort_topic(0, topics.ODOM)])}
    n = 0
    for _t, m, _l, _p in rec.iter_decoded([topics.TF]):
        ft = tf.decode(m)[topics.base_frame(0)]
        assert np.allclose(ft.translation[:2], odom[ft.stamp_ns], atol=1e-6)
        n += 1
    assert n == sim.steps + 1
    (_t, static, _l, _p), = rec.iter_decoded([topics.TF_STATIC])
    assert tf.decode(static)[topics.ODOM_FRAME].parent == topics.MAP_FRAME
