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

from .geometry import min_image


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
        dx = min_image(escort_pos[b, k, 0] - px, world)
        dy = min_image(escort_pos[b, k, 1] - py, world)
        rho = math.sqrt(dx * dx + dy * dy)
        if rho > 1e-9:
            erx, ery = dx / rho, dy / rho
        else:
            erx, ery = 1.0, 0.0
        dphi = _wrap_angle(slots[(i + best_m) % K] - ang[i])
        vx = vx_p + gain * (radius - rho) * erx + gain * radius * dphi * (-ery)
        vy = vy_p + gain * (radius - rho) * ery + gain * radius * dphi * erx
        sp = math.sqrt(vx * vx + vy * vy)
        if sp > max_speed:
            vx *= max_speed / sp
            vy *= max_speed / sp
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


def static_formation_reference(payload_pos, payload_vel, escort_pos, active, *, radius, gain, max_speed,
                               world) -> np.ndarray:
    """Plain numpy/Python twin of the static kernel for one env: (E, 2) actions (float64)."""
    E = escort_pos.shape[0]
    out = np.zeros((E, 2))
    ks = [k for k in range(E) if active[k]]
    if not ks:
        return out
    d = {k: (escort_pos[k] - payload_pos + world / 2) % world - world / 2 for k in ks}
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
