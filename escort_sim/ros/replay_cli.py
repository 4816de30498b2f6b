"""``escort-replay``: inspect, replay, render and salvage escort MCAP recordings.

    escort-replay info PATH [--json]
    escort-replay play PATH [--rate X] [--loop] [--topics T ...] [--no-clock] [--delay S]
    escort-replay render PATH --out run.gif|run.mp4|frame.png [--episode N] [--rays]
                  [--frame K] [--fps F] [--stride S]
    escort-replay recover IN OUT

Exit codes: 0 success; 1 ``info`` found a MISMATCH between the recorded events and what the
recorded poses imply (or another failure); 2 bad input (missing, empty, non-MCAP, torn,
foreign file, bad arguments); 130 interrupted. See docs/recording.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import threading
import time
from typing import Any, Callable, Sequence

from escort_sim.ros.mcap_io import (COMMAND_LOG_TOPIC, META_CONFIG, Episode, Frame, Recording,
                                    RecordingError, ScanResult, Timeline, cfg_value,
                                    load_timeline, message_class, open_recording,
                                    playback_qos, scan_records, split_episodes, stamp_ns,
                                    torus_delta)

EXIT_OK, EXIT_MISMATCH, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130

OUTCOMES = ("goal", "payload_obstacle", "payload_escort", "escort_obstacle", "timeout")
COLLISIONS = ("payload_obstacle", "payload_escort", "escort_obstacle")
_EPS = 1e-4  # m; float32 state vs float64 recomputation


class UsageError(Exception):
    """Bad command-line arguments (exit code 2)."""


# --------------------------------------------------------------------------- config

def resolved_config(rec: Recording) -> dict[str, str]:
    """The recording's ``escort_config`` over the project defaults (for older/foreign files)."""
    from escort_sim.config import SimConfig, flatten

    out = {k: str(v) for k, v in flatten(SimConfig()).items()}
    out.update(rec.metadata.get(META_CONFIG, {}))
    return out


@dataclasses.dataclass
class Physics:
    size: float
    dt: float
    cordon: float
    payload_r: float
    payload_r_max: float
    transform: bool
    transform_freq: float
    payload_speed: float
    obstacle_r: float
    escort_r: float
    obstacle_speed: float
    escort_speed: float
    goal_distance: float
    steps_to_goal: int
    max_steps: int
    max_range: float

    @classmethod
    def from_config(cls, c: dict[str, str]) -> "Physics":
        dt = cfg_value(c, "world.dt", 0.2)
        speed = cfg_value(c, "payload.speed", 0.25)
        gd = cfg_value(c, "payload.goal_distance", 20.0)
        return cls(size=cfg_value(c, "world.size", 50.0), dt=dt,
                   cordon=cfg_value(c, "reward.cordon_radius", 5.0),
                   payload_r=cfg_value(c, "payload.radius", 1.5),
                   payload_r_max=cfg_value(c, "payload.transform_max_radius", 2.5),
                   transform=bool(cfg_value(c, "payload.transform", 0.0)),
                   transform_freq=cfg_value(c, "payload.transform_freq", 0.5),
                   payload_speed=speed, obstacle_r=cfg_value(c, "obstacles.radius", 0.5),
                   escort_r=cfg_value(c, "escorts.radius", 0.5),
                   obstacle_speed=cfg_value(c, "obstacles.max_speed", 1.0),
                   escort_speed=cfg_value(c, "escorts.max_speed", 3.0), goal_distance=gd,
                   steps_to_goal=int(round(gd / (speed * dt))) if speed > 0 and dt > 0 else 0,
                   max_steps=int(cfg_value(c, "episode.max_steps", 500)),
                   max_range=cfg_value(c, "lidar.max_range", 8.0))

    def payload_radius(self, t: float) -> float:
        """The (optionally transforming) payload radius t seconds into an episode."""
        if not self.transform:
            return self.payload_r
        x = (t * self.transform_freq) % 2.0
        frac = x if x <= 1.0 else 2.0 - x
        return self.payload_r + (self.payload_r_max - self.payload_r) * frac


# --------------------------------------------------------------------------- recomputation

