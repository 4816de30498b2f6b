"""Simulated 2-D LiDAR on the torus: ranges from an escort's centre to discs.

Conventions (docs/architecture.md): escorts have no heading, beam ``i`` of ``n`` points at
angle ``-pi + i * 2*pi / n`` in the world frame. A range is the distance from the origin to the
first crossing of a disc boundary along the beam, using the nearest periodic image of every
disc (``max_range + radius < world_size / 2`` makes one image enough). ``+inf`` means no
return within ``max_range`` (REP 117; a hit at exactly ``max_range`` counts) and every beam
reads ``0.0`` when the origin lies inside or on a disc. Output is float32.

Three entry points:

* :func:`scan_into` -- the numba kernel the env step kernel calls per escort and channel. It
  allocates nothing and overwrites ``out``. Discs farther than ``max_range + r`` are skipped and
  each remaining disc only visits the beams of its angular interval ``bearing +- asin(r / d)``:
  the walk starts at the last beam clockwise of the lower tangent (found with one ``atan2`` of
  the tangent direction, which itself is plain algebra), steps counter-clockwise with a rotation
  recurrence (no trig per beam) and stops at the first miss past the bearing. Beam indices wrap
  modulo ``n`` (intervals crossing the +-pi seam). Every visited beam gets the exact ray/circle
  test, so the walk's bounds decide only which beams are visited (a skipped beam can only be
  one within rounding of tangency, where the reading is ill-posed anyway). All arithmetic is float64
  (``np.float64(x)``, not ``float(x)``, which numba keeps float32 for a float32 argument); a hit
  at most a relative 1e-12 past ``max_range`` is clamped to it, absorbing the ~1e-16 direction
  rounding of the recurrence so that a hit exactly at ``max_range`` counts as in the reference.
* :func:`scan` -- the validated public function; it runs :func:`scan_into`.
* :func:`scan_reference` -- plain float64 numpy brute force over every beam and disc, the oracle.
"""

from __future__ import annotations

import math
import numbers

import numba as nb
import numpy as np

from .geometry import dist2, min_image, min_image_delta

__all__ = ["scan", "scan_into", "scan_reference"]

_PI = math.pi
_TWO_PI = 2.0 * math.pi
_RANGE_SLACK = 1e-12
# Taylor series of sin/cos for the sub-beam rotation |f| < dtheta (error < 1e-15 for |f| <= 0.2)
_SERIES_MAX_STEP = 0.2
_S3, _S5, _S7, _S9 = 1.0 / 6.0, 1.0 / 20.0, 1.0 / 42.0, 1.0 / 72.0
_C2, _C4, _C6, _C8, _C10 = 1.0 / 2.0, 1.0 / 12.0, 1.0 / 30.0, 1.0 / 56.0, 1.0 / 90.0


# --------------------------------------------------------------------------- numba kernel

