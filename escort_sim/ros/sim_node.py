"""``escort-sim``: the simulator as a ROS 2 node (one EscortEnv, B = 1, stepped per control period).

Published every step (stamp = sim time of the step, ``convert.stamp_for_step``):

* per active escort k, under ``/escort_<k>/``: ``scan/escorts``, ``scan/payload``,
  ``scan/obstacles`` (one stamp per triple, frame ``escort_<k>/base_link``) and ``odom``
  (frame ``odom``; also for a suspended escort, which stays in the world);
* ``/payload/odom``, ``/obstacles`` (PoseArray), ``/clock``, ``/tf`` (``odom -> escort_<k>/base_link``,
  ``odom -> payload/base_link``; ``/tf_static`` ``map -> odom`` once, transient local);
  ``/escort_sim/markers`` (rate limited, wall time) and ``/escort_sim/events`` (JSON,
  :mod:`escort_msgs_py.events`; also the escorts' own ``policy_fault`` events, relayed).

Sim time is ``g * dt`` for a global step counter ``g`` that never goes back. When a step ends an
episode, its final state (the collision, the goal, the time limit) is published at ``g`` as
ground truth only (odometry, obstacles, clock, markers -- no scans: nothing is left to answer),
and the next episode's reset state follows at ``g + 1`` with scans. The escorts therefore see
two periods between the last triple of an episode and the first of the next, and restart their
observation history on any stamp gap that is not one period (the env restarts it at a reset and
at a join).

Modes (``mode`` parameter):

* ``lockstep``: publish step g, wait until every active escort has answered step g (or
  ``step_timeout``; a missing escort idles for that step and a ``step_timeout`` event lists it),
  step, publish g+1. Answers are matched to steps by one of two mechanisms (docs/ros.md):
  ``TwistStamped`` on ``cmd_vel_stamped`` echoing the triple's stamp (exact), or plain ``Twist``
  on ``cmd_vel`` with owed-reply accounting (after a timeout the escort owes one reply; the next
  Twist it sends is that late reply and is discarded with a ``command_rejected``/``late`` event).
* ``realtime``: a wall-clock timer at ``rate / world.dt`` Hz applies each escort's latest command
  (zero before its first).

Escorts join by appearing in the ROS graph (a publisher of node ``/escort_<k>/escort_<k>`` on
``/escort_<k>/cmd_vel`` or ``cmd_vel_stamped``, polled every ``graph_period``); the sim creates
their scan publishers, waits until that instance's scan subscriptions have matched, then adds
them at the next step boundary. Publishers of other nodes, ids >= ``escorts.max_count`` and
second instances of an active id are refused with an event and a warning, and their commands are
rejected (``foreign``). An escort silent for ``escort_timeout`` with a triple to answer is
suspended in place (it idles, nobody waits for it) and resumes on its next command; after
``escort_remove_timeout`` more it leaves the world. It leaves at once when its command publisher
disappears from the graph (clean exit).

The node only converts and calls: the lockstep matching is :class:`escort_sim.ros.lockstep.StepArbiter`,
the join/leave decisions :class:`escort_sim.ros.membership.Roster` (both plain Python, tested
without DDS) carried out by the :class:`escort_sim.ros.sim_join.JoinLeave` side of the node, the ROS graph is read by :mod:`escort_sim.ros.sim_graph`, messages go out through
:class:`escort_sim.ros.sim_publisher.SimPublisher`, the summary is :mod:`escort_sim.ros.summary`.

Exit codes: 0 after the requested episodes or on SIGINT/SIGTERM, 2 for bad parameters.
"""

from __future__ import annotations

import math
import sys
import time
from collections import deque
from typing import Sequence

import numpy as np

import escort_msgs_py  # noqa: F401  (sets AMENT_PREFIX_PATH / RMW_IMPLEMENTATION)
from rclpy.node import Node

from escort_msgs_py import convert, events, templates, topics
from escort_sim.env import EscortEnv
from escort_sim.metrics import EpisodeRecord
from escort_sim.ros import runtime
from escort_sim.ros.latency import LatencyHistogram
from escort_sim.ros.lockstep import StepArbiter, Verdict, realtime_verdict
from escort_sim.ros.membership import ACTIVE, PENDING, SUSPENDED, Roster, Source
from escort_sim.ros.params import (SIM_NODE_PARAMS, ParamError, SimSettings, check_params_file_sections,
                                   declare_sim_parameters, params_files)
