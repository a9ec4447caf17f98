"""Throughput benchmark: the Taichi kernels (f32, f64) against the vectorised NumPy
reference (taichi_vehicle/reference/numpy_step.py) on 1 and 2 processes, and simulated vehicle-seconds per
wall second of an integration scheme and time step against the paper's scheme at dt = 5e-5.

    python tools/bench.py                       # the full run (several minutes; quiet machine!)
    python tools/bench.py --quick               # about a minute: B in {1, 256, 4096}, 1 repeat
    python tools/bench.py --json out.json --plot out.png
    python tools/bench.py --quick --sizes 4096 --fp 32 --integrator split_euler --dt 1e-3,2e-3
    python tools/bench.py --quick --sizes 4096 --fp 32 --impls taichi --ground heightmap

It prints the machine first (CPU model, family/model/stepping, SIMD flags, cores and the
GEMM peak of tools/peak_flops.py, all recorded under ``machine`` in the JSON), then the
ratios measured side by side in the run (scheme and time step over the paper's, Taichi over
NumPy, f32 over f64, share of the peak), then the absolute figures, which differ 3-4x between
machines of this kind.

Workload (tools/bench_workload.py): the cosine-wave scene with the paper's vehicle, 16
different vehicles (ground amplitude, wheel spin, drive torque drawn per vehicle) tiled to
B, all driving. A warm-up of ``--warmup`` steps (not timed, run once with the NumPy
reference in float64 and shared by every implementation) brings them from the drop onto the
ground to a driving state; every timed launch starts from that state, so the timed window is
always the same stretch of driving (``--window`` steps at dt = 5e-5).

Schemes and time steps: ``--integrator NAME[,NAME...]`` (``run.integrator``:
semi_implicit_euler, the paper's and the default, split_euler, implicit_spokes) and ``--dt
DT[,DT...]`` (``run.dt``, default 5e-5) time every (integrator, dt) pair at every (fp, B)
with the Taichi kernels, and always the baseline, the paper's scheme at dt = 5e-5, beside it.
The warm state is the same for all: the one above, reached by the NumPy reference with the
paper's scheme at 5e-5 (the same physical state whatever the scheme timed from it). The window
(the most steps a timed launch takes from it) at another dt covers the same *simulated* time,
``--window`` x 5e-5 s (``--window`` x 5e-5 / dt steps, at least 1): every scheme drives over
(at most) the same stretch of the wave.
Each result records ``integrator``, ``dt`` and ``sim_seconds_per_s`` = vehicle_steps_per_s x
dt; ``ratios.sim_time`` (also ``sim_time_ratios``) holds, per (integrator, dt, fp, B) other
than the baseline, its sim_seconds_per_s over the baseline's at the same fp and B, printed
first. The NumPy reference implements only the paper's scheme: it is timed at dt = 5e-5 only,
and the NumPy ratios and the share of the peak concern the paper's scheme at 5e-5 only.

Grounds: ``--ground expr,heightmap`` (default expr, the workload above). ``heightmap`` times the
same 16 vehicles on cosine_wave's cosine at one amplitude, A = 0.5 (a heightmap cannot vary A
per vehicle without a terrain per vehicle), sampled into two identical ``--heightmap-shape``
(default 1024 x 1024) .npy heightmaps of 64 m x 64 m centred on the start (written once to the
cache folder or the run's temp folder), the vehicles alternating ``ground.terrain_index`` 0/1;
and beside it the expression at the same fixed A (``expr_fixedA``), like for like. The NumPy
reference has no heightmaps: both start from the fixed-A expression's warm state (the same
ground up to the interpolation error, ``heightmap.max_interp_error_m``); the grid is checked to
cover the points over warm-up and window. Rows record ``ground``, heightmap rows
``heightmap_shape`` and ``n_terrains``; ``ground_ratios`` (printed first) holds heightmap over
expr_fixedA vehicle-steps/s at the same (scheme, fp, B). Taichi only; NumPy runs on ``expr``.

Every (implementation, precision, B) runs in a fresh subprocess (``--worker``,
tools/bench_workers.py) so that ``ti.init``'s precision, the peak RSS and the compile times
are its own. Taichi compile times: ``cold`` with an empty offline cache, ``warm`` from a
second process on the same cache. Each repeat runs as many launches as it takes to fill
``--target`` seconds of stepping (compiled beforehand: no compile time in it); the figure is
the median over ``--repeats`` repeats, min and max shown. The other parts:
tools/bench_machine.py (machine), tools/bench_flops.py (flops per vehicle-step),
tools/bench_cli_start.py (CLI start-up), tools/bench_table.py (terminal table, plot),
tools/bench_report.py (the Results section of docs/PERFORMANCE.md).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

if str(Path(__file__).resolve().parent) not in sys.path:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
# the names tools/lane_study.py and older callers use are re-exported here
from bench_cli_start import cli_start, stats  # noqa: E402,F401
from bench_flops import flop_count, ground_calls, ground_ops  # noqa: E402,F401
from bench_machine import add_peak, describe, machine_info, measure_peak, peak_line  # noqa: E402
from bench_table import derive, fmt_dt, plot, print_table, ratios  # noqa: E402,F401
from bench_workers import (MARK, WORKERS, _available_mb, _emit, _predict_rss_mb,  # noqa: E402,F401
                           prepare_grounds, run_plain, run_worker)
from bench_workload import (HM_SHAPE, N_TEMPLATES, PAPER_DT, PAPER_INTEGRATOR, ROOT, TOOLS,  # noqa: E402,F401
                            _dt_list, _ground_list, _integrator_list, _prepare_key, _shape_arg,
                            check_schemes, default_cache_dir, grounds, integrator_names, is_paper_scheme,
                            light_import, template_values, tiled_values, window_steps)

__all__ = ["add_arguments", "main", "run", "parse_args", "config", "run_worker", "WORKERS", "MARK",
           "N_TEMPLATES", "ROOT", "TOOLS", "SIZES", "QUICK_SIZES", "machine_info", "flop_count",
           "ground_ops", "ground_calls", "template_values", "tiled_values", "cli_start", "print_table",
           "plot", "ratios"]

SIZES = (1, 16, 256, 4096, 65536)
QUICK_SIZES = (1, 256, 4096)


def _log(msg):
    print(msg, file=sys.stderr, flush=True)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quick", action="store_true",
                   help="B in {1, 256, 4096}, 1 repeat, short repeats: about a minute")
    p.add_argument("--sizes", default=None, help="comma-separated batch sizes (default 1,16,256,4096,65536)")
    p.add_argument("--repeats", type=int, default=None, help="timed repeats per point (default 5; quick 1)")
    p.add_argument("--target", type=float, default=None,
                   help="seconds of stepping per repeat (default 1.0; quick 0.15)")
    p.add_argument("--impls", default="taichi,numpy",
                   help="which implementations: taichi, numpy (default both)")
    p.add_argument("--fp", default=None,
                   help="Taichi precisions (default 32,64; quick: 32, and 64 at the middle size only)")
    p.add_argument("--numpy-fp", default=None, help="NumPy precisions (default 64,32; quick 64)")
    p.add_argument("--numpy-procs", default="1,2", help="NumPy process counts (default 1,2)")
    p.add_argument("--numpy-budget", type=float, default=120.0,
                   help="skip a NumPy point whose calibration step predicts more than this many "
                        "seconds for its repeats (default 120)")
    p.add_argument("--integrator", type=_integrator_list, default=None, metavar="NAME[,NAME...]",
                   help="Taichi: time these run.integrator schemes (" + ", ".join(integrator_names())
                        + f"; default {PAPER_INTEGRATOR}, the paper's), beside the paper's at dt = 5e-5")
    p.add_argument("--dt", type=_dt_list, default=None, metavar="DT[,DT...]",
                   help="Taichi: time steps to time each scheme at (default 5e-5), beside the paper's "
                        "scheme at 5e-5; the window covers the same simulated time")
    p.add_argument("--ground", type=_ground_list, default=None, metavar="expr[,heightmap]",
                   help="Taichi: grounds to time (default expr); heightmap: cosine_wave's cosine at A = 0.5 "
                        "in two heightmaps, per-vehicle terrain index, beside the expression at that A")
    p.add_argument("--heightmap-shape", type=_shape_arg, default=None, metavar="N|NXxNY",
                   help="nodes of the --ground heightmap (default 1024 = 1024x1024)")
    p.add_argument("--warmup", type=int, default=8000, help="untimed warm-up steps (default 8000 = 0.4 s)")
    p.add_argument("--window", type=int, default=10000,
                   help="most steps of one timed launch, all from the warm state (default 10000); at "
                        "another --dt the same simulated time: window x 5e-5 / dt steps")
    p.add_argument("--cache-dir", default=None,
                   help="keep Taichi's offline cache (and the warm workload state) here between runs: "
                        "compile times are then not cold (default with --quick: "
                        "~/.cache/taichi_vehicle/bench; the full run uses fresh empty caches)")
    p.add_argument("--cold", action="store_true",
                   help="with --quick: fresh empty caches anyway (cold compiles; slower)")
    p.add_argument("--no-plain", action="store_true", help="skip the B = 1 plain-ground target")
    p.add_argument("--no-cli", action="store_true", help="skip the CLI start-up timings")
    p.add_argument("--no-peak", action="store_true", help="skip the machine-peak GEMM")
    p.add_argument("--json", dest="json_out", default=None, metavar="FILE", help="write the results as JSON")
    p.add_argument("--plot", default=None, metavar="FILE", help="log-log plot of throughput against B")
    p.add_argument("--worker", default=None, help=argparse.SUPPRESS)


def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(ap)
    return ap.parse_args(argv)


def main(args) -> int:
    if isinstance(args, (list, tuple)) or args is None:
        args = parse_args(args)
    if args.worker:
        spec = json.loads(args.worker)
        _emit(WORKERS[spec["kind"]](spec))
        return 0
    return run(args)


def config(args) -> dict:
    """The run's settings from the options (``--quick`` changes the defaults)."""
    quick = args.quick
    c = {"quick": quick,
         "sizes": [int(s) for s in args.sizes.split(",")] if args.sizes else list(QUICK_SIZES if quick else SIZES),
         "repeats": args.repeats or (1 if quick else 5), "target_s": args.target or (0.15 if quick else 1.0),
         "warmup": min(args.warmup, 6000) if quick else args.warmup,
         "window": min(args.window, 4000) if quick else args.window,
         "impls": sorted({s.strip() for s in args.impls.split(",")}),
         "fp": [int(s) for s in (args.fp or "32,64").split(",") if s],
         "numpy_fp": [int(s) for s in (args.numpy_fp or ("64" if quick else "64,32")).split(",") if s],
         "numpy_procs": [int(s) for s in args.numpy_procs.split(",") if s]}
    integrators = getattr(args, "integrator", None) or [PAPER_INTEGRATOR]
    dts = getattr(args, "dt", None) or [PAPER_DT]
    # the baseline first, then every other (integrator, dt), each once
    schemes = [{"integrator": PAPER_INTEGRATOR, "dt": PAPER_DT}]
    for i in integrators:
        for dt in dts:
            sc = {"integrator": i, "dt": float(dt)}
            if not is_paper_scheme(sc) and sc not in schemes:
                schemes.append(sc)
    c["schemes"] = schemes
    c["grounds"] = grounds(getattr(args, "ground", None) or ["expr"])
    if "heightmap" in c["grounds"]:
        c["heightmap_shape"] = list(getattr(args, "heightmap_shape", None) or HM_SHAPE)
    return c


