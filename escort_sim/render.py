"""Top-down rendering of escort scenes from plain arrays (matplotlib Agg + numpy; no ROS).

:class:`Scene` holds one episode as arrays; :func:`render_frame` draws one frame into an RGB
array; :func:`write_animation` writes a GIF (Pillow, always available) or an MP4 (needs
``imageio-ffmpeg`` or an ``ffmpeg`` binary on PATH); :func:`write_png` writes a still.

Drawn: the torus world ``[0, size)^2``, the payload disc, its cordon circle (dashed; periodic
images near the edges), the goal (star), obstacles, escorts (labelled with their id),
optionally the LiDAR returns of each escort (one line per beam that hit something; colour by
channel: escorts, payload, obstacles), the colliding pair of a collision (red rings) and a
legend; the caption gives the step and the episode time.
"""

from __future__ import annotations

import dataclasses
import math
import os
import shutil
import subprocess
from typing import Sequence

import numpy as np

CHANNEL_COLOURS = ("#2ca02c", "#1f77b4", "#d62728")  # escorts, payload, obstacles


class RenderError(Exception):
    """The requested output cannot be produced (message says why and what to use instead)."""


@dataclasses.dataclass(frozen=True)
class CollisionMark:
    """The colliding pair to mark: from frame ``frame`` on, rings around the discs at ``a`` and
    ``b`` (radii ``ra``, ``rb``), a line between them and ``label``."""

    frame: int
    a: np.ndarray   # (2,)
    b: np.ndarray   # (2,)
    ra: float
    rb: float
    label: str


@dataclasses.dataclass
class Scene:
    """One episode as arrays. ``T`` frames, ``E`` escort slots (ids in ``escort_ids``)."""

    world_size: float
    payload: np.ndarray                  # (T, 2)
    payload_radius: np.ndarray           # (T,)
    obstacles: list[np.ndarray]          # T arrays of shape (N_t, 2)
    escorts: np.ndarray                  # (T, E, 2)
    escort_mask: np.ndarray              # (T, E) bool
    escort_ids: list[int]
    cordon_radius: float = 5.0
    obstacle_radius: float = 0.5
    escort_radius: float = 0.5
    goal: np.ndarray | None = None       # (2,)
    times: np.ndarray | None = None      # (T,) episode time in seconds (for the caption)
    steps: np.ndarray | None = None      # (T,) step index within the episode
    rays: np.ndarray | None = None       # (T, E, 3, R) ranges in metres (inf = no return)
    max_range: float = 8.0
    title: str = ""
    collision: CollisionMark | None = None

    @property
    def n_frames(self) -> int:
        return int(self.payload.shape[0])


def _periodic_images(xy: np.ndarray, r: float, size: float) -> list[tuple[float, float]]:
    """Centres of the periodic images of a circle of radius r that intersect the world square."""
    out = []
    for dx in (-size, 0.0, size):
        for dy in (-size, 0.0, size):
            x, y = xy[0] + dx, xy[1] + dy
            if -r < x < size + r and -r < y < size + r:
                out.append((x, y))
    return out


