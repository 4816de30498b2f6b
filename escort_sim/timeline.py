"""Recorded world states back into frames and episodes (numpy only; no ROS, no file format).

The ROS side (:func:`escort_sim.ros.mcap_reader.recorded_states`) decodes a recording's pose
topics into :class:`RecordedStates` -- plain samples with both their ``header.stamp`` and their
log time -- and :func:`build_timeline` / :func:`split_episodes` rebuild what happened:

* a :class:`Frame` per payload state, with the obstacles and escorts of the same stamp;
* events placed on the frames' time base;
* :class:`Episode` s between ``episode_start`` / ``episode_end`` events.

:mod:`escort_sim.episode_check` then recomputes each episode's breach time and outcome.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import numpy as np

from .config import SimConfig
from .geometry import min_image_delta

SNAP_NS = 1_000_000
"""Event times within 1 ms of a state's stamp are put on that stamp (float seconds -> ns)."""


class PoseSample(NamedTuple):
    """One recorded position: of the payload, or of escort ``escort`` (-1 for the payload)."""

    stamp_ns: int      # header.stamp of the message (0 is a valid stamp: the sim's first step)
    log_ns: int        # the recording's log time
    order: int         # position in log order (ties keep write order)
    xy: tuple[float, float]
    escort: int = -1


class ObstacleSample(NamedTuple):
    stamp_ns: int
    log_ns: int
    xy: np.ndarray     # (N, 2) float64


class EventSample(NamedTuple):
    log_ns: int
    event: dict[str, Any]


@dataclasses.dataclass
class RecordedStates:
    """Everything the timeline is rebuilt from, in log order."""

    payload: list[PoseSample]
    obstacles: list[ObstacleSample]
    escorts: list[PoseSample]
    events: list[EventSample]
    escort_ids: list[int]  # escorts with an odometry topic in the recording


@dataclasses.dataclass
class Frame:
    """The recorded world state at one instant (one payload state)."""

    t_ns: int                     # the state's time: header.stamp (log time if nothing is stamped)
    payload: np.ndarray           # (2,) float64
    obstacles: np.ndarray         # (N, 2) float64 (N = 0 if no obstacles were recorded at t_ns)
    escorts: dict[int, np.ndarray]  # escort id -> (2,) float64, escorts with an odom at t_ns
    order: int                    # position in log order (ties keep write order)
    rank: int = 0                 # index among the payload states that share t_ns


@dataclasses.dataclass
class Timeline:
    frames: list[Frame]
    events: list[tuple[int, dict[str, Any]]]   # (time_ns in the frames' time base, event)
    escort_ids: list[int]
    max_obstacles: int
    time_base: str = "log"        # how event times were placed: "log" time or the event's "t"


def build_timeline(states: RecordedStates, *, use_log_time: bool = False) -> Timeline:
    """Frames (payload, obstacles, escorts) and events, in time order.

    States are keyed by their ``header.stamp`` (the sim stamps every message of one step alike),
    so recordings made by the sim (log time = stamp) and by ``escort-record`` (log time =
    receive time) pair the same way (``use_log_time``, or a publisher that never stamps: key by
    log time). Several payload states with one stamp (a terminal state and the next episode's
    reset state) pair by rank in write/receive order: payload #i with obstacles #i. Events are
    placed at their log time when log times are the stamps, else at their ``"t"`` (seconds)."""
    if not use_log_time and len(states.payload) > 1 and all(p.stamp_ns == 0 for p in states.payload):
        return build_timeline(states, use_log_time=True)  # a publisher that does not stamp

    def key(sample: PoseSample | ObstacleSample) -> int:
        return sample.log_ns if use_log_time else sample.stamp_ns

    obstacles: dict[int, list[np.ndarray]] = {}
    for o in states.obstacles:
        obstacles.setdefault(key(o), []).append(o.xy)
    escorts: dict[int, dict[int, list[tuple[float, float]]]] = {}
    for e in states.escorts:
        escorts.setdefault(key(e), {}).setdefault(e.escort, []).append(e.xy)
    payload = sorted(((key(p), p.order, p.xy) for p in states.payload), key=lambda x: (x[0], x[1]))
    frames: list[Frame] = []
    rank: dict[int, int] = {}
    empty = np.zeros((0, 2), np.float64)
    max_n = 0
    for t, order, xy in payload:
        i = rank.get(t, 0)
        rank[t] = i + 1
        obs_list = obstacles.get(t, [])
        obs = obs_list[min(i, len(obs_list) - 1)] if obs_list else empty
        max_n = max(max_n, len(obs))
        esc = {k: np.array(samples[min(i, len(samples) - 1)], np.float64)
               for k, samples in escorts.get(t, {}).items()}
        frames.append(Frame(t_ns=t, payload=np.array(xy, np.float64), obstacles=obs, escorts=esc,
                            order=order, rank=i))
    total = len(states.payload)
    same = sum(key(p) == p.log_ns for p in states.payload)
    base = "log"
    events = [(e.log_ns, e.event) for e in states.events]
    if total and same < total / 2:  # log times are receive times: use the events' own "t"
        base = "t"
        events = []
        for e in states.events:
            try:
                t_ev = int(round(float(e.event["t"]) * 1e9))
            except (KeyError, TypeError, ValueError):
                t_ev = e.log_ns
            events.append((t_ev, e.event))
    if frames and events:
        events = _snap(events, np.array(sorted({f.t_ns for f in frames}), np.int64))
    return Timeline(frames=frames, events=events, escort_ids=sorted(states.escort_ids),
                    max_obstacles=max_n, time_base=base)


