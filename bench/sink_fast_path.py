"""The MCAP writer process's per-step CPU: mcap_sink.fast_adder against Writer.add_message.

    .venv/bin/python bench/sink_fast_path.py [--steps 3000] [--rounds 5]

Feeds ``escort_sim.ros.mcap_sink.serve`` (in this process, from memory) the frames of
``--steps`` simulator-like steps -- 22 messages each: 9 scan-sized (2,000 bytes) and 13 small
(300 bytes), zstd chunks of 1 MiB -- once with the fast path and once with it switched off
(``Writer.add_message`` per message), alternating rounds; prints CPU us per step (medians).
"""

from __future__ import annotations

import argparse
import io
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--rounds", type=int, default=5)
    a = ap.parse_args(argv)
    if a.steps < 1 or a.rounds < 1:
        print("sink_fast_path: --steps and --rounds must be >= 1", file=sys.stderr)
        return 2
    from escort_sim.ros import mcap_sink as S

    frames = [S.json_frame(S.START, {"profile": "ros2", "library": "bench", "compression": "ZSTD",
                                     "chunk_size": 1 << 20, "metadata": {}}),
              S.json_frame(S.SCHEMA, {"id": 1, "name": "a", "encoding": "ros2msg", "data": "x"})]
    frames += [S.json_frame(S.CHANNEL, {"id": c, "topic": f"/t{c}", "message_encoding": "cdr", "schema_id": 1,
                                        "metadata": {}}) for c in range(1, 23)]
    blob = os.urandom(2000)
    for s in range(a.steps):
        frames.append(S.messages_frame([(c, s * 1000, blob[:2000 if c <= 9 else 300], s * 1000, s)
                                        for c in range(1, 23)]))
    frames.append(S.frame(S.CLOSE, b""))
    data = b"".join(frames)
    fast = S.fast_adder
    out = {"fast_adder": [], "add_message": []}
    try:
        for _ in range(a.rounds):
            for name in out:
                S.fast_adder = fast if name == "fast_adder" else (lambda writer: None)
                fd, path = tempfile.mkstemp(suffix=".mcap")
                os.close(fd)
                t0 = time.process_time()
                S.serve(path, io.BytesIO(data), io.BytesIO())
                out[name].append(1e6 * (time.process_time() - t0) / a.steps)
                os.remove(path)
    finally:
        S.fast_adder = fast
    for name, v in out.items():
        print(f"{name:12s} {statistics.median(v):6.0f} us per step of 22 messages (rounds: "
              f"{', '.join(f'{x:.0f}' for x in v)})")
    print(f"load average {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