def _dists(a: Any, pts: Any, size: float) -> Any:
    import numpy as np

    pts = np.asarray(pts, np.float64).reshape(-1, 2)
    if len(pts) == 0:
        return np.zeros(0)
    d = torus_delta(pts, a, size)
    return np.hypot(d[:, 0], d[:, 1])


def breach(frame: Frame, ph: Physics) -> bool:
    """Any obstacle centre strictly inside the cordon around the payload centre."""
    d = _dists(frame.payload, frame.obstacles, ph.size)
    return bool((d < ph.cordon).any())


def gaps(frame: Frame, ph: Physics, payload_r: float) -> dict[str, float]:
    """Smallest surface gap (distance - sum of radii; < 0 = overlap) per collision kind."""
    import numpy as np

    out = {k: math.inf for k in COLLISIONS}
    d = _dists(frame.payload, frame.obstacles, ph.size)
    if len(d):
        out["payload_obstacle"] = float(d.min() - payload_r - ph.obstacle_r)
    esc = list(frame.escorts.values())
    if esc:
        de = _dists(frame.payload, np.array(esc), ph.size)
        out["payload_escort"] = float(de.min() - payload_r - ph.escort_r)
        if len(frame.obstacles):
            best = math.inf
            for e in esc:
                do = _dists(e, frame.obstacles, ph.size)
                best = min(best, float(do.min()))
            out["escort_obstacle"] = best - ph.escort_r - ph.obstacle_r
    return out


def first_collision(g: dict[str, float], tol: float) -> str | None:
    """The kernel's order: payload-obstacle, payload-escort, escort-obstacle."""
    for kind in COLLISIONS:
        if g[kind] < tol:
            return kind
    return None


def _reach(kind: str, ph: Physics) -> float:
    """How much a gap of this kind can shrink in one control period."""
    v = {"payload_obstacle": ph.payload_speed + ph.obstacle_speed,
         "payload_escort": ph.payload_speed + ph.escort_speed,
         "escort_obstacle": ph.escort_speed + ph.obstacle_speed}[kind]
    return v * ph.dt + 1e-3


