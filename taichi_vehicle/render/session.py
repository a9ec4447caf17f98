"""One rendering: the chosen vehicles, ground mesh, camera, backend, PNG frames and video.

:class:`FrameRenderer` takes one frame at a time (all B vehicles' points) so that a
finished run (``render DIR``) and a running one (``run --render``) go the same way.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .common import Topology, make_view, stamp, valid_vehicles, vehicle_colors
from .ground_mesh import ground_for
from .video import VideoWriter, save_png

BACKENDS = ("auto", "ggui", "mpl")
CAMERAS = ("follow", "fixed", "top")
MAX_VERTICES = {"ggui": 40000, "mpl": 2500}   # ground grid size of each backend


@dataclass
class Options:
    size: tuple = (1280, 720)
    camera: str = "follow"
    every: int = 1
    video: str | None = "mp4"       # "mp4", "gif" or None
    backend: str = "auto"
    fps: float | None = None        # default: real time (1 / (frame interval * every))
    quiet: bool = False


def taichi_ready() -> bool:
    """Whether ``ti.init`` has been called in this process (GGUI needs a runtime)."""
    import taichi as ti

    return ti.lang.impl.get_runtime().prog is not None


def make_backend(name: str, size, topo, mesh_factory, colors, say=print):
    """The renderer of backend ``name``; ``auto`` tries GGUI and falls back to matplotlib,
    saying so in one line. ``mesh_factory(backend_name)`` builds the ground mesh."""
    from .ggui import GGUIUnavailable

    if name in ("auto", "ggui"):
        from ..runtime import init
        from .ggui import GGUIRenderer, open_window

        if not taichi_ready():
            init(arch="cpu", fp=32)
        try:
            window = open_window(size)           # before the mesh: fail fast without Vulkan
        except GGUIUnavailable as exc:
            if name == "ggui":
                raise
            say(f"GGUI unavailable ({exc}); rendering with matplotlib instead "
                "(on Debian: apt-get install mesa-vulkan-drivers libvulkan1)")
        else:
            try:
                return GGUIRenderer(size, topo, mesh_factory("ggui"), colors, window=window)
            except BaseException:
                from .ggui import destroy_window
                destroy_window(window)
                raise
    from .mpl import MplRenderer

    return MplRenderer(size, topo, mesh_factory("mpl"), colors)


class FrameRenderer:
    """Renders frames into ``out_dir/frames/frame_00000.png ...`` and ``out_dir/movie.<video>``.

    ``points0`` (B, n, 3) is the first frame; ``region`` (lo, hi) the box the drawn vehicles
    cover over the whole run when it is known (``render DIR``), else the ground grid is sized
    around the first frame with room to travel and re-centred when they leave it.
    ``color_values``/``color_label`` colour the vehicles by a parameter.
    """

    def __init__(self, out_dir, scene_dict: dict, topo: Topology, ground_params: np.ndarray,
                 vehicles, points0: np.ndarray, dt_frame: float, opts: Options, region=None,
                 color_values=None, color_label: str | None = None, label: str = ""):
        self.out = Path(out_dir)
        self.opts = opts
        self.vehicles = np.asarray(vehicles, dtype=int)
        self.topo = topo
        self.label = label
        self.frames_dir = self.out / "frames"
        self.frames_dir.mkdir(parents=True, exist_ok=True)
        for old in self.frames_dir.glob("frame_*.png"):      # frames of an earlier render
            old.unlink()
        B = len(self.vehicles)
        cv = None if color_values is None else np.asarray(color_values, dtype=float)[self.vehicles]
        colors = vehicle_colors(B, cv)
        self.colorbar = None if cv is None else (color_label or "colour", float(np.nanmin(cv)), float(np.nanmax(cv)))
        gp = np.asarray(ground_params, dtype=float)[self.vehicles]
        if len(gp) > 1 and not np.allclose(gp, gp[0]):
            self._say(f"note: the drawn vehicles have different ground parameters; the ground drawn "
                      f"is vehicle {self.vehicles[0]}'s")
        sel = points0[self.vehicles]
        self.live = region is None
        lo, hi = region if region is not None else _bbox(sel)
        self.region = (np.asarray(lo, dtype=float), np.asarray(hi, dtype=float))
        extra = (0.0, 0.0) if region is not None else (30.0, 10.0)

        def mesh_factory(backend):
            return ground_for(scene_dict, gp[0], lo, hi, MAX_VERTICES[backend], extra=extra)

        every = max(1, int(opts.every))
        self.fps = float(opts.fps) if opts.fps else min(60.0, 1.0 / (dt_frame * every))
        self.video = None
        if opts.video:     # first: a missing video library fails before any window is opened
            self.video = VideoWriter(self.out / f"movie.{opts.video}", self.fps, opts.video)
        try:
            # the fallback is said even with quiet: the frames will look different
            self.renderer = make_backend(opts.backend, opts.size, topo, mesh_factory, colors,
                                         say=lambda m: print(m, file=sys.stderr))
        except BaseException:
            if self.video is not None:
                self.video.close()
            raise
        self.mesh = self.renderer.mesh
        self.n_written = 0
        self.render_s = 0.0
        self.write_s = 0.0
        if self.live and opts.camera == "fixed":
            # the fixed camera of a live run frames the start with room to move along x
            self.region = (self.region[0] - [5.0, 2.0, 0.0], self.region[1] + [5.0, 2.0, 0.0])

    def _say(self, msg):
        if not self.opts.quiet:
            print(msg, file=sys.stderr)

    @property
    def backend(self) -> str:
        return self.renderer.name

    def due(self, index: int) -> bool:
        return index % max(1, int(self.opts.every)) == 0

    def render(self, points: np.ndarray, t: float) -> np.ndarray:
        """Draw one frame of all B vehicles' points (B, n, 3) (only the chosen are drawn);
        returns the stamped image without writing it."""
        t0 = time.perf_counter()
        sel = points[self.vehicles]
        if self.live:
            lo, hi = _bbox(sel)
            self.mesh.cover(lo, hi)
        W, H = self.opts.size
        view = make_view(self.opts.camera, sel, W / H, self.region)
        img = self.renderer.render(sel, view)
        n_ok = int(valid_vehicles(sel).sum())
        text = f"t = {t:.2f} s"
        if len(sel) > 1:
            text += f"   {n_ok}/{len(sel)} vehicles"
        if self.label:
            text += f"   {self.label}"
        img = stamp(img, text, self.colorbar)
        self.render_s += time.perf_counter() - t0
        return img

    def frame(self, points: np.ndarray, t: float) -> Path:
        """Render and write the next frame (PNG, and the video)."""
        img = self.render(points, t)
        t0 = time.perf_counter()
        path = self.frames_dir / f"frame_{self.n_written:05d}.png"
        save_png(path, img)
        if self.video is not None:
            self.video.append(img)
        self.n_written += 1
        self.write_s += time.perf_counter() - t0
        return path

    def finish(self) -> dict:
        """Close the video; a summary of what was written and how fast."""
        t0 = time.perf_counter()
        video = self.video.close() if self.video is not None else None
        self.write_s += time.perf_counter() - t0
        self.renderer.close()
        total = self.render_s + self.write_s
        stats = {"backend": self.backend, "frames": self.n_written, "frames_dir": str(self.frames_dir),
                 "video": str(video) if video else None, "render_s": self.render_s,
                 "write_s": self.write_s,
                 "fps": self.n_written / total if total > 0 else float("nan"),
                 "render_fps": self.n_written / self.render_s if self.render_s > 0 else float("nan")}
        self._say(f"rendered {self.n_written} frames ({self.backend}, {self.opts.size[0]}x{self.opts.size[1]}) "
                  f"at {stats['fps']:.1f} frames/s ({stats['render_fps']:.1f} drawing only) into "
                  f"{self.frames_dir}" + (f" and {video}" if video else ""))
        return stats


def _bbox(points: np.ndarray):
    p = points.reshape(-1, 3)
    p = p[np.isfinite(p).all(axis=1)]
    if len(p) == 0:
        return np.array([-1.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.0])
    return p.min(axis=0), p.max(axis=0)