from escort_sim.ros.record_pause import RecordSpans
from escort_sim.ros.sim_join import JoinLeave
from escort_sim.ros.sim_publisher import SimPublisher
from escort_sim.ros.summary import build_summary, print_summary, summary_text, write_summary_file

NS = 1_000_000_000
TICK_S = 0.005
"""Housekeeping timer: step timeouts, the watchdog, joins waiting for matched subscriptions."""
RECORD_LOSS_NS = 1_000_000_000
"""The most sim time a SIGKILLed recording may lose: the threaded writer's flush period is this
minus one step (:mod:`escort_sim.ros.recorder`)."""


def _single_numba_thread() -> None:
    """One env (B = 1) gains nothing from numba's parallel kernels, and on busy cores the
    thread pool costs ~100x the step itself (6.6 ms against 0.07 ms measured on 2 cores).

    When torch shares the process (in-process tests: sim and escort nodes in one executor),
    numba's OpenMP layer and torch fight over the OpenMP thread count (each policy call then
    takes ~30 ms); the workqueue layer avoids that, if numba has not started its threads yet."""
    try:
        import numba
        from numba.np.ufunc import parallel as _nb_parallel

        if "torch" in sys.modules and not getattr(_nb_parallel, "_is_initialized", True):
            numba.config.THREADING_LAYER = "workqueue"
        numba.set_num_threads(1)
    except Exception:  # pragma: no cover
        pass


