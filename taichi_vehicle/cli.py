"""The command line: ``taichi-vehicle run|sweep|render|bench`` (also ``python -m taichi_vehicle``)."""

from __future__ import annotations

import argparse
import importlib
import sys
import time
from pathlib import Path

import numpy as np

from .scene import SceneError

# subcommand -> module providing add_arguments(parser) and main(args) -> int
COMMANDS = {
    "run": ("taichi_vehicle.cli", "run a scene and write trajectory.npz, summary.json, speed.png"),
    "sweep": ("taichi_vehicle.sweep.command", "run a parameter sweep as one batch of vehicles"),
    "render": ("taichi_vehicle.render.command", "render a finished run into PNG frames and a video"),
    "bench": ("taichi_vehicle.benchcmd", "throughput benchmark (tools/bench.py)"),
}


def add_common(p: argparse.ArgumentParser) -> None:
    """Options shared by the commands that simulate."""
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scene value, e.g. --set ground.friction=0.9 (repeatable)")
    p.add_argument("--arch", choices=("cpu", "cuda", "vulkan"), default="cpu", help="Taichi backend")
    p.add_argument("--fp", choices=("32", "64"), default=None,
                   help="float precision (default: the scene's run.precision)")
    p.add_argument("--fast-math", action="store_true",
                   help="let LLVM reorder floating-point arithmetic: ~30%% faster for one vehicle, "
                        "slower for batches, and results then differ in round-off between batch "
                        "sizes (default: IEEE arithmetic, bit-identical at every lane width)")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scene", nargs="?", default=None,
                   help="scene file or bundled scene name (default: plain_ground)")
    p.add_argument("--out", default=None, help="output folder (default: runs/<scene name>)")
    p.add_argument("--vehicles", type=int, default=None, help="number of vehicles (replicated)")
    p.add_argument("--points", action="store_true", help="also record every point at every frame")
    p.add_argument("--lanes", type=int, default=None,
                   help="vehicles per thread in SIMD lanes (default: from the number of "
                        "vehicles, up to 8 in f32 and 2 in f64, 1 for a single vehicle; "
                        "the results do not depend on it)")
    p.add_argument("--plot-vehicles", default=None, help="vehicles drawn in speed.png, e.g. 0,5,9")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_common(p)
    try:
        from .render.command import add_live_arguments
    except ImportError:
        return
    add_live_arguments(p)


def fast_math_enabled() -> bool:
    import taichi as ti
    return bool(ti.lang.impl.current_cfg().fast_math)


def prepare(args, extra_overrides=None):
    """Load the scene with overrides, initialise Taichi; return the scene."""
    from . import load_scene
    from .runtime import init

    overrides = list(args.overrides or [])
    if getattr(args, "vehicles", None) is not None:
        overrides.append(f"run.vehicles={args.vehicles}")
    if args.fp is not None:
        overrides.append(f'run.precision="f{args.fp}"')
    overrides += extra_overrides or []
    scene = load_scene(args.scene, overrides)
    init(arch=args.arch, fp=scene["run.precision"][1:], fast_math=bool(getattr(args, "fast_math", False)))
    return scene


def summarize(scene, arrays: dict, status: np.ndarray, diverged_step: np.ndarray, extra=None) -> dict:
    """The resolved scene and per-vehicle results."""
    com, vel = arrays["body_com"], arrays["body_vel"]
    speed = np.linalg.norm(vel, axis=-1)
    steps = np.linalg.norm(np.diff(com, axis=0), axis=-1)
    vehicles = []
    for b in range(com.shape[1]):
        good = np.isfinite(com[:, b, 0])
        last = int(np.flatnonzero(good)[-1]) if good.any() else 0
        vehicles.append({
            "vehicle": b,
            "final_position": com[last, b].tolist(),
            "max_speed": float(np.nanmax(speed[:, b])) if good.any() else None,
            "distance_travelled": float(np.nansum(steps[:, b])),
            "status": "diverged" if status[b] else "ok",
            "diverged_at_step": int(diverged_step[b]) if status[b] else None,
        })
    out = {"scene": scene.to_dict(), "scene_file": scene.source, "frames": int(com.shape[0]),
           "vehicles": vehicles}
    out.update(extra or {})
    return out