def run_taichi(doc, c, args, states, persistent, caches) -> None:
    """Every (fp, B, scheme, ground) point; ``states``: each ground's warm state file."""
    sizes, fps, quick = c["sizes"], c["fp"], c["quick"]
    mid = sizes[len(sizes) // 2]
    points = [(fp, B) for fp in fps for B in sizes]
    if quick and args.fp is None:
        # a minute does not hold 6 cold compiles: f64 only at the middle size
        points = [(fp, B) for fp, B in points if fp == 32 or B == mid]
        doc["notes"].append(f"--quick: Taichi f64 measured at B = {mid} only, plain_ground in f32 only"
                            + ("" if persistent else f", the warm compile at B = {mid} only"))
    hm = doc.get("heightmap")
    for fp, B, sc, g in ((fp, B, sc, g) for fp, B in points for sc in c["schemes"] for g in c["grounds"]):
        paper = is_paper_scheme(sc)
        integ, dt = sc["integrator"], sc["dt"]
        what = ("" if paper else f" {integ} dt={fmt_dt(dt)}") + ("" if g == "expr" else f" {g}")
        cache, gcache = caches(f"f{fp}-{B}" + ("" if paper else f"-{integ}-{dt:g}") + ("" if g == "expr" else f"-{g}"))
        state_file = states[g]
        gspec = {} if g == "expr" else {"ground": g, **({"heightmap": hm} if g == "heightmap" else {})}
        env = {"TAICHI_VEHICLE_CACHE": gcache}
        _log(f"taichi f{fp} B={B}{what}: {'compile' if persistent else 'cold compile'} + timing")
        win = window_steps(c["window"], dt)
        r = run_worker({"kind": "taichi", "fp": fp, "B": B, "cache": cache, "state_file": state_file,
                        "target": c["target_s"], "repeats": c["repeats"], "window": win, **gspec,
                        **({} if paper else {"integrator": integ, "dt": dt})}, env)
        row = {"impl": "taichi", "fp": fp, "B": B, "integrator": integ, "dt": dt, "window_steps": win,
               "window_sim_s": win * dt, "ground": g}
        if g == "heightmap":
            row.update(heightmap_shape=list(hm["shape"]), n_terrains=hm["n_terrains"])
        if "error" in r:
            row["error"] = r["error"]
            _log(r["error"])
            doc["results"].append(row)
            continue
        warm = warm_build = None
        if persistent is None and (not quick or (B == mid and fp == fps[0])):
            wr = run_worker({"kind": "taichi", "fp": fp, "B": B, "cache": cache, "state_file": state_file,
                             "compile_only": True, **gspec, **({} if paper else {"integrator": integ, "dt": dt})},
                            env)
            warm, warm_build = wr.get("compile_s"), wr.get("build_s")
            row["warm_process"] = wr
        row.update(r)
        if persistent is None:
            row["compile_s_cold"], row["compile_s_warm"] = r["compile_s"], warm
            row["build_s_cold"], row["build_s_warm"] = r["build_s"], warm_build
        else:                       # not cold: reported apart
            row["compile_s_cold"] = row["compile_s_warm"] = None
            row["build_s_cold"] = row["build_s_warm"] = None
            row["compile_s_persistent_cache"] = r["compile_s"]
            row["build_s_persistent_cache"] = r["build_s"]
        doc["results"].append(row)
        if r.get("diverged"):
            doc["notes"].append(f"taichi f{fp} B={B}{what}: {r['diverged']} vehicle(s) diverged in the window")
        _log(f"  {np.median(r['repeats']):.3g} vehicle-steps/s, {np.median(r['repeats']) * dt:.3g} "
             "simulated vehicle-s/s, compile "
             f"{'(persistent cache) ' if persistent else 'cold '}{r['compile_s']:.2f} s"
             + (f", warm {warm:.2f} s" if warm is not None else ""))


def run_numpy(doc, c, args, state_file) -> None:
    if state_file is None:
        doc["notes"].append("NumPy reference: the expression ground with per-vehicle A only (--ground expr): "
                            "not measured")
        return
    others = [f"{sc['integrator']} dt={fmt_dt(sc['dt'])}" for sc in c["schemes"] if not is_paper_scheme(sc)]
    if others:
        msg = ("NumPy reference: the paper's scheme at dt = 5e-5 only (it implements no other); "
               f"skipped for {', '.join(others)}")
        _log(msg)
        doc["notes"].append(msg)
    for fp in c["numpy_fp"]:
        for procs in c["numpy_procs"]:
            done = []                 # (B, peak RSS MB) measured so far
            for B in c["sizes"]:
                row = {"impl": f"numpy-{procs}p", "fp": fp, "B": B, "processes": procs,
                       "integrator": PAPER_INTEGRATOR, "dt": PAPER_DT, "ground": "expr"}
                avail = _available_mb()
                if done and avail is not None:
                    need = _predict_rss_mb(done, B, fp)
                    if need > 0.7 * avail:
                        row["skipped"] = (f"predicted peak RSS {need:.0f} MB is over 70% of the "
                                          f"{avail:.0f} MB available")
                        _log(f"numpy f{fp} {procs}p B={B} skipped: {row['skipped']}")
                        doc["notes"].append(f"numpy-{procs}p f{fp} B={B} skipped: {row['skipped']}")
                        doc["results"].append(row)
                        continue
                _log(f"numpy f{fp} {procs} process(es) B={B}")
                r = run_worker({"kind": "numpy", "fp": fp, "B": B, "procs": procs,
                                "state_file": state_file, "target": c["target_s"], "repeats": c["repeats"],
                                "window": c["window"], "budget": args.numpy_budget})
                row.update(r)
                row["compile_s_cold"] = row["compile_s_warm"] = None
                doc["results"].append(row)
                if r.get("skipped"):
                    _log(f"  skipped: {r['skipped']}")
                    doc["notes"].append(f"numpy-{procs}p f{fp} B={B} skipped: {r['skipped']}")
                elif r.get("error"):
                    _log(r["error"])
                else:
                    _log(f"  {np.median(r['repeats']):.3g} vehicle-steps/s")
                    done.append((B, r["peak_rss_mb"]))
                    if r.get("processes_used", procs) < procs:
                        doc["notes"].append(f"numpy-{procs}p B={B}: only {r['processes_used']} "
                                            "process(es) had vehicles to step")


def run(args) -> int:
    t_start = time.perf_counter()
    c = config(args)
    quick = c["quick"]
    err = check_schemes(c["schemes"])         # a time step the scene refuses: before anything runs
    if err:
        print(f"bench: {err}", file=sys.stderr)
        return 2
    doc = {"machine": machine_info(), "config": c, "results": [], "notes": []}
    for line in describe(doc["machine"], with_peak=False):
        print(line, flush=True)
    load = doc["machine"]["load_average_at_start"]
    if load and load[0] > 0.5:
        doc["notes"].append(f"load average {load[0]:.2f} at start: "
                            "the machine was not idle, timings are noisy")
    if not args.no_peak:
        _log("machine peak (NumPy GEMM)")
        doc["peak"] = measure_peak(quick)
        add_peak(doc["machine"], doc["peak"])
        print(peak_line(doc["machine"], doc["peak"]), flush=True)
    tmp = tempfile.mkdtemp(prefix="tvbench-")
    persistent = None
    if args.cache_dir or (quick and not args.cold):
        persistent = Path(args.cache_dir) if args.cache_dir else default_cache_dir()
        persistent.mkdir(parents=True, exist_ok=True)
        doc["notes"].append(f"Taichi caches in {persistent} kept between runs: compile times are not "
                            "cold (warm from the second run on); --cold measures them cold")
    c["persistent_cache"] = str(persistent) if persistent else None

    def caches(tag):
        """(offline cache, ground-module cache) of one point: fresh, or the persistent ones."""
        if persistent is not None:
            return str(persistent / "ticache"), str(persistent / "grcache")
        return str(Path(tmp) / f"ticache-{tag}"), str(Path(tmp) / f"grcache-{tag}")

    try:
        states = prepare_grounds(doc, c, tmp, persistent, _log)
        if states is None:
            return 1
        w = doc["workload"]
        light_import()
        from taichi_vehicle.config.scene import load_scene
        sc = load_scene("cosine_wave")
        dt = float(sc["run.dt"])
        doc["flops"] = flop_count(w["n_rim"], ground_ops(sc.ground_expr), w["contacts_per_vehicle_step"],
                                  ground_calls(sc.ground_expr))
        if "taichi" in c["impls"]:
            run_taichi(doc, c, args, states, persistent, caches)
        if "numpy" in c["impls"]:
            run_numpy(doc, c, args, states.get("expr"))
        if len(c["schemes"]) > 1 and "taichi" not in c["impls"]:
            doc["notes"].append("--integrator/--dt time the Taichi kernels only: not measured (--impls)")
        if "taichi" in c["impls"] and not args.no_plain:
            run_plain(doc, c, args, caches, _log)
        if not args.no_cli:
            _log("CLI start-up")
            doc["cli_start"] = cli_start(1 if quick else 3, _log, persistent)
        derive(doc, dt)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    doc["total_wall_s"] = time.perf_counter() - t_start
    try:
        doc["machine"]["load_average_at_end"] = list(os.getloadavg())
    except OSError:
        pass
    print_table(doc)
    print(f"(benchmark wall time {doc['total_wall_s']:.0f} s)")
    if args.json_out:
        Path(args.json_out).write_text(json.dumps(doc, indent=1))
        print(f"wrote {args.json_out}")
    if args.plot:
        plot(doc, args.plot)
        print(f"wrote {args.plot}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
