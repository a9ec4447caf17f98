"""``taichi-vehicle render DIR`` and the ``--render`` options of ``taichi-vehicle run``.

    taichi-vehicle render DIR [--every K] [--vehicles 0,5,9 | --all] [--size 1280x720]
        [--camera follow|fixed|top] [--video mp4|gif|none] [--frames png|none] [--backend auto|ggui|mpl]
    taichi-vehicle run SCENE --render [--render-every K] [--render-vehicles 0,5 | --render-all] ...

``render DIR`` defaults to every frame at 1280x720; ``run --render`` to every 2nd frame at
960x540 (the video still plays in real time, at half the frame rate), so that rendering on a
CPU (software Vulkan) does not take several times the physics. What was used is in the
returned summary's ``settings`` and in ``DIR/render.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from .common import Topology, parse_size
from .session import BACKENDS, CAMERAS, LIVE_DEFAULTS, FrameRenderer, Options


def _options(p, prefix: str, dest: str = "render_", defaults: Options | None = None) -> None:
    """The render options, named ``--{prefix}every`` etc. with dests ``render_every`` etc.;
    ``defaults``: the Options whose values are the defaults (``Options()`` for ``render DIR``,
    :func:`live_options` for ``run --render``)."""
    d = defaults or Options()
    size = f"{d.size[0]}x{d.size[1]}"
    a = lambda name, **kw: p.add_argument(f"--{prefix}{name}", dest=dest + name.replace("-", "_"), **kw)  # noqa: E731
    a("every", type=int, default=d.every, metavar="K",
      help=f"render every K-th frame (default {d.every}; 1: every frame)")
    g = p.add_mutually_exclusive_group()
    g.add_argument(f"--{prefix}vehicles", dest=dest + "vehicles", default=None, metavar="0,5,9",
                   help="vehicles to draw (default: vehicle 0)")
    g.add_argument(f"--{prefix}all", dest=dest + "all", action="store_true",
                   help="draw every vehicle of the batch, each in its own colour")
    a("size", default=size, metavar="WxH", help=f"frame size in pixels (default {size})")
    a("camera", choices=CAMERAS, default=d.camera,
      help="follow the drawn vehicles, a fixed view of the whole run, or a top view (default follow)")
    a("video", choices=("mp4", "gif", "none"), default=d.video or "none",
      help=f"video written beside the frames (default {d.video or 'none'})")
    a("frames", choices=("png", "none"), default="png" if d.frames else "none",
      help="PNG frames in frames/, or none (only the video; faster) (default png)")
    a("backend", choices=BACKENDS, default=d.backend,
      help="ggui (Taichi, Vulkan), mpl (matplotlib) or auto: ggui where Vulkan works, else mpl")
    a("fps", type=float, default=None, metavar="FPS",
      help="video frame rate (default: real time, 1 / (frame interval x K), at most 60)")
    a("color-by", default=None, metavar="PARAM",
      help="colour the vehicles by a ground parameter, e.g. A (default: one colour each)")


def live_options() -> Options:
    """``run --render``'s defaults: :data:`~.session.LIVE_DEFAULTS` over ``Options()``."""
    return replace(Options(), **LIVE_DEFAULTS)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dir", help="a run's output folder (trajectory.npz recorded with --points)")
    _options(p, "")
    p.add_argument("--quiet", action="store_true", help="no progress messages")


def add_live_arguments(p: argparse.ArgumentParser) -> None:
    """``run``'s options: --render and the render options prefixed with ``render-``."""
    p.add_argument("--render", action="store_true",
                   help="render frames and a video while running (see the render-* options)")
    _options(p, "render-", defaults=live_options())


def options_from_args(args) -> Options:
    video = args.render_video
    if int(args.render_every) < 1:
        raise ValueError(f"every {args.render_every}: must be 1 or more")
    if args.render_fps is not None and not args.render_fps > 0:
        raise ValueError(f"fps {args.render_fps}: must be positive")
    frames = getattr(args, "render_frames", "png") != "none"
    if not frames and video == "none":
        raise ValueError("--frames none with --video none: nothing would be written")
    return Options(size=parse_size(args.render_size), camera=args.render_camera,
                   every=int(args.render_every), video=None if video == "none" else video,
                   backend=args.render_backend, fps=args.render_fps, quiet=getattr(args, "quiet", False),
                   frames=frames)


def choose_vehicles(args, n: int) -> np.ndarray:
    if args.render_all:
        return np.arange(n)
    if not args.render_vehicles:
        return np.array([0])
    try:
        v = np.array([int(s) for s in str(args.render_vehicles).split(",") if s.strip()])
    except ValueError:
        raise ValueError(f"vehicles {args.render_vehicles!r}: expected indices such as 0,5,9") from None
    bad = v[(v < 0) | (v >= n)]
    if len(v) == 0 or len(bad):
        raise ValueError(f"vehicles {args.render_vehicles!r}: indices must be 0..{n - 1}")
    return v


