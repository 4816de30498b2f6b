"""How every ROS entry point starts and stops (``escort-sim``, ``escort-agent``, ``escort-record``,
``escort-replay play``): one helper, so they all behave alike.

    def main(args=None) -> int:
        split = runtime.split_ros_args("escort-x", args)      # (rclpy argv, the other arguments)
        if split is None:
            return runtime.EXIT_BAD_INPUT                      # malformed --ros-args
        ros_argv, rest = split
        ns = parse(rest)                                      # own options, checked before ROS starts
        return runtime.run("escort-x", ros_argv, lambda session: body(session, ns),
                           bad_input=(ParamError,))

:func:`run` prepares the process environment (:func:`prepare_environment`: ``AMENT_PREFIX_PATH``,
``RMW_IMPLEMENTATION`` and the Fast DDS discovery profile), calls ``rclpy.init`` with the
``--ros-args`` (remappings, ``-p``, ``--params-file``, log levels: every entry point honours
them), turns SIGINT and SIGTERM into :attr:`RosSession.stop` (rclpy's own handlers are off, so
a node can finish its work -- close a recording, print a summary -- before shutting down),
and at the end tears ROS down whatever happened, within a bound (:func:`bounded_teardown`): the
executors are shut down, the nodes destroyed (their endpoints leave every other process's graph
at once) and rclpy shut down, under a watchdog. Fast DDS 2.14 can deadlock in that teardown
(``rcl_logging_fini`` destroying the /rosout publisher against the liveliness timer thread and a
discovery thread; docs/ros.md); the watchdog then says so on stderr and ends the process with
the exit code it was going to return, :data:`TEARDOWN_TIMEOUT_S` after the teardown began
(faulthandler's C-level timer backs it up half a second later should the hang hold the GIL:
exit code 1 and every thread's stack on stderr). With ``exit_process=True`` (an entry point
running as its own process) the process then ends with ``os._exit`` after flushing stdout and
stderr: Python's own finalisation of torch, numba and rclpy took another 1.5-2 s on two busy
cores, nothing of which a finished node needs.

Exit codes: the body's return value; :data:`EXIT_BAD_INPUT` (2) for malformed ``--ros-args``, a
failing ``rclpy.init`` or an exception in ``bad_input`` (printed as one ``prog: error: ...`` line).
"""

from __future__ import annotations

import faulthandler
import hashlib
import os
import signal
import sys
import tempfile
import threading
import time
from typing import Any, Callable, MutableMapping, Sequence

from escort_msgs_py.ros_env import ensure_ros_environment

EXIT_OK, EXIT_FAILURE, EXIT_BAD_INPUT = 0, 1, 2

SPIN_PERIOD_S = 0.05
"""Longest wait of one executor turn: how fast a stop request or ``until`` is noticed."""

TEARDOWN_TIMEOUT_S = 2.0
"""Longest ROS teardown (executors, nodes, rclpy shutdown) before the watchdog ends the process."""

PROFILE_DIR_ENV = "ESCORT_PROFILE_DIR"
"""When set, :func:`run` profiles the entry point's body with cProfile on the main thread's CPU
clock and writes ``<dir>/<prog>-<pid>.prof`` before the teardown, and beside it
``<prog>-<pid>.json``: the process's CPU seconds (all threads), the main thread's and the wall
time of the body (``bench/ros_profile.py`` reads them)."""

# --------------------------------------------------------------------------- DDS discovery

