"""Microbenchmark of escort_sim.lidar.scan_into (single thread, numba loop, no Python overhead).

    python bench/lidar_micro.py [--beams 512] [--scenes 256] [--reps 20]

Prints microseconds per 512-beam channel scan for
  dense30 : 30 obstacle discs (r = 0.5) uniformly within 9 m of the escort (all near range),
  world30 : 30 obstacle discs uniform over the 50 m world (most beyond range, the typical case),
  escort  : one escort-step of 3 channels as in the env (7 other escorts r = 0.5 within ~4 m of
            the payload plus self-excluded own slot, payload r = 1.5 at ~3 m, 50 obstacles
            uniform in the world),
and, for comparison, a brute-force kernel (every beam x every disc within reach, precomputed
beam directions) on the same scenes.
"""

from __future__ import annotations

import argparse
import math
import time

import numba as nb
import numpy as np

from escort_sim.geometry import min_image
from escort_sim.lidar import scan_into

W = 50.0
RMAX = 8.0


# The bench kernels are compiled without cache=True: numba would keep a cached one whose escort_sim types
# have since changed (escort_sim/jit_cache.py guards only that package's own cache).
@nb.njit
def brute_into(ox, oy, centers, radii, valid, n_beams, max_range, world_size, out, cos_t, sin_t):
    """Every beam x every disc in range, with precomputed beam directions (the comparison)."""
    for i in range(n_beams):
        out[i] = np.inf
    x0 = np.float64(ox)
    y0 = np.float64(oy)
    for k in range(centers.shape[0]):
        if not valid[k]:
            continue
        r = np.float64(radii[k])
        dx = min_image(np.float64(centers[k, 0]) - x0, world_size)
        dy = min_image(np.float64(centers[k, 1]) - y0, world_size)
        d2 = dx * dx + dy * dy
        c = d2 - r * r
        if c <= 0.0:
            for i in range(n_beams):
                out[i] = 0.0
            return
        if d2 > (max_range + r) ** 2:
            continue
        for i in range(n_beams):
            b = cos_t[i] * dx + sin_t[i] * dy
            disc = b * b - c
            if b > 0.0 and disc >= 0.0:
                t = b - math.sqrt(disc)
                if t <= max_range and t < out[i]:
                    out[i] = t


@nb.njit
def _drive(kernel_id, origins, centers, radii, valid, n_beams, reps, out, cos_t, sin_t):
    acc = 0.0
    for _ in range(reps):
        for s in range(origins.shape[0]):
            if kernel_id == 0:
                scan_into(origins[s, 0], origins[s, 1], centers[s], radii[s], valid[s], n_beams,
                          RMAX, W, out)
            else:
                brute_into(origins[s, 0], origins[s, 1], centers[s], radii[s], valid[s], n_beams,
                           RMAX, W, out, cos_t, sin_t)
            acc += out[0]
    return acc


def _scenes(rng, kind, n_scenes):
    o = rng.uniform(0, W, (n_scenes, 2))
    if kind == "dense30":
        ang = rng.uniform(-math.pi, math.pi, (n_scenes, 30))
        dist = rng.uniform(1.0, 9.0, (n_scenes, 30))
        c = o[:, None, :] + dist[..., None] * np.stack([np.cos(ang), np.sin(ang)], -1)
        r = np.full((n_scenes, 30), 0.5)
    elif kind == "world30":
        c = rng.uniform(0, W, (n_scenes, 30, 2))
        r = np.full((n_scenes, 30), 0.5)
    elif kind == "escorts":  # own slot 0 at the origin (invalid) + 7 others around the payload
        pay = o + rng.uniform(-3.0, 3.0, (n_scenes, 2))
        c = pay[:, None, :] + rng.uniform(-4.0, 4.0, (n_scenes, 8, 2))
        c[:, 0] = o
        r = np.full((n_scenes, 8), 0.5)
    elif kind == "payload":
        ang = rng.uniform(-math.pi, math.pi, n_scenes)
        c = (o + 3.0 * np.stack([np.cos(ang), np.sin(ang)], -1))[:, None, :]
        r = np.full((n_scenes, 1), 1.5)
    elif kind == "obstacles50":
        c = rng.uniform(0, W, (n_scenes, 50, 2))
        r = np.full((n_scenes, 50), 0.5)
    else:
        raise ValueError(kind)
    valid = np.ones(r.shape, np.bool_)
    if kind == "escorts":
        valid[:, 0] = False
    return (np.mod(o, W).astype(np.float32), np.mod(c, W).astype(np.float32),
            r.astype(np.float32), valid)


def _time(kernel_id, scene, n_beams, reps):
    o, c, r, v = scene
    out = np.empty(n_beams, np.float32)
    theta = -np.pi + np.arange(n_beams) * (2.0 * np.pi / n_beams)
    cos_t, sin_t = np.cos(theta), np.sin(theta)
    _drive(kernel_id, o[:2], c[:2], r[:2], v[:2], n_beams, 1, out, cos_t, sin_t)  # compile / warm
    best = math.inf
    for _ in range(5):
        t0 = time.perf_counter()
        _drive(kernel_id, o, c, r, v, n_beams, reps, out, cos_t, sin_t)
        best = min(best, (time.perf_counter() - t0) / (reps * o.shape[0]))
    return best * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--beams", type=int, default=512)
    ap.add_argument("--scenes", type=int, default=256)
    ap.add_argument("--reps", type=int, default=20)
    a = ap.parse_args()
    rng = np.random.default_rng(0)
    scenes = {k: _scenes(rng, k, a.scenes) for k in ("dense30", "world30", "escorts", "payload", "obstacles50")}
    res = {}
    for name, sc in scenes.items():
        res[name] = (_time(0, sc, a.beams, a.reps), _time(1, sc, a.beams, max(1, a.reps // 4)))
    print(f"us per {a.beams}-beam channel scan (best of 5, single thread): interval kernel | brute force")
    for name in ("dense30", "world30"):
        fast, brute = res[name]
        print(f"  {name:10s} {fast:7.3f} | {brute:7.3f}   (x3 channels: {3 * fast:6.2f} | {3 * brute:6.2f})")
    step = [sum(res[k][i] for k in ("escorts", "payload", "obstacles50")) for i in (0, 1)]
    for name in ("escorts", "payload", "obstacles50"):
        print(f"  {name:10s} {res[name][0]:7.3f} | {res[name][1]:7.3f}")
    print(f"  escort-step (escorts + payload + obstacles50): {step[0]:.2f} | {step[1]:.2f} us")


if __name__ == "__main__":
    main()