def _num(x: Any) -> float | None:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def check_episode(ep: Episode, ph: Physics) -> dict[str, Any]:
    """Recompute an episode's breach time and outcome from its recorded poses and compare them
    with its episode_end event. Returns a JSON-ready dict with ``check`` = OK / MISMATCH /
    SKIPPED and the reasons in ``problems``."""
    end = ep.end or {}
    row: dict[str, Any] = {
        "episode": ep.number,
        "outcome": end.get("outcome"), "success": end.get("success"),
        "length": end.get("length"), "breach_time": _num(end.get("breach_time")),
        "return": _num(end.get("return")), "n_escorts": end.get("n_escorts"),
        "frames": len(ep.frames), "terminal_recorded": ep.has_terminal,
        "outcome_recomputed": None, "success_recomputed": None,
        "breach_time_recomputed": None, "check": "SKIPPED", "problems": [],
    }
    problems: list[str] = row["problems"]
    if ep.end is None:
        problems.append("no episode_end event (recording stopped mid-episode)")
        return row
    if ep.start is None or not ep.has_reset:
        problems.append("episode start not recorded (recording began mid-episode)")
        return row
    L = ep.length
    if L is None or L < 1:
        row["check"] = "MISMATCH"
        problems.append(f"episode_end has no valid length ({end.get('length')!r})")
        return row
    steps = ep.frames[1:]  # states after steps 1..m
    m = len(steps)
    if m < L - 1 or m > L:
        row["check"] = "MISMATCH"
        problems.append(f"{m} step states recorded for an episode of length {L} "
                        f"(expected {L - 1} or {L})")
        return row
    terminal = m == L
    row["terminal_recorded"] = terminal
    # breach time -------------------------------------------------------------------------
    flags = [breach(f, ph) for f in steps]
    count = sum(flags)
    lo, hi = count, count + (0 if terminal else 1)
    row["breach_time_recomputed"] = 100.0 * count / L
    if not terminal:
        row["breach_time_recomputed_max"] = 100.0 * hi / L
    rec_bt = row["breach_time"]
    if rec_bt is None:
        problems.append("episode_end has no breach_time")
    else:
        rec_count = rec_bt * L / 100.0
        # breach time is a count of steps: compare counts (the event's percent may come from float32)
        if not (lo - 1e-3 <= rec_count <= hi + 1e-3) or abs(rec_count - round(rec_count)) > 1e-3:
            problems.append(f"breach_time {rec_bt:.3f}% but the recorded poses give "
                            f"{100.0 * lo / L:.3f}%" + ("" if terminal else
                                                        f"..{100.0 * hi / L:.3f}%"))
    # collisions before the end -------------------------------------------------------------
    for i, f in enumerate(steps[: L - 1], start=1):
        g = gaps(f, ph, ph.payload_radius(i * ph.dt))
        kind = first_collision(g, -_EPS)
        if kind is not None:
            problems.append(f"{kind} overlap at step {i} ({-g[kind]:.3f} m) but the episode "
                            f"went on to step {L}")
            break
    # outcome ---------------------------------------------------------------------------------
    outcome = str(end.get("outcome", "")).lower()
    if outcome not in OUTCOMES:
        problems.append(f"unknown outcome {end.get('outcome')!r}")
    r_end = max(ph.payload_radius((L - 1) * ph.dt), ph.payload_radius(L * ph.dt))
    if terminal:
        g = gaps(steps[-1], ph, r_end)
        kind = first_collision(g, _EPS)
        if kind is not None:
            recomputed = kind
        elif L >= ph.steps_to_goal:
            recomputed = "goal"
        elif L >= ph.max_steps:
            recomputed = "timeout"
        else:
            recomputed = "running"
        row["outcome_recomputed"] = recomputed
        row["success_recomputed"] = recomputed == "goal"
        if recomputed != outcome:
            problems.append(f"outcome {outcome!r} but the final recorded state gives {recomputed!r}")
    else:
        # the state after the last step was not recorded: check the claim is possible
        last = ep.frames[-1]
        g = gaps(last, ph, r_end)
        possible = [k for k in COLLISIONS if g[k] <= _reach(k, ph)]
        ok = True
        if outcome in COLLISIONS:
            ok = outcome in possible and L <= min(ph.steps_to_goal, ph.max_steps)
            why = (f"the closest {outcome.replace('_', '-')} gap one step before the end is "
                   f"{g[outcome]:.3f} m (more than one step of motion)") if outcome not in possible \
                else f"length {L} is past the goal/time limit"
        elif outcome == "goal":
            ok = L == ph.steps_to_goal
            why = f"length {L} != steps to goal {ph.steps_to_goal}"
        elif outcome == "timeout":
            ok = L == ph.max_steps and L < ph.steps_to_goal
            why = f"length {L} != episode.max_steps {ph.max_steps}"
        else:
            why = ""
        if not ok:
            problems.append(f"outcome {outcome!r} is impossible: {why}")
        if outcome == "goal" and not possible:
            row["outcome_recomputed"], row["success_recomputed"] = "goal", True
        elif outcome in COLLISIONS and ok:
            row["outcome_recomputed"], row["success_recomputed"] = outcome, False
        elif outcome == "timeout" and ok:
            row["outcome_recomputed"], row["success_recomputed"] = "timeout", False
        elif ok:  # goal with a collision possible on the unrecorded last step: undetermined
            row["outcome_recomputed"], row["success_recomputed"] = outcome, outcome == "goal"
            row["outcome_exact"] = False
        else:
            row["outcome_recomputed"] = "?"
            row["success_recomputed"] = L >= ph.steps_to_goal and not possible
        row.setdefault("outcome_exact", False)
    succ = end.get("success")
    if isinstance(succ, bool) and succ != (outcome == "goal"):
        problems.append(f"success={succ} contradicts outcome {outcome!r}")
    if isinstance(succ, bool) and row["success_recomputed"] is not None \
            and succ != row["success_recomputed"]:
        problems.append(f"success={succ} but the recorded poses give "
                        f"success={row['success_recomputed']}")
    row["check"] = "MISMATCH" if problems else "OK"
    return row


