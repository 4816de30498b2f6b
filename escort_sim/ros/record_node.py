"""``escort-record``: record topics of a live ROS 2 graph into an escort MCAP file.

Like ``ros2 bag record -s mcap`` for runs that ``escort-sim`` did not start (or to record from
another machine): same layout and recorder as ``escort-sim record:=PATH``.

    escort-record --all [-o run.mcap] [--duration S] [--compression zstd|lz4|none]
    escort-record --topics /payload/odom /obstacles /escort_sim/events ... [-o run.mcap]

``--all`` records every project topic (``escort_msgs_py.topics``) seen on the graph, including
escorts that join later (the graph is polled twice a second). Each topic is subscribed once it
has a publisher, with a QoS request adapted to the publishers' offers (rosbag2's rule: reliable
only if every publisher is, transient-local only if every publisher is) and the offers are stored
in the channel's ``offered_qos_profiles``. Messages are stored as received (raw CDR, no
re-serialization); the log time is the receive time on the node's clock (system time, or sim
time with ``--use-sim-time``). Stops after ``--duration`` seconds, on Ctrl-C or SIGTERM. It starts
like every ROS entry point (:mod:`escort_sim.ros.runtime`): ``--ros-args`` (remapping, log
levels, ``-p use_sim_time:=true``) and the DDS discovery profile apply.
Exit codes: 0 ok, 2 bad arguments / unwritable output / malformed ``--ros-args``.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any, Sequence

from escort_sim.ros import runtime
from escort_sim.ros.mcap_layout import RecordingError
from escort_sim.ros.mcap_types import message_class

DEFAULT_DEPTH = 100


def adapted_request(offers: Sequence[Any], depth: int = DEFAULT_DEPTH) -> Any:
    """The subscription QoS that connects to every publisher in ``offers`` (rosbag2's rule)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    reliable = bool(offers) and all(o.reliability == ReliabilityPolicy.RELIABLE for o in offers)
    transient = bool(offers) and all(o.durability == DurabilityPolicy.TRANSIENT_LOCAL for o in offers)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if transient else DurabilityPolicy.VOLATILE)


def _make_node_class():
    from rclpy.node import Node

    class RecordNode(Node):
        """Subscribes to the chosen topics as they appear and writes them to ``recorder``."""

        def __init__(self, recorder: Any, *, topics: Sequence[str] | None, all_topics: bool,
                     use_sim_time: bool = False, poll_s: float = 0.5, context: Any = None,
                     log: Any = None) -> None:
            from rclpy.parameter import Parameter

            # only when asked: a False override would mask `--ros-args -p use_sim_time:=true`
            over = [Parameter("use_sim_time", value=True)] if use_sim_time else None
            super().__init__("escort_record", context=context, parameter_overrides=over)
            self.recorder = recorder
            self.wanted = list(topics or [])
            self.all_topics = all_topics
            self.subs: dict[str, Any] = {}
            self._warned: set[str] = set()
            self._say = log or (lambda s: self.get_logger().info(s))
            self.discover()
            self._timer = self.create_timer(poll_s, self._tick)

        def _now_ns(self) -> int:
            return int(self.get_clock().now().nanoseconds)

        def _tick(self) -> None:
            self.discover()
            self.recorder.maybe_flush(time.monotonic_ns())

        def discover(self) -> list[str]:
            """Subscribe to newly published topics; returns the topics added."""
            from escort_msgs_py import topics as T

            added = []
            graph = dict(self.get_topic_names_and_types())
            if self.all_topics:
                names = [n for n in graph if T.topic_type(n) is not None]
            else:
                names = [n for n in self.wanted if n in graph]
            for name in sorted(names):
                if name in self.subs:
                    continue
                types = graph.get(name) or []
                if len(types) != 1:
                    if name not in self._warned:
                        self._warned.add(name)
                        self._say(f"skipping {name}: {len(types)} types on the graph {types}")
                    continue
                infos = self.get_publishers_info_by_topic(name)
                if not infos:
                    continue  # wait until it has a publisher
                try:
                    cls = message_class(types[0])
                except RecordingError as exc:
                    if name not in self._warned:
                        self._warned.add(name)
                        self._say(f"skipping {name}: {exc}")
                    continue
                offers = [i.qos_profile for i in infos]
                self.recorder.register(name, cls, qos_profiles=offers)
                self.subs[name] = self.create_subscription(
                    cls, name, lambda data, topic=name: self._on_msg(topic, data),
                    adapted_request(offers), raw=True)
                added.append(name)
                self._say(f"recording {name} [{types[0]}]")
            return added

        def _on_msg(self, topic: str, data: bytes) -> None:
            self.recorder.write_serialized(topic, data, self._now_ns())

    return RecordNode