FASTDDS_PROFILE_XML = """<?xml version="1.0" encoding="UTF-8" ?>
<!-- escort nodes: faster participant discovery (escort_sim/ros/runtime.py, docs/ros.md).
     Fast DDS's defaults announce a participant 5 times at 0.1 s and then every 3 s; on this
     kind of machine a node's first endpoints were then seen by the others 2.8-2.9 s after
     creation. Announcing every 0.5 s (10 initial announcements) brings that to 0.002-0.1 s. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="escort_participant" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <leaseDuration><sec>20</sec></leaseDuration>
          <leaseAnnouncement><sec>0</sec><nanosec>500000000</nanosec></leaseAnnouncement>
          <initialAnnouncements>
            <count>10</count>
            <period><sec>0</sec><nanosec>100000000</nanosec></period>
          </initialAnnouncements>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
  <!-- Reliable writers repair a lost sample when a reader answers their heartbeat; Fast DDS
       heartbeats every 3 s, and a reader delivers nothing past a lost sample until then. A node
       hung for a second (SIGSTOP, a swap storm) loses samples sent to it meanwhile, so its next
       scans waited 2.8-3.0 s; heartbeating every 0.1 s repairs them within 0.1 s. -->
  <data_writer profile_name="escort_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>100000000</nanosec></heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
"""

_PROFILE_VARS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")


def ensure_dds_profile(env: MutableMapping[str, str] | None = None) -> str | None:
    """Point Fast DDS at :data:`FASTDDS_PROFILE_XML` unless the user chose a profile file.

    Sets ``FASTRTPS_DEFAULT_PROFILES_FILE`` (Fast DDS 2.x, ROS 2 Jazzy) and
    ``FASTDDS_DEFAULT_PROFILES_FILE`` in ``env`` (default ``os.environ``; call before
    ``rclpy.init``). ``ESCORT_DDS_PROFILE=0`` disables this. Returns the file used, or None."""
    env = os.environ if env is None else env
    if env.get("ESCORT_DDS_PROFILE", "1") == "0" or any(env.get(v) for v in _PROFILE_VARS):
        return None
    if env.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp") not in ("rmw_fastrtps_cpp", "rmw_fastrtps_dynamic_cpp"):
        return None
    digest = hashlib.sha256(FASTDDS_PROFILE_XML.encode()).hexdigest()[:12]
    path = os.path.join(tempfile.gettempdir(), f"escort_fastdds_{digest}.xml")
    if not os.path.isfile(path):
        fd, tmp = tempfile.mkstemp(prefix=".escort_fastdds_", suffix=".xml", dir=os.path.dirname(path))
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(FASTDDS_PROFILE_XML)
        os.replace(tmp, path)
    for v in _PROFILE_VARS:
        env[v] = path
    return path


def prepare_environment(env: MutableMapping[str, str] | None = None) -> MutableMapping[str, str]:
    """Everything a process needs before ``rclpy.init``: the ROS variables
    (:func:`escort_msgs_py.ros_env.ensure_ros_environment`) and the DDS profile, in ``env``
    (default ``os.environ``; ``escort-launch`` passes its children's environment). Returns ``env``."""
    env = os.environ if env is None else env
    ensure_ros_environment(env)
    ensure_dds_profile(env)
    return env


def make_executor(context=None):
    """The executor the entry points spin: rclpy's C++ ``EventsExecutor`` (rclpy >= 7.1,
    experimental) when available -- measured 1.6x the steps/s of ``SingleThreadedExecutor``
    and half its latency with four nodes on two busy cores -- else ``SingleThreadedExecutor``.
    ``ESCORT_EXECUTOR=single`` forces the latter."""
    from rclpy.executors import SingleThreadedExecutor

    if os.environ.get("ESCORT_EXECUTOR", "events") != "single":
        try:
            from rclpy.experimental import EventsExecutor

            return EventsExecutor(context=context)
        except Exception:  # pragma: no cover - older rclpy
            pass
    return SingleThreadedExecutor(context=context)


# --------------------------------------------------------------------------- arguments