def analyze(rec: Recording, timeline: Timeline | None = None) -> dict[str, Any]:
    """The ``info`` report (JSON-ready)."""
    config = resolved_config(rec)
    ph = Physics.from_config(config)
    tl = timeline if timeline is not None else load_timeline(rec)
    episodes = split_episodes(tl, config)
    rows = [check_episode(ep, ph) for ep in episodes]
    topics = []
    for ch in sorted(rec.channels.values(), key=lambda c: c.topic):
        topics.append({"topic": ch.topic, "type": ch.type_name, "count": ch.count,
                       "qos": _qos_summary(ch.metadata)})
    checked = [r for r in rows if r["check"] != "SKIPPED"]
    n = len(checked)

    def mean(xs: list[float | None]) -> float | None:
        xs2 = [x for x in xs if x is not None]
        return sum(xs2) / len(xs2) if xs2 else None

    summary = {
        "episodes": len(rows), "episodes_checked": n,
        "success_rate": mean([1.0 if r["success"] is True else 0.0 for r in checked]) if n else None,
        "success_rate_recomputed": mean([None if r["success_recomputed"] is None else
                                         float(bool(r["success_recomputed"])) for r in checked]),
        "breach_time_mean": mean([r["breach_time"] for r in checked]),
        "breach_time_mean_recomputed": mean([r["breach_time_recomputed"] for r in checked]),
        "breach_time_mean_recomputed_max": mean([
            r.get("breach_time_recomputed_max", r["breach_time_recomputed"]) for r in checked]),
        "mismatches": sum(r["check"] == "MISMATCH" for r in rows),
    }
    events = {}
    for _t, ev in tl.events:
        k = str(ev.get("kind"))
        events[k] = events.get(k, 0) + 1
    report = {
        "path": rec.path, "profile": rec.profile, "library": rec.library,
        "message_count": rec.message_count, "start_ns": rec.start_ns, "end_ns": rec.end_ns,
        "duration_s": (rec.end_ns - rec.start_ns) / 1e9 if rec.message_count else 0.0,
        "topics": topics, "metadata": sorted(rec.metadata),
        "config_hash": rec.metadata.get(META_CONFIG, {}).get("config_hash"),
        "versions": rec.metadata.get("escort_versions", {}),
        "escort_ids": tl.escort_ids, "states": len(tl.frames), "event_counts": events,
        "event_time_base": tl.time_base,
        "commands": _command_summary(rec), "episodes": rows, "summary": summary,
        "check": ("NO_EPISODES" if n == 0 else ("MISMATCH" if summary["mismatches"] else "OK")),
    }
    if summary["mismatches"] and report["check"] != "MISMATCH":
        report["check"] = "MISMATCH"
    return report


def _qos_summary(meta: dict[str, str]) -> str:
    from escort_sim.ros.mcap_io import qos_from_yaml

    try:
        profiles = qos_from_yaml(meta.get("offered_qos_profiles", ""))
    except Exception:
        return "unparseable"
    if not profiles:
        return "-"
    p = profiles[0]
    depth = f" {p.depth}" if p.history.short_key == "keep_last" else ""
    return f"{p.reliability.short_key}, {p.durability.short_key}, {p.history.short_key}{depth}"


def _command_summary(rec: Recording) -> dict[str, Any]:
    if COMMAND_LOG_TOPIC not in rec.topics:
        return {}
    by_status: dict[str, int] = {}
    by_escort: dict[str, int] = {}
    for _t, msg, _l, _p in rec.iter_decoded([COMMAND_LOG_TOPIC]):
        try:
            c = json.loads(msg.data)
        except ValueError:
            continue
        s = str(c.get("status"))
        by_status[s] = by_status.get(s, 0) + 1
        e = str(c.get("escort"))
        by_escort[e] = by_escort.get(e, 0) + 1
    return {"total": sum(by_status.values()), "by_status": by_status, "by_escort": by_escort}


