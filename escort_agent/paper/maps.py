"""The value-map task: scenes from the standard policy, then each policy's critic on a grid.

Scenes: ``scenes`` episodes of the standard 3-escort policy at 50 obstacles (seed of the run),
each captured at steps ``step - 2, step - 1, step`` (:class:`escort_sim.eval_hooks.SceneCapture`,
during :func:`escort_sim.evaluation.run_episodes`). Every critic sees the same scenes, so the maps
differ only by the policy. Per scene and critic: the map (:func:`value_map.value_map`), its
radial profile, and the *cordon preference* -- the mean value with the escort inside the cordon
ring band (3-5 m from the payload centre) minus outside it (5-7 m), over the map's value range
(max - min): > 0 means the critic prefers the escort inside the cordon.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from escort_sim.config import SimConfig
from escort_sim.eval_hooks import SceneCapture

from .models import ModelSet
from .value_map import radial_profile, value_map

INNER_BAND = (3.0, 5.0)
OUTER_BAND = (5.0, 7.0)


def cordon_preference(offsets: np.ndarray, values: np.ndarray) -> float:
    yy, xx = np.meshgrid(offsets, offsets, indexing="ij")
    r = np.hypot(xx, yy)
    ok = np.isfinite(values)
    span = float(np.nanmax(values) - np.nanmin(values)) if ok.any() else float("nan")
    inner = ok & (r >= INNER_BAND[0]) & (r < INNER_BAND[1])
    outer = ok & (r >= OUTER_BAND[0]) & (r < OUTER_BAND[1])
    if not inner.any() or not outer.any() or not span > 0:
        return float("nan")
    return float((values[inner].mean() - values[outer].mean()) / span)


@dataclass(frozen=True)
class ValueMapTask:
    critics: tuple[str, ...]
    """Policies whose critics are mapped (the standard one first)."""
    scene_policy: str
    seed: int
    scenes: int
    grid: int
    """Grid points per side (the paper: a 10 m x 10 m square around the payload)."""
    half_size: float = 5.0
    obstacles: int = 50
    escorts: int = 3
    step: int = 60
    """Scene time: after the ~56 steps of initial positioning the paper reports."""
    slot: int = 0
    kind: str = field(default="value_map", init=False)

    @property
    def label(self) -> str:
        return f"value_map_{'-'.join(self.critics)}_obs{self.obstacles}_t{self.step}"

    @property
    def cost(self) -> int:
        return self.scenes

    def needs(self) -> tuple[str, ...]:
        return (self.scene_policy,)

    def config(self) -> SimConfig:
        return SimConfig().replace(**{"escorts.count": self.escorts, "obstacles.count": self.obstacles})

    def local_spec(self) -> dict:
        return {"kind": self.kind, "critics": list(self.critics), "scene_policy": self.scene_policy,
                "seed": self.seed, "scenes": self.scenes, "grid": self.grid, "half_size": self.half_size,
                "obstacles": self.obstacles, "escorts": self.escorts, "step": self.step, "slot": self.slot}

    def spec(self, models: ModelSet) -> dict:
        d = self.local_spec()
        d["scene_policy_sha256"] = models.digest(self.scene_policy)
        d["critic_sha256"] = {c: (models.digest(c, critic=True) if models.critic_path(c).is_file() else None)
                              for c in self.critics}
        return d

    def run(self, models: ModelSet, on_episodes=None) -> dict:
        from escort_sim.evaluation import run_episodes

        from .points import make_controller

        t0 = time.perf_counter()
        cfg = self.config()
        n_try = self.scenes + max(4, self.scenes // 2)  # some episodes end before the scene step
        caps = [SceneCapture([self.step - 2, self.step - 1, self.step], episodes=[j]) for j in range(n_try)]
        run_episodes(cfg, make_controller(self.scene_policy, models), n_try, self.seed, progress=False,
                     hooks=caps, on_episodes=None)
        scenes = [c.snapshots for c in caps if c.snapshots][: self.scenes]
        if on_episodes is not None:
            on_episodes(self.scenes)
        first = scenes[0][-1] if scenes else None
        out: dict = {"scene_episodes": [s[-1].episode_id for s in scenes], "maps": {},
                     "scene": None if first is None else scene_drawing(first, cfg, self.slot)}
        for name in self.critics:
            path = models.critic_path(name)
            if not path.is_file():
                out["maps"][name] = {"missing": f"no critic {path} next to the policy {models.path(name)} "
                                                f"(escort-train writes policy.critic.pt beside policy.pt)"}
                continue
            critic = models.load_critic(name)
            per: list[dict] = []
            for snaps in scenes:
                m = value_map(critic, snaps, cfg, self.slot, self.half_size, self.grid)
                per.append({"values": m["values"], "offsets": m["offsets"]})
            out["maps"][name] = {
                "offsets": [float(x) for x in per[0]["offsets"]] if per else [],
                "values": [[None if not math.isfinite(v) else round(float(v), 5) for v in r] for r in per[0]["values"]]
                if per else [],
                "radial": [radial_profile(p["offsets"], p["values"]) for p in per],
                "cordon_preference": [cordon_preference(p["offsets"], p["values"]) for p in per],
                "critic_extra_dim": int(critic.extra_dim),
            }
        out["wall_s"] = round(time.perf_counter() - t0, 2)
        return out


def scene_drawing(snap, cfg: SimConfig, slot: int) -> dict:
    """Positions relative to the payload of the last snapshot (for the figure)."""
    from escort_sim.geometry import min_image_delta

    s = snap.state
    rel = (lambda xy: min_image_delta(np.asarray(xy, np.float64) - s["payload_pos"], cfg.world.size))
    others = s["active"].copy()
    others[slot] = False
    return {"payload_radius": float(s["payload_radius"]), "cordon_radius": cfg.reward.cordon_radius,
            "escort_radius": cfg.escorts.radius, "obstacle_radius": cfg.obstacles.radius,
            "lidar_range": cfg.lidar.max_range,
            "payload_dir": [float(x) for x in s["payload_dir"]],
            "escorts": rel(s["escort_pos"][others]).round(3).tolist(),
            "obstacles": rel(s["obstacle_pos"]).round(3).tolist()}
