"""``escort-agent --id K --policy PATH.pt``: one escort, one process, its own sensors only.

The node lives in namespace ``/escort_<K>`` and uses relative topic names only
(:mod:`escort_msgs_py.topics`): it subscribes to its three scans and publishes its velocity
command; it never touches another escort's topics
(``tests/test_ros_inprocess.py::test_graph_isolation`` checks the live graph).

Per scan triple (three LaserScans with the same ``header.stamp``, matched exactly by
:class:`ExactStampSync`; the scans arrive serialized (``raw=True`` subscriptions) and are read by
:class:`escort_msgs_py.templates.ScanReader`, the command goes out as wire-template bytes --
no Python message is built on the hot path, docs/performance.md):

1. ranges -> :class:`escort_sim.observation.ObservationHistory` (the env's own function), which
   is restarted when the stamps are not one control period apart (episode start: the simulator
   skips one period of sim time at every reset; join or rejoin: the first triple);
2. the TorchScript policy (``escort_agent.policy.load_policy``, one torch thread, inference
   mode) -> world-frame ``(vx, vy)``, clipped to ``escorts.max_speed``;
3. published as ``TwistStamped`` on ``cmd_vel_stamped`` echoing the triple's stamp (default,
   exact step matching in lockstep), or as plain ``Twist`` on ``cmd_vel`` with ``stamped:=false``.

Faults it reports instead of hiding (docs/ros.md):

* **policy health** (:class:`~escort_agent.ros.policy_health.PolicyHealth`): a non-finite or
  over-speed output is still published sanitized (zero / clipped), but counted, the first of each
  kind logged, a ``policy_fault`` event published on ``events`` (thinned), and after
  ``max_bad_outputs`` in a row the escort stops with exit code 1;
* **simulator lost** (:class:`~escort_agent.ros.sim_watch.SimWatch`): no scans and no simulator
  publishing this escort's scans on the graph for ``sim_loss_timeout`` -> a warning, then it waits
  for the simulator to come back, or exits with code 1 (``--exit-on-sim-loss``);
* **id taken**: before it publishes, ``escort-agent`` listens ``id_check`` seconds on its command
  topics; commands from another node mean the id is in use: exit code 2 (run each id once).

``--policy untrained`` exports a freshly initialised network (seed 0, labelled UNTRAINED in its
metadata and in the log) to a temporary file: a plumbing check (trained policies ship in
``models/``).

Exit codes: 0 on a clean stop (SIGINT/SIGTERM); 1 after ``max_bad_outputs`` bad policy outputs
in a row, or a lost simulator with ``--exit-on-sim-loss``; 2 for a missing, corrupt or mismatched
policy, a bad parameter or a taken id.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
from typing import Any, Callable, Sequence

import numpy as np

import escort_msgs_py  # noqa: F401  (sets AMENT_PREFIX_PATH / RMW_IMPLEMENTATION)
import torch
from rclpy.node import Node

from escort_msgs_py import convert, events, qos, templates, topics

from escort_agent.ros.policy_health import NONFINITE, OVERSPEED, PolicyHealth
from escort_agent.ros.sim_watch import SimWatch
from escort_sim.observation import ObservationHistory
from escort_sim.ros import runtime
from escort_sim.ros.params import (AGENT_NODE_PARAMS, SIM_NODE_PARAMS, ParamError, all_agent_param_names,
                                   build_config, check_params_file_sections, check_unknown_overrides,
                                   declare_config_parameters, declare_node_parameters, params_files)

NS = 1_000_000_000
SIM_POLL_S = 0.5
"""Period of the simulator check, on a steady clock (with ``use_sim_time`` the node's own clock
stops with the simulator)."""
_FAULT_OF_STATUS = {convert.VELOCITY_NONFINITE: NONFINITE, convert.VELOCITY_CLIPPED: OVERSPEED}

# The command publisher offers no finite liveliness lease: nothing here watches it (the simulator
# notices a dead escort with its watchdog), and Fast DDS's automatic-liveliness timer thread is
# one of the three threads of the teardown deadlock seen at SIGINT (docs/ros.md, shutdown).


class IdTaken(ParamError):
    """Another node already sends this escort's commands (exit code 2)."""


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
                 context=None, parameter_overrides=None, warmup: int = 3, start: bool = True,
                 exit_on_sim_loss: bool | None = None, **node_kwargs) -> None:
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
        if exit_on_sim_loss:
            over["exit_on_sim_loss"] = True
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
        self.id_check_s = vals["id_check"]
        self.exit_on_sim_loss = vals["exit_on_sim_loss"]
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
        self.reader = templates.ScanReader(lid.n_beams)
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
        self._cmd_out = templates.TwistStampedOut(self.frame_id)
        self.health = PolicyHealth(vals["max_bad_outputs"])
        self.sim_watch = SimWatch(vals["sim_loss_timeout"])
        self.failure: str | None = None
        """Why the escort must stop (a failing policy, a lost simulator with exit_on_sim_loss)."""
        self._pub = self._events = None
        self._subs: list = []
        from rclpy.clock import Clock, ClockType

        self._sim_timer = self.create_timer(SIM_POLL_S, self._check_sim, clock=Clock(clock_type=ClockType.STEADY_TIME))
        if start:
            self.start()

    @property
    def command_topic(self) -> str:
        return topics.CMD_VEL_STAMPED if self.stamped else topics.CMD_VEL

    def start(self) -> None:
        """Create the command and events publishers and the scan subscriptions: from now on the
        simulator sees this escort (its command publisher) and it answers every scan triple."""
        from geometry_msgs.msg import Twist, TwistStamped
        from sensor_msgs.msg import LaserScan
        from std_msgs.msg import String

        self._pub = self.create_publisher(TwistStamped if self.stamped else Twist, self.command_topic, qos.CMD_QOS)
        self._events = self.create_publisher(String, topics.ESCORT_EVENTS, qos.EVENTS_QOS)
        self._subs = [
            self.create_subscription(LaserScan, name, self._make_cb(i), qos.SCAN_QOS, raw=True)
            for i, name in enumerate(topics.SCAN_TOPICS)
        ]
        self.get_logger().info(
            f"escort {self.escort_id} ready: {'TwistStamped' if self.stamped else 'Twist'} on {self.command_topic}")

    def listen_for_owner(self, spin_for: Callable[[float], None]) -> dict[str, int]:
        """Before :meth:`start`: count the commands other nodes send on this escort's command
        topics while ``spin_for(id_check_s)`` spins the node. Non-empty: the id is taken."""
        from geometry_msgs.msg import Twist, TwistStamped

        heard: dict[str, int] = {}

        def cb(rel):
            return lambda _m: heard.__setitem__(rel, heard.get(rel, 0) + 1)

        subs = [self.create_subscription(Twist, topics.CMD_VEL, cb(topics.CMD_VEL), qos.CMD_QOS),
                self.create_subscription(TwistStamped, topics.CMD_VEL_STAMPED, cb(topics.CMD_VEL_STAMPED),
                                         qos.CMD_QOS)]
        try:
            spin_for(self.id_check_s)
        finally:
            for sub in subs:
                self.destroy_subscription(sub)
        return heard

    def _check_sim(self) -> None:
        """Wall-clock poll: is a simulator publishing this escort's scans on the graph?"""
        if self._pub is None:
            return
        on_graph = any(self.count_publishers(topics.escort_topic(self.escort_id, rel)) > 0
                       for rel in topics.SCAN_TOPICS)
        lost = self.sim_watch.poll(on_graph, time.monotonic())
        if lost is None:
            return
        what = (f"simulator lost: no scans for {lost.silent_s:.1f} s and no simulator publishing "
                f"escort {self.escort_id}'s scans on the graph")
        if self.exit_on_sim_loss:
            self.get_logger().error(f"{what}; exiting (--exit-on-sim-loss)")
            self.failure = "simulator lost"
        else:
            self.get_logger().warning(f"{what}; waiting for it to come back (--exit-on-sim-loss to exit)")

    def _make_cb(self, channel: int):
        """The callback of scan channel ``channel``: serialized LaserScan bytes (or a message)."""
        read = self.reader.read

        def cb(data) -> None:
            try:
                view = read(data) if isinstance(data, bytes) else convert.scan_view(data)
            except ValueError as exc:
                self._bad_scan(exc)
                return
            triple = self.sync.add(channel, view.stamp_ns, view)
            if triple is not None:
                self._on_triple(triple)
        return cb

    def _bad_scan(self, exc: Exception) -> None:
        self.bad_scans += 1
        if self.bad_scans == 1:
            self.get_logger().error(f"ignoring malformed scan triple: {exc}")

    def _on_triple(self, msgs) -> None:
        """``msgs``: the triple as :class:`escort_msgs_py.convert.ScanView` (what the callbacks pass)."""
        stamp_ns = msgs[0].stamp_ns
        back = self.sim_watch.scans(time.monotonic())
        if back is not None:
            self.get_logger().info(f"simulator is back after {back.lost_s:.1f} s")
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
            self._bad_scan(exc)
            return
        period = round(float(msgs[0].scan_time) * NS) or self.default_period_ns
        last = self._last_stamp_ns
        if last is None or abs((stamp_ns - last) - period) > period // 2:
            self.history.reset()  # episode start, join, or a gap: the env restarts the history
            self.resets += 1
        self._last_stamp_ns = stamp_ns
        obs = self.history.push(self._ranges)
        act = np.asarray(self.policy.act(obs), np.float32).reshape(2)
        raw_vx, raw_vy = float(act[0]), float(act[1])
        vx, vy, status = convert.sanitize_velocity(raw_vx, raw_vy, self.max_speed)
        if status != convert.VELOCITY_OK:
            self._policy_fault(_FAULT_OF_STATUS[status], raw_vx, raw_vy, stamp_ns)
        elif self.health.consecutive:
            self.health.check(None)
        self.last_action[:] = (vx, vy)
        if self.stamped:
            out = self._cmd_out.fill(stamp_ns, vx, vy)
        else:
            out = convert.make_twist(vx, vy)
        self._last_msg = out
        self._pub.publish(out)
        self.triples += 1

    def _policy_fault(self, reason: str, vx: float, vy: float, stamp_ns: int) -> None:
        h = self.health.check(reason)
        what = "non-finite" if reason == NONFINITE else f"faster than escorts.max_speed={self.max_speed} m/s"
        if h.first:
            self.get_logger().warning(
                f"policy output ({vx!r}, {vy!r}) is {what}; published "
                f"{'zero' if reason == NONFINITE else 'clipped'} instead (further ones are counted; "
                f"{self.health.max_consecutive or 'no'} in a row stop the escort)")
        if h.publish_event and self._events is not None:
            fields = {"vx": vx, "vy": vy} if math.isfinite(vx) and math.isfinite(vy) else {}
            self._events.publish(events.make_event_msg(
                events.POLICY_FAULT, t=stamp_ns / NS, step=stamp_ns // self.default_period_ns, escort=self.escort_id,
                reason=reason, count=h.count, consecutive=h.consecutive, fatal=h.fatal, **fields))
        if h.fatal:
            self.failure = (f"the policy produced {h.consecutive} bad outputs in a row (last: {reason}; "
                            f"max_bad_outputs={self.health.max_consecutive})")
            self.get_logger().error(f"{self.failure}; stopping")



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
    ap.add_argument("--exit-on-sim-loss", action="store_true",
                    help="exit (status 1) when the simulator is lost instead of waiting for it "
                         "(same as -p exit_on_sim_loss:=true)")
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
    try:
        check_params_file_sections(params_files(ros_argv))
    except ParamError as exc:
        print(f"escort-agent: error: {exc}", file=sys.stderr)
        return runtime.EXIT_BAD_INPUT
    torch.set_num_threads(1)
    from escort_agent.policy import PolicyError

    return runtime.run("escort-agent", ros_argv, lambda session: _run_agent(session, ns),
                       bad_input=(PolicyError, ParamError), exit_process=args is None)


def _run_agent(session: runtime.RosSession, ns: argparse.Namespace) -> int:
    node = session.add(EscortAgentNode(ns.id, ns.policy, stamped=False if ns.plain_twist else None,
                                       exit_on_sim_loss=ns.exit_on_sim_loss, start=False))
    if node.id_check_s > 0:
        def spin_for(seconds: float) -> None:
            end = time.monotonic() + seconds
            session.spin(node, until=lambda: time.monotonic() >= end)

        heard = node.listen_for_owner(spin_for)
        if session.stop.is_set():
            return runtime.EXIT_OK
        if heard:
            where = ", ".join(f"{topics.escort_topic(ns.id, rel)} ({n})" for rel, n in sorted(heard.items()))
            raise IdTaken(f"escort id {ns.id} is taken: another node sent its commands within "
                          f"{node.id_check_s:g} s on {where}; run each id once")
    node.start()
    session.spin(node, period=0.1, until=lambda: node.failure is not None)
    node.get_logger().info(f"stopping ({node.triples} scan triples answered"
                           + (f", {node.health.bad} bad policy outputs" if node.health.bad else "") + ")")
    return runtime.EXIT_FAILURE if node.failure is not None else runtime.EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