class EscortSimNode(JoinLeave, Node):
    """The simulator node. Spin it with any executor; ``finished`` turns true after
    ``episodes`` episodes (never with ``episodes:=0``); :meth:`summary` gives the results."""

    def __init__(self, *, context=None, parameter_overrides=None, overrides: dict | None = None,
                 **node_kwargs) -> None:
        super().__init__(topics.SIM_NODE_NAME, context=context, parameter_overrides=parameter_overrides,
                         **node_kwargs)
        if self.get_parameter("use_sim_time").value:
            # The sim is the clock source; its own timers must run on wall time.
            self.get_logger().warning("use_sim_time is ignored by escort_sim (it publishes /clock)")
            from rclpy.parameter import Parameter

            self.set_parameters([Parameter("use_sim_time", value=False)])
        self.settings: SimSettings = declare_sim_parameters(self, overrides)
        s = self.settings
        cfg = self.cfg = s.cfg
        _single_numba_thread()
        # auto_reset=False: the final state of each episode is published before the next starts
        self.env = EscortEnv(cfg, 1, seed=s.seed, spawn_escorts=False, auto_reset=False)
        self.env.reset()
        self.E = cfg.escorts.max_count
        self.dt_ns = round(cfg.world.dt * NS)
        self.max_speed = float(cfg.escorts.max_speed)
        self.lockstep = s.mode == "lockstep"
        self.arbiter = StepArbiter(s.step_timeout, cfg.world.dt / s.rate)
        self.roster = Roster(self.E, join_timeout_s=s.join_timeout, escort_timeout_s=s.escort_timeout,
                             remove_after_s=s.escort_remove_timeout, commands_per_step=s.commands_per_step)
        self._actions = np.zeros((1, self.E, 2), np.float32)
        self._twist_reader = templates.TwistStampedReader()
        self._latest: dict[int, tuple[float, float]] = {}  # realtime: each escort's latest command
        self._rt_stamp: dict[int, int] = {}  # realtime: the stamp of each escort's latest applied command
        self._rt_max_age_ns = round(s.escort_timeout * NS)
        self.records: list[EpisodeRecord] = []
        self.finished = False
        self.stop_reason = ""
        self.g = 0  # global step counter; stamp = g * dt
        self.steps = 0  # env steps taken
        self.event_log: deque = deque(maxlen=10000)
        self.latency = LatencyHistogram()
        self._graph_due = False
        self.started = False
        self.start_wall = time.monotonic()
        self.run_start_wall: float | None = None
        self.run_end_wall: float | None = None
        self._t0_wall = time.monotonic()
        self.recorder = self._open_recorder(s.record) if s.record else None
        self.out = SimPublisher(self, cfg, markers=s.markers, markers_rate=s.markers_rate,
                                recorder=self.recorder)
        self.record_spans = RecordSpans(paused=s.record_paused)
        self.out.set_paused(s.record_paused)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        # Command subscriptions for every slot exist from the start, so a new escort's publisher
        # matches them as soon as it is created (its first answer is not lost to discovery).
        self._cmd_subs: dict[int, list] = {k: self._make_cmd_subs(k) for k in range(self.E)}
        self._graph_timer = self.create_timer(s.graph_period, self._poll_graph)
        self._tick_timer = self.create_timer(TICK_S, self._tick)
        self._rt_timer = None
        if not self.lockstep:
            self._rt_timer = self.create_timer(cfg.world.dt / s.rate, self._rt_step)
        self.get_logger().info(
            f"escort_sim: mode={s.mode} seed={s.seed} episodes={s.episodes or 'forever'} "
            f"obstacles={cfg.obstacles.count} max_escorts={self.E}"
            + (f" waiting for escorts 0..{s.wait_for_escorts - 1}" if s.wait_for_escorts else "")
            + (f" recording to {s.record}" if s.record else ""))

    def _open_recorder(self, path: str):
        from escort_sim.ros.mcap_layout import META_CONFIG
        from escort_sim.ros.recorder import McapRecorder, RecorderError, config_metadata

        meta = {META_CONFIG: config_metadata(self.cfg),
                "escort_run": {"seed": str(self.settings.seed), "mode": self.settings.mode,
                               "episodes": str(self.settings.episodes)}}
        try:
            period = max(RECORD_LOSS_NS - round(self.cfg.world.dt * NS), round(self.cfg.world.dt * NS))
            return McapRecorder(path, metadata=meta, process=True, flush_period_ns=period,
                                on_full=self._recorder_full)
        except (RecorderError, OSError) as exc:
            raise ParamError(f"parameter record={path!r}: {exc}") from None

    def _on_set_parameters(self, params):
        """``record_paused`` takes effect at the next step (a pause first hands the steps so far
        to the writer); the other parameters are read at start only, as before."""
        from rcl_interfaces.msg import SetParametersResult

        for p in params:
            if p.name != "record_paused":
                continue
            if not isinstance(p.value, bool):
                return SetParametersResult(successful=False, reason=f"parameter record_paused={p.value!r} is "
                                           f"invalid: expected true or false")
            if self.recorder is None and p.value:
                return SetParametersResult(successful=False, reason="record_paused: nothing is recorded "
                                           "(record:= is empty)")
        for p in params:
            if p.name == "record_paused" and self.recorder is not None:
                if self.record_spans.set_paused(p.value, self.g, time.monotonic()):
                    self.out.set_paused(p.value)
                    if p.value:
                        try:
                            self.recorder.flush(wait=False)
                        except Exception as exc:  # noqa: BLE001 - the next write raises it again
                            self.get_logger().error(f"recording: handing the steps before the pause over "
                                                    f"failed: {exc}")
                    self.get_logger().info(f"recording {'paused' if p.value else 'resumed'} at step {self.g}")
        return SetParametersResult(successful=True)

    def _recorder_full(self, unread: int) -> None:
        """The recorder's writer process fell behind: the step waits (nothing is dropped)."""
        n = self.recorder.queue_full if self.recorder is not None else 1
        if n == 1 or n % 100 == 0:
            self.get_logger().warning(f"recording: the MCAP writer process is behind ({unread} bytes unread in its "
                                      f"pipe); the simulator waits for it (time {n}; nothing is dropped)")

    # ================================================================ compatibility views
    @property
    def links(self):
        """escort id -> :class:`~escort_sim.ros.membership.Member` (the roster's members)."""
        return self.roster.members

    @property
    def step_timeouts(self) -> int:
        return self.arbiter.step_timeouts

    @property
    def resends(self) -> int:
        return self.arbiter.resends

    @property
    def stamp_ns(self) -> int:
        return self.g * self.dt_ns

    def event(self, kind: str, **fields) -> dict:
        ev = self.out.event(kind, t=self.stamp_ns / NS, step=self.g, stamp_ns=self.stamp_ns, **fields)
        self.event_log.append(ev)
        return ev

    # ================================================================ commands
    def _on_cmd(self, k: int, msg, topic: str) -> None:
        if self.finished:
            return
        now = time.monotonic()
        stamped = topic == topics.CMD_VEL_STAMPED
        try:
            cmd = self._twist_reader.read(msg) if isinstance(msg, bytes) else templates.twist_view(msg)
        except ValueError:
            cmd = None
        check = self.roster.command(k, topic, now, answers_ns=cmd.stamp_ns if stamped and cmd is not None else None)
        if check.source in (Source.FOREIGN, Source.AMBIGUOUS, Source.RATE):
            self._reject(k, check.source.value, math.nan, math.nan, 0, record=False)
            return
        recv_ns = time.time_ns()
        if cmd is None:
            if check.wake is not None:  # the roster has already woken it: carry that out
                self._carry_out(check.wake)
            self._reject(k, "malformed", math.nan, math.nan, recv_ns, record=False)
            return
        raw_vx, raw_vy = cmd.vx, cmd.vy
        if check.source == Source.BEHIND:
            # Hung, now answering its backlog: not caught up yet (membership, "Liveness").
            if check.probe and self.started and not self.finished:
                self.out.probe(k, self.env, self.stamp_ns)
                self.roster.probe_sent(k, self.stamp_ns, now)
            self._reject(k, "late", raw_vx, raw_vy, recv_ns, answered=cmd.stamp_ns / NS)
            return
        if check.wake is not None:
            # Alive again (it was hung): back in the team; this answer to an old triple is not applied.
            self._carry_out(check.wake)
            self._reject(k, "late", raw_vx, raw_vy, recv_ns)
            return
        if check.source == Source.PENDING:
            return  # not in the world yet (its first scans have not been sent)
        vx, vy, status = convert.sanitize_velocity(raw_vx, raw_vy, self.max_speed)
        if status != convert.VELOCITY_OK:
            self._reject(k, status, raw_vx, raw_vy, recv_ns)
        applied = "applied" if status == convert.VELOCITY_OK else status
        st = cmd.stamp_ns if stamped else None
        if not self.lockstep:
            if st is not None:
                v = realtime_verdict(st, self.stamp_ns, self._rt_stamp.get(k), self._rt_max_age_ns)
                if v != Verdict.ACCEPT:
                    self._reject(k, v.value, raw_vx, raw_vy, recv_ns, answered=st / NS)
                    return
                self._rt_stamp[k] = st
                self._note_latency(st, now)
            self._latest[k] = (vx, vy)
            self._record_cmd(k, recv_ns, raw_vx, raw_vy, applied)
            return
        cur = self.stamp_ns
        d = self.arbiter.command(k, vx, vy, stamp_ns=st)
        if d.verdict == Verdict.ACCEPT:
            self._note_latency(cur, now)
            self._record_cmd(k, recv_ns, raw_vx, raw_vy, applied)
            if d.complete:
                self._maybe_advance()
        elif d.verdict in (Verdict.LATE, Verdict.STALE):
            extra = {} if d.answered_ns is None else {"answered": d.answered_ns / NS}
            self._reject(k, d.verdict.value, raw_vx, raw_vy, recv_ns, **extra)

    def _note_latency(self, stamp_ns: int, now: float) -> None:
        t = self.out.published_at(stamp_ns)
        if t is not None:
            self.latency.add(int((now - t) * NS))

    def _record_cmd(self, k, recv_ns, vx, vy, status) -> None:
        if self.out.recording:
            self.recorder.record_command(k, self.g, recv_ns, vx, vy, status)

    def _reject(self, k: int, reason: str, vx: float, vy: float, recv_ns: int, *, record: bool = True,
                **extra) -> None:
        sanitized = reason in (convert.VELOCITY_NONFINITE, convert.VELOCITY_CLIPPED)
        r = self.roster.rejected(k, reason, warn_once=sanitized)
        if r.warn:
            what = "non-finite (zeroed)" if reason == convert.VELOCITY_NONFINITE else \
                f"faster than {self.max_speed} m/s (clipped)"
            self.get_logger().warning(f"escort {k}: command ({vx!r}, {vy!r}) is {what}; "
                                      f"further ones are counted, not logged")
        if record and not sanitized:  # late / stale: logged as not applied
            self._record_cmd(k, recv_ns, vx, vy, reason)
        if r.publish_event:
            fields = {"count": r.count}
            if math.isfinite(vx) and math.isfinite(vy):
                fields.update(vx=vx, vy=vy)
            fields.update(extra)
            self.event(events.COMMAND_REJECTED, escort=k, reason=reason, **fields)

    # ================================================================ stepping
    def _start(self) -> None:
        """Begin the first episode (lockstep with wait_for_escorts: the team in slot order)."""
        team = [k for k in self.roster.in_state(PENDING)
                if self.roster.get(k).ready and k < self.settings.wait_for_escorts]
        if team:
            self.env.reset_with_team(team)
            for k in team:
                self._activate(k)
        self.started = True
        self.run_start_wall = time.monotonic()
        self.record_spans.start(self.g, self.run_start_wall)
        self.event(events.EPISODE_START, episode=int(self.env.episode_ids[0]),
                   n_escorts=int(self.env.active[0].sum()))
        self._add_ready()
        self._publish_step()

    def _maybe_advance(self) -> None:
        if self.lockstep and self.started and not self.finished and self.arbiter.complete:
            self._advance()

    def _advance(self) -> None:
        a = self._actions
        a[:] = 0.0
        for k, (vx, vy) in self.arbiter.replies.items():
            if self.env.active[0, k]:
                a[0, k, 0], a[0, k, 1] = vx, vy
        self._env_step(a)

    def _rt_step(self) -> None:
        if self.finished or not self.started:
            return
        a = self._actions
        a[:] = 0.0
        for k in self.roster.in_state(ACTIVE):
            a[0, k, 0], a[0, k, 1] = self._latest.get(k, (0.0, 0.0))
        self._env_step(a)

    def _env_step(self, actions: np.ndarray) -> None:
        _obs, _r, _term, _trunc, info = self.env.step(actions)
        self.steps += 1
        self.arbiter.stepped(time.monotonic())
        self.g += 1
        done = bool(info["done"][0])
        if done:
            # The final state of the episode (the collision, the goal): ground truth only, at
            # stamp g -- no scans, there is nothing left to answer. The next episode starts at
            # g + 1, so the escorts see a gap of two periods between triples.
            self._publish_step(with_scans=False)
        for rec in info["episodes"]:
            self.records.append(rec)
            d = rec.to_dict()
            self.event(events.EPISODE_END, episode=rec.episode_id, outcome=rec.outcome, success=rec.success,
                       length=rec.length, breach_time=round(rec.breach_time, 6), n_escorts=rec.n_escorts,
                       **{"return": round(d["return"], 6)})
            self.get_logger().info(
                f"episode {rec.episode_id}: {rec.outcome} ({'success' if rec.success else 'failure'}), "
                f"{rec.length} steps, breach {rec.breach_time:.1f}%, {rec.n_escorts} escorts")
        if self.settings.steps and self.steps >= self.settings.steps:
            self._finish("steps done")
            return
        if done:
            if self.settings.episodes and len(self.records) >= self.settings.episodes:
                self._finish("episodes done")
                return
            self.env.start_next_episode(0)
            self.g += 1
            self.event(events.EPISODE_START, episode=int(self.env.episode_ids[0]),
                       n_escorts=int(self.env.active[0].sum()))
        self._add_ready()
        self._publish_step()

    def _publish_step(self, with_scans: bool = True) -> None:
        """Publish the current state as step ``g`` and (lockstep) start waiting for answers.
        ``with_scans=False``: the ground truth only (an episode's final state)."""
        now = time.monotonic()
        active = self.env.active[0]
        in_world = [k for k in self.roster.in_state(ACTIVE, SUSPENDED) if active[k]]
        answering = [k for k in in_world if self.roster.get(k).state == ACTIVE] if with_scans else []
        self.out.publish_state(self.env, self.stamp_ns, in_world, answering, now=now)
        if not with_scans:
            return
        self.roster.new_step()
        for k in answering:
            self.roster.triple_sent(k, now)
        self.arbiter.step_published(self.stamp_ns, answering, now)

    def _tick(self) -> None:
        if self.finished:
            return
        now = time.monotonic()
        if self._graph_due:
            self._poll_graph()
        s = self.settings
        if not self.started:
            if now - self._t0_wall < s.start_delay:
                return
            if s.wait_for_escorts:
                need = range(s.wait_for_escorts)
                if all(self.roster.get(k) is not None and self.roster.get(k).state == PENDING and self._ready(k)
                       for k in need):
                    self._start()
                return
            self._start()
            return
        for decision in self.roster.watchdog(now):
            self._carry_out(decision)
            if self.finished:
                return
        if not self.lockstep:
            return
        d = self.arbiter.tick(now)
        for k in d.resend:
            # An overdue answer: the first scans after a join (or the answer) may have been
            # lost to discovery; re-send the same triple (same stamp, not re-recorded).
            self.out.resend(k)
        if d.timed_out:
            missing = list(d.timed_out)
            self.event(events.STEP_TIMEOUT, missing=missing, timeout_s=s.step_timeout)
            self.get_logger().warning(f"step {self.g}: no answer from escort(s) {missing} within "
                                      f"{s.step_timeout} s; they idle this step")
        if d.advance:
            self._advance()

    # ================================================================ end
    def _finish(self, reason: str) -> None:
        if self.finished:
            return
        self.finished = True
        self.stop_reason = reason
        self.run_end_wall = time.monotonic()
        self.record_spans.close(self.g, self.run_end_wall)
        for t in (self._graph_timer, self._tick_timer, self._rt_timer):
            if t is not None:
                t.cancel()

    def close(self) -> None:
        """Stop stepping and close the recording (idempotent)."""
        self._finish(self.stop_reason or "stopped")
        if self.recorder is not None:
            try:
                self.recorder.close()
            except Exception as exc:  # pragma: no cover
                self.get_logger().error(f"closing the recording failed: {exc}")

    def summary(self) -> dict:
        run_s = ((self.run_end_wall or time.monotonic()) - self.run_start_wall) \
            if self.run_start_wall is not None else 0.0
        return build_summary(
            self.records, steps=self.steps, step_timeouts=self.step_timeouts, resends=self.resends,
            stop_reason=self.stop_reason, wall_s=time.monotonic() - self.start_wall, run_s=run_s,
            latency=self.latency,
            rejected={**self.roster.foreign, **{k: m.rejected for k, m in self.roster.members.items()}},
            env_rejected_actions=self.env.rejected_actions,
            recording=None if self.recorder is None else {
                "path": self.recorder.path, "messages": sum(self.recorder.counts.values()),
                "flushes": self.recorder.n_flushes, "queue_full": self.recorder.queue_full,
                "queue_wait_s": round(self.recorder.queue_wait_s, 3),
                "flush_wait_s": round(self.recorder.flush_wait_s, 3),
                "paused_steps": self.record_spans.paused_steps, "spans": self.record_spans.as_list(),
                "spans_dropped": self.record_spans.dropped})

    def summary_text(self) -> str:
        return summary_text(self.summary())