class _Painter:
    """One matplotlib figure reused for every frame (artists updated in place)."""

    def __init__(self, scene: Scene, size_px: int = 560, rays: bool = False) -> None:
        import matplotlib

        matplotlib.use("Agg", force=False)
        from matplotlib.collections import EllipseCollection, LineCollection
        from matplotlib.figure import Figure
        from matplotlib.backends.backend_agg import FigureCanvasAgg

        self.scene = scene
        self.rays = rays and scene.rays is not None
        dpi = 80
        self.fig = Figure(figsize=(size_px / dpi, size_px / dpi), dpi=dpi)
        self.canvas = FigureCanvasAgg(self.fig)
        ax = self.ax = self.fig.add_axes((0.06, 0.06, 0.9, 0.88))
        s = scene.world_size
        ax.set_xlim(0, s)
        ax.set_ylim(0, s)
        ax.set_aspect("equal")
        ax.set_facecolor("#f7f7f2")
        ax.tick_params(labelsize=7)
        self.title = ax.set_title(scene.title, fontsize=9)

        def discs(colour: str, edge: str, z: int, alpha: float = 1.0) -> EllipseCollection:
            c = EllipseCollection(widths=[], heights=[], angles=[], units="xy",
                                  offsets=np.zeros((0, 2)), offset_transform=ax.transData,
                                  facecolors=colour, edgecolors=edge, linewidths=0.6,
                                  alpha=alpha, zorder=z)
            ax.add_collection(c)
            return c

        self.obst = discs("#8c8c8c", "#555555", 3)
        self.esc = discs("#2ca02c", "#145214", 5)
        self.pay = discs("#1f77b4", "#0b3c61", 4)
        self.cordon = EllipseCollection(widths=[], heights=[], angles=[], units="xy",
                                        offsets=np.zeros((0, 2)), offset_transform=ax.transData,
                                        facecolors="none", edgecolors="#1f77b4",
                                        linestyles="--", linewidths=1.0, zorder=2)
        ax.add_collection(self.cordon)
        self.ray_lines = LineCollection([], linewidths=0.4, alpha=0.35, zorder=1)
        ax.add_collection(self.ray_lines)
        self.goal = None
        if scene.goal is not None:
            (self.goal,) = ax.plot([scene.goal[0]], [scene.goal[1]], marker="*", ms=14,
                                   color="#ff9900", mec="#7a4a00", zorder=6, ls="none")
        self.labels = [ax.text(0, 0, str(k), fontsize=6, ha="center", va="center",
                               color="white", zorder=7, visible=False) for k in scene.escort_ids]
        self.caption = ax.text(0.01, 0.99, "", transform=ax.transAxes, fontsize=8, va="top",
                               ha="left", zorder=8,
                               bbox=dict(boxstyle="round", fc="white", ec="#999999", alpha=0.8))
        self.collision = []
        cm = scene.collision
        if cm is not None:
            from matplotlib.patches import Circle

            for xy, r in ((cm.a, cm.ra), (cm.b, cm.rb)):
                ring = Circle((float(xy[0]), float(xy[1])), r + 0.35, fill=False, ec="#e6007e", lw=1.8,
                              zorder=9, visible=False)
                ax.add_patch(ring)
                self.collision.append(ring)
            (line,) = ax.plot([cm.a[0], cm.b[0]], [cm.a[1], cm.b[1]], color="#e6007e", lw=1.2,
                              zorder=9, visible=False)
            text = ax.text(float(cm.b[0]), float(cm.b[1]) + cm.rb + 0.8, cm.label.replace("_", "-"),
                           color="#e6007e", fontsize=7, ha="center", zorder=9, visible=False)
            self.collision += [line, text]
        self._legend(ax)
        n_beams = scene.rays.shape[-1] if scene.rays is not None else 0
        ang = -math.pi + np.arange(n_beams) * (2 * math.pi / max(n_beams, 1))
        self._cos, self._sin = np.cos(ang), np.sin(ang)

    def _legend(self, ax) -> None:
        from matplotlib.lines import Line2D

        def disc(face: str, edge: str, label: str, ms: float = 8) -> Line2D:
            return Line2D([], [], ls="none", marker="o", ms=ms, mfc=face, mec=edge, label=label)

        handles = [disc("#1f77b4", "#0b3c61", "payload"),
                   Line2D([], [], ls="--", color="#1f77b4", label="cordon"),
                   disc("#2ca02c", "#145214", "escort", 6), disc("#8c8c8c", "#555555", "obstacle", 6)]
        if self.goal is not None:
            handles.append(Line2D([], [], ls="none", marker="*", ms=10, color="#ff9900", mec="#7a4a00",
                                  label="goal"))
        if self.scene.collision is not None:
            handles.append(disc("none", "#e6007e", "collision", 9))
        if self.rays:
            handles += [Line2D([], [], color=c, lw=1.2, label=f"{n} return")
                        for c, n in zip(CHANNEL_COLOURS, ("escort", "payload", "obstacle"))]
        ax.legend(handles=handles, loc="lower right", fontsize=6, framealpha=0.8, ncol=2)

    @staticmethod
    def _set(coll, centres: np.ndarray, radius: float | np.ndarray) -> None:
        centres = np.asarray(centres, np.float64).reshape(-1, 2)
        d = np.broadcast_to(2.0 * np.asarray(radius, np.float64), (len(centres),))
        coll.set_widths(d)  # full widths in data units (units="xy")
        coll.set_heights(d)
        coll.set_angles(np.zeros(len(centres)))
        coll.set_offsets(centres if len(centres) else np.zeros((0, 2)))

    def draw(self, k: int) -> np.ndarray:
        sc = self.scene
        s = sc.world_size
        p = sc.payload[k]
        pr = float(sc.payload_radius[k])
        self._set(self.pay, _periodic_images(p, pr, s), pr)
        self._set(self.cordon, _periodic_images(p, sc.cordon_radius, s), sc.cordon_radius)
        obs = sc.obstacles[k] if k < len(sc.obstacles) else np.zeros((0, 2))
        self._set(self.obst, obs, sc.obstacle_radius)
        mask = sc.escort_mask[k]
        self._set(self.esc, sc.escorts[k][mask], sc.escort_radius)
        for j, lab in enumerate(self.labels):
            if mask[j]:
                lab.set_position((sc.escorts[k, j, 0], sc.escorts[k, j, 1]))
                lab.set_visible(True)
            else:
                lab.set_visible(False)
        if self.rays:
            segs, cols = [], []
            for j in range(len(sc.escort_ids)):
                if not mask[j]:
                    continue
                ex, ey = sc.escorts[k, j]
                for c in range(3):
                    r = sc.rays[k, j, c]
                    hit = np.isfinite(r) & (r > 0)
                    if not hit.any():
                        continue
                    rr = r[hit]
                    x2 = ex + rr * self._cos[hit]
                    y2 = ey + rr * self._sin[hit]
                    seg = np.stack([np.stack([np.full_like(x2, ex), np.full_like(y2, ey)], -1),
                                    np.stack([x2, y2], -1)], 1)
                    segs.append(seg)
                    cols.extend([CHANNEL_COLOURS[c]] * len(seg))
            self.ray_lines.set_segments(np.concatenate(segs) if segs else [])
            self.ray_lines.set_color(cols if cols else "none")
        if sc.collision is not None:
            for artist in self.collision:
                artist.set_visible(k >= sc.collision.frame)
        parts = []
        if sc.steps is not None:
            parts.append(f"step {int(sc.steps[k])}")
        if sc.times is not None:
            parts.append(f"t = {float(sc.times[k]):.1f} s")
        parts.append(f"{int(mask.sum())} escorts")
        self.caption.set_text("   ".join(parts))
        self.canvas.draw()
        buf = np.asarray(self.canvas.buffer_rgba())
        return buf[..., :3].copy()


