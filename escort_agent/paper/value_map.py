"""Value-function maps (the paper's Fig. 6 a-b): the critic's value of one escort at each point
of a grid around the payload, everything else as it was.

A scene is ``H`` consecutive snapshots of one episode (:class:`escort_sim.eval_hooks.SceneCapture`
during a run of the standard policy). For a grid point ``p`` the escort in ``slot`` is put at
``p`` in each of the ``H`` snapshots (it stands still there; payload, obstacles and the other
escorts move as they did), its three LiDAR channels are scanned there with the simulator's own
:func:`escort_sim.lidar.scan` and stacked oldest first like the env does
(:mod:`escort_sim.observation`): that is "observations over 3 timesteps to form a state".
The critic maps it to a value. Points where the escort would overlap the payload, an obstacle
or another escort (a collision state) are NaN. A centralised critic (``extra_dim > 0``) also
gets the privileged features (:func:`escort_sim.privileged.global_state`) of the last snapshot
with the escort at ``p`` and at rest.

Shapes: G grid points, H history, C = 3 * n_beams, E escort slots, F privileged features.
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import Sequence

import numpy as np

from escort_sim.config import SimConfig
from escort_sim.eval_hooks import Snapshot
from escort_sim.geometry import min_image_delta
from escort_sim.lidar import scan
from escort_sim.observation import normalize_scans


def grid_points(center: np.ndarray, half_size: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``(offsets (n,), points (n*n, 2))``: an n x n grid of side ``2 * half_size`` centred on
    ``center``, row-major with y outer (row i = offsets[i] in y), wrapped onto no torus."""
    off = np.linspace(-half_size, half_size, n)
    yy, xx = np.meshgrid(off, off, indexing="ij")
    pts = np.stack([xx.ravel(), yy.ravel()], -1) + np.asarray(center, np.float64)
    return off, pts


def observe_at(snaps: Sequence[Snapshot], cfg: SimConfig, slot: int, xy: np.ndarray) -> np.ndarray:
    """Observation ``(G, H, C)`` of escort ``slot`` placed at ``xy``: ``(G, 2)`` (the same point
    in every snapshot) or ``(G, H, 2)`` (one point per snapshot), ``H = len(snaps)``."""
    H = len(snaps)
    xy = np.asarray(xy, np.float64)
    if xy.ndim == 2:
        xy = np.repeat(xy[:, None, :], H, axis=1)
    if xy.ndim != 3 or xy.shape[1:] != (H, 2):
        raise ValueError(f"xy must have shape (G, 2) or (G, {H}, 2), got {xy.shape}")
    R, rng, world = cfg.lidar.n_beams, cfg.lidar.max_range, cfg.world.size
    G = xy.shape[0]
    ranges = np.empty((G, H, 3, R), np.float32)
    for h, snap in enumerate(snaps):
        s = snap.state
        others = s["active"].copy()
        others[slot] = False
        esc = s["escort_pos"][others]
        pay = s["payload_pos"][None, :]
        obst = s["obstacle_pos"]
        kw = dict(n_beams=R, max_range=rng, world_size=world)
        for g in range(G):
            o = xy[g, h]
            ranges[g, h, 0] = scan(o, esc, cfg.escorts.radius, **kw)
            ranges[g, h, 1] = scan(o, pay, float(s["payload_radius"]), **kw)
            ranges[g, h, 2] = scan(o, obst, cfg.obstacles.radius, **kw)
    return normalize_scans(ranges, rng)


def collides(snap: Snapshot, cfg: SimConfig, slot: int, xy: np.ndarray) -> np.ndarray:
    """``(G,)`` bool: an escort at ``xy`` would overlap the payload, an obstacle or another escort."""
    s = snap.state
    world = cfg.world.size
    er = cfg.escorts.radius

    def near(centres: np.ndarray, dist: float) -> np.ndarray:
        if centres.shape[0] == 0:
            return np.zeros(xy.shape[0], bool)
        d = min_image_delta(centres[None, :, :] - xy[:, None, :], world)
        return (np.einsum("gmi,gmi->gm", d, d) < dist * dist).any(1)

    others = s["active"].copy()
    others[slot] = False
    return (near(s["payload_pos"][None, :].astype(np.float64), float(s["payload_radius"]) + er)
            | near(s["obstacle_pos"].astype(np.float64), cfg.obstacles.radius + er)
            | near(s["escort_pos"][others].astype(np.float64), 2 * er))


def privileged_at(snap: Snapshot, cfg: SimConfig, slot: int, xy: np.ndarray,
                  max_count: int | None = None) -> np.ndarray:
    """``(G, F)`` privileged critic features of escort ``slot`` at ``xy`` (at rest) in ``snap``.

    ``max_count``: the escort slots the critic was trained with (its feature size depends on it,
    :func:`escort_sim.privileged.feature_dim`); the snapshot's slots beyond it must be empty.
    """
    from escort_sim.privileged import global_state

    G = xy.shape[0]
    E = snap.state["active"].shape[0]
    if max_count is not None and max_count != E:
        if max_count < E and snap.state["active"][max_count:].any():
            raise ValueError(f"the critic knows {max_count} escort slots but the scene has escorts in slots "
                             f"{np.flatnonzero(snap.state['active']).tolist()}")
        if max_count > E:
            raise ValueError(f"the critic knows {max_count} escort slots, the scene only {E}")
        snap = Snapshot(snap.episode_id, {k: (v[:max_count] if k in ("escort_pos", "escort_vel", "active") else v)
                                          for k, v in snap.state.items()}, snap.payload_vel, snap.obs[:max_count])
        cfg = cfg.replace(**{"escorts.max_count": max_count, "escorts.count": min(cfg.escorts.count, max_count)})
    state = {k: np.repeat(np.asarray(v)[None], G, axis=0) for k, v in snap.state.items()}
    state["escort_pos"][:, slot] = np.mod(xy, cfg.world.size).astype(np.float32)
    state["escort_vel"][:, slot] = 0.0
    env = SimpleNamespace(cfg=cfg, state=SimpleNamespace(**state),
                          payload_vel=np.repeat(snap.payload_vel[None], G, axis=0))
    return global_state(env)[:, slot]


def value_map(critic, snaps: Sequence[Snapshot], cfg: SimConfig, slot: int, half_size: float,
              n: int) -> dict:
    """``{"offsets": (n,), "values": (n, n) with NaN at collision points}`` (row = y offset)."""
    last = snaps[-1]
    off, pts = grid_points(last.state["payload_pos"], half_size, n)
    obs = observe_at(snaps, cfg, slot, pts)
    extra = None
    if critic.extra_dim:
        trained = (critic.meta.get("sim") or {}).get("escorts", {}).get("max_count")
        extra = privileged_at(last, cfg, slot, pts, max_count=trained)
    v = critic.value(obs, extra).astype(np.float64)
    v[collides(last, cfg, slot, pts)] = np.nan
    return {"offsets": off, "values": v.reshape(n, n)}


def radial_profile(offsets: np.ndarray, values: np.ndarray, bin_m: float = 0.5) -> dict:
    """Mean value by distance from the payload centre, in bins of ``bin_m``; NaNs skipped."""
    yy, xx = np.meshgrid(offsets, offsets, indexing="ij")
    r = np.hypot(xx, yy).ravel()
    v = values.ravel()
    edges = np.arange(0.0, r.max() + bin_m, bin_m)
    centres, means = [], []
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = (r >= lo) & (r < hi) & np.isfinite(v)
        if sel.any():
            centres.append(0.5 * (lo + hi))
            means.append(float(v[sel].mean()))
    return {"r": centres, "mean": means}