def format_report(rep: dict[str, Any]) -> str:
    def f(x: Any, fmt: str = "{:.2f}") -> str:
        return "-" if x is None else fmt.format(x)

    lines = [f"file:       {rep['path']}",
             f"profile:    {rep['profile']}   library: {rep['library']}",
             f"messages:   {rep['message_count']}   duration: {rep['duration_s']:.3f} s   "
             f"states: {rep['states']}   escorts seen: {rep['escort_ids'] or '-'}",
             f"metadata:   {', '.join(rep['metadata']) or '-'}"
             + (f"   config hash {rep['config_hash']}" if rep.get("config_hash") else ""),
             "", "topics:"]
    w = max([len(t["topic"]) for t in rep["topics"]] + [5])
    wt = max([len(t["type"]) for t in rep["topics"]] + [4])
    for t in rep["topics"]:
        lines.append(f"  {t['topic']:<{w}}  {t['type']:<{wt}}  {t['count']:>8}  {t['qos']}")
    if rep["commands"]:
        c = rep["commands"]
        lines.append("")
        lines.append(f"commands:   {c['total']} received  "
                     + ", ".join(f"{k} {v}" for k, v in sorted(c["by_status"].items())))
    if rep["event_counts"]:
        lines.append("events:     " + ", ".join(f"{k} {v}" for k, v in sorted(rep["event_counts"].items())))
    lines.append("")
    if rep["episodes"]:
        lines.append("episodes:")
        lines.append(f"  {'ep':>4} {'outcome':<17} {'recomputed':<17} {'len':>5} "
                     f"{'breach%':>8} {'recomputed%':>14}  check")
        for r in rep["episodes"]:
            recomp = f(r["breach_time_recomputed"])
            if r.get("breach_time_recomputed_max") is not None:  # last step's state not recorded
                recomp += f"..{r['breach_time_recomputed_max']:.2f}"
            lines.append(f"  {r['episode']:>4} {str(r['outcome']):<17} "
                         f"{str(r['outcome_recomputed'] or '-'):<17} {str(r['length']):>5} "
                         f"{f(r['breach_time']):>8} {recomp:>14}  {r['check']}")
            for p in r["problems"]:
                lines.append(f"         {'!' if r['check'] == 'MISMATCH' else '-'} {p}")
        s = rep["summary"]
        lines.append("")
        lines.append(f"success rate:  recorded {f(s['success_rate'], '{:.1%}')}   "
                     f"recomputed {f(s['success_rate_recomputed'], '{:.1%}')}   "
                     f"({s['episodes_checked']} of {s['episodes']} episodes checked)")
        hi = s.get("breach_time_mean_recomputed_max")
        lines.append(f"breach time:   recorded {f(s['breach_time_mean'])}%   "
                     f"recomputed {f(s['breach_time_mean_recomputed'])}"
                     + (f"..{hi:.2f}" if hi is not None and hi != s['breach_time_mean_recomputed']
                        else "") + "%")
        if any(r.get("breach_time_recomputed_max") is not None for r in rep["episodes"]):
            lines.append("               (a..b: the state after an episode's last step is not "
                         "recorded, so that step's breach is unknown)")
    else:
        lines.append("episodes:   none (no episode_start/episode_end events)")
    lines.append(f"check:         {rep['check']}")
    return "\n".join(lines)


# --------------------------------------------------------------------------- render

def select_episode(episodes: list[Episode], number: int | None) -> Episode:
    if not episodes:
        raise RecordingError("the recording has no episodes with recorded states")
    if number is None:
        for ep in episodes:
            if ep.frames:
                return ep
        raise RecordingError("no episode in the recording has recorded states")
    for ep in episodes:
        if ep.number == number:
            if not ep.frames:
                raise RecordingError(f"episode {number} has no recorded states")
            return ep
    raise UsageError(f"episode {number} is not in the recording; it has episodes "
                     f"{', '.join(str(e.number) for e in episodes)}")


def episodes_for_render(rec: Recording, tl: Timeline, config: dict[str, str]) -> list[Episode]:
    eps = split_episodes(tl, config)
    if eps:
        return eps
    if not tl.frames:
        return []
    return [Episode(number=0, start=None, end=None, start_ns=tl.frames[0].t_ns,
                    end_ns=tl.frames[-1].t_ns, frames=list(tl.frames))]


