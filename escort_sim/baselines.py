"""Baseline controllers with the interface a trained policy has: ``(obs, env) -> actions``.

``none``: no escorts at all (the payload alone). ``static``: the K active escorts hold slots
evenly spaced on a circle around the payload, driven there from ground truth.

Static tracking law (per escort, in the payload's frame, polar coordinates):
  slots at angles theta_p + 2*pi*j/K (theta_p = the payload's heading, slot 0 in front);
  escorts are matched to slots by angular order with the cyclic shift that minimises the
  squared angular displacement, so escorts never cross each other or the payload;
  v = v_payload + g * (R - rho) * e_rho + g * R * wrap(phi_slot - phi) * e_phi,
  norm clipped to escorts.max_speed, with gain g = 2 /s (time constant 0.5 s).
Moving along the circle instead of straight to the slot keeps an escort ~R from the
payload's centre, so it never cuts through the payload.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from .geometry import clip_speed, min_image, min_image_delta


@dataclass(frozen=True)
class StaticFormationConfig:
    radius: float = 3.0
    """Formation circle radius around the payload centre, m."""
    gain: float = 2.0
    """Proportional gain g of the tracking law, 1/s."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.radius) and self.radius > 0):
            raise ValueError(f"static formation radius={self.radius!r} is invalid: expected a number > 0")
        if not (math.isfinite(self.gain) and self.gain > 0):
            raise ValueError(f"static formation gain={self.gain!r} is invalid: expected a number > 0")


@nb.njit(cache=True, inline="always")
def _wrap_angle(a):
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@nb.njit(cache=True, inline="always")
def _polar_from(x, y, px, py, world):
    """(dx, dy, rho, unit radial x, y) of the point (x, y) seen from (px, py), nearest image; the
    radial unit is +x at the centre itself."""
    dx = min_image(x - px, world)
    dy = min_image(y - py, world)
    rho = math.sqrt(dx * dx + dy * dy)
    if rho > 1e-9:
        return dx, dy, rho, dx / rho, dy / rho
    return dx, dy, rho, 1.0, 0.0


@nb.njit(cache=True)
def _static_one(b, payload_pos, payload_vel, escort_pos, active, radius, gain, max_speed, world, out):
    E = escort_pos.shape[1]
    idx = np.empty(E, np.int64)
    ang = np.empty(E, np.float64)
    K = 0
    px, py = payload_pos[b, 0], payload_pos[b, 1]
    for k in range(E):
        out[b, k, 0] = 0.0
        out[b, k, 1] = 0.0
        if active[b, k]:
            dx = min_image(escort_pos[b, k, 0] - px, world)
            dy = min_image(escort_pos[b, k, 1] - py, world)
            idx[K] = k
            ang[K] = math.atan2(dy, dx)
            K += 1
    if K == 0:
        return
    vx_p, vy_p = payload_vel[b, 0], payload_vel[b, 1]
    heading = math.atan2(vy_p, vx_p) if (vx_p != 0.0 or vy_p != 0.0) else 0.0
    # sort active escorts by angle (insertion sort: K is small)
    for i in range(1, K):
        a, j0 = ang[i], idx[i]
        j = i - 1
        while j >= 0 and ang[j] > a:
            ang[j + 1] = ang[j]
            idx[j + 1] = idx[j]
            j -= 1
        ang[j + 1] = a
        idx[j + 1] = j0
    # slots sorted by angle in (-pi, pi]
    slots = np.empty(K, np.float64)
    for j in range(K):
        slots[j] = _wrap_angle(heading + 2.0 * math.pi * j / K)
    slots.sort()
    best_m, best_cost = 0, 1e300
    for m in range(K):
        cost = 0.0
        for i in range(K):
            d = _wrap_angle(slots[(i + m) % K] - ang[i])
            cost += d * d
        if cost < best_cost:
            best_cost, best_m = cost, m
    for i in range(K):
        k = idx[i]
        dx, dy, rho, erx, ery = _polar_from(escort_pos[b, k, 0], escort_pos[b, k, 1], px, py, world)
        dphi = _wrap_angle(slots[(i + best_m) % K] - ang[i])
        vx = vx_p + gain * (radius - rho) * erx + gain * radius * dphi * (-ery)
        vy = vy_p + gain * (radius - rho) * ery + gain * radius * dphi * erx
        vx, vy = clip_speed(vx, vy, max_speed)
        out[b, k, 0] = vx
        out[b, k, 1] = vy