def frame_indices(n_frames: int, stride: int = 1, max_frames: int | None = None) -> list[int]:
    """The frames an animation contains: every ``stride``-th from 0, the last one always
    included, and (if ``max_frames``) the stride raised so at most ``max_frames`` remain."""
    if n_frames <= 0:
        return []
    stride = max(1, int(stride))
    if max_frames is not None and max_frames > 0 and n_frames > max_frames:
        stride = max(stride, math.ceil((n_frames - 1) / max(max_frames - 1, 1)))
    idx = list(range(0, n_frames, stride))
    if idx[-1] != n_frames - 1:
        idx.append(n_frames - 1)
    return idx


def render_frame(scene: Scene, k: int, *, rays: bool = False, size_px: int = 560) -> np.ndarray:
    """One frame as an (H, W, 3) uint8 array."""
    if not -scene.n_frames <= k < scene.n_frames:
        raise RenderError(f"frame {k} is out of range: the episode has {scene.n_frames} frames "
                          f"(0..{scene.n_frames - 1})")
    return _Painter(scene, size_px, rays).draw(k % scene.n_frames)


def write_png(scene: Scene, path: str, k: int, *, rays: bool = False, size_px: int = 560) -> None:
    from PIL import Image

    Image.fromarray(render_frame(scene, k, rays=rays, size_px=size_px)).save(path, format="PNG")


