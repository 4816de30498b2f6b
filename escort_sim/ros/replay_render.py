"""``escort-replay render``: the scene of one recorded episode (plain arrays for
:mod:`escort_sim.render`), with the goal and, on request, the recorded LiDAR returns."""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from escort_sim.config import SimConfig
from escort_sim.episode_check import COLLISIONS, closest_pair, finite_or_none, payload_radius
from escort_sim.geometry import min_image_delta
from escort_sim.metrics import Outcome
from escort_sim.ros.mcap_layout import RecordingError, UsageError
from escort_sim.ros.mcap_reader import Recording, stamp_ns
from escort_sim.timeline import Episode, Timeline, split_episodes, whole_recording_episode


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


def episodes_for_render(tl: Timeline, cfg: SimConfig) -> list[Episode]:
    """The recording's episodes, or all its frames as one when it has no episode events."""
    return split_episodes(tl, cfg) or whole_recording_episode(tl)


def build_scene(rec: Recording, ep: Episode, cfg: SimConfig, *, rays: bool) -> Any:
    """The :class:`escort_sim.render.Scene` of ``ep``: positions, the payload radius, the goal,
    episode time (step x ``world.dt``), the colliding pair of a collision, optionally the rays."""
    from escort_sim.render import Scene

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
    steps = np.array([(f.t_ns - t0) / (cfg.world.dt * 1e9) for f in frames])
    steps = np.round(steps).astype(int) if ep.has_reset else np.arange(Tn)
    radius = np.array([payload_radius(cfg, s * cfg.world.dt) for s in steps])
    goal = None
    g = (ep.start or {}).get("goal")
    if isinstance(g, (list, tuple)) and len(g) == 2 and all(finite_or_none(v) is not None for v in g):
        goal = np.array([float(g[0]), float(g[1])])
    if goal is None:
        goal = _goal_from_markers(rec, ep)
    if goal is None and ep.has_reset and Tn >= 2:
        d = min_image_delta(pay[1] - pay[0], cfg.world.size)
        n = float(np.hypot(*d))
        if n > 1e-9:
            goal = np.mod(pay[0] + d / n * cfg.payload.goal_distance, cfg.world.size)
    ray_arr = None
    if rays:
        ray_arr = _load_rays(rec, ep, ids, col)
    title = os.path.basename(rec.path) + f"  episode {ep.number}"
    if ep.end:
        title += f": {ep.end.get('outcome')} after {ep.end.get('length')} steps"
    return Scene(world_size=cfg.world.size, payload=pay, payload_radius=radius,
                 obstacles=[f.obstacles for f in frames], escorts=esc, escort_mask=mask,
                 escort_ids=ids, cordon_radius=cfg.reward.cordon_radius, obstacle_radius=cfg.obstacles.radius,
                 escort_radius=cfg.escorts.radius, goal=goal,
                 times=steps * cfg.world.dt, steps=steps, rays=ray_arr,
                 max_range=cfg.lidar.max_range, title=title,
                 collision=collision_mark(ep, cfg, float(radius[-1]) if Tn else 0.0))


def collision_mark(ep: Episode, cfg: SimConfig, payload_r: float) -> Any:
    """Where the episode's collision happened: the closest pair of the ``episode_end`` outcome's
    kind in the last recorded state (None for goal/timeout or without recorded states)."""
    from escort_sim.render import CollisionMark

    outcome = str((ep.end or {}).get("outcome", "")).lower()
    if outcome not in COLLISIONS or not ep.frames:
        return None
    pair = closest_pair(ep.frames[-1], cfg, outcome, payload_r)
    if pair is None:
        return None
    ra = payload_r if outcome != Outcome.ESCORT_OBSTACLE.label else cfg.escorts.radius
    rb = cfg.escorts.radius if outcome == Outcome.PAYLOAD_ESCORT.label else cfg.obstacles.radius
    return CollisionMark(frame=len(ep.frames) - 1, a=pair.a, b=pair.b, ra=ra, rb=rb, label=outcome)


def _goal_from_markers(rec: Recording, ep: Episode) -> Any:
    """The goal marker (namespace ``goal``) of the episode's first MarkerArray, if recorded."""
    from escort_msgs_py import topics as T
    from escort_msgs_py.markers import MARKER_NS_GOAL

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
