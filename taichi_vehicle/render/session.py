"""One rendering: the chosen vehicles, ground mesh, camera, backend, PNG frames and video.

:class:`FrameRenderer` takes one frame at a time (all B vehicles' points) so that a
finished run (``render DIR``) and a running one (``run --render``) go the same way. Frames
are drawn in the calling thread and written (PNG, video) by one background thread, in
order, at most a few frames behind, so that PNG and H.264 encoding overlap the next frame's
drawing (and the physics of a live run).
"""

from __future__ import annotations

import queue
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .common import Topology, make_view, stamp, valid_vehicles, vehicle_colors
from .ground_mesh import ground_for
from .outputs import FRAME_PATTERN, FRAMES_DIR, MANIFEST, clear_render, frame_name, write_manifest
from .video import PNG_COMPRESS_LEVEL, VideoWriter, save_png

BACKENDS = ("auto", "ggui", "mpl")
CAMERAS = ("follow", "fixed", "top")
MAX_VERTICES = {"ggui": 40000, "mpl": 2500}   # ground grid size of each backend


@dataclass
class Options:
    """Render settings. The defaults are ``render DIR``'s; ``run --render`` has its own
    (:data:`LIVE_DEFAULTS`: a smaller frame and every 2nd frame, so rendering does not
    dominate the run)."""

    size: tuple = (1280, 720)
    camera: str = "follow"
    every: int = 1
    video: str | None = "mp4"       # "mp4", "gif" or None
    backend: str = "auto"
    fps: float | None = None        # default: real time (1 / (frame interval * every))
    quiet: bool = False
    frames: bool = True             # write the PNG frames (False: only the video)


# ``run --render``'s defaults, where they differ from Options' (``render DIR``'s)
LIVE_DEFAULTS = {"size": (960, 540), "every": 2}
WRITE_QUEUE = 4                     # frames the writer thread may be behind


def taichi_ready() -> bool:
    """Whether ``ti.init`` has been called in this process (GGUI needs a runtime)."""
    import taichi as ti

    return ti.lang.impl.get_runtime().prog is not None


