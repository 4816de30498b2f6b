"""Re-check a recorded episode: breach time and outcome recomputed from its recorded poses.

Built on the configuration the recording was made with (:class:`~escort_sim.config.SimConfig`)
and the kernels' own rules: the payload radius of :func:`escort_sim.physics.payload_radius_at`,
the collision order of the step kernel (payload-obstacle, payload-escort, escort-obstacle:
:class:`escort_sim.metrics.Outcome`), breach = an obstacle centre strictly inside the cordon
(nearest periodic image, :func:`escort_sim.geometry.min_image_delta`), breach time = breached
steps / length. numpy only; ``escort-replay info`` (:mod:`escort_sim.ros.replay_report`) reports it.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Any, NamedTuple

import numpy as np

from .config import SimConfig
from .geometry import min_image_delta
from .kernels import params_from_config
from .metrics import Outcome
from .physics import payload_radius_at
from .timeline import Episode, Frame

OUTCOMES = tuple(o.label for o in Outcome if o is not Outcome.RUNNING)
"""Every label an ``episode_end`` event may carry."""
COLLISIONS = tuple(o.label for o in Outcome if o.is_collision)
"""Collision labels in the kernel's order of checking (the enum's order)."""
GOAL, TIMEOUT, RUNNING = Outcome.GOAL.label, Outcome.TIMEOUT.label, Outcome.RUNNING.label
EPS_M = 1e-4
"""Overlap tolerance (m): float32 state against the float64 recomputation."""


@lru_cache(maxsize=8)
def _kernel_params(cfg: SimConfig) -> Any:
    return params_from_config(cfg)


def payload_radius(cfg: SimConfig, t: float) -> float:
    """The payload radius ``t`` seconds into an episode, by the kernel's own function."""
    return float(payload_radius_at(float(t), _kernel_params(cfg)))


# --------------------------------------------------------------------------- recomputation

def _dists(a: Any, pts: Any, size: float) -> Any:
    pts = np.asarray(pts, np.float64).reshape(-1, 2)
    if len(pts) == 0:
        return np.zeros(0)
    d = min_image_delta(pts - np.asarray(a, np.float64), size)
    return np.hypot(d[:, 0], d[:, 1])


def breach(frame: Frame, cfg: SimConfig) -> bool:
    """Any obstacle centre strictly inside the cordon around the payload centre."""
    d = _dists(frame.payload, frame.obstacles, cfg.world.size)
    return bool((d < cfg.reward.cordon_radius).any())


def gaps(frame: Frame, cfg: SimConfig, payload_r: float) -> dict[str, float]:
    """Smallest surface gap (distance - sum of radii; < 0 = overlap) per collision kind."""
    out = {k: math.inf for k in COLLISIONS}
    d = _dists(frame.payload, frame.obstacles, cfg.world.size)
    if len(d):
        out["payload_obstacle"] = float(d.min() - payload_r - cfg.obstacles.radius)
    esc = list(frame.escorts.values())
    if esc:
        de = _dists(frame.payload, np.array(esc), cfg.world.size)
        out["payload_escort"] = float(de.min() - payload_r - cfg.escorts.radius)
        if len(frame.obstacles):
            best = math.inf
            for e in esc:
                do = _dists(e, frame.obstacles, cfg.world.size)
                best = min(best, float(do.min()))
            out["escort_obstacle"] = best - cfg.escorts.radius - cfg.obstacles.radius
    return out


class Pair(NamedTuple):
    """The two bodies of one collision kind closest to each other (surface gap, < 0 = overlap)."""

    kind: str
    a: np.ndarray  # (2,) centre of the first body (payload, or the escort)
    b: np.ndarray  # (2,) centre of the second (obstacle or escort), its periodic image nearest a
    gap: float


def closest_pair(frame: Frame, cfg: SimConfig, kind: str, payload_r: float) -> Pair | None:
    """The closest pair of bodies of collision ``kind`` in ``frame`` (None if it has none)."""
    size = cfg.world.size
    esc = np.array(list(frame.escorts.values()), np.float64).reshape(-1, 2)
    obs = np.asarray(frame.obstacles, np.float64).reshape(-1, 2)
    if kind == Outcome.PAYLOAD_OBSTACLE.label:
        firsts, seconds, radii = frame.payload.reshape(1, 2), obs, payload_r + cfg.obstacles.radius
    elif kind == Outcome.PAYLOAD_ESCORT.label:
        firsts, seconds, radii = frame.payload.reshape(1, 2), esc, payload_r + cfg.escorts.radius
    elif kind == Outcome.ESCORT_OBSTACLE.label:
        firsts, seconds, radii = esc, obs, cfg.escorts.radius + cfg.obstacles.radius
    else:
        raise ValueError(f"{kind!r} is not a collision kind ({', '.join(COLLISIONS)})")
    if not len(firsts) or not len(seconds):
        return None
    best: Pair | None = None
    for a in firsts:
        d = _dists(a, seconds, size)
        j = int(np.argmin(d))
        if best is None or d[j] - radii < best.gap:
            b = a + min_image_delta(seconds[j] - a, size)  # the image nearest to a (for drawing)
            best = Pair(kind, a.copy(), b, float(d[j] - radii))
    return best