@nb.njit(cache=True)
def scan_into(ox, oy, centers, radii, valid, n_beams, max_range, world_size, out):
    """Scan from ``(ox, oy)`` into ``out`` (float32, length ``n_beams``, overwritten).

    ``centers`` (M, 2) float32 disc centres, ``radii`` (M,) float32, ``valid`` (M,) bool: a
    False entry is ignored (self-exclusion, inactive slots). Preconditions (checked by
    :func:`scan`, not here): finite inputs, positive radii, coordinates in ``[0, world_size)``
    (differences up to 1.5 world sizes are handled), ``max_range + r < world_size / 2``.
    """
    n = int(n_beams)
    if out.shape[0] < n:
        raise ValueError("scan_into: out is shorter than n_beams")
    rmax = np.float64(max_range)
    # beam directions come from a rotation recurrence (~1e-16 off): accept a hit a few ulps past
    # max_range and clamp it, so that a hit exactly at max_range counts as in the reference
    accept = rmax * (1.0 + _RANGE_SLACK)
    wsize = np.float64(world_size)
    for i in range(n):
        out[i] = np.inf
    m = centers.shape[0]
    if m == 0 or n <= 0:
        return
    dtheta = _TWO_PI / n
    inv_dtheta = n / _TWO_PI
    cos_step = math.cos(dtheta)
    sin_step = math.sin(dtheta)
    use_series = dtheta <= _SERIES_MAX_STEP
    x0 = np.float64(ox)
    y0 = np.float64(oy)
    for k in range(m):
        if not valid[k]:
            continue
        r = np.float64(radii[k])
        cx = np.float64(centers[k, 0])
        cy = np.float64(centers[k, 1])
        d2 = dist2(cx, cy, x0, y0, wsize)  # = dx * dx + dy * dy below, to the bit
        reach = rmax + r
        if d2 > reach * reach:  # nearest boundary point beyond max_range (so the origin is outside)
            continue
        c = d2 - r * r
        if c <= 0.0:  # origin inside or on this disc: every beam reads 0
            for i in range(n):
                out[i] = 0.0
            return
        dx = min_image(cx - x0, wsize)
        dy = min_image(cy - y0, wsize)
        # lower (clockwise) tangent direction: the bearing rotated by -asin(r/d), without trig
        inv_d2 = 1.0 / d2
        ch = math.sqrt(c)  # d * cos(half)
        tx = (dx * ch + dy * r) * inv_d2
        ty = (dy * ch - dx * r) * inv_d2
        a = math.atan2(ty, tx) + _PI  # in [0, 2 pi]
        lo = int(math.floor(a * inv_dtheta))
        f = a - lo * dtheta  # beam lo lies f (in [0, dtheta)) clockwise of the tangent
        if use_series:
            f2 = f * f
            sf = f * (1.0 - f2 * _S3 * (1.0 - f2 * _S5 * (1.0 - f2 * _S7 * (1.0 - f2 * _S9))))
            cf = 1.0 - f2 * _C2 * (1.0 - f2 * _C4 * (1.0 - f2 * _C6 * (1.0 - f2 * _C8 * (1.0 - f2 * _C10))))
        else:
            sf = math.sin(f)
            cf = math.cos(f)
        ux = tx * cf + ty * sf
        uy = ty * cf - tx * sf
        # walk counter-clockwise from beam lo; once past the bearing, the first miss ends the
        # disc (the perpendicular distance only grows from there). At most n beams.
        for j in range(lo, lo + n):
            b = ux * dx + uy * dy
            disc = b * b - c
            if b > 0.0 and disc >= 0.0:
                t = b - math.sqrt(disc)
                if t <= accept:
                    if t > rmax:
                        t = rmax
                    idx = j
                    if idx >= n:
                        idx -= n
                    if t < out[idx]:
                        out[idx] = t
            elif b > 0.0 and ux * dy - uy * dx < 0.0:
                break
            tmp = ux * cos_step - uy * sin_step
            uy = uy * cos_step + ux * sin_step
            ux = tmp


# --------------------------------------------------------------------------- validation

def _as_positive_int(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name}={value!r} is invalid: expected an integer >= 1")
    if int(value) < 1:
        raise ValueError(f"{name}={value!r} is invalid: expected an integer >= 1")
    return int(value)


def _as_positive_float(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name}={value!r} is invalid: expected a finite number > 0")
    v = float(value)
    if not (math.isfinite(v) and v > 0.0):
        raise ValueError(f"{name}={value!r} is invalid: expected a finite number > 0")
    return v