def build_scene(rec: Recording, ep: Episode, config: dict[str, str], *, rays: bool) -> Any:
    import numpy as np
    from escort_sim.render import Scene

    ph = Physics.from_config(config)
    frames = ep.frames
    ids = sorted({k for f in frames for k in f.escorts})
    col = {k: j for j, k in enumerate(ids)}
    Tn, E = len(frames), len(ids)
    esc = np.zeros((Tn, E, 2))
    mask = np.zeros((Tn, E), bool)
    for i, f in enumerate(frames):
        for k, xy in f.escorts.items():
            esc[i, col[k]] = xy
            mask[i, col[k]] = True
    pay = np.array([f.payload for f in frames]).reshape(Tn, 2)
    t0 = frames[0].t_ns
    steps = np.array([(f.t_ns - t0) / (ph.dt * 1e9) for f in frames])
    steps = np.round(steps).astype(int) if ep.has_reset else np.arange(Tn)
    radius = np.array([ph.payload_radius(s * ph.dt) for s in steps])
    goal = None
    g = (ep.start or {}).get("goal")
    if isinstance(g, (list, tuple)) and len(g) == 2 and all(_num(v) is not None for v in g):
        goal = np.array([float(g[0]), float(g[1])])
    if goal is None:
        goal = _goal_from_markers(rec, ep)
    if goal is None and ep.has_reset and Tn >= 2:
        d = torus_delta(pay[1], pay[0], ph.size)
        n = float(np.hypot(*d))
        if n > 1e-9:
            goal = np.mod(pay[0] + d / n * ph.goal_distance, ph.size)
    ray_arr = None
    if rays:
        ray_arr = _load_rays(rec, ep, ids, col)
    title = os.path.basename(rec.path) + f"  episode {ep.number}"
    if ep.end:
        title += f": {ep.end.get('outcome')} after {ep.end.get('length')} steps"
    return Scene(world_size=ph.size, payload=pay, payload_radius=radius,
                 obstacles=[f.obstacles for f in frames], escorts=esc, escort_mask=mask,
                 escort_ids=ids, cordon_radius=ph.cordon, obstacle_radius=ph.obstacle_r,
                 escort_radius=ph.escort_r, goal=goal,
                 times=np.array([f.t_ns / 1e9 for f in frames]), steps=steps, rays=ray_arr,
                 max_range=ph.max_range, title=title)


def _goal_from_markers(rec: Recording, ep: Episode) -> Any:
    """The goal marker (namespace ``goal``) of the episode's first MarkerArray, if recorded."""
    import numpy as np
    from escort_msgs_py import topics as T

    try:
        from escort_msgs_py.convert import MARKER_NS_GOAL
    except ImportError:  # pragma: no cover
        MARKER_NS_GOAL = "goal"
    if T.MARKERS not in rec.topics or not ep.frames:
        return None
    lo, hi = ep.frames[0].t_ns, ep.frames[-1].t_ns
    for _t, msg, log_ns, _p in rec.iter_decoded([T.MARKERS]):
        for m in msg.markers:
            t = stamp_ns(m, log_ns)
            if lo <= t <= hi and m.ns == MARKER_NS_GOAL and m.action == m.ADD:
                return np.array([m.pose.position.x, m.pose.position.y])
    return None


def _load_rays(rec: Recording, ep: Episode, ids: list[int], col: dict[int, int]) -> Any:
    import numpy as np
    from escort_msgs_py import topics as T

    topic_of: dict[str, tuple[int, int]] = {}
    for k in ids:
        for c, rel in enumerate(T.SCAN_TOPICS):
            topic_of[T.escort_topic(k, rel)] = (k, c)
    present = [t for t in topic_of if t in rec.topics]
    if not present:
        raise RecordingError("--rays: the recording has no scan topics for this episode's escorts")
    want = {(f.t_ns, f.rank): i for i, f in enumerate(ep.frames)}
    n_beams = 0
    scans: dict[tuple[int, int, int], list[Any]] = {}
    lo, hi = ep.frames[0].t_ns, ep.frames[-1].t_ns
    slack = 5_000_000_000  # receive-time recordings log scans after their stamp
    for topic, msg, log_ns, _p in rec.iter_decoded(present, start_ns=max(0, lo - slack),
                                                   end_ns=hi + slack):
        t = stamp_ns(msg, log_ns)
        if t < lo or t > hi:
            continue
        k, c = topic_of[topic]
        r = np.array(msg.ranges, dtype=np.float32)
        n_beams = max(n_beams, len(r))
        scans.setdefault((t, k, c), []).append(r.copy())
    out = np.full((len(ep.frames), len(ids), 3, max(n_beams, 1)), np.inf, np.float32)
    for (t, k, c), lst in scans.items():
        for rank, r in enumerate(lst):
            i = want.get((t, rank), want.get((t, 0)))
            if i is not None and len(r) == n_beams:
                out[i, col[k], c] = r
    return out


