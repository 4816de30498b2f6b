"""Pure numba kernels of the Payload Protection Task over B environments.

State lives in plain arrays owned by the caller (``escort_sim.env.EscortEnv``); every kernel
reads and writes them explicitly and keeps no state of its own. Work is parallel over
environments only (``prange``), and each environment consumes its own RNG stream in a fixed
order, so results do not depend on the batch size or on the number of threads.

Per control period (``step_kernel``), for each running env:
  1. escort velocities = actions (norm clipped), payload velocity = speed * direction;
  2. ``substeps`` physics sub-steps of length h: social-force acceleration of the obstacles
     (+ white-noise fluctuation), speed cap, positions advance, payload radius follows the
     optional transform, collisions checked after every sub-step (the first one ends the period);
  3. goal / time-limit checks, the team reward, cordon breach accounting;
  4. optional team churn (training), LiDAR scans and observation history of active escorts;
  5. with auto-reset, a finished env records its episode and starts its next one in place.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba as nb
import numpy as np

from .config import SimConfig
from .geometry import clip_speed, min_image, wrap_coord
from .lidar import scan_into
from .rng import _GOLDEN, _M2, _mix, normal, uniform
from .social_force import grid_dims, obstacle_accel_into

# Outcome codes (kept in sync with escort_sim.metrics.Outcome).
RUNNING, GOAL, PAYLOAD_OBSTACLE, PAYLOAD_ESCORT, ESCORT_OBSTACLE, TIMEOUT = 0, 1, 2, 3, 4, 5

_SPAWN_TRIES = 2000


class KernelParams(NamedTuple):
    """Scalars of the config in the form the kernels take (built by :func:`params_from_config`)."""

    world: float
    dt: float
    substeps: int
    payload_radius: float
    payload_speed: float
    goal_distance: float
    steps_to_goal: int
    payload_force: bool
    transform: bool
    transform_freq: float
    transform_max_radius: float
    obstacle_radius: float
    obstacle_max_speed: float
    v0_mean: float
    v0_std: float
    tau: float
    V0: float
    sigma: float
    dt_e: float
    cutoff: float
    cos_phi: float
    out_weight: float
    fluct_std: float
    spawn_min_payload: float
    escort_radius: float
    escort_max_speed: float
    spawn_min: float
    spawn_max: float
    team_count: int
    team_min: int
    churn_prob: float
    n_beams: int
    max_range: float
    r_step: float
    r_goal: float
    r_collision: float
    cordon_coef: float
    cordon_radius: float
    max_steps: int
    n_cells: int


def params_from_config(cfg: SimConfig) -> KernelParams:
    w, p, o, e, l, r = cfg.world, cfg.payload, cfg.obstacles, cfg.escorts, cfg.lidar, cfg.reward
    return KernelParams(
        float(w.size), float(w.dt), int(w.substeps),
        float(p.radius), float(p.speed), float(p.goal_distance), int(cfg.steps_to_goal),
        bool(p.social_force), bool(p.transform), float(p.transform_freq), float(p.transform_max_radius),
        float(o.radius), float(o.max_speed), float(o.desired_speed), float(o.desired_speed_std),
        float(o.relaxation_time), float(o.potential_strength), float(o.potential_range),
        float(o.ellipse_step_time), float(o.cutoff), math.cos(math.radians(o.vision_angle_deg / 2.0)),
        float(o.out_of_view_weight), float(o.fluctuation_std), float(o.spawn_min_payload_distance),
        float(e.radius), float(e.max_speed), float(e.spawn_min_distance), float(e.spawn_max_distance),
        int(e.count), int(e.count_min), float(e.churn_prob),
        int(l.n_beams), float(l.max_range),
        float(r.step), float(r.goal), float(r.collision), float(r.cordon_coef), float(r.cordon_radius),
        int(cfg.episode.max_steps), int(grid_dims(float(w.size), float(o.cutoff))),
    )


# --------------------------------------------------------------------------- small helpers

@nb.njit(cache=True, inline="always")
def episode_seed(seed, episode):
    """numba twin of ``escort_sim.rng.episode_state`` (tested equal)."""
    z = _mix(np.uint64(seed) * _GOLDEN + np.uint64(0x632BE59BD9B4E019))
    return _mix(z ^ (np.uint64(episode) * _M2 + _GOLDEN))


@nb.njit(cache=True, inline="always")
def payload_radius_at(t, P):
    """Radius at time t: constant, or a triangle wave radius <-> max with ramps of 1/f seconds."""
    if not P.transform:
        return P.payload_radius
    x = (t * P.transform_freq) % 2.0
    frac = x if x <= 1.0 else 2.0 - x
    return P.payload_radius + (P.transform_max_radius - P.payload_radius) * frac


@nb.njit(cache=True, inline="always")
def _dist2(ax, ay, bx, by, world):
    dx = min_image(ax - bx, world)
    dy = min_image(ay - by, world)
    return dx * dx + dy * dy


@nb.njit(cache=True)
def _escort_spot_free(b, slot, x, y, escort_pos, active, obstacle_pos, P):
    """True if an escort at (x, y) overlaps no other active escort and no obstacle."""
    de = 2.0 * P.escort_radius
    for k in range(escort_pos.shape[1]):
        if k != slot and active[b, k]:
            if _dist2(x, y, escort_pos[b, k, 0], escort_pos[b, k, 1], P.world) < de * de:
                return False
    do = P.escort_radius + P.obstacle_radius
    for j in range(obstacle_pos.shape[1]):
        if _dist2(x, y, obstacle_pos[b, j, 0], obstacle_pos[b, j, 1], P.world) < do * do:
            return False
    return True


@nb.njit(cache=True)
def spawn_escort(b, slot, payload_pos, escort_pos, escort_vel, active, obstacle_pos, rng, P):
    """Place escort ``slot`` of env ``b`` 2.5-3.5 m from the payload (uniform over the annulus),
    overlap-free with escorts and obstacles; marks it active. Returns False only if no free spot
    was found (then it is placed at the best of the tried spots and still activated)."""
    r1, r2 = P.spawn_min, P.spawn_max
    best_x, best_y, best_clear = 0.0, 0.0, -1.0
    for _ in range(_SPAWN_TRIES):
        rad = math.sqrt(r1 * r1 + (r2 * r2 - r1 * r1) * uniform(rng, b))
        ang = 2.0 * math.pi * uniform(rng, b)
        x = wrap_coord(payload_pos[b, 0] + rad * math.cos(ang), P.world)
        y = wrap_coord(payload_pos[b, 1] + rad * math.sin(ang), P.world)
        if _escort_spot_free(b, slot, x, y, escort_pos, active, obstacle_pos, P):
            escort_pos[b, slot, 0] = x
            escort_pos[b, slot, 1] = y
            escort_vel[b, slot, 0] = 0.0
            escort_vel[b, slot, 1] = 0.0
            active[b, slot] = True
            return True
        # keep the least-bad spot in case the annulus is crowded
        clear = 1e9
        for k in range(escort_pos.shape[1]):
            if k != slot and active[b, k]:
                clear = min(clear, _dist2(x, y, escort_pos[b, k, 0], escort_pos[b, k, 1], P.world))
        for j in range(obstacle_pos.shape[1]):
            clear = min(clear, _dist2(x, y, obstacle_pos[b, j, 0], obstacle_pos[b, j, 1], P.world))
        if clear > best_clear:
            best_clear, best_x, best_y = clear, x, y
    escort_pos[b, slot, 0] = best_x
    escort_pos[b, slot, 1] = best_y
    escort_vel[b, slot, 0] = 0.0
    escort_vel[b, slot, 1] = 0.0
    active[b, slot] = True
    return False


@nb.njit(cache=True)
def _reset_one(b, team, seed, episode_ids, S, P):
    """Start episode ``episode_ids[b]`` in env b; ``team[b]`` (E,) marks the slots to spawn
    (ignored when P.team_min > 0: then slots 0..K-1 with K drawn uniformly)."""
    (payload_pos, payload_start, payload_dir, payload_r, goal, escort_pos, escort_vel, active,
     obstacle_pos, obstacle_vel, obstacle_dir, obstacle_v0, step, breach, outcome, ret, rng,
     obs, scans, fresh) = S
    E = escort_pos.shape[1]
    N = obstacle_pos.shape[1]
    rng[b] = episode_seed(seed, episode_ids[b])
    # payload and goal (exactly goal_distance away in a uniform direction)
    px = P.world * uniform(rng, b)
    py = P.world * uniform(rng, b)
    ang = 2.0 * math.pi * uniform(rng, b)
    payload_pos[b, 0] = px
    payload_pos[b, 1] = py
    payload_start[b, 0] = px
    payload_start[b, 1] = py
    payload_dir[b, 0] = math.cos(ang)
    payload_dir[b, 1] = math.sin(ang)
    payload_r[b] = payload_radius_at(0.0, P)
    goal[b, 0] = wrap_coord(px + P.goal_distance * math.cos(ang), P.world)
    goal[b, 1] = wrap_coord(py + P.goal_distance * math.sin(ang), P.world)
    # obstacles: uniform, >= spawn_min_payload from the payload centre, no mutual overlap
    dmin_p = P.spawn_min_payload
    dmin_o = 2.0 * P.obstacle_radius
    for j in range(N):
        x = 0.0
        y = 0.0
        for _ in range(100 * _SPAWN_TRIES):
            x = P.world * uniform(rng, b)
            y = P.world * uniform(rng, b)
            if _dist2(x, y, px, py, P.world) < dmin_p * dmin_p:
                continue
            ok = True
            for i in range(j):
                if _dist2(x, y, obstacle_pos[b, i, 0], obstacle_pos[b, i, 1], P.world) < dmin_o * dmin_o:
                    ok = False
                    break
            if ok:
                break
        obstacle_pos[b, j, 0] = x
        obstacle_pos[b, j, 1] = y
        a = 2.0 * math.pi * uniform(rng, b)
        obstacle_dir[b, j, 0] = math.cos(a)
        obstacle_dir[b, j, 1] = math.sin(a)
        v0 = P.v0_mean
        if P.v0_std > 0.0:
            v0 = min(max(P.v0_mean + P.v0_std * normal(rng, b), 0.0), P.obstacle_max_speed)
        obstacle_v0[b, j] = v0
        # start at the desired velocity so the crowd is in its steady regime from step 0
        obstacle_vel[b, j, 0] = v0 * obstacle_dir[b, j, 0]
        obstacle_vel[b, j, 1] = v0 * obstacle_dir[b, j, 1]
    # escorts
    for k in range(E):
        if active[b, k]:
            clear_slot(b, k, S)
    if P.team_min > 0:
        n = P.team_min + int(uniform(rng, b) * (P.team_count - P.team_min + 1))
        n = min(n, P.team_count)
        for k in range(E):
            if k < n:
                spawn_escort(b, k, payload_pos, escort_pos, escort_vel, active, obstacle_pos, rng, P)
    else:
        for k in range(E):
            if team[b, k]:
                spawn_escort(b, k, payload_pos, escort_pos, escort_vel, active, obstacle_pos, rng, P)
    for k in range(E):
        fresh[b, k] = active[b, k]
    step[b] = 0
    breach[b] = 0
    outcome[b] = RUNNING
    ret[b] = 0.0


@nb.njit(cache=True)
def clear_slot(b, k, S):
    """Deactivate slot k of env b and blank its velocity, scans and observation history."""
    S[7][b, k] = False
    S[6][b, k, 0] = 0.0
    S[6][b, k, 1] = 0.0
    S[17][b, k, :, :] = 0.0
    S[18][b, k, :, :] = np.inf


# --------------------------------------------------------------------------- sensing

@nb.njit(cache=True)
def scan_escort(b, k, S, P, valid_e, radii_e, radii_p, valid_p, radii_o, valid_o):
    """LiDAR triple of escort k of env b into ``scans[b, k]`` (ranges in metres)."""
    payload_pos = S[0]
    escort_pos, active, obstacle_pos = S[5], S[7], S[8]
    scans = S[18]
    ox = escort_pos[b, k, 0]
    oy = escort_pos[b, k, 1]
    for i in range(escort_pos.shape[1]):
        valid_e[i] = active[b, i] and i != k
    scan_into(ox, oy, escort_pos[b], radii_e, valid_e, P.n_beams, P.max_range, P.world, scans[b, k, 0])
    radii_p[0] = S[3][b]
    scan_into(ox, oy, payload_pos[b:b + 1], radii_p, valid_p, P.n_beams, P.max_range, P.world, scans[b, k, 1])
    scan_into(ox, oy, obstacle_pos[b], radii_o, valid_o, P.n_beams, P.max_range, P.world, scans[b, k, 2])


@nb.njit(cache=True)
def observe_escort(b, k, S, P):
    """Normalise scans[b, k] into the newest history row of obs[b, k] (all rows if fresh);
    the numba twin of ``escort_sim.observation`` (tested equal)."""
    obs, scans, fresh = S[17], S[18], S[19]
    H = obs.shape[2]
    R = P.n_beams
    inv = np.float32(1.0 / P.max_range)
    if not fresh[b, k]:
        for h in range(H - 1):
            obs[b, k, h, :] = obs[b, k, h + 1, :]
    for c in range(3):
        for i in range(R):
            v = scans[b, k, c, i] * inv
            if not (v <= 1.0):  # inf, NaN or beyond range
                v = 1.0
            elif v < 0.0:
                v = 0.0
            obs[b, k, H - 1, c * R + i] = v
    if fresh[b, k]:
        for h in range(H - 1):
            obs[b, k, h, :] = obs[b, k, H - 1, :]
        fresh[b, k] = False


@nb.njit(cache=True)
def _scan_scratch(S, P):
    """Per-env scratch for scan_escort: masks and radii of the three channels."""
    E = S[5].shape[1]
    N = S[8].shape[1]
    return (np.empty(E, np.bool_), np.full(E, P.escort_radius, np.float32), np.empty(1, np.float32),
            np.ones(1, np.bool_), np.full(N, P.obstacle_radius, np.float32), np.ones(N, np.bool_))


@nb.njit(cache=True)
def sense_env(b, S, P):
    """Scans and observations of every active escort of env b (inactive slots are cleared
    when they become inactive, not here)."""
    active = S[7]
    valid_e, radii_e, radii_p, valid_p, radii_o, valid_o = _scan_scratch(S, P)
    for k in range(active.shape[1]):
        if active[b, k]:
            scan_escort(b, k, S, P, valid_e, radii_e, radii_p, valid_p, radii_o, valid_o)
            observe_escort(b, k, S, P)


# --------------------------------------------------------------------------- physics

@nb.njit(cache=True)
def _collision(b, S, P, pr):
    """First collision kind in env b with payload radius pr (payload-obstacle checked first)."""
    payload_pos, escort_pos, active, obstacle_pos = S[0], S[5], S[7], S[8]
    px, py = payload_pos[b, 0], payload_pos[b, 1]
    N = obstacle_pos.shape[1]
    E = escort_pos.shape[1]
    d = pr + P.obstacle_radius
    for j in range(N):
        if _dist2(px, py, obstacle_pos[b, j, 0], obstacle_pos[b, j, 1], P.world) < d * d:
            return PAYLOAD_OBSTACLE
    d = pr + P.escort_radius
    for k in range(E):
        if active[b, k] and _dist2(px, py, escort_pos[b, k, 0], escort_pos[b, k, 1], P.world) < d * d:
            return PAYLOAD_ESCORT
    d = P.escort_radius + P.obstacle_radius
    for k in range(E):
        if active[b, k]:
            ex, ey = escort_pos[b, k, 0], escort_pos[b, k, 1]
            for j in range(N):
                if _dist2(ex, ey, obstacle_pos[b, j, 0], obstacle_pos[b, j, 1], P.world) < d * d:
                    return ESCORT_OBSTACLE
    return RUNNING


@nb.njit(cache=True)
def physics_period(b, actions, S, P, acc, src_pos, src_vel, src_valid, cell_head, cell_next):
    """Advance env b by one control period; returns the collision code (RUNNING if none)."""
    (payload_pos, payload_start, payload_dir, payload_r, goal, escort_pos, escort_vel, active,
     obstacle_pos, obstacle_vel, obstacle_dir, obstacle_v0, step, breach, outcome, ret, rng,
     obs, scans, fresh) = S
    E = escort_pos.shape[1]
    N = obstacle_pos.shape[1]
    h = P.dt / P.substeps
    sqrt_h = math.sqrt(h)
    vmax_e = P.escort_max_speed
    for k in range(E):
        if active[b, k]:
            vx = np.float64(actions[b, k, 0])  # float64: see clip_speed
            vy = np.float64(actions[b, k, 1])
            vx, vy = clip_speed(vx, vy, vmax_e)
            escort_vel[b, k, 0] = vx
            escort_vel[b, k, 1] = vy
        else:
            escort_vel[b, k, 0] = 0.0
            escort_vel[b, k, 1] = 0.0
    pvx = P.payload_speed * payload_dir[b, 0]
    pvy = P.payload_speed * payload_dir[b, 1]
    # repulsion sources: escorts (+ payload when it exerts a social force)
    for k in range(E):
        src_valid[k] = active[b, k]
        src_vel[k, 0] = escort_vel[b, k, 0]
        src_vel[k, 1] = escort_vel[b, k, 1]
    src_valid[E] = P.payload_force
    src_vel[E, 0] = pvx
    src_vel[E, 1] = pvy
    for s in range(P.substeps):
        for k in range(E):
            src_pos[k, 0] = escort_pos[b, k, 0]
            src_pos[k, 1] = escort_pos[b, k, 1]
        src_pos[E, 0] = payload_pos[b, 0]
        src_pos[E, 1] = payload_pos[b, 1]
        if N > 0:
            obstacle_accel_into(obstacle_pos[b], obstacle_vel[b], obstacle_dir[b], obstacle_v0[b],
                                src_pos, src_vel, src_valid, P.tau, P.V0, P.sigma, P.dt_e, P.cutoff,
                                P.cos_phi, P.out_weight, P.world, cell_head, cell_next, acc)
        for j in range(N):
            wx = obstacle_vel[b, j, 0] + h * acc[j, 0]
            wy = obstacle_vel[b, j, 1] + h * acc[j, 1]
            if P.fluct_std > 0.0:  # Euler-Maruyama: std of the velocity kick is sigma sqrt(h)
                wx += P.fluct_std * sqrt_h * normal(rng, b)
                wy += P.fluct_std * sqrt_h * normal(rng, b)
            wx, wy = clip_speed(wx, wy, P.obstacle_max_speed)
            obstacle_vel[b, j, 0] = wx
            obstacle_vel[b, j, 1] = wy
            obstacle_pos[b, j, 0] = wrap_coord(obstacle_pos[b, j, 0] + h * wx, P.world)
            obstacle_pos[b, j, 1] = wrap_coord(obstacle_pos[b, j, 1] + h * wy, P.world)
        for k in range(E):
            if active[b, k]:
                escort_pos[b, k, 0] = wrap_coord(escort_pos[b, k, 0] + h * escort_vel[b, k, 0], P.world)
                escort_pos[b, k, 1] = wrap_coord(escort_pos[b, k, 1] + h * escort_vel[b, k, 1], P.world)
        # the payload's position is exact in time (no drift): start + speed * t * dir
        t = (step[b] * P.substeps + s + 1) * h
        dist = min(P.payload_speed * t, P.goal_distance)
        payload_pos[b, 0] = wrap_coord(payload_start[b, 0] + dist * payload_dir[b, 0], P.world)
        payload_pos[b, 1] = wrap_coord(payload_start[b, 1] + dist * payload_dir[b, 1], P.world)
        payload_r[b] = payload_radius_at(t, P)
        c = _collision(b, S, P, payload_r[b])
        if c != RUNNING:
            return c
    return RUNNING


@nb.njit(cache=True)
def cordon_penalty(b, S, P):
    """(sum over obstacles with d < S of (1 - d / S), any obstacle inside) for env b."""
    payload_pos, obstacle_pos = S[0], S[8]
    px, py = payload_pos[b, 0], payload_pos[b, 1]
    R = P.cordon_radius
    total = 0.0
    inside = False
    for j in range(obstacle_pos.shape[1]):
        d2 = _dist2(px, py, obstacle_pos[b, j, 0], obstacle_pos[b, j, 1], P.world)
        if d2 < R * R:
            total += 1.0 - math.sqrt(d2) / R
            inside = True
    return total, inside


@nb.njit(cache=True)
def _churn(b, S, P, left, final_obs):
    """Training-time team change after sensing: with probability churn_prob one escort leaves
    (its last observation goes to ``final_obs`` for bootstrapping) or one joins (it is sensed
    now; the others see it from the next step)."""
    payload_pos, escort_pos, escort_vel, active, obstacle_pos, rng = S[0], S[5], S[6], S[7], S[8], S[16]
    obs, fresh = S[17], S[19]
    E = escort_pos.shape[1]
    if P.churn_prob <= 0.0 or P.team_min <= 0 or uniform(rng, b) >= P.churn_prob:
        return
    n = 0
    for k in range(E):
        if active[b, k]:
            n += 1
    cap = min(P.team_count, E)
    leave = n >= cap or (n > P.team_min and uniform(rng, b) < 0.5)
    if leave and n > P.team_min and n > 0:
        pick = int(uniform(rng, b) * n)
        for k in range(E):
            if active[b, k]:
                if pick == 0:
                    left[b, k] = True
                    final_obs[b, k] = obs[b, k]
                    clear_slot(b, k, S)
                    break
                pick -= 1
    elif n < cap:
        for k in range(E):
            if not active[b, k] and not left[b, k]:
                spawn_escort(b, k, payload_pos, escort_pos, escort_vel, active, obstacle_pos, rng, P)
                fresh[b, k] = True
                sense_one(b, k, S, P)
                break


@nb.njit(cache=True, parallel=True)
def step_kernel(actions, running, auto_reset, seed, episode_ids, num_episodes, team, respawn_team,
                S, P, reward, terminated, truncated, done, idle,
                final_obs, final_active, left, ep_outcome, ep_length, ep_breach, ep_return, ep_escorts):
    """One control period for every env with ``running[b]``; see the module docstring.

    actions (B,E,2) float32 (already finite); outputs are (B,) per-env arrays; ``final_obs``
    (B,E,H,C) receives the last observation of envs that finished; ``left`` (B,E) marks escorts
    that left this step (their final observation is in ``final_obs`` too).
    """
    B = actions.shape[0]
    E = actions.shape[1]
    N = S[8].shape[1]
    obs = S[17]
    active = S[7]
    for b in nb.prange(B):
        reward[b] = 0.0
        terminated[b] = False
        truncated[b] = False
        done[b] = False
        for k in range(E):
            left[b, k] = False
        if not running[b]:
            continue
        acc = np.zeros((N, 2), np.float32)
        src_pos = np.zeros((E + 1, 2), np.float32)
        src_vel = np.zeros((E + 1, 2), np.float32)
        src_valid = np.zeros(E + 1, np.bool_)
        cell_head = np.empty(P.n_cells * P.n_cells, np.int32)
        cell_next = np.empty(max(N, 1), np.int32)
        code = physics_period(b, actions, S, P, acc, src_pos, src_vel, src_valid, cell_head, cell_next)
        step = S[12]
        step[b] += 1
        r = P.r_step
        pen, inside = cordon_penalty(b, S, P)
        r -= P.cordon_coef * pen
        if inside:
            S[13][b] += 1
        if code != RUNNING:
            r += P.r_collision
            terminated[b] = True
        elif step[b] >= P.steps_to_goal:
            code = GOAL
            r += P.r_goal
            terminated[b] = True
        elif step[b] >= P.max_steps:
            code = TIMEOUT
            truncated[b] = True
        S[14][b] = code
        S[15][b] += r
        reward[b] = r
        sense_env(b, S, P)
        if code == RUNNING:
            _churn(b, S, P, left, final_obs)
            continue
        # episode finished
        done[b] = True
        n_active = 0
        for k in range(E):
            final_active[b, k] = active[b, k]
            if active[b, k]:
                n_active += 1
        final_obs[b] = obs[b]
        ep_outcome[b] = code
        ep_length[b] = step[b]
        ep_breach[b] = S[13][b]  # steps with a breach; the shell turns it into a percentage
        ep_return[b] = S[15][b]
        ep_escorts[b] = n_active
        if auto_reset:
            nxt = episode_ids[b] + B
            if num_episodes >= 0 and nxt >= num_episodes:
                idle[b] = True
                continue
            episode_ids[b] = nxt
            # respawn_team: the slots active at the end come back (ROS sim / manual teams)
            _reset_one(b, final_active if respawn_team else team, seed, episode_ids, S, P)
            sense_env(b, S, P)


@nb.njit(cache=True, parallel=True)
def reset_kernel(mask, team, seed, episode_ids, S, P):
    """Reset every env with ``mask[b]`` to the start of episode ``episode_ids[b]``."""
    for b in nb.prange(mask.shape[0]):
        if mask[b]:
            _reset_one(b, team, seed, episode_ids, S, P)
            sense_env(b, S, P)


@nb.njit(cache=True)
def sense_one(b, k, S, P):
    """Scan and observe one escort (after it joined between steps); others see it next step."""
    valid_e, radii_e, radii_p, valid_p, radii_o, valid_o = _scan_scratch(S, P)
    scan_escort(b, k, S, P, valid_e, radii_e, radii_p, valid_p, radii_o, valid_o)
    observe_escort(b, k, S, P)