USAGE = "usage: escort-sim [--ros-args -p name:=value ... --params-file FILE]"


def main(args: Sequence[str] | None = None) -> int:
    split = runtime.split_ros_args("escort-sim", args)
    if split is None:
        return runtime.EXIT_BAD_INPUT
    ros_argv, rest = split
    if rest:
        if rest[0] in ("-h", "--help"):
            print(__doc__)
            print("Parameters: every config leaf (e.g. -p obstacles.count:=30) and " + ", ".join(SIM_NODE_PARAMS))
            print(USAGE)
            return runtime.EXIT_OK
        print(f"escort-sim: error: unexpected arguments {rest}; parameters go after --ros-args "
              f"(e.g. escort-sim --ros-args -p obstacles.count:=30)", file=sys.stderr)
        return runtime.EXIT_BAD_INPUT
    try:
        check_params_file_sections(params_files(ros_argv))
    except ParamError as exc:
        print(f"escort-sim: error: {exc}", file=sys.stderr)
        return runtime.EXIT_BAD_INPUT
    return runtime.run("escort-sim", ros_argv, _run_sim, bad_input=(ParamError,), exit_process=args is None)


def _run_sim(session: runtime.RosSession) -> int:
    node = session.add(EscortSimNode())
    try:
        session.spin(node, until=lambda: node.finished)
        if session.signal is not None:
            node.get_logger().info(f"stopping on {session.signal_name}")
            node._finish("signal")
    finally:
        node.close()
        print_summary(node.summary_text())
        write_summary_file(node.summary(), node.settings.summary_file)
    return runtime.EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