def _snap(events: list[tuple[int, dict]], times: np.ndarray) -> list[tuple[int, dict]]:
    out = []
    for t_ev, ev in events:
        j = int(np.searchsorted(times, t_ev))
        best = t_ev
        for c in (j - 1, j):
            if 0 <= c < len(times) and abs(int(times[c]) - t_ev) <= SNAP_NS:
                best = int(times[c])
        out.append((best, ev))
    return out


@dataclasses.dataclass
class Episode:
    """One recorded episode: its events and the frames that belong to it.

    ``frames[0]`` is the reset state when ``has_reset`` (logged at the start event's time);
    the others are the states after steps 1, 2, ...; ``has_terminal`` says whether the state
    after the last step (``length``) was recorded."""

    number: int
    start: dict[str, Any] | None
    end: dict[str, Any] | None
    start_ns: int
    end_ns: int | None
    frames: list[Frame]
    has_reset: bool = False
    has_terminal: bool = False

    @property
    def complete(self) -> bool:
        return self.end is not None

    @property
    def length(self) -> int | None:
        if self.end is None:
            return None
        try:
            return int(self.end.get("length"))
        except (TypeError, ValueError):
            return None


def max_payload_step(cfg: SimConfig) -> float:
    """How far the payload may move between two consecutive states of one episode (m)."""
    return 1.5 * cfg.payload.speed * cfg.world.dt + 1e-3


def _continuous(a: Frame, b: Frame, cfg: SimConfig) -> bool:
    d = min_image_delta(b.payload - a.payload, cfg.world.size)
    return float(np.hypot(d[0], d[1])) <= max_payload_step(cfg)


def split_episodes(tl: Timeline, cfg: SimConfig) -> list[Episode]:
    """Episodes from the ``episode_start`` / ``episode_end`` events and the frames between them.

    A frame logged at an episode boundary time belongs to the episode it is continuous with:
    the payload moves at most ``payload.speed * world.dt`` per step and jumps at a reset."""
    starts: dict[int, tuple[int, dict]] = {}
    ends: dict[int, tuple[int, dict]] = {}
    order: list[int] = []
    for t, ev in tl.events:
        kind = ev.get("kind")
        if kind not in ("episode_start", "episode_end"):
            continue
        try:
            num = int(ev.get("episode"))
        except (TypeError, ValueError):
            continue
        if num not in starts and num not in ends:
            order.append(num)
        (starts if kind == "episode_start" else ends).setdefault(num, (t, ev))
    frames = tl.frames
    out: list[Episode] = []
    prev_end: int | None = None
    for num in order:
        s = starts.get(num)
        e = ends.get(num)
        t0 = s[0] if s else (prev_end if prev_end is not None else (frames[0].t_ns if frames else 0))
        t1 = e[0] if e else None
        window = [f for f in frames if f.t_ns >= t0 and (t1 is None or f.t_ns <= t1)]
        ep = Episode(number=num, start=s[1] if s else None, end=e[1] if e else None,
                     start_ns=t0, end_ns=t1, frames=[])
        # Several states at the start time: the reset state is the one the next state continues
        # from (else the last written; an earlier one is the previous episode's end). At the end
        # time: the state continuous with the one before (a later one is the next reset).
        at_start = [f for f in window if f.t_ns == t0]
        rest = [f for f in window if f.t_ns != t0]
        middle = [f for f in rest if t1 is None or f.t_ns < t1]
        chosen: list[Frame] = []
        if at_start:
            pick = at_start[-1]
            if len(at_start) > 1 and middle:
                cont = [f for f in at_start if _continuous(f, middle[0], cfg)]
                pick = cont[-1] if cont else pick
            chosen.append(pick)
            ep.has_reset = s is not None
        if t1 is not None and t1 != t0:
            at_end = [f for f in rest if f.t_ns == t1]
            chosen.extend(middle)
            cont = [f for f in at_end if not chosen or _continuous(chosen[-1], f, cfg)]
            if cont:
                chosen.append(cont[0])
                ep.has_terminal = True
        else:
            chosen.extend(middle)
        ep.frames = chosen
        if ep.length is not None and ep.has_terminal:
            n_steps = len(chosen) - (1 if ep.has_reset else 0)
            ep.has_terminal = n_steps >= ep.length
        out.append(ep)
        if t1 is not None:
            prev_end = t1
    return out


def whole_recording_episode(tl: Timeline) -> list[Episode]:
    """A recording without episode events: all its frames as one episode (number 0)."""
    if not tl.frames:
        return []
    return [Episode(number=0, start=None, end=None, start_ns=tl.frames[0].t_ns,
                    end_ns=tl.frames[-1].t_ns, frames=list(tl.frames))]