def split_ros_args(prog: str, args: Sequence[str] | None) -> tuple[list[str], list[str]] | None:
    """``(argv for rclpy.init, the arguments outside --ros-args ... --)``; ``argv`` is
    ``sys.argv`` or ``[prog, *args]``. Prints a one-line error and returns None for malformed
    ``--ros-args`` (the caller exits with :data:`EXIT_BAD_INPUT`)."""
    ensure_ros_environment()
    from rclpy.utilities import remove_ros_args

    argv = list(sys.argv if args is None else [prog, *args])
    try:
        return argv, remove_ros_args(argv)[1:]
    except Exception as exc:  # noqa: BLE001 - malformed --ros-args, unreadable params file
        print(f"{prog}: error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return None


# --------------------------------------------------------------------------- the session

class RosSession:
    """What an entry point's body gets from :func:`run`: the stop request and a bounded spin."""

    def __init__(self, prog: str) -> None:
        self.prog = prog
        self.stop = threading.Event()
        """Set by SIGINT/SIGTERM (or :meth:`request_stop`): the body should wind down."""
        self.signal: int | None = None
        self.nodes: list[Any] = []
        self.executor: Any = None
        """The session's one executor (:func:`make_executor`), created by the first :meth:`spin`:
        a node stays in it across spins (a node in two EventsExecutors leaks: the idle one keeps
        queueing its events)."""

    def request_stop(self, sig: int | None = None, _frame: Any = None) -> None:
        if sig is not None and self.signal is None:
            self.signal = sig
        self.stop.set()

    @property
    def signal_name(self) -> str | None:
        return None if self.signal is None else signal.Signals(self.signal).name

    def add(self, node: Any) -> Any:
        """Register ``node`` to be destroyed at the end of the session; returns it."""
        self.nodes.append(node)
        return node

    def spin(self, *nodes: Any, until: Callable[[], bool] = lambda: False,
             period: float = SPIN_PERIOD_S) -> str:
        """Spin ``nodes`` (registered with :meth:`add` too) with :func:`make_executor` until a
        stop is requested, ``until()`` turns true or the context shuts down. Returns why:
        ``"signal"``, ``"done"``, ``"interrupted"`` (KeyboardInterrupt / external shutdown) or
        ``"shutdown"``."""
        import rclpy
        from rclpy.executors import ExternalShutdownException

        if self.executor is None:
            self.executor = make_executor()
        ex = self.executor
        for node in nodes:
            if node not in self.nodes:
                self.add(node)
            if node not in ex.get_nodes():
                ex.add_node(node)
        try:
            while not self.stop.is_set() and not until() and rclpy.ok():
                ex.spin_once(timeout_sec=period)
        except (KeyboardInterrupt, ExternalShutdownException):
            self.stop.set()
            return "interrupted"
        if self.stop.is_set():
            return "signal"
        return "done" if until() else "shutdown"


def destroy_nodes_and_shutdown(nodes: Sequence[Any], executors: Sequence[Any] = ()) -> None:
    """End of a ROS entry point: shut ``executors`` down, destroy ``nodes`` and shut rclpy down,
    never raising (both may already be gone after Ctrl-C or an external shutdown)."""
    import rclpy

    for ex in executors:
        try:
            ex.shutdown(timeout_sec=0.5)
        except Exception:  # noqa: BLE001 - best effort at exit
            pass
    for node in reversed(list(nodes)):
        try:
            node.destroy_node()
        except Exception:  # noqa: BLE001 - best effort at exit
            pass
    try:
        rclpy.try_shutdown()
    except Exception:  # noqa: BLE001
        pass


def _flush_stdio() -> None:
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except Exception:  # noqa: BLE001 - a closed pipe must not stop the exit
            pass


def bounded_teardown(prog: str, teardown: Callable[[], None], rc: int, *,
                     timeout_s: float = TEARDOWN_TIMEOUT_S, backstop: bool = True) -> float:
    """Run ``teardown()``; if it has not returned after ``timeout_s``, flush, print one line and
    ``os._exit(rc)`` from a watchdog thread. ``backstop``: also arm faulthandler's C-level timer
    (``timeout_s + 0.5``; exit code 1 with every thread's stack), which fires even when the hang
    holds the GIL. Returns the teardown's duration in seconds."""
    done = threading.Event()
    t0 = time.monotonic()

    def watchdog() -> None:
        if done.wait(timeout_s):
            return
        _flush_stdio()
        try:
            os.write(2, (f"{prog}: shutdown watchdog: the ROS teardown did not finish within {timeout_s:g} s "
                         f"(a Fast DDS teardown deadlock); exiting with status {rc}\n").encode())
        finally:
            os._exit(rc)

    threading.Thread(target=watchdog, name="shutdown-watchdog", daemon=True).start()
    if backstop:
        faulthandler.dump_traceback_later(timeout_s + 0.5, exit=True)
    try:
        teardown()
    finally:
        done.set()
        if backstop:
            faulthandler.cancel_dump_traceback_later()
    return time.monotonic() - t0


def exit_now(rc: int) -> None:
    """End this process at once with ``rc`` after flushing stdout and stderr (no interpreter
    finalisation: see the module docstring)."""
    _flush_stdio()
    os._exit(rc)


def run(prog: str, ros_argv: Sequence[str], body: Callable[[RosSession], int], *,
        bad_input: tuple[type[BaseException], ...] = (), exit_process: bool = False) -> int:
    """Run ``body(session)`` inside an initialised rclpy context (see the module docstring).
    ``exit_process``: the caller is the process's entry point (``main`` without arguments): end
    the process with the exit code after the teardown instead of returning it."""
    prepare_environment()
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions

    try:
        rclpy.init(args=list(ros_argv), signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # noqa: BLE001 - malformed --ros-args / params file
        print(f"{prog}: error: {str(exc).splitlines()[0] if str(exc) else exc!r}", file=sys.stderr)
        return _finish(EXIT_BAD_INPUT, exit_process)
    session = RosSession(prog)
    old = {s: signal.signal(s, session.request_stop) for s in (signal.SIGINT, signal.SIGTERM)}
    rc = EXIT_FAILURE
    profiler = _start_profiler()
    try:
        rc = body(session)
    except bad_input as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        rc = EXIT_BAD_INPUT
    except (KeyboardInterrupt, ExternalShutdownException):
        rc = EXIT_OK
    finally:
        # a second Ctrl-C during the teardown must not interrupt it half-way
        for s in old:
            signal.signal(s, signal.SIG_IGN)
        _dump_profile(profiler, prog)
        bounded_teardown(prog, lambda: destroy_nodes_and_shutdown(
            session.nodes, [session.executor] if session.executor is not None else []), rc, backstop=exit_process)
        for s, h in old.items():
            signal.signal(s, h)
    return _finish(rc, exit_process)


def _start_profiler():
    """A running cProfile.Profile when :data:`PROFILE_DIR_ENV` is set, else None."""
    if not os.environ.get(PROFILE_DIR_ENV):
        return None
    import cProfile

    profiler = cProfile.Profile(time.thread_time)
    profiler.start_wall = time.monotonic()
    profiler.start_cpu = (os.times(), time.thread_time())
    profiler.enable()
    return profiler


def _dump_profile(profiler, prog: str) -> None:
    if profiler is None:
        return
    profiler.disable()
    import json

    (t0, th0), t1 = profiler.start_cpu, os.times()
    usage = {"prog": prog, "wall_s": time.monotonic() - profiler.start_wall,
             "process_cpu_s": (t1.user - t0.user) + (t1.system - t0.system),
             "main_thread_cpu_s": time.thread_time() - th0}
    out = os.path.join(os.environ[PROFILE_DIR_ENV], f"{prog}-{os.getpid()}.prof")
    try:
        profiler.dump_stats(out)
        with open(out[:-len(".prof")] + ".json", "w", encoding="utf-8") as fh:
            json.dump(usage, fh)
    except OSError as exc:
        print(f"{prog}: could not write the profile {out}: {exc}", file=sys.stderr)


def _finish(rc: int, exit_process: bool) -> int:
    if exit_process:
        exit_now(rc)
    return rc