def _validate(origin_xy, centers_xy, radii, n_beams, max_range, world_size):
    """Checked float64 copies: origin (2,), centers (M, 2), radii (M,), and the scalars."""
    n = _as_positive_int("n_beams", n_beams)
    rmax = _as_positive_float("max_range", max_range)
    wsize = _as_positive_float("world_size", world_size)
    try:
        origin = np.asarray(origin_xy, dtype=np.float64)
        centers = np.asarray(centers_xy, dtype=np.float64)
        rad = np.asarray(radii, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"scan inputs must be numeric arrays: {exc}") from exc
    if origin.shape != (2,):
        raise ValueError(f"origin_xy must have shape (2,), got {origin.shape}")
    if centers.size == 0 and centers.ndim <= 2 and (centers.ndim < 2 or centers.shape[-1] in (0, 2)):
        centers = centers.reshape(0, 2)
    if centers.ndim != 2 or centers.shape[1] != 2:
        raise ValueError(f"centers_xy must have shape (M, 2), got {centers.shape}")
    m = centers.shape[0]
    if rad.ndim == 0:
        rad = np.full(m, float(rad))
    elif rad.shape != (m,):
        raise ValueError(f"radii must be a scalar or have shape ({m},) matching centers_xy, got {rad.shape}")
    if not np.all(np.isfinite(origin)):
        raise ValueError(f"origin_xy must be finite, got {origin.tolist()}")
    if not np.all(np.isfinite(centers)):
        bad = int(np.argwhere(~np.isfinite(centers))[0, 0])
        raise ValueError(f"centers_xy must be finite; row {bad} is {centers[bad].tolist()}")
    if not np.all(np.isfinite(rad) & (rad > 0.0)):
        bad = int(np.argwhere(~(np.isfinite(rad) & (rad > 0.0)))[0, 0])
        raise ValueError(f"radii must be finite and > 0; radius {bad} is {rad[bad]!r}")
    rmax_disc = float(rad.max()) if m else 0.0
    if not rmax_disc + rmax < 0.5 * wsize:
        raise ValueError(f"max_range + max radius = {rmax + rmax_disc!r} must be < world_size/2 = "
                         f"{0.5 * wsize!r} (one periodic image per disc)")
    return origin, centers, rad, n, rmax, wsize


# --------------------------------------------------------------------------- public API

def scan(origin_xy, centers_xy, radii, *, n_beams: int = 512, max_range: float = 8.0,
         world_size: float = 50.0) -> np.ndarray:
    """Ranges (float32, shape ``(n_beams,)``) seen from ``origin_xy`` for discs
    ``(centers_xy[j], radii[j])``; ``radii`` is a scalar or an (M,) array, M may be 0.
    Coordinates may be any finite numbers (they are wrapped onto the torus). Raises
    ValueError on ill-shaped or non-finite inputs, non-positive radii or a world too small.
    """
    origin, centers, rad, n, rmax, wsize = _validate(origin_xy, centers_xy, radii,
                                                     n_beams, max_range, world_size)
    o32 = np.mod(origin, wsize).astype(np.float32)
    c32 = np.mod(centers, wsize).astype(np.float32)
    # float32 rounding of a value just below world_size can give world_size itself: map to 0
    o32[o32 >= np.float32(wsize)] = 0.0
    c32[c32 >= np.float32(wsize)] = 0.0
    r32 = rad.astype(np.float32)
    valid = np.ones(centers.shape[0], dtype=np.bool_)
    out = np.empty(n, dtype=np.float32)
    scan_into(float(o32[0]), float(o32[1]), c32, r32, valid, n, rmax, wsize, out)
    return out


def scan_reference(origin_xy, centers_xy, radii, *, n_beams: int = 512, max_range: float = 8.0,
                   world_size: float = 50.0) -> np.ndarray:
    """The oracle: float64 brute-force ray/circle intersection of every beam with every disc
    (nearest periodic image), cast to float32 at the end. Same signature and result as :func:`scan`.
    """
    origin, centers, rad, n, rmax, wsize = _validate(origin_xy, centers_xy, radii,
                                                     n_beams, max_range, world_size)
    ranges = np.full(n, np.inf)
    if centers.shape[0] == 0:
        return ranges.astype(np.float32)
    delta = min_image_delta(centers - origin, wsize)          # (M, 2) origin -> disc centre
    c = np.sum(delta * delta, axis=1) - rad * rad             # |d|^2 - r^2  (M,)
    if np.any(c <= 0.0):
        return np.zeros(n, dtype=np.float32)
    theta = -np.pi + np.arange(n) * (2.0 * np.pi / n)
    u = np.stack([np.cos(theta), np.sin(theta)], axis=1)      # (n, 2) beam directions
    b = u @ delta.T                                           # (n, M)
    disc = b * b - c[None, :]                                 # t^2 - 2 b t + c = 0
    with np.errstate(invalid="ignore"):
        t_near = b - np.sqrt(disc)
    hit = (disc >= 0.0) & (t_near >= 0.0) & (t_near <= rmax)
    t = np.where(hit, t_near, np.inf)
    ranges = t.min(axis=1)
    return ranges.astype(np.float32)