@nb.njit(cache=True, parallel=True)
def static_formation_kernel(payload_pos, payload_vel, escort_pos, active, radius, gain, max_speed, world, out):
    """Static formation actions for every env: out (B, E, 2)."""
    for b in nb.prange(escort_pos.shape[0]):
        _static_one(b, payload_pos, payload_vel, escort_pos, active, radius, gain, max_speed, world, out)


class StaticFormation:
    """The ``static`` baseline: K escorts hold evenly spaced slots on a circle (ground truth)."""

    name = "static"

    def __init__(self, cfg: StaticFormationConfig = StaticFormationConfig()) -> None:
        self.cfg = cfg

    def __call__(self, obs: np.ndarray, env) -> np.ndarray:
        st = env.state
        out = np.zeros((env.num_envs, env.max_escorts, 2), np.float32)
        static_formation_kernel(st.payload_pos, env.payload_vel, st.escort_pos, st.active,
                                float(self.cfg.radius), float(self.cfg.gain),
                                float(env.cfg.escorts.max_speed), float(env.cfg.world.size), out)
        return out


class NoEscorts:
    """The ``none`` baseline: there are no escorts (use with escorts.count = 0)."""

    name = "none"

    def __call__(self, obs: np.ndarray, env) -> np.ndarray:
        return np.zeros((env.num_envs, env.max_escorts, 2), np.float32)


class GoalSeeker:
    """A payload that drives straight at its goal at (nearly) ``payload.speed`` (ground truth; for
    ``payload.control = "policy"``, where the single agent is the payload). It is the payload-alone
    DRL policy's DAgger teacher: the same straight line as the ``none`` baseline, so distillation
    starts PPO from driving straight instead of from noise."""

    name = "goal"
    reach = 0.98
    """Largest velocity *component* commanded, as a fraction of ``payload.speed``. The policy's
    mean is ``speed * tanh(.)`` per component, so a label of (speed, 0) would need tanh = 1; the
    teacher commands ``reach * speed / max(|u_x|, |u_y|)`` along the goal direction ``u`` instead,
    which the env's norm clip turns into the exact direction at >= 98% of full speed (full
    speed off the axes)."""

    def __call__(self, obs: np.ndarray, env) -> np.ndarray:
        st = env.state
        if not env.payload_agent:
            raise ValueError("the goal teacher drives the payload: it needs payload.control = 'policy'")
        d = min_image_delta(st.goal - st.payload_pos, float(env.cfg.world.size))
        big = np.abs(d).max(axis=1, keepdims=True)
        scale = np.divide(np.float32(self.reach * env.cfg.payload.speed), big, out=np.zeros_like(big), where=big > 0)
        out = np.zeros((env.num_envs, env.max_escorts, 2), np.float32)
        out[:, 0] = d * scale
        return out


def static_formation_reference(payload_pos, payload_vel, escort_pos, active, *, radius, gain, max_speed,
                               world) -> np.ndarray:
    """Plain numpy/Python twin of the static kernel for one env: (E, 2) actions (float64)."""
    E = escort_pos.shape[0]
    out = np.zeros((E, 2))
    ks = [k for k in range(E) if active[k]]
    if not ks:
        return out
    d = {k: min_image_delta(np.asarray(escort_pos[k], np.float64) - payload_pos, world) for k in ks}
    ang = {k: math.atan2(d[k][1], d[k][0]) for k in ks}
    order = sorted(ks, key=lambda k: ang[k])
    K = len(order)
    heading = math.atan2(payload_vel[1], payload_vel[0]) if np.any(payload_vel != 0) else 0.0
    wrap = lambda a: (a + math.pi) % (2 * math.pi) - math.pi  # noqa: E731
    slots = sorted(wrap(heading + 2 * math.pi * j / K) for j in range(K))
    costs = [sum(wrap(slots[(i + m) % K] - ang[order[i]]) ** 2 for i in range(K)) for m in range(K)]
    m = int(np.argmin(costs))
    for i, k in enumerate(order):
        rho = float(np.hypot(*d[k]))
        er = d[k] / rho
        ephi = np.array([-er[1], er[0]])
        v = payload_vel + gain * (radius - rho) * er + gain * radius * wrap(slots[(i + m) % K] - ang[k]) * ephi
        sp = float(np.hypot(*v))
        out[k] = v * (max_speed / sp) if sp > max_speed else v
    return out


# --------------------------------------------------------------------------- privileged interceptor