def write_outputs(out: Path, scene, sim, rec, timings: dict, plot_vehicles=None) -> dict:
    from .io import save_json, save_npz
    from .plots import speed_plot

    arrays = rec.as_arrays()
    st = sim.body_state()
    topo = {}
    if "points" in arrays:
        topo = {"springs": sim.batch.springs(), "point_group": sim.batch.point_group(),
                "n_rim": np.int64(sim.n_rim)}
    save_npz(out / "trajectory.npz", status=st["status"], ground_params=sim.batch.ground_params,
             **topo, **arrays)
    summary = summarize(scene, arrays, st["status"], st["diverged_step"],
                        {"steps": sim.step_count, "timings_s": timings,
                         "kernel": {"lanes": sim.lanes.L, "fast_math": fast_math_enabled()}})
    save_json(out / "summary.json", summary)
    speed_plot(out / "speed.png", np.linalg.norm(arrays["body_vel"], axis=-1),
               title=Path(scene.source).stem, vehicles=plot_vehicles,
               frame_interval=sim.steps_per_frame * sim.dt)
    return summary


def main_run(args) -> int:
    from tqdm import tqdm

    from . import Simulator
    from .record import Records

    t0 = time.perf_counter()
    scene = prepare(args)
    out = Path(args.out or Path("runs") / Path(scene.source).stem)
    sim = Simulator(scene, lanes=args.lanes)
    sim.compile()
    t_build = time.perf_counter()
    live = None
    if getattr(args, "render", False):
        from .render.command import live_renderer
        live = live_renderer(args, sim, out)
    n_frames = scene.n_frames
    bar = tqdm(total=n_frames, unit="frame", disable=args.quiet or None, file=sys.stderr,
               desc=Path(scene.source).stem)
    interrupted = False
    render_s = 0.0
    first_frames_at = None

    def on_frames(r, k):
        nonlocal render_s, first_frames_at
        if first_frames_at is None:
            first_frames_at = time.time()    # the start-up benchmark's end point
        bar.update(k)
        if live is not None:
            t = time.perf_counter()
            live.frame(r)
            render_s += time.perf_counter() - t

    points = args.points or live is not None
    rec = Records.start(sim, points)
    if live is not None:
        live.frame(rec)
    try:
        sim.run(points=points, on_frames=on_frames, records=rec,
                chunk_frames=max(1, min(sim.max_chunk, 25)))
    except KeyboardInterrupt:
        interrupted = True
        print("\ninterrupted: writing the frames computed so far", file=sys.stderr)
    physics_s = rec.physics_s
    bar.close()
    if live is not None:
        t = time.perf_counter()
        live.finish()
        render_s += time.perf_counter() - t
    timings = {"setup_and_compile": t_build - t0, "physics": physics_s, "render": render_s,
               "wall": time.perf_counter() - t0,
               "first_frames_done_unix": first_frames_at}   # time.time() after the first chunk
    plot = [int(v) for v in args.plot_vehicles.split(",")] if args.plot_vehicles else None
    summary = write_outputs(out, scene, sim, rec, timings, plot)
    if interrupted:
        summary_path = out / "summary.json"
        print(f"partial results ({rec.n_frames} frames) in {summary_path.parent}", file=sys.stderr)
        return 130
    n_div = sum(v["status"] == "diverged" for v in summary["vehicles"])
    vs = sim.step_count * sim.n_vehicles / max(physics_s, 1e-12)
    print(f"{Path(scene.source).stem}: {sim.n_vehicles} vehicle(s), {sim.step_count} steps, "
          f"{rec.n_frames} frames; physics {physics_s:.2f} s ({vs / 1e6:.2f} M vehicle-steps/s), "
          f"render {render_s:.2f} s, setup+compile {t_build - t0:.2f} s; "
          f"{n_div} diverged; outputs in {out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="taichi-vehicle", description=__doc__)
    sub = parser.add_subparsers(dest="command")
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text)
        try:
            mod = sys.modules[__name__] if module == __name__ else importlib.import_module(module)
        except ImportError as exc:
            p.set_defaults(_missing=f"{name}: not available ({exc})")
            continue
        mod.add_arguments(p)
        p.set_defaults(_main=main_run if mod is sys.modules[__name__] else mod.main)
    return parser


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    if not argv or argv[0] not in COMMANDS and argv[0] not in ("-h", "--help"):
        argv = ["run", *argv]          # `taichi-vehicle [SCENE]` is `taichi-vehicle run [SCENE]`
    args = parser.parse_args(argv)
    if getattr(args, "_missing", None):
        print(f"taichi-vehicle {args._missing}", file=sys.stderr)
        return 2
    try:
        return int(args._main(args) or 0)
    except SceneError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