# --------------------------------------------------------------------------- play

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


# --------------------------------------------------------------------------- recover

@dataclasses.dataclass
class RecoverReport:
    messages: int = 0
    schemas: int = 0
    channels: int = 0
    metadata: int = 0
    attachments: int = 0
    complete: bool = False
    torn_at: int | None = None
    reason: str = ""
    dropped: int = 0


def recover(src: str, dst: str) -> RecoverReport:
    """Copy every complete record of ``src`` (read linearly, up to the first torn or corrupt
    record) into a new, valid MCAP file ``dst``."""
    from mcap import records as R
    from mcap.writer import CompressionType, Writer

    if os.path.abspath(src) == os.path.abspath(dst):
        raise UsageError("recover: OUT must be a different file than IN")
    res = ScanResult()
    rep = RecoverReport()
    # first pass only to validate the start and pick the compression (cheap: stops early)
    comp = "zstd"
    header = None
    for r in scan_records(src, res, expand_chunks=False):
        if isinstance(r, R.Header):
            header = r
        if isinstance(r, R.Chunk):
            comp = r.compression or "none"
            break
    if header is None:
        raise RecordingError(f"{src!r} has no MCAP header record: nothing to recover")
    ctype = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4}.get(comp, CompressionType.NONE)
    tmp = dst + ".partial"
    res = ScanResult()
    schema_map: dict[int, int] = {}
    channel_map: dict[int, int] = {}
    try:
        with open(tmp, "wb") as fh:
            w = Writer(fh, compression=ctype)
            in_data = True
            for r in scan_records(src, res):
                if isinstance(r, R.Header):
                    w.start(profile=r.profile, library=r.library)
                elif isinstance(r, R.DataEnd):
                    in_data = False
                elif isinstance(r, R.Schema):
                    if r.id not in schema_map:
                        schema_map[r.id] = w.register_schema(r.name, r.encoding, r.data)
                        rep.schemas += 1
                elif isinstance(r, R.Channel):
                    if r.id not in channel_map:
                        if r.schema_id != 0 and r.schema_id not in schema_map:
                            continue  # its schema was lost: so are its messages
                        channel_map[r.id] = w.register_channel(
                            r.topic, r.message_encoding,
                            schema_map.get(r.schema_id, 0), dict(r.metadata))
                        rep.channels += 1
                elif isinstance(r, R.Message) and in_data:
                    cid = channel_map.get(r.channel_id)
                    if cid is None:
                        rep.dropped += 1
                        continue
                    w.add_message(cid, r.log_time, r.data, r.publish_time, r.sequence)
                    rep.messages += 1
                elif isinstance(r, R.Metadata) and in_data:
                    w.add_metadata(r.name, dict(r.metadata))
                    rep.metadata += 1
                elif isinstance(r, R.Attachment) and in_data:
                    w.add_attachment(r.create_time, r.log_time, r.name, r.media_type, r.data)
                    rep.attachments += 1
            w.finish()
        os.replace(tmp, dst)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    rep.complete, rep.torn_at, rep.reason = res.complete, res.torn_at, res.reason
    return rep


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
    rec = open_recording(a.path)
    config = resolved_config(rec)
    tl = load_timeline(rec)
    ep = select_episode(episodes_for_render(rec, tl, config), a.episode)
    scene = build_scene(rec, ep, config, rays=a.rays)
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


def _cmd_recover(a: argparse.Namespace) -> int:
    rep = recover(a.src, a.dst)
    state = "complete file (nothing was torn)" if rep.complete else \
        f"torn at byte {rep.torn_at}: {rep.reason}"
    print(f"escort-replay: recovered {rep.messages} messages on {rep.channels} channels, "
          f"{rep.metadata} metadata records into {a.dst}; input: {state}", file=sys.stderr)
    if rep.messages == 0:
        print("escort-replay: warning: no complete message could be salvaged (the file was torn "
              "before the first flush)", file=sys.stderr)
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
