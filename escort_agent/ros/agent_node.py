"""``escort-agent --id K --policy PATH.pt``: one escort, one process, its own sensors only.

The node lives in namespace ``/escort_<K>`` and uses relative topic names only
(:mod:`escort_msgs_py.topics`): it subscribes to its three scans and publishes its velocity
command; it never touches another escort's topics
(``tests/test_ros_inprocess.py::test_graph_isolation`` checks the live graph).

Per scan triple (three LaserScans with the same ``header.stamp``, matched exactly by
:class:`ExactStampSync`):

1. ranges -> :class:`escort_sim.observation.ObservationHistory` (the env's own function), which
   is restarted when the stamps are not one control period apart (episode start: the simulator
   skips one period of sim time at every reset; join or rejoin: the first triple);
2. the TorchScript policy (``escort_agent.policy.load_policy``, one torch thread, inference
   mode) -> world-frame ``(vx, vy)``, clipped to ``escorts.max_speed``;
3. published as ``TwistStamped`` on ``cmd_vel_stamped`` echoing the triple's stamp (default,
   exact step matching in lockstep), or as plain ``Twist`` on ``cmd_vel`` with ``stamped:=false``.

``--policy untrained`` exports a freshly initialised network (seed 0, labelled UNTRAINED in its
metadata and in the log) to a temporary file: a plumbing check (trained policies ship in
``models/``).

Exit codes: 0 on a clean stop (SIGINT/SIGTERM), 2 for a missing, corrupt or mismatched policy
or a bad parameter.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from typing import Any, Callable, Sequence

import numpy as np

import escort_msgs_py  # noqa: F401  (sets AMENT_PREFIX_PATH / RMW_IMPLEMENTATION)
import torch
from rclpy.node import Node

from escort_msgs_py import convert, qos, topics

from escort_sim.observation import ObservationHistory
from escort_sim.ros import runtime
from escort_sim.ros.params import (AGENT_NODE_PARAMS, SIM_NODE_PARAMS, ParamError, all_agent_param_names,
                                   build_config, check_unknown_overrides, declare_config_parameters,
                                   declare_node_parameters)

NS = 1_000_000_000
AGENT_LIVELINESS_LEASE_S = 0.5
"""The command publisher offers AUTOMATIC liveliness with this lease (a subscriber asking for a
lease of at least this long can watch it; the simulator itself subscribes without one, so that
any reliable Twist publisher connects)."""


class ExactStampSync:
    """Tiny exact-time synchronizer: ``n`` channels, one message each with the same stamp.

    ``add(channel, stamp_ns, msg)`` returns the list of ``n`` messages when the set for that
    stamp is complete (and drops every older incomplete set, which can never complete in a
    stream with increasing stamps), else None. At most ``max_pending`` stamps are kept.
    """

    def __init__(self, n: int = 3, max_pending: int = 8) -> None:
        self.n = int(n)
        self.max_pending = int(max_pending)
        self._pending: dict[int, list[Any]] = {}
        self.dropped = 0

    def add(self, channel: int, stamp_ns: int, msg: Any) -> list[Any] | None:
        slot = self._pending.get(stamp_ns)
        if slot is None:
            slot = self._pending[stamp_ns] = [None] * self.n
            if len(self._pending) > self.max_pending:
                oldest = min(self._pending)
                del self._pending[oldest]
                self.dropped += 1
                if oldest == stamp_ns:
                    return None
        slot[channel] = msg
        if any(m is None for m in slot):
            return None
        del self._pending[stamp_ns]
        stale = [s for s in self._pending if s < stamp_ns]
        for s in stale:
            del self._pending[s]
        self.dropped += len(stale)
        return slot

    def clear(self) -> None:
        self._pending.clear()


def _resolve_policy(spec: str, cfg, arch: str, log: Callable[[str], None]):
    """Path or 'untrained' -> LoadedPolicy (PolicyError on a bad file)."""
    from escort_agent.policy import load_policy

    if spec == "untrained":
        from escort_agent.export import export_untrained

        fd, path = tempfile.mkstemp(prefix="escort_untrained_", suffix=".pt")
        os.close(fd)
        try:
            export_untrained(path, cfg, arch)
            policy = load_policy(path, cfg)
        finally:
            try:
                os.unlink(path)
            except OSError:
                pass
        log(f"policy: UNTRAINED {arch} network (randomly initialised, seed 0) -- a stand-in, "
            f"not a trained escort")
        return policy
    policy = load_policy(spec, cfg)
    label = "trained" if policy.trained else "UNTRAINED"
    log(f"policy: {spec} ({label}, arch {policy.meta.get('arch')}, "
        f"train_steps {policy.meta.get('train_steps')})")
    return policy


class EscortAgentNode(Node):
    """One escort: its three scans in, its velocity command out (see the module docstring).

    ``policy``: a LoadedPolicy, a path, ``'untrained'`` or None (then the ``policy``
    parameter). ``cfg`` (a SimConfig) overrides the config parameters when given."""

    def __init__(self, escort_id: int, policy: Any = None, *, cfg=None, stamped: bool | None = None,
                 context=None, parameter_overrides=None, warmup: int = 3, **node_kwargs) -> None:
        k = int(escort_id)
        super().__init__(topics.escort_node_name(k), namespace=topics.escort_ns(k), context=context,
                         parameter_overrides=parameter_overrides, **node_kwargs)
        self.escort_id = k
        check_unknown_overrides(self, all_agent_param_names(), tolerated=set(SIM_NODE_PARAMS))
        raw = declare_config_parameters(self)
        self.cfg = cfg if cfg is not None else build_config(raw)
        over = {"id": k}
        if stamped is not None:
            over["stamped"] = bool(stamped)
        if policy is not None and isinstance(policy, (str, os.PathLike)):
            over["policy"] = os.fspath(policy)
        elif policy is not None:
            over["policy"] = getattr(policy, "path", "<object>") or "<object>"
        declared_id = self.declare_parameter("id", k).value
        if declared_id != k:
            raise ParamError(f"parameter id={declared_id!r} conflicts with --id {k}")
        vals = declare_node_parameters(self, {n: p for n, p in AGENT_NODE_PARAMS.items() if n != "id"},
                                       over)
        self.stamped = vals["stamped"]
        if policy is None or isinstance(policy, (str, os.PathLike)):
            policy = _resolve_policy(vals["policy"], self.cfg, vals["arch"], self.get_logger().info)
        self.policy = policy
        for w in getattr(policy, "warnings", []):
            self.get_logger().warning(w)
        lid = self.cfg.lidar
        self.n_beams, self.max_range = lid.n_beams, lid.max_range
        self.max_speed = float(self.cfg.escorts.max_speed)
        self.default_period_ns = round(self.cfg.world.dt * NS)
        self.history = ObservationHistory(lid.n_beams, lid.max_range, lid.history)
        self._ranges = np.empty((3, lid.n_beams), np.float32)
        for _ in range(max(0, warmup)):  # TorchScript profiling runs happen before the first scan
            self.policy.act(np.zeros((lid.history, 3 * lid.n_beams), np.float32))
        self.sync = ExactStampSync(len(topics.SCAN_TOPICS))
        self._last_stamp_ns: int | None = None
        self.triples = 0
        self.resets = 0
        self.bad_scans = 0
        self.duplicates = 0
        self._last_msg = None
        self.last_action = np.zeros(2, np.float32)
        self.frame_id = topics.base_frame(k)
        cmd_q = qos.cmd_qos(liveliness_lease_s=AGENT_LIVELINESS_LEASE_S)
        if self.stamped:
            from geometry_msgs.msg import TwistStamped

            self._pub = self.create_publisher(TwistStamped, topics.CMD_VEL_STAMPED, cmd_q)
        else:
            from geometry_msgs.msg import Twist

            self._pub = self.create_publisher(Twist, topics.CMD_VEL, cmd_q)
        from sensor_msgs.msg import LaserScan

        self._subs = [
            self.create_subscription(LaserScan, name, self._make_cb(i), qos.SCAN_QOS)
            for i, name in enumerate(topics.SCAN_TOPICS)
        ]
        self.get_logger().info(
            f"escort {k} ready: {'TwistStamped on ' + topics.CMD_VEL_STAMPED if self.stamped else 'Twist on ' + topics.CMD_VEL}")

    def _make_cb(self, channel: int):
        def cb(msg) -> None:
            st = msg.header.stamp
            triple = self.sync.add(channel, st.sec * NS + st.nanosec, msg)
            if triple is not None:
                self._on_triple(triple)
        return cb

    def _on_triple(self, msgs) -> None:
        st = msgs[0].header.stamp
        stamp_ns = st.sec * NS + st.nanosec
        if stamp_ns == self._last_stamp_ns:
            # The simulator re-sent a triple whose answer it has not seen (lost to discovery):
            # answer again, unchanged. A plain Twist cannot say which step it answers, so a
            # plain-Twist escort answers each stamp exactly once.
            self.duplicates += 1
            if self.stamped and self._last_msg is not None:
                self._pub.publish(self._last_msg)
            return
        try:
            convert.scans_to_array(msgs, self.n_beams, self.max_range, out=self._ranges)
        except ValueError as exc:
            self.bad_scans += 1
            if self.bad_scans == 1:
                self.get_logger().error(f"ignoring malformed scan triple: {exc}")
            return
        period = round(float(msgs[0].scan_time) * NS) or self.default_period_ns
        last = self._last_stamp_ns
        if last is None or abs((stamp_ns - last) - period) > period // 2:
            self.history.reset()  # episode start, join, or a gap: the env restarts the history
            self.resets += 1
        self._last_stamp_ns = stamp_ns
        obs = self.history.push(self._ranges)
        act = np.asarray(self.policy.act(obs), np.float32).reshape(2)
        vx, vy, _status = convert.sanitize_velocity(float(act[0]), float(act[1]), self.max_speed)
        self.last_action[:] = (vx, vy)
        if self.stamped:
            out = convert.make_twist_stamped(vx, vy, st, self.frame_id)
        else:
            out = convert.make_twist(vx, vy)
        self._last_msg = out
        self._pub.publish(out)
        self.triples += 1



def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="escort-agent",
                                 description="One escort robot: its own three LiDAR scans in, a velocity "
                                             "command out (TorchScript policy).",
                                 epilog="ROS parameters (after --ros-args): every config leaf "
                                        "(e.g. -p lidar.n_beams:=512), stamped, policy, arch, use_sim_time.")
    ap.add_argument("--id", type=int, required=True, help="escort id K (namespace /escort_<K>)")
    ap.add_argument("--policy", default=None,
                    help="TorchScript policy file, or 'untrained' (default: the 'policy' parameter)")
    ap.add_argument("--plain-twist", action="store_true",
                    help="publish plain Twist on cmd_vel instead of TwistStamped (same as -p stamped:=false)")
    return ap


def main(args: Sequence[str] | None = None) -> int:
    split = runtime.split_ros_args("escort-agent", args)
    if split is None:
        return runtime.EXIT_BAD_INPUT
    ros_argv, rest = split
    ns = build_parser().parse_args(rest)
    if ns.id < 0:
        print("escort-agent: error: --id must be >= 0", file=sys.stderr)
        return runtime.EXIT_BAD_INPUT
    torch.set_num_threads(1)
    from escort_agent.policy import PolicyError

    return runtime.run("escort-agent", ros_argv, lambda session: _run_agent(session, ns),
                       bad_input=(PolicyError, ParamError))


def _run_agent(session: runtime.RosSession, ns: argparse.Namespace) -> int:
    node = session.add(EscortAgentNode(ns.id, ns.policy, stamped=False if ns.plain_twist else None))
    session.spin(node, period=0.1)
    node.get_logger().info(f"stopping ({node.triples} scan triples answered)")
    return runtime.EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