def make_record_node(recorder: Any, **kwargs: Any) -> Any:
    """A RecordNode (the class is built lazily so importing this module needs no rclpy)."""
    return _make_node_class()(recorder, **kwargs)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="escort-record", description="Record escort topics from the "
                                "live ROS 2 graph into an MCAP file (rosbag2 layout).")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--all", action="store_true", help="every escort project topic on the graph")
    g.add_argument("--topics", nargs="+", metavar="TOPIC", help="these topics")
    p.add_argument("-o", "--output", default=None, help="output .mcap (default escort_<time>.mcap)")
    p.add_argument("--duration", type=float, default=None, help="stop after S seconds")
    p.add_argument("--compression", default="zstd", choices=("zstd", "lz4", "none"))
    p.add_argument("--use-sim-time", action="store_true", help="log times from /clock")
    p.add_argument("--flush-period", type=float, default=1.0, metavar="S",
                   help="close a chunk and flush the file at least every S seconds (1.0)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    split = runtime.split_ros_args("escort-record", argv)
    if split is None:
        return runtime.EXIT_BAD_INPUT
    ros_argv, rest = split
    try:
        a = build_parser().parse_args(rest)
    except SystemExit as exc:
        return int(exc.code or 0)
    if a.duration is not None and not a.duration > 0:
        print("escort-record: error: --duration must be > 0", file=sys.stderr)
        return runtime.EXIT_BAD_INPUT
    if not a.flush_period > 0:
        print("escort-record: error: --flush-period must be > 0", file=sys.stderr)
        return runtime.EXIT_BAD_INPUT
    if a.topics:
        bad = [t for t in a.topics if not t.startswith("/")]
        if bad:
            print(f"escort-record: error: topics must be absolute names: {', '.join(bad)}",
                  file=sys.stderr)
            return runtime.EXIT_BAD_INPUT
    out = a.output or time.strftime("escort_%Y%m%d_%H%M%S.mcap")
    from escort_sim.ros.recorder import McapRecorder, RecorderError

    try:
        recorder = McapRecorder(out, metadata={"escort_record": {
            "argv": " ".join(sys.argv), "mode": "all" if a.all else "topics"}},
            flush_period_ns=int(a.flush_period * 1e9), compression=a.compression)
    except RecorderError as exc:
        print(f"escort-record: error: {exc}", file=sys.stderr)
        return runtime.EXIT_BAD_INPUT
    try:
        rc = runtime.run("escort-record", ros_argv, lambda session: _record(session, recorder, a, out))
    finally:
        recorder.close()
    counts = recorder.counts
    print(f"escort-record: wrote {sum(counts.values())} messages on {len(counts)} topics to {out}",
          file=sys.stderr)
    for t, n in sorted(counts.items()):
        print(f"  {t}: {n}", file=sys.stderr)
    return rc


def _record(session: runtime.RosSession, recorder: Any, a: argparse.Namespace, out: str) -> int:
    node = session.add(make_record_node(recorder, topics=a.topics, all_topics=a.all,
                                        use_sim_time=a.use_sim_time,
                                        log=lambda s: print(f"escort-record: {s}", file=sys.stderr)))
    deadline = None if a.duration is None else time.monotonic() + a.duration
    print(f"escort-record: writing {out}; Ctrl-C stops", file=sys.stderr)
    session.spin(node, until=lambda: deadline is not None and time.monotonic() >= deadline, period=0.1)
    return runtime.EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
