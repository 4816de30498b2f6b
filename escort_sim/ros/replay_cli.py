"""``escort-replay``: inspect, replay, render and salvage escort MCAP recordings.

    escort-replay info PATH [--json]
    escort-replay play PATH [--rate X] [--loop] [--topics T ...] [--no-clock] [--delay S]
    escort-replay render PATH --out run.gif|run.mp4|frame.png [--episode N] [--rays]
                  [--frame K] [--fps F] [--stride S]
    escort-replay recover IN OUT

Exit codes: 0 success; 1 ``info`` found a MISMATCH between the recorded events and what the
recorded poses imply (or another failure); 2 bad input or output, checked before any work
(missing, unreadable, empty, non-MCAP, torn, foreign file; an output in a missing or
unwritable directory; bad arguments; ``recover`` of a non-ROS file or one with no complete
message); 130 interrupted. See docs/recording.md.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from typing import Sequence

from escort_sim.ros.mcap_layout import RecordingError, UsageError
from escort_sim.ros.mcap_reader import load_timeline, open_recording, recording_config
from escort_sim.ros.mcap_scan import recover
from escort_sim.ros.replay_play import play
from escort_sim.ros.replay_render import build_scene, episodes_for_render, select_episode
from escort_sim.ros.replay_report import analyze, format_report

EXIT_OK, EXIT_MISMATCH, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130


# --------------------------------------------------------------------------- CLI

class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # exit code 2 with a one-line message
        self.print_usage(sys.stderr)
        raise UsageError(message)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="escort-replay", description="Inspect, replay, render and salvage escort "
                "MCAP recordings (see docs/recording.md).")
    sub = p.add_subparsers(dest="cmd", required=True, parser_class=_Parser)
    i = sub.add_parser("info", help="topics, counts, episodes; recompute success and breach time")
    i.add_argument("path")
    i.add_argument("--json", action="store_true", help="one JSON object on stdout")
    pl = sub.add_parser("play", help="republish on the original topics with the original timing")
    pl.add_argument("path")
    pl.add_argument("--rate", type=float, default=1.0, help="time scale (2 = twice as fast)")
    pl.add_argument("--loop", action="store_true", help="start over at the end")
    pl.add_argument("--topics", nargs="+", metavar="TOPIC", help="only these topics")
    pl.add_argument("--no-clock", action="store_true",
                    help="do not publish /clock from the log times (replay a recorded /clock)")
    pl.add_argument("--delay", type=float, default=0.5, metavar="S",
                    help="seconds to wait after creating publishers (discovery), default 0.5")
    r = sub.add_parser("render", help="top-down animation (.gif/.mp4) or a still (.png)")
    r.add_argument("path")
    r.add_argument("--out", required=True, help="run.gif, run.mp4 or frame.png")
    r.add_argument("--episode", type=int, help="episode number (default: the first recorded)")
    r.add_argument("--rays", action="store_true", help="draw the recorded LiDAR returns")
    r.add_argument("--frame", type=int, default=None,
                   help="frame index for a .png (0 = reset state, -1 = last; default 0)")
    r.add_argument("--fps", type=float, default=10.0, help="animation frames per second (10)")
    r.add_argument("--stride", type=int, default=1, help="render every S-th frame (default 1)")
    r.add_argument("--size", type=int, default=560, help="image side in pixels (560)")
    rc = sub.add_parser("recover", help="salvage a torn recording into a valid file")
    rc.add_argument("src", metavar="IN")
    rc.add_argument("dst", metavar="OUT")
    return p


def _cmd_info(a: argparse.Namespace) -> int:
    rec = open_recording(a.path)
    rep = analyze(rec)
    if a.json:
        print(json.dumps(rep, indent=1, default=str))
    else:
        print(format_report(rep))
    return EXIT_MISMATCH if rep["check"] == "MISMATCH" else EXIT_OK


def _cmd_play(a: argparse.Namespace) -> int:
    rec = open_recording(a.path)
    if not (a.rate > 0 and math.isfinite(a.rate)):
        raise UsageError(f"--rate {a.rate} is invalid: expected a positive number")
    if a.topics:
        missing = [t for t in a.topics if t not in rec.topics]
        if missing:
            raise UsageError(f"topic(s) not in the recording: {', '.join(missing)}; it has "
                             f"{', '.join(sorted(rec.topics))}")
    from escort_sim.ros import runtime

    progress = {"published": 0}

    def body(session: runtime.RosSession) -> int:
        import rclpy

        node = session.add(rclpy.create_node("escort_replay"))
        span = (rec.end_ns - rec.start_ns) / 1e9 / a.rate
        print(f"escort-replay: playing {rec.message_count} messages ({span:.1f} s at rate "
              f"{a.rate}){' in a loop' if a.loop else ''}; Ctrl-C stops", file=sys.stderr)
        play(rec, node, rate=a.rate, loop=a.loop, topics=a.topics, clock=not a.no_clock,
             delay_s=max(0.0, a.delay), progress=progress, stop=session.stop,
             log=lambda s: print(f"escort-replay: {s}", file=sys.stderr))
        if session.stop.is_set():
            print("escort-replay: interrupted", file=sys.stderr)
        return EXIT_OK

    rc = runtime.run("escort-replay", a.ros_argv, body)
    print(f"escort-replay: published {progress['published']} messages", file=sys.stderr)
    return rc


def _cmd_render(a: argparse.Namespace) -> int:
    from escort_sim.render import RenderError, write_animation, write_png

    ext = os.path.splitext(a.out)[1].lower()
    if ext not in (".gif", ".mp4", ".png"):
        raise UsageError(f"--out {a.out!r}: use a .gif, .mp4 or .png file name")
    if ext == ".mp4":
        from escort_sim.render import ffmpeg_available

        if not ffmpeg_available():
            raise UsageError("writing .mp4 needs an ffmpeg encoder (pip install imageio-ffmpeg, or "
                             "an ffmpeg binary on PATH); none is installed: use --out run.gif")
    if a.stride < 1:
        raise UsageError(f"--stride {a.stride} is invalid: expected an integer >= 1")
    if not (a.fps > 0 and math.isfinite(a.fps)):
        raise UsageError(f"--fps {a.fps} is invalid: expected a positive number")
    check_output_path(a.out, "--out")
    rec = open_recording(a.path)
    cfg = recording_config(rec)
    ep = select_episode(episodes_for_render(load_timeline(rec), cfg), a.episode)
    scene = build_scene(rec, ep, cfg, rays=a.rays)
    try:
        if ext == ".png":
            k = 0 if a.frame is None else a.frame
            write_png(scene, a.out, k, rays=a.rays, size_px=a.size)
            print(f"escort-replay: wrote {a.out} (episode {ep.number}, frame {k} of "
                  f"{scene.n_frames})", file=sys.stderr)
        else:
            n = write_animation(scene, a.out, fps=a.fps, rays=a.rays, stride=a.stride,
                                size_px=a.size)
            print(f"escort-replay: wrote {a.out}: episode {ep.number}, {n} frames at {a.fps:g} fps",
                  file=sys.stderr)
    except RenderError as exc:
        raise UsageError(str(exc)) from exc
    return EXIT_OK


def check_output_path(path: str, what: str) -> None:
    """Fail fast (UsageError, exit 2) for an output file that cannot be written: before any work."""
    parent = os.path.dirname(os.path.abspath(path))
    if os.path.isdir(path):
        raise UsageError(f"{what} {path!r} is a directory; give a file name")
    if not os.path.isdir(parent):
        raise UsageError(f"{what} {path!r}: directory {parent!r} does not exist")
    if not os.access(parent, os.W_OK):
        raise UsageError(f"{what} {path!r}: directory {parent!r} is not writable")


def _cmd_recover(a: argparse.Namespace) -> int:
    check_output_path(a.dst, "OUT")
    rep = recover(a.src, a.dst)
    state = "complete file (nothing was torn)" if rep.complete else \
        f"torn at byte {rep.torn_at}: {rep.reason}"
    print(f"escort-replay: recovered {rep.messages} messages on {rep.channels} channels, "
          f"{rep.metadata} metadata records into {a.dst}; input: {state}", file=sys.stderr)
    if rep.dropped:
        print(f"escort-replay: warning: {rep.dropped} messages had no channel and were dropped",
              file=sys.stderr)
    return EXIT_OK


def main(argv: Sequence[str] | None = None) -> int:
    from escort_sim.ros.runtime import split_ros_args

    split = split_ros_args("escort-replay", argv)
    if split is None:
        return EXIT_BAD_INPUT
    ros_argv, rest = split
    try:
        a = build_parser().parse_args(rest)
        a.ros_argv = ros_argv
        return {"info": _cmd_info, "play": _cmd_play, "render": _cmd_render,
                "recover": _cmd_recover}[a.cmd](a)
    except SystemExit as exc:  # --help
        return int(exc.code or 0)
    except (UsageError, RecordingError) as exc:
        print(f"escort-replay: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("escort-replay: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        return EXIT_OK
    except Exception as exc:  # never a traceback for a user; ESCORT_DEBUG=1 shows it
        if os.environ.get("ESCORT_DEBUG"):
            raise
        print(f"escort-replay: error: {type(exc).__name__}: {exc} (set ESCORT_DEBUG=1 for the "
              f"traceback)", file=sys.stderr)
        return EXIT_MISMATCH


if __name__ == "__main__":
    sys.exit(main())
