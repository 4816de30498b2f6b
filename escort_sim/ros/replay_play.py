"""``escort-replay play``: republish a recording on its original topics with its timing."""

from __future__ import annotations

import math
import threading
import time
from typing import Any, Callable, Sequence

from escort_sim.ros.mcap_layout import RecordingError, UsageError
from escort_sim.ros.mcap_qos import playback_qos
from escort_sim.ros.mcap_reader import Recording
from escort_sim.ros.mcap_types import message_class


def play(rec: Recording, node: Any, *, rate: float = 1.0, loop: bool = False,
         topics: Sequence[str] | None = None, clock: bool = True, delay_s: float = 0.2,
         stop: threading.Event | None = None, max_loops: int | None = None,
         log: Callable[[str], None] = lambda s: None, progress: dict | None = None) -> int:
    """Republish ``rec`` through ``node`` with the recorded timing (log times / ``rate``), each
    channel with its recorded QoS, and /clock from the log times (unless ``clock`` is False, in
    which case a recorded /clock channel is replayed as is). Returns messages published."""
    from escort_msgs_py import topics as T
    from escort_msgs_py.qos import CLOCK_QOS
    from rosgraph_msgs.msg import Clock

    if not (rate > 0 and math.isfinite(rate)):
        raise UsageError(f"--rate {rate} is invalid: expected a positive number")
    stop = stop or threading.Event()
    selected = list(topics) if topics else [t for t in rec.topics]
    unknown = [t for t in selected if t not in rec.topics]
    if unknown:
        raise UsageError(f"topic(s) not in the recording: {', '.join(unknown)}; it has "
                         f"{', '.join(sorted(rec.topics))}")
    if clock:
        selected = [t for t in selected if t != T.CLOCK]
    pubs: dict[int, Any] = {}
    for t in selected:
        ch = rec.topics[t]
        try:
            cls = message_class(ch.type_name)
        except RecordingError as exc:
            log(f"skipping {t}: {exc}")
            continue
        pubs[ch.id] = node.create_publisher(cls, t, playback_qos(ch.metadata))
    clock_pub = node.create_publisher(Clock, T.CLOCK, CLOCK_QOS) if clock else None
    ctx = node.context

    def wait_until(deadline: float) -> bool:
        while True:
            if stop.is_set() or not ctx.ok():
                return False
            left = deadline - time.monotonic()
            if left <= 0:
                return True
            stop.wait(min(left, 0.05))

    if delay_s > 0 and not wait_until(time.monotonic() + delay_s):
        return 0
    published = 0
    loops = 0
    want = [rec.channels[c].topic for c in pubs]
    while True:
        wall0 = None
        t0 = None
        last_clock = None
        for ch, m in rec.iter_raw(want, log_time_order=True):
            if wall0 is None:
                wall0, t0 = time.monotonic(), m.log_time
            if not wait_until(wall0 + (m.log_time - t0) / 1e9 / rate):
                return published
            if clock_pub is not None and m.log_time != last_clock:
                c = Clock()
                c.clock.sec, c.clock.nanosec = divmod(int(m.log_time), 1_000_000_000)
                clock_pub.publish(c)
                last_clock = m.log_time
            pubs[ch.id].publish(bytes(m.data))
            published += 1
            if progress is not None:
                progress["published"] = published
        loops += 1
        if not loop or (max_loops is not None and loops >= max_loops) or stop.is_set():
            return published
