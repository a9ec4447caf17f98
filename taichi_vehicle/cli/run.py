"""``taichi-vehicle run``: one batch of a scene, its trajectory, summary, plots and frames.
The simulation is imported when the command runs, not when its options are read (``--help``
loads no Taichi)."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from .common import add_common, positive_int, prepare


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scene", nargs="?", default=None,
                   help="scene file or bundled scene name (default: plain_ground)")
    p.add_argument("--out", default=None, help="output folder (default: runs/<scene name>)")
    p.add_argument("--vehicles", type=positive_int, default=None, help="number of vehicles (replicated)")
    p.add_argument("--points", action="store_true", help="also record every point at every frame")
    p.add_argument("--lanes", type=positive_int, default=None,
                   help="vehicles per thread in SIMD lanes (default: from the number of "
                        "vehicles, up to 8 in f32 and 2 in f64, 1 for a single vehicle; "
                        "the results do not depend on it)")
    p.add_argument("--plot-vehicles", default=None, help="vehicles drawn in speed.png, e.g. 0,5,9")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_common(p)
    try:
        from ..render.command import add_live_arguments
    except ImportError:
        return
    add_live_arguments(p)


def penetration_report(scene, sim) -> tuple[np.ndarray, list[int]]:
    """(B,) deepest penetration of each vehicle so far as a fraction of its wheel radius,
    and the vehicles beyond ``run.max_penetration``."""
    depth = sim.body_state()["max_penetration"]
    frac = depth / sim.batch.values["vehicle.wheel_radius"]
    return frac, [int(b) for b in np.flatnonzero(frac > scene["run.max_penetration"])]


def summarize(scene, arrays: dict, status: np.ndarray, diverged_step: np.ndarray, extra=None,
              penetration: np.ndarray | None = None, initial_depth: np.ndarray | None = None) -> dict:
    """The resolved scene and per-vehicle results."""
    com, vel = arrays["body_com"], arrays["body_vel"]
    speed = np.linalg.norm(vel, axis=-1)
    steps = np.linalg.norm(np.diff(com, axis=0), axis=-1)
    bound = scene["run.max_penetration"]
    vehicles = []
    for b in range(com.shape[1]):
        good = np.isfinite(com[:, b, 0])
        last = int(np.flatnonzero(good)[-1]) if good.any() else 0
        v = {
            "vehicle": b,
            "final_position": com[last, b].tolist(),
            "max_speed": float(np.nanmax(speed[:, b])) if good.any() else None,
            "distance_travelled": float(np.nansum(steps[:, b])),
            "status": "diverged" if status[b] else "ok",
            "diverged_at_step": int(diverged_step[b]) if status[b] else None,
        }
        if penetration is not None:
            v["max_penetration_rel"] = float(penetration[b])
            v["penetration_exceeded"] = bool(penetration[b] > bound)
        if initial_depth is not None:
            v["initial_penetration_m"] = float(initial_depth[b])
        vehicles.append(v)
    out = {"scene": scene.to_dict(), "scene_file": scene.source, "frames": int(com.shape[0]),
           "vehicles": vehicles}
    out.update(extra or {})
    return out


def write_outputs(out: Path, scene, sim, rec, timings: dict, plot_vehicles=None, extra=None) -> dict:
    """trajectory.npz, summary.json and speed.png in ``out``."""
    from ..io import save_json, save_npz
    from ..analysis.plots import path_plot, speed_plot
    from ..sim.runtime import runtime_info

    arrays = rec.as_arrays()
    st = sim.body_state()
    topo = {}
    if "points" in arrays:
        topo = {"springs": sim.batch.springs(), "point_group": sim.batch.point_group(),
                "n_rim": np.int64(sim.n_rim), "n_wheels": np.int64(sim.batch.n_wheels),
                "wheel_centres": sim.batch.kingpin[0]}
        lines = sim.batch.body_lines()
        if lines is not None:                         # several bodies: their rings and joints
            topo["body_lines"] = lines
    pen, flagged = penetration_report(scene, sim)
    save_npz(out / "trajectory.npz", status=st["status"], ground_params=sim.batch.ground_params,
             max_penetration_rel=pen, wheel_contact=arrays["wheel_normal_force"] > 0,
             **topo, **arrays)
    if sim.batch.terrain is not None:     # a heightmap ground: its terrains (render reads them)
        sim.batch.terrain.save(out / "terrain.npz")
        extra = {**(extra or {}), "terrains": sim.batch.terrain.describe(),
                 "terrain_index": sim.batch.terrain_index}
    info = runtime_info()
    summary = summarize(scene, arrays, st["status"], st["diverged_step"],
                        {"steps": sim.step_count, "timings_s": timings,
                         "kernel": {"lanes": sim.lanes.L, "fast_math": info["fast_math"]},
                         "runtime": {k: info[k] for k in ("arch_requested", "arch", "fallback",
                                                          "threads", "cpu_count", "cpu_model")},
                         "penetration_bound_rel": scene["run.max_penetration"],
                         "penetration_exceeded": flagged, **(extra or {})},
                        penetration=pen, initial_depth=(extra or {}).pop("_initial_depth", None))
    save_json(out / "summary.json", summary)
    speed_plot(out / "speed.png", np.linalg.norm(arrays["body_vel"], axis=-1), arrays["t"],
               title=Path(scene.source).stem, vehicles=plot_vehicles,
               diverged_t=np.where(st["status"] != 0, st["diverged_step"] * sim.dt, np.nan))
    path_plot(out / "path.png", arrays["body_com"], title=Path(scene.source).stem, vehicles=plot_vehicles)
    return summary


def _vehicle_list(idx: list[int], most: int = 8) -> str:
    shown = ", ".join(str(i) for i in idx[:most])
    return shown + (f" and {len(idx) - most} more" if len(idx) > most else "")


def main_run(args) -> int:
    from .. import Simulator
    from ..model.placement import check_initial_placement
    from ..io import check_output_dir, start_run_dir, write_or_rescue
    from ..sim.record import Records
    from ..sweep.progress import Progress

    t0 = time.perf_counter()
    scene_name = Path(args.scene).stem if args.scene else "plain_ground"
    scene = prepare(args)               # a bad scene leaves no output folder behind
    out = check_output_dir(args.out or Path("runs") / scene_name)   # before anything is computed
    if scene.has_sweep:
        print(f"note: {scene.source} has a [sweep] table; 'taichi-vehicle sweep {args.scene}' runs "
              f"the sweep, 'run' runs one batch of the scene as it is", file=sys.stderr)
    sim = Simulator(scene, lanes=args.lanes)
    depth0, placement_warning = check_initial_placement(sim.batch, scene)
    if placement_warning:
        print(f"warning: {placement_warning}", file=sys.stderr)
    start_run_dir(out)                  # remove what a previous run wrote here ...
    from ..render.outputs import clear_render
    clear_render(out)                   # ... and its frames and video
    sim.compile()
    t_build = time.perf_counter()
    live = None
    if getattr(args, "render", False):
        from ..render.command import live_renderer
        live = live_renderer(args, sim, out)
    n_frames = scene.n_frames
    bar = Progress(n_frames, unit="frame", desc=Path(scene.source).stem, quiet=args.quiet)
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
        sim.run(points=points, on_frames=on_frames, records=rec)
    except KeyboardInterrupt:
        interrupted = True
        print("\ninterrupted: writing the frames computed so far", file=sys.stderr)
    physics_s = rec.physics_s
    bar.close()
    render_info = None
    if live is not None and not interrupted:
        t = time.perf_counter()
        render_info = live.finish()
        render_s += time.perf_counter() - t
    timings = {"setup_and_compile": t_build - t0, "physics": physics_s, "render": render_s,
               "wall": time.perf_counter() - t0,
               "first_frames_done_unix": first_frames_at}   # time.time() after the first chunk
    plot = [int(v) for v in args.plot_vehicles.split(",")] if args.plot_vehicles else None
    extra = {"interrupted": interrupted, "frames_done": rec.n_frames - 1, "frames_planned": n_frames,
             "warnings": list(scene.warnings) + ([placement_warning] if placement_warning else []),
             "_initial_depth": depth0}
    if render_info is not None:
        extra["render"] = render_info
    written = {}

    def write(folder):
        written["summary"] = write_outputs(folder, scene, sim, rec, timings, plot, dict(extra))

    out = write_or_rescue(out, write)
    summary = written["summary"]
    if interrupted:
        print(f"partial results ({rec.n_frames - 1} of {n_frames} frames) in {out}", file=sys.stderr)
        return 130
    n_div = sum(v["status"] == "diverged" for v in summary["vehicles"])
    flagged = summary["penetration_exceeded"]
    vs = sim.step_count * sim.n_vehicles / max(physics_s, 1e-12)
    deep = ""
    if flagged:
        worst = max(v["max_penetration_rel"] for v in summary["vehicles"])
        deep = (f"; WARNING {len(flagged)} vehicle(s) ({_vehicle_list(flagged)}) went deeper into "
                f"the ground than run.max_penetration = {scene['run.max_penetration']:g} wheel "
                f"radii (up to {worst:.2f}): results unreliable, is run.dt = {sim.dt:g} too large?")
    print(f"{Path(scene.source).stem}: {sim.n_vehicles} vehicle(s), {sim.step_count} steps, "
          f"{rec.n_frames} frames; physics {physics_s:.2f} s ({vs / 1e6:.2f} M vehicle-steps/s), "
          f"render {render_s:.2f} s, setup+compile {t_build - t0:.2f} s; "
          f"{n_div} diverged{deep}; outputs in {out}")
    return 0


main = main_run