@dataclass(frozen=True)
class InterceptorConfig:
    """A privileged (ground-truth) controller that blocks obstacles on a collision course;
    escorts without a threat spread on a ring around the payload (no heading-locked slots).

    It is a stronger baseline than ``static`` and the teacher that training distils into the
    LiDAR-only policy before PPO fine-tuning (docs/training.md)."""

    horizon: float = 6.0
    """Look-ahead for closest-approach prediction, s."""
    watch_radius: float = 9.0
    """Obstacles farther than this from the payload are ignored, m."""
    threat_margin: float = 2.5
    """An obstacle is a threat if its predicted miss distance < payload + obstacle radius + this."""
    block_distance: float = 1.6
    """The escort holds this far from the obstacle's centre, on its side toward the payload, m."""
    gain: float = 2.5
    """Proportional gain toward the target point, 1/s."""
    avoid_obstacle: float = 1.4
    """Escorts are pushed away from obstacles closer than this (centre distance), m."""
    avoid_payload: float = 2.7
    """... and from the payload centre when closer than payload radius + this - 1.5, m."""
    formation_radius: float = 3.0


@nb.njit(cache=True)
def _ring_spread_one(b, payload_pos, payload_vel, escort_pos, active, radius, gain, world, out):
    """Ring law: hold radius R around the payload and push away (tangentially) from the other
    escorts within LiDAR range, weighted by 1 - |angle gap| / pi; evenly spaced is the
    equilibrium, and nothing depends on the payload's heading."""
    E = escort_pos.shape[1]
    px, py = payload_pos[b, 0], payload_pos[b, 1]
    for k in range(E):
        out[b, k, 0] = 0.0
        out[b, k, 1] = 0.0
        if not active[b, k]:
            continue
        dx, dy, rho, erx, ery = _polar_from(escort_pos[b, k, 0], escort_pos[b, k, 1], px, py, world)
        phi = math.atan2(dy, dx)
        tang = 0.0
        for j in range(E):
            if j == k or not active[b, j]:
                continue
            ex = min_image(escort_pos[b, j, 0] - escort_pos[b, k, 0], world)
            ey = min_image(escort_pos[b, j, 1] - escort_pos[b, k, 1], world)
            if ex * ex + ey * ey > 64.0:  # beyond LiDAR range
                continue
            qx = min_image(escort_pos[b, j, 0] - px, world)
            qy = min_image(escort_pos[b, j, 1] - py, world)
            gap = _wrap_angle(phi - math.atan2(qy, qx))
            w = 1.0 - abs(gap) / math.pi
            tang += w if gap >= 0.0 else -w
        vx = payload_vel[b, 0] + gain * (radius - rho) * erx + gain * radius * tang * (-ery)
        vy = payload_vel[b, 1] + gain * (radius - rho) * ery + gain * radius * tang * erx
        out[b, k, 0] = vx
        out[b, k, 1] = vy