def make_backend(name: str, size, topo, mesh_factory, colors, say=print):
    """The renderer of backend ``name``; ``auto`` tries GGUI and falls back to matplotlib,
    saying so in one line. ``mesh_factory(backend_name)`` builds the ground mesh."""
    from .ggui import GGUIUnavailable

    if name in ("auto", "ggui"):
        from ..sim.runtime import init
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
                 color_values=None, color_label: str | None = None, label: str = "", terrain=None):
        self.out = Path(out_dir)
        self.opts = opts
        self.vehicles = np.asarray(vehicles, dtype=int)
        self.topo = topo
        self.label = label
        self.frames_dir = self.out / FRAMES_DIR
        if not opts.frames and not opts.video:
            raise ValueError("nothing to write: no PNG frames and no video")
        self.out.mkdir(parents=True, exist_ok=True)
        clear_render(self.out)          # exactly what an earlier render here wrote (render.json)
        if opts.frames:
            self.frames_dir.mkdir(parents=True, exist_ok=True)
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
            return ground_for(scene_dict, gp[0], lo, hi, MAX_VERTICES[backend], extra=extra, terrain=terrain)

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
        self.render_s = 0.0             # drawing, in this thread
        self.write_s = 0.0              # PNG and video writing, in the writer thread
        self.wait_s = 0.0               # this thread waiting for the writer
        self.settings = {
            "size": [int(v) for v in opts.size], "every": every, "camera": opts.camera,
            "backend": self.backend, "backend_requested": opts.backend,
            "vehicles": [int(v) for v in self.vehicles], "color_by": self.colorbar[0] if self.colorbar else None,
            "frames": "png" if opts.frames else None, "png_compress_level": PNG_COMPRESS_LEVEL,
            "video": opts.video, "video_fps": self.fps, "frame_interval_s": float(dt_frame),
        }
        self._video_name = self.video.path.name if self.video is not None else None
        self._manifest(complete=False)
        self._queue: queue.Queue = queue.Queue(maxsize=WRITE_QUEUE)
        self._error: BaseException | None = None
        self._writer = threading.Thread(target=self._write_loop, name="taichi-vehicle-render-writer", daemon=True)
        self._writer.start()
        self._finished = None
        self._closed = False
        if self.live and opts.camera == "fixed":
            # the fixed camera of a live run frames the start with room to move along x
            self.region = (self.region[0] - [5.0, 2.0, 0.0], self.region[1] + [5.0, 2.0, 0.0])

    def _manifest(self, complete: bool, video=None) -> None:
        """Record (before writing them) the files this render writes, so the next render
        into this folder removes exactly those (:func:`~.outputs.clear_render`)."""
        write_manifest(self.out, {
            "complete": complete, "frames_dir": FRAMES_DIR, "frame_pattern": FRAME_PATTERN,
            "frames": self.n_written if self.opts.frames else 0,
            "video": video if complete else self._video_name, "settings": self.settings})

    def _write_loop(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            if self._error is not None:       # after a failure: drain, so frame() never blocks
                continue
            path, img = item
            t0 = time.perf_counter()
            try:
                if path is not None:
                    save_png(path, img)
                if self.video is not None:
                    self.video.append(img)
            except BaseException as exc:      # noqa: BLE001 - raised again in frame()/finish()
                self._error = exc
            self.write_s += time.perf_counter() - t0

    def _raise_write_error(self) -> None:
        if self._error is not None:
            raise RuntimeError(f"writing frames into {self.out} failed: {self._error}") from self._error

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

    def frame(self, points: np.ndarray, t: float) -> Path | None:
        """Render the next frame and hand it to the writer (PNG, and the video); the PNG's
        path (written by the time :meth:`finish` returns), or None without PNG frames."""
        self._raise_write_error()
        img = self.render(points, t)
        path = self.frames_dir / frame_name(self.n_written) if self.opts.frames else None
        self.n_written += 1
        if path is not None:
            self._manifest(complete=False)      # listed before it is written
        t0 = time.perf_counter()
        self._queue.put((path, img))
        self.wait_s += time.perf_counter() - t0
        return path

    def _stop_writer(self) -> None:
        if self._writer.is_alive():
            self._queue.put(None)
            self._writer.join()

    def finish(self) -> dict:
        """Wait for the writer, close the video; a summary of what was written, with which
        settings (``settings``) and how fast. Safe to call twice (returns the same)."""
        if self._finished is not None:
            return self._finished
        if self._closed:
            raise RuntimeError("this render was closed (given up) before it finished")
        t0 = time.perf_counter()
        try:
            self._stop_writer()
            video = self.video.close() if self.video is not None else None
        finally:
            self._closed = True
            self.renderer.close()
        self.wait_s += time.perf_counter() - t0
        self._raise_write_error()
        self._manifest(complete=True, video=video.name if video else None)
        busy = self.render_s + self.wait_s      # this thread's time in frame() and finish()
        stats = {"backend": self.backend, "frames": self.n_written,
                 "frames_dir": str(self.frames_dir) if self.opts.frames else None,
                 "video": str(video) if video else None, "manifest": str(self.out / MANIFEST),
                 "settings": dict(self.settings),
                 "render_s": self.render_s, "write_s": self.write_s, "wait_s": self.wait_s,
                 "fps": self.n_written / busy if busy > 0 else None,
                 "render_fps": self.n_written / self.render_s if self.render_s > 0 else None}
        W, H = self.opts.size
        where = " and ".join(str(v) for v in (stats["frames_dir"], video) if v)
        K = self.settings["every"]
        self._say(f"rendered {self.n_written} frames ({self.backend}, {W}x{H}, "
                  f"{'every frame' if K == 1 else f'1 frame in {K}'}"
                  + (f", video at {self.fps:g} frames/s" if video else "")
                  + f") at {stats['fps'] or 0:.1f} frames/s ({stats['render_fps'] or 0:.1f} drawing only) into {where}")
        self._finished = stats
        return stats

    def close(self) -> None:
        """Give up without finishing (an error elsewhere): stop the writer, close the video
        (what was written of it), free the window; best effort, raises nothing. The frames
        written so far stay, listed in ``render.json`` (``complete: false``)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._stop_writer()
            if self.video is not None:
                self.video.close()
        except Exception:  # noqa: BLE001 - called while another error propagates
            pass
        finally:
            self.renderer.close()


def _bbox(points: np.ndarray):
    p = points.reshape(-1, 3)
    p = p[np.isfinite(p).all(axis=1)]
    if len(p) == 0:
        return np.array([-1.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.0])
    return p.min(axis=0), p.max(axis=0)
