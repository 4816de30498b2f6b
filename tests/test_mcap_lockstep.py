"""The sim node records a lockstep run losslessly: every scan triple and every received command,
and each episode's final state (ground truth at its own stamp, no scans), so ``escort-replay
info`` recomputes every episode exactly.

In-process: the real ``EscortSimNode`` with ``record:=PATH`` and three hand-written escorts that
answer each scan triple with a TwistStamped echoing its stamp (no torch), one executor, private
Context, bounded spins.
"""

from __future__ import annotations

import json
import time
from collections import Counter, defaultdict

import pytest

pytestmark = pytest.mark.ros

rclpy = pytest.importorskip("rclpy")


class StampedEscort:
    def __init__(self, ctx, k: int) -> None:
        from escort_msgs_py import convert, qos, topics as T
        from geometry_msgs.msg import TwistStamped
        from sensor_msgs.msg import LaserScan

        self.k = k
        self.node = rclpy.create_node(T.escort_node_name(k), namespace=T.escort_ns(k), context=ctx)
        self.pub = self.node.create_publisher(TwistStamped, T.CMD_VEL_STAMPED, qos.CMD_QOS)
        self.seen: dict[int, int] = defaultdict(int)
        self.answered: list[int] = []
        self._convert = convert
        for rel in T.SCAN_TOPICS:
            self.node.create_subscription(LaserScan, rel, self._on_scan, qos.SCAN_QOS)

    def _on_scan(self, msg) -> None:
        st = self._convert.nanoseconds_from_stamp(msg.header.stamp)
        self.seen[st] += 1
        if self.seen[st] == 3:  # the whole triple: answer it
            self.answered.append(st)
            vx = 0.3 if self.k == 0 else -0.2
            self.pub.publish(self._convert.make_twist_stamped(vx, 0.1, msg.header.stamp))


def test_lockstep_recording_is_lossless(ros_context, tmp_path, capsys):
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from escort_msgs_py import topics as T
    from escort_sim.ros.mcap_layout import COMMAND_LOG_TOPIC
    from escort_sim.ros.mcap_reader import open_recording
    from escort_sim.ros.replay_cli import main
    from escort_sim.ros.sim_node import EscortSimNode

    path = str(tmp_path / "lockstep.mcap")
    params = {"obstacles.count": 20, "episode.max_steps": 40, "payload.goal_distance": 2.0,
              "episodes": 2, "wait_for_escorts": 3, "seed": 4, "record": path}
    sim = EscortSimNode(context=ros_context,
                        parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
    escorts = [StampedEscort(ros_context, k) for k in range(3)]
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(sim)
    for e in escorts:
        ex.add_node(e.node)
    try:
        end = time.monotonic() + 90
        while not sim.finished and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.02)
        assert sim.finished, "the sim did not finish its 2 episodes in time"
        summary = sim.summary()
    finally:
        sim.close()
        ex.shutdown(timeout_sec=1.0)
        for e in escorts:
            e.node.destroy_node()
        sim.destroy_node()
    assert summary["step_timeouts"] == 0 and summary["rejected"] == {}

    rec = open_recording(path)
    dt_ns = 200_000_000
    n_eps = len(summary["episodes"])
    assert n_eps == 2
    states = sorted(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
                    for _t, m, _l, _p in rec.iter_decoded([T.PAYLOAD_ODOM]))
    # one state per stamp, no stamp skipped: each episode's reset state and the state after each
    # of its steps, the last of which (the final state) has a stamp of its own
    assert len(states) == len(set(states)) == summary["steps"] + n_eps
    assert states == [g * dt_ns for g in range(len(states))]
    ev = [(lt, json.loads(m.data)) for _t, m, lt, _p in rec.iter_decoded([T.EVENTS])]
    starts = [lt for lt, e in ev if e.get("kind") == "episode_start"]
    ends = [lt for lt, e in ev if e.get("kind") == "episode_end"]
    assert [e["length"] for lt, e in ev if e.get("kind") == "episode_end"] == \
        [r["length"] for r in summary["episodes"]]
    # episode i ends at the stamp of its final state, the next one starts one period later
    assert len(starts) == len(ends) == n_eps and starts[0] == 0
    for i, r in enumerate(summary["episodes"]):
        assert ends[i] == starts[i] + r["length"] * dt_ns, i
        if i + 1 < n_eps:
            assert starts[i + 1] == ends[i] + dt_ns, i
    assert ends[-1] == states[-1]  # the run's last message is the final state of its last episode
    finals = set(ends)
    scans: dict[int, Counter] = {k: Counter() for k in range(3)}
    odom: dict[int, set] = {k: set() for k in range(3)}
    for k in range(3):
        for rel in T.SCAN_TOPICS:
            for _t, m, lt, _p in rec.iter_decoded([T.escort_topic(k, rel)]):
                st = m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
                assert st == lt  # the sim logs at the step's sim time
                scans[k][st] += 1
        odom[k] = {m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
                   for _t, m, _l, _p in rec.iter_decoded([T.escort_topic(k, T.ODOM)])}
    for k in range(3):
        # every published triple is in the file, complete, once per channel: one per step, at
        # every state's stamp but the final states' (ground truth only: odometry, no scans)
        assert set(scans[k].values()) == {3}, k
        assert len(scans[k]) == summary["steps"], k
        assert set(scans[k]) == set(states) - finals, k
        assert odom[k] == set(states), k
        # and is exactly what the escort received
        assert sorted(escorts[k].answered) == sorted(scans[k]), k
    # every received command is logged, applied to the step whose scans it answered
    cmds = [json.loads(m.data) for _t, m, _l, _p in rec.iter_decoded([COMMAND_LOG_TOPIC])]
    for k in range(3):
        mine = [c for c in cmds if c["escort"] == k]
        assert len(mine) == len(escorts[k].answered)
        assert {c["status"] for c in mine} == {"applied"}
        assert sorted(c["step"] * dt_ns for c in mine) == sorted(escorts[k].answered)
    # no state without its obstacles and clock
    for topic in (T.OBSTACLES, T.CLOCK):
        stamps = sorted(lt for _t, _m, lt, _p in rec.iter_decoded([topic]))
        assert stamps == states, topic
    # and the recording checks out against its own events, exactly: the final states are there
    assert main(["info", path]) == 0
    out = capsys.readouterr().out
    assert "check:         OK" in out
    assert ".." not in out.split("episodes:\n", 1)[1]  # no a..b breach range
    assert main(["info", path, "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["check"] == "OK" and rep["states"] == len(states)
    for row, r in zip(rep["episodes"], summary["episodes"]):
        assert row["check"] == "OK" and row["terminal_recorded"] is True, row
        assert "breach_time_recomputed_max" not in row, row
        assert row["outcome_recomputed"] == row["outcome"] == r["outcome"], row
        assert row["breach_time_recomputed"] == pytest.approx(r["breach_time"], abs=1e-4), row