def ffmpeg_available() -> bool:
    try:
        import imageio_ffmpeg  # noqa: F401

        return True
    except ImportError:
        return shutil.which("ffmpeg") is not None


def write_animation(scene: Scene, path: str, *, fps: float = 10.0, rays: bool = False,
                    stride: int = 1, max_frames: int | None = None, size_px: int = 560) -> int:
    """Write ``path`` (.gif or .mp4); returns the number of frames written."""
    ext = os.path.splitext(path)[1].lower()
    if ext not in (".gif", ".mp4"):
        raise RenderError(f"unsupported animation format {ext or path!r}: use .gif, .mp4 or .png")
    if not (fps > 0 and math.isfinite(fps)):
        raise RenderError(f"--fps {fps} is invalid: expected a positive number")
    if ext == ".mp4" and not ffmpeg_available():
        raise RenderError("writing .mp4 needs an ffmpeg encoder (pip install imageio-ffmpeg, or an "
                          "ffmpeg binary on PATH); none is installed: use --out run.gif instead")
    idx = frame_indices(scene.n_frames, stride, max_frames)
    if not idx:
        raise RenderError("the episode has no recorded frames to render")
    painter = _Painter(scene, size_px, rays)
    if ext == ".gif":
        _write_gif(painter, idx, path, fps)
    else:
        _write_mp4(painter, idx, path, fps)
    return len(idx)


def _write_gif(painter: _Painter, idx: Sequence[int], path: str, fps: float) -> None:
    from PIL import Image

    frames = []
    for k in idx:  # a palette per frame (GIF local colour tables): small markers keep their colour
        im = Image.fromarray(painter.draw(k))
        frames.append(im.quantize(colors=128, method=Image.Quantize.FASTOCTREE,
                                  dither=Image.Dither.NONE))
    duration = max(20, int(round(1000.0 / fps)))  # GIF delays are in 10 ms units
    frames[0].save(path, format="GIF", save_all=True, append_images=frames[1:],
                   duration=duration, loop=0, optimize=False, disposal=1)


def _write_mp4(painter: _Painter, idx: Sequence[int], path: str, fps: float) -> None:
    try:
        import imageio.v2 as iio
        import imageio_ffmpeg  # noqa: F401

        with iio.get_writer(path, fps=fps, codec="libx264", macro_block_size=16) as w:
            for k in idx:
                w.append_data(painter.draw(k))
        return
    except ImportError:
        pass
    first = painter.draw(idx[0])
    h, w = first.shape[:2]
    h2, w2 = h - h % 2, w - w % 2
    cmd = [shutil.which("ffmpeg") or "ffmpeg", "-loglevel", "error", "-y", "-f", "rawvideo",
           "-pix_fmt", "rgb24", "-s", f"{w2}x{h2}", "-r", f"{fps}", "-i", "-", "-an",
           "-pix_fmt", "yuv420p", "-vcodec", "libx264", path]
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE)
    try:
        assert proc.stdin is not None
        proc.stdin.write(first[:h2, :w2].tobytes())
        for k in idx[1:]:
            proc.stdin.write(painter.draw(k)[:h2, :w2].tobytes())
        proc.stdin.close()
    finally:
        rc = proc.wait(timeout=120)
    if rc != 0:
        raise RenderError(f"ffmpeg failed (exit code {rc}) writing {path!r}; use --out run.gif")
