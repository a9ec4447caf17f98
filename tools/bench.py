"""Throughput benchmark: the Taichi kernels (f32, f64) against the vectorised NumPy
reference (tools/numpy_reference.py) on 1 and 2 processes.

    python tools/bench.py                       # the full run (several minutes; quiet machine!)
    python tools/bench.py --quick               # about a minute: B in {1, 256, 4096}, 1 repeat
    python tools/bench.py --json out.json --plot out.png
    taichi-vehicle bench ...                    # the same, through the CLI

It prints the machine first (CPU model, family/model/stepping, SIMD flags, cores and the
GEMM peak of tools/peak_flops.py, all recorded under ``machine`` in the JSON), then the
ratios measured side by side in the run (Taichi over NumPy, f32 over f64, share of the
peak), then the absolute figures, which differ 3-4x between machines of this kind.

Workload (tools/bench_workload.py): the cosine-wave scene with the paper's vehicle, 16
different vehicles (ground amplitude, wheel spin, drive torque drawn per vehicle) tiled to
B, all driving. A warm-up of ``--warmup`` steps (not timed, run once with the NumPy
reference in float64 and shared by every implementation) brings them from the drop onto the
ground to a driving state; every timed launch starts from that state, so the timed window is
always the same ``--window`` steps of driving.

Every (implementation, precision, B) runs in a fresh subprocess (``--worker``,
tools/bench_workers.py) so that ``ti.init``'s precision, the peak RSS and the compile times
are its own. Taichi compile times: ``cold`` with an empty offline cache, ``warm`` from a
second process on the same cache. Each repeat runs as many launches as it takes to fill
``--target`` seconds of stepping; the figure is the median over ``--repeats`` repeats, min
and max shown. The other parts: tools/bench_machine.py (machine), tools/bench_flops.py
(flops per vehicle-step), tools/bench_cli_start.py (CLI start-up), tools/bench_table.py
(terminal table, plot), tools/bench_report.py (the Results section of docs/PERFORMANCE.md).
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
from bench_cli_start import cli_start, stats  # noqa: E402
from bench_flops import flop_count, ground_calls, ground_ops  # noqa: E402,F401
from bench_machine import add_peak, describe, machine_info, measure_peak, peak_line  # noqa: E402
from bench_table import plot, print_table, ratios  # noqa: E402
from bench_workers import MARK, WORKERS, _emit, run_worker  # noqa: E402,F401
from bench_workload import (N_TEMPLATES, ROOT, TOOLS, _prepare_key, default_cache_dir,  # noqa: E402,F401
                            light_import, template_values, tiled_values)

__all__ = ["add_arguments", "main", "run", "parse_args", "config", "run_worker", "WORKERS", "MARK",
           "N_TEMPLATES", "ROOT", "TOOLS", "SIZES", "QUICK_SIZES", "machine_info", "flop_count",
           "ground_ops", "ground_calls", "template_values", "tiled_values", "cli_start", "print_table",
           "plot", "ratios"]

SIZES = (1, 16, 256, 4096, 65536)
QUICK_SIZES = (1, 256, 4096)


def _log(msg):
    print(msg, file=sys.stderr, flush=True)


def _predict_rss_mb(done: list, B: int, fp: int) -> float:
    """Peak RSS at B from the points measured so far: the last one plus a per-vehicle slope,
    from the last two points if they are far enough apart, else a generous 100 kB a vehicle
    in float64 (the reference's temporaries are ~40 kB), half in float32."""
    (b1, r1) = done[-1]
    slope = (100.0 if fp == 64 else 50.0) / 1024.0          # MB per vehicle
    if len(done) >= 2:
        b0, r0 = done[-2]
        if b1 >= 4 * b0 and r1 > r0:
            slope = max(slope / 4, (r1 - r0) / (b1 - b0))
    return r1 + slope * (B - b1)


def _available_mb() -> float | None:
    try:
        import psutil
        return psutil.virtual_memory().available / 2**20
    except Exception:
        return None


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
    p.add_argument("--warmup", type=int, default=8000, help="untimed warm-up steps (default 8000 = 0.4 s)")
    p.add_argument("--window", type=int, default=10000,
                   help="most steps of one timed launch, all from the warm state (default 10000)")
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
    return c


def prepare(doc, c, tmp, persistent) -> str | None:
    """The warm state (from the persistent cache if there); its file, or None on failure."""
    prep = {"kind": "prepare", "templates": N_TEMPLATES, "warmup": c["warmup"], "window": c["window"]}
    state_file = str(Path(tmp) / "warm_state.npz")
    cached = None
    if persistent is not None:
        key = _prepare_key(prep)
        cached = (persistent / f"warm_state_{key}.npz", persistent / f"warm_state_{key}.json")
    if cached and cached[0].exists() and cached[1].exists():
        state_file = str(cached[0])
        w = json.loads(cached[1].read_text())
        _log(f"workload: warm state from {cached[0]}")
    else:
        _log(f"preparing the workload ({N_TEMPLATES} vehicles, {c['warmup']} warm-up steps, "
             f"{c['window']}-step window)")
        w = run_worker({**prep, "state_file": state_file})
        if "error" in w:
            _log(w["error"])
            return None
        if cached:
            shutil.copyfile(state_file, cached[0])
            cached[1].write_text(json.dumps(w))
    doc["workload"] = w
    _log(f"  rim points in contact {100 * w['rim_contact_fraction']:.1f}%, wheels in contact "
         f"{100 * w['wheels_in_contact']:.0f}%, vehicles with a rim contact "
         f"{100 * w['vehicles_with_rim_contact']:.0f}%, mean body speed {w['mean_body_speed']:.2f} m/s")
    return state_file


def run_taichi(doc, c, args, state_file, persistent, caches) -> None:
    sizes, fps, quick = c["sizes"], c["fp"], c["quick"]
    mid = sizes[len(sizes) // 2]
    points = [(fp, B) for fp in fps for B in sizes]
    if quick and args.fp is None:
        # a minute does not hold 6 cold compiles: f64 only at the middle size
        points = [(fp, B) for fp, B in points if fp == 32 or B == mid]
        doc["notes"].append(f"--quick: Taichi f64 measured at B = {mid} only, plain_ground in f32 only"
                            + ("" if persistent else f", the warm compile at B = {mid} only"))
    for fp, B in points:
        cache, gcache = caches(f"f{fp}-{B}")
        env = {"TAICHI_VEHICLE_CACHE": gcache}
        _log(f"taichi f{fp} B={B}: {'compile' if persistent else 'cold compile'} + timing")
        r = run_worker({"kind": "taichi", "fp": fp, "B": B, "cache": cache, "state_file": state_file,
                        "target": c["target_s"], "repeats": c["repeats"], "window": c["window"]}, env)
        row = {"impl": "taichi", "fp": fp, "B": B}
        if "error" in r:
            row["error"] = r["error"]
            _log(r["error"])
            doc["results"].append(row)
            continue
        warm = warm_build = None
        if persistent is None and (not quick or (B == mid and fp == fps[0])):
            wr = run_worker({"kind": "taichi", "fp": fp, "B": B, "cache": cache,
                             "state_file": state_file, "compile_only": True}, env)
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
        _log(f"  {np.median(r['repeats']):.3g} vehicle-steps/s, compile "
             f"{'(persistent cache) ' if persistent else 'cold '}{r['compile_s']:.2f} s"
             + (f", warm {warm:.2f} s" if warm is not None else ""))


def run_numpy(doc, c, args, state_file) -> None:
    for fp in c["numpy_fp"]:
        for procs in c["numpy_procs"]:
            done = []                 # (B, peak RSS MB) measured so far
            for B in c["sizes"]:
                row = {"impl": f"numpy-{procs}p", "fp": fp, "B": B, "processes": procs}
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


def run_plain(doc, c, args, caches) -> None:
    doc["b1_target"] = []
    for fp in (c["fp"][:1] if c["quick"] and args.fp is None else c["fp"]):
        # the defaults (IEEE arithmetic, one lane), and tv.init(fast_math=True)
        for variant in ("default", "fast_math"):
            _log(f"B = 1 target: plain_ground f{fp}, 100,000 steps, {variant}")
            ti_c, gr_c = caches(f"plain-f{fp}-{variant}")
            r = run_worker({"kind": "plain", "fp": fp, "cache": ti_c, "fast_math": variant == "fast_math",
                            "repeats": max(3, c["repeats"])}, {"TAICHI_VEHICLE_CACHE": gr_c})
            r["fp"] = fp
            r["variant"] = variant
            doc["b1_target"].append(r)


def derive(doc, dt: float) -> None:
    """Rates (median, min, max), simulated seconds per second, share of the GEMM peak, and
    the ratios between points (``speedup_vs_numpy_*`` on the Taichi rows, ``doc['ratios']``)."""
    flops = doc["flops"]
    for r in doc["results"]:
        if r.get("repeats") and not r.get("skipped") and not r.get("error"):
            s = stats(r["repeats"])
            r["vehicle_steps_per_s"], r["min"], r["max"] = s["median"], s["min"], s["max"]
            r["sim_seconds_per_s"] = s["median"] * dt
            if doc.get("peak"):
                pk = doc["peak"]["float32" if r["fp"] == 32 else "float64"]["gflops"]
                r["share_of_peak"] = s["median"] * flops["per_vehicle_step"] / (pk * 1e9)
                r["gflops"] = s["median"] * flops["per_vehicle_step"] / 1e9
    doc["ratios"] = ratios(doc)
    by_key = {(r["impl"], r["fp"], r["B"]): r for r in doc["results"]}
    for row in doc["ratios"]["rows"]:
        if row["impl"] == "taichi":
            r = by_key[(row["impl"], row["fp"], row["B"])]
            for procs in (1, 2):
                if f"x_numpy_{procs}p" in row:
                    r[f"speedup_vs_numpy_{procs}p"] = row[f"x_numpy_{procs}p"]
                    r[f"speedup_vs_numpy_{procs}p_fp"] = row[f"x_numpy_{procs}p_fp"]


def run(args) -> int:
    t_start = time.perf_counter()
    c = config(args)
    quick = c["quick"]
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
        state_file = prepare(doc, c, tmp, persistent)
        if state_file is None:
            return 1
        w = doc["workload"]
        light_import()
        from taichi_vehicle.scene import load_scene
        sc = load_scene("cosine_wave")
        dt = float(sc["run.dt"])
        doc["flops"] = flop_count(w["n_rim"], ground_ops(sc.ground_expr), w["contacts_per_vehicle_step"],
                                  ground_calls(sc.ground_expr))
        if "taichi" in c["impls"]:
            run_taichi(doc, c, args, state_file, persistent, caches)
        if "numpy" in c["impls"]:
            run_numpy(doc, c, args, state_file)
        if "taichi" in c["impls"] and not args.no_plain:
            run_plain(doc, c, args, caches)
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