def first_collision(g: dict[str, float], tol: float) -> str | None:
    """The kernel's order: payload-obstacle, payload-escort, escort-obstacle."""
    for kind in COLLISIONS:
        if g[kind] < tol:
            return kind
    return None


def _reach(kind: str, cfg: SimConfig) -> float:
    """How much a gap of this kind can shrink in one control period."""
    v = {"payload_obstacle": cfg.payload.speed + cfg.obstacles.max_speed,
         "payload_escort": cfg.payload.speed + cfg.escorts.max_speed,
         "escort_obstacle": cfg.escorts.max_speed + cfg.obstacles.max_speed}[kind]
    return v * cfg.world.dt + 1e-3


def finite_or_none(x: Any) -> float | None:
    """``float(x)`` if that is a finite number, else None (event fields are untrusted JSON)."""
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def check_episode(ep: Episode, cfg: SimConfig) -> dict[str, Any]:
    """Recompute an episode's breach time and outcome from its recorded poses and compare them
    with its episode_end event. Returns a JSON-ready dict with ``check`` = OK / MISMATCH /
    SKIPPED and the reasons in ``problems``."""
    end = ep.end or {}
    row: dict[str, Any] = {
        "episode": ep.number,
        "outcome": end.get("outcome"), "success": end.get("success"),
        "length": end.get("length"), "breach_time": finite_or_none(end.get("breach_time")),
        "return": finite_or_none(end.get("return")), "n_escorts": end.get("n_escorts"),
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
    flags = [breach(f, cfg) for f in steps]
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
        g = gaps(f, cfg, payload_radius(cfg, i * cfg.world.dt))
        kind = first_collision(g, -EPS_M)
        if kind is not None:
            problems.append(f"{kind} overlap at step {i} ({-g[kind]:.3f} m) but the episode "
                            f"went on to step {L}")
            break
    # outcome ---------------------------------------------------------------------------------
    outcome = str(end.get("outcome", "")).lower()
    if outcome not in OUTCOMES:
        problems.append(f"unknown outcome {end.get('outcome')!r}")
    r_end = max(payload_radius(cfg, (L - 1) * cfg.world.dt), payload_radius(cfg, L * cfg.world.dt))
    if terminal:
        g = gaps(steps[-1], cfg, r_end)
        kind = first_collision(g, EPS_M)
        if kind is not None:
            recomputed = kind
        elif L >= cfg.steps_to_goal:
            recomputed = GOAL
        elif L >= cfg.episode.max_steps:
            recomputed = TIMEOUT
        else:
            recomputed = RUNNING
        row["outcome_recomputed"] = recomputed
        row["success_recomputed"] = recomputed == GOAL
        if recomputed != outcome:
            problems.append(f"outcome {outcome!r} but the final recorded state gives {recomputed!r}")
    else:
        # the state after the last step was not recorded: check the claim is possible
        last = ep.frames[-1]
        g = gaps(last, cfg, r_end)
        possible = [k for k in COLLISIONS if g[k] <= _reach(k, cfg)]
        ok = True
        if outcome in COLLISIONS:
            ok = outcome in possible and L <= min(cfg.steps_to_goal, cfg.episode.max_steps)
            why = (f"the closest {outcome.replace('_', '-')} gap one step before the end is "
                   f"{g[outcome]:.3f} m (more than one step of motion)") if outcome not in possible \
                else f"length {L} is past the goal/time limit"
        elif outcome == GOAL:
            ok = L == cfg.steps_to_goal
            why = f"length {L} != steps to goal {cfg.steps_to_goal}"
        elif outcome == TIMEOUT:
            ok = L == cfg.episode.max_steps and L < cfg.steps_to_goal
            why = f"length {L} != episode.max_steps {cfg.episode.max_steps}"
        else:
            why = ""
        if not ok:
            problems.append(f"outcome {outcome!r} is impossible: {why}")
        if outcome == GOAL and not possible:
            row["outcome_recomputed"], row["success_recomputed"] = GOAL, True
        elif outcome in COLLISIONS and ok:
            row["outcome_recomputed"], row["success_recomputed"] = outcome, False
        elif outcome == TIMEOUT and ok:
            row["outcome_recomputed"], row["success_recomputed"] = TIMEOUT, False
        elif ok:  # goal with a collision possible on the unrecorded last step: undetermined
            row["outcome_recomputed"], row["success_recomputed"] = outcome, outcome == GOAL
            row["outcome_exact"] = False
        else:
            row["outcome_recomputed"] = "?"
            row["success_recomputed"] = L >= cfg.steps_to_goal and not possible
        row.setdefault("outcome_exact", False)
    succ = end.get("success")
    if isinstance(succ, bool) and succ != (outcome == GOAL):
        problems.append(f"success={succ} contradicts outcome {outcome!r}")
    if isinstance(succ, bool) and row["success_recomputed"] is not None \
            and succ != row["success_recomputed"]:
        problems.append(f"success={succ} but the recorded poses give "
                        f"success={row['success_recomputed']}")
    row["check"] = "MISMATCH" if problems else "OK"
    return row