def color_values(name, scene_dict: dict, ground_params: np.ndarray):
    """Per-vehicle values of ground parameter ``name`` (or None)."""
    if not name:
        return None
    names = list(scene_dict["ground"].get("params", {}))
    key = name.removeprefix("ground.params.")
    if key not in names:
        raise ValueError(f"--color-by {name!r}: not a ground parameter (these are: {', '.join(names) or 'none'})")
    return np.asarray(ground_params)[:, names.index(key)]


def render_dir(run_dir, vehicles=None, opts: Options | None = None, color_by: str | None = None) -> dict:
    """Render a finished run (``trajectory.npz`` with points, ``summary.json``); returns the
    :meth:`FrameRenderer.finish` summary. ``vehicles``: indices (default [0])."""
    run_dir = Path(run_dir)
    opts = opts or Options()
    with np.load(run_dir / "trajectory.npz") as z:
        data = {k: z[k] for k in z.files}
    if "points" not in data:
        raise ValueError(f"{run_dir / 'trajectory.npz'} has no points: run with --points (or use run --render)")
    scene = json.loads((run_dir / "summary.json").read_text())["scene"]
    pts, t = data["points"], data["t"]
    B = pts.shape[1]
    vehicles = np.arange(1) if vehicles is None else np.asarray(vehicles, dtype=int)
    if "body_com" in data:                     # diverged frames: NaN records, not drawn
        pts = np.where(np.isfinite(data["body_com"])[:, :, None, :].all(-1, keepdims=True), pts, np.nan)
    frames = np.arange(0, len(t), opts.every)
    sel = pts[frames][:, vehicles]
    fin = sel[np.isfinite(sel).all(-1)]
    region = (fin.min(0), fin.max(0)) if len(fin) else (np.full(3, -1.0), np.full(3, 1.0))
    W = int(data.get("n_wheels", 4))
    topo = Topology.build(int(data.get("n_rim", (pts.shape[2] - 2 * W) // W)), data.get("springs"), W,
                          data.get("wheel_centres"), data.get("body_lines"))
    gp = data.get("ground_params", np.zeros((B, 1)))
    dt = float(t[1] - t[0]) if len(t) > 1 else float(scene["run"]["frame_interval"])
    terrain = None
    if (run_dir / "terrain.npz").exists():        # a heightmap ground: its terrains, as run
        from ..terrain import TerrainSet
        terrain = TerrainSet.load(run_dir / "terrain.npz")
    fr = FrameRenderer(run_dir, scene, topo, gp, vehicles, pts[0], dt, opts, region=region,
                       color_values=color_values(color_by, scene, gp), color_label=color_by, terrain=terrain)
    from tqdm import tqdm

    try:
        for f in tqdm(frames, unit="frame", desc=f"render {run_dir.name}", disable=opts.quiet or None,
                      file=sys.stderr):
            fr.frame(pts[f], float(t[f]))
    except BaseException:
        fr.close()
        raise
    return fr.finish()


def main(args) -> int:
    try:
        opts = options_from_args(args)
        run_dir = Path(args.dir)
        if not (run_dir / "trajectory.npz").exists():
            print(f"error: {run_dir / 'trajectory.npz'} not found", file=sys.stderr)
            return 2
        with np.load(run_dir / "trajectory.npz") as z:
            B = z["body_com"].shape[1]
        render_dir(run_dir, choose_vehicles(args, B), opts, args.render_color_by)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except RuntimeError as exc:          # GGUI forced where it cannot run, a missing video library
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


class LiveRenderer:
    """What ``run --render`` drives: :meth:`frame` after every frame, :meth:`finish` at the end."""

    def __init__(self, args, sim, out_dir):
        from ..config.scene import SceneError

        try:
            opts = options_from_args(args)
            vehicles = choose_vehicles(args, sim.n_vehicles)
            scene = sim.scene.to_dict()
            gp = sim.batch.ground_params
            cv = color_values(args.render_color_by, scene, gp)
        except ValueError as exc:
            raise SceneError(f"--render: {exc}") from None
        topo = Topology.of_batch(sim.batch)
        try:
            self.fr = FrameRenderer(out_dir, scene, topo, gp, vehicles, sim.points(), sim.steps_per_frame * sim.dt,
                                    opts, color_values=cv, color_label=args.render_color_by,
                                    terrain=sim.batch.terrain)
        except RuntimeError as exc:      # GGUI forced where it cannot run, no video library
            raise SceneError(f"--render: {exc}") from None
        self.stats = None

    def frame(self, records) -> None:
        index = records.n_frames - 1
        if not self.fr.due(index):
            return
        pts = np.array(records.parts["points"][-1][-1], dtype=float)
        com = records.parts["body_com"][-1][-1]
        pts[~np.isfinite(com).all(-1)] = np.nan
        self.fr.frame(pts, records.t0 + records.dt_frame * index)

    def finish(self) -> dict:
        """The :meth:`FrameRenderer.finish` summary: frames, video, ``settings`` (size,
        every, camera, backend, vehicles, video fps ...) and timings."""
        if self.stats is None:
            self.stats = self.fr.finish()
        return self.stats


def live_renderer(args, sim, out_dir) -> LiveRenderer:
    return LiveRenderer(args, sim, out_dir)