@nb.njit(cache=True)
def _interceptor_one(b, payload_pos, payload_vel, payload_r, escort_pos, active, obstacle_pos, obstacle_vel,
                     P, max_speed, world, out):
    (horizon, watch, margin, block, gain, avoid_o, avoid_p, form_r) = P
    E = escort_pos.shape[1]
    N = obstacle_pos.shape[1]
    px, py = payload_pos[b, 0], payload_pos[b, 1]
    vpx, vpy = payload_vel[b, 0], payload_vel[b, 1]
    # default: spread evenly on a ring around the payload, using only what an escort's own LiDAR
    # shows (payload and nearby escorts), so that a LiDAR-only student can imitate it
    _ring_spread_one(b, payload_pos, payload_vel, escort_pos, active, form_r, 2.0, world, out)
    # threats sorted by time of closest approach
    tt = np.empty(N, np.float64)
    ti = np.empty(N, np.int64)
    nt = 0
    R = payload_r[b] + 0.5 + margin
    for j in range(N):
        dx = min_image(obstacle_pos[b, j, 0] - px, world)
        dy = min_image(obstacle_pos[b, j, 1] - py, world)
        if dx * dx + dy * dy > watch * watch:
            continue
        ux = obstacle_vel[b, j, 0] - vpx
        uy = obstacle_vel[b, j, 1] - vpy
        uu = ux * ux + uy * uy
        t = 0.0 if uu < 1e-9 else min(max(-(dx * ux + dy * uy) / uu, 0.0), horizon)
        mx, my = dx + ux * t, dy + uy * t
        if mx * mx + my * my < R * R:
            tt[nt] = t
            ti[nt] = j
            nt += 1
    order = np.argsort(tt[:nt])
    used = np.zeros(E, np.bool_)
    for q in range(nt):
        j = ti[order[q]]
        ox, oy = obstacle_pos[b, j, 0], obstacle_pos[b, j, 1]
        dx = min_image(px - ox, world)
        dy = min_image(py - oy, world)
        d = math.sqrt(dx * dx + dy * dy) + 1e-9
        tx, ty = ox + block * dx / d, oy + block * dy / d  # between the obstacle and the payload
        # never aim inside the payload's keep-out disc: project the target out along payload->obstacle
        keep = payload_r[b] + 0.5 + 0.6
        qx = min_image(tx - px, world)
        qy = min_image(ty - py, world)
        qd = math.sqrt(qx * qx + qy * qy)
        if qd < keep:
            tx, ty = px - keep * dx / d, py - keep * dy / d
        best, bk = 1e18, -1
        for k in range(E):
            if active[b, k] and not used[k]:
                ex = min_image(escort_pos[b, k, 0] - tx, world)
                ey = min_image(escort_pos[b, k, 1] - ty, world)
                c = ex * ex + ey * ey
                if c < best:
                    best, bk = c, k
        if bk < 0:
            break
        used[bk] = True
        ex = min_image(tx - escort_pos[b, bk, 0], world)
        ey = min_image(ty - escort_pos[b, bk, 1], world)
        out[b, bk, 0] = obstacle_vel[b, j, 0] + gain * ex
        out[b, bk, 1] = obstacle_vel[b, j, 1] + gain * ey
    # safety filter for every escort: cap the nominal command, then remove velocity components
    # toward anything inside its keep-out distance and push outward
    for k in range(E):
        if not active[b, k]:
            continue
        vx, vy = out[b, k, 0], out[b, k, 1]
        vx, vy = clip_speed(vx, vy, max_speed)
        ex, ey = escort_pos[b, k, 0], escort_pos[b, k, 1]
        for j in range(N + 1):
            if j < N:
                dx = min_image(ex - obstacle_pos[b, j, 0], world)
                dy = min_image(ey - obstacle_pos[b, j, 1], world)
                lim, contact = avoid_o, 1.0
                rvx, rvy = obstacle_vel[b, j, 0], obstacle_vel[b, j, 1]
            else:
                dx = min_image(ex - px, world)
                dy = min_image(ey - py, world)
                contact = payload_r[b] + 0.5
                lim = contact + avoid_p - 2.0
                rvx, rvy = vpx, vpy
            d2 = dx * dx + dy * dy
            if d2 >= lim * lim:
                continue
            d = math.sqrt(d2) + 1e-9
            nx, ny = dx / d, dy / d  # outward normal
            # relative velocity along the normal must not be negative (no closing in)
            closing = (vx - rvx) * nx + (vy - rvy) * ny
            if closing < 0.0:
                vx -= closing * nx
                vy -= closing * ny
            push = max_speed * (lim - d) / max(lim - contact, 1e-3)
            vx += push * nx
            vy += push * ny
        vx, vy = clip_speed(vx, vy, max_speed)
        out[b, k, 0] = vx
        out[b, k, 1] = vy


@nb.njit(cache=True, parallel=True)
def interceptor_kernel(payload_pos, payload_vel, payload_r, escort_pos, active, obstacle_pos, obstacle_vel, P,
                       max_speed, world, out):
    for b in nb.prange(escort_pos.shape[0]):
        _interceptor_one(b, payload_pos, payload_vel, payload_r, escort_pos, active, obstacle_pos, obstacle_vel,
                         P, max_speed, world, out)


class Interceptor:
    """The ``interceptor`` baseline (privileged): block the most urgent threats, else formation."""

    name = "interceptor"

    def __init__(self, cfg: InterceptorConfig = InterceptorConfig()) -> None:
        self.cfg = cfg
        c = cfg
        self._p = (float(c.horizon), float(c.watch_radius), float(c.threat_margin), float(c.block_distance),
                   float(c.gain), float(c.avoid_obstacle), float(c.avoid_payload), float(c.formation_radius))

    def __call__(self, obs: np.ndarray, env) -> np.ndarray:
        st = env.state
        out = np.zeros((env.num_envs, env.max_escorts, 2), np.float32)
        interceptor_kernel(st.payload_pos, env.payload_vel, st.payload_radius, st.escort_pos, st.active,
                           st.obstacle_pos, st.obstacle_vel, self._p, float(env.cfg.escorts.max_speed),
                           float(env.cfg.world.size), out)
        return out
