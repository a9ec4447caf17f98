"""The benchmark's workers: each runs in a fresh ``python tools/bench.py --worker '{...}'``
process (so ``ti.init``'s precision, the peak RSS and the compile times are its own) and
prints one JSON line back, marked with ``MARK``.

    prepare  warm the template vehicles up (NumPy float64), count contacts over the window
             (``fixed_A``: all on one ground amplitude, the heightmap comparison's state)
    taichi   Simulator.step(n) of the fused kernel at (integrator, dt, fp, B) on a ground
             ("expr", "expr_fixedA", "heightmap"): build, compile, repeats (the warm state is
             the same whatever the scheme and time step)
    numpy    the NumPy reference (1 or more processes) at (fp, B): build, repeats
    plain    the B = 1 target: plain_ground, 100,000 steps as advance(250)
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time

import numpy as np

from bench_workload import (FIXED_A, N_TEMPLATES, ROOT, TOOLS, _peak_rss_mb, _prepare_key, _reference,
                            extent_problem, light_import, template_values, tiled_state, tiled_values,
                            workload_scene, write_heightmaps)

MARK = "@@BENCH@@ "
BENCH = TOOLS / "bench.py"


def _emit(obj) -> None:
    sys.stdout.write(MARK + json.dumps(obj) + "\n")
    sys.stdout.flush()


def _plan(per_step: float, target: float, window: int) -> tuple[int, int]:
    """(steps per launch, launches per repeat) for a repeat of about ``target`` seconds."""
    n = int(max(1, min(window, math.ceil(target / max(per_step, 1e-12)))))
    launches = int(max(1, math.ceil(target / max(n * per_step, 1e-12))))
    return n, launches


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


def _field_bytes(obj) -> int:
    import taichi as ti
    sizes = {ti.f32: 4, ti.f64: 8, ti.i32: 4, ti.i64: 8, ti.u8: 1, ti.i8: 1, ti.u32: 4,
             ti.f16: 2, ti.i16: 2, ti.u16: 2, ti.u64: 8}
    total = 0
    for v in vars(obj).values():
        if isinstance(v, ti.Field):
            n = v.n * v.m if isinstance(v, ti.MatrixField) else 1
            total += int(np.prod(v.shape)) * n * sizes[v.dtype]
    return total


def _load_state(sim, batch, x, v, L, R):
    """Put the warm state into a Simulator (its State.load takes a Batch)."""
    import dataclasses
    if hasattr(sim, "set_state"):
        sim.set_state(x, v, L, R)
    else:
        sim.state.load(dataclasses.replace(batch, x=x, v=v, L=L, R=R))


def worker_prepare(spec: dict) -> dict:
    """Warm the template vehicles up (NumPy reference, float64: no kernel to compile, and it
    agrees with the kernels, tests/test_reference.py) and count contacts over the window."""
    load_scene, build_batch = light_import()
    ref_mod = _reference()
    scene = workload_scene(load_scene, 64)
    k = spec["templates"]
    batch = build_batch(scene, k, template_values(k, spec.get("fixed_A")))
    ref = ref_mod.NumpyReference(scene, batch, dtype=np.float64, track_contacts=True)
    lo, hi = np.full(2, np.inf), np.full(2, -np.inf)

    def span():                 # the points' extent in x, y (a heightmap must cover it)
        p = ref.points()[..., :2].reshape(-1, 2)
        lo[:], hi[:] = np.minimum(lo, p.min(axis=0)), np.maximum(hi, p.max(axis=0))
    span()
    ref.step(spec["warmup"])
    span()
    st = ref.body_state()
    np.savez(spec["state_file"], **{key: st[key] for key in ("x", "v", "L", "R")})
    speed_start = float(ref.body_speed().mean())
    ref.set_state(st["x"], st["v"], st["L"], st["R"])          # resets the contact counters
    every = max(1, spec["window"] // 50)
    speed = []
    for _ in range(spec["window"] // every):
        ref.step(every)
        speed.append(ref.body_speed().mean())
        span()
    c = ref.contact_stats()
    n_rim4 = 4 * ref.n_rim
    return {"rim_contact_fraction": c["rim_fraction"], "body_contact_fraction": c["body_fraction"],
            "wheels_in_contact": c["wheels_in_contact"], "vehicles_with_rim_contact": c["vehicles_in_contact"],
            "contacts_per_vehicle_step": c["rim_fraction"] * n_rim4 + c["body_fraction"] * 8,
            "mean_body_speed": float(np.mean(speed)), "speed_start": speed_start,
            "diverged": int(ref.status.sum()), "n_rim": int(ref.n_rim), "warmup_steps": spec["warmup"],
            "window_steps": spec["window"], "templates": k, "counted_steps": c["steps"],
            "warmed_up_with": "numpy_reference float64", "fixed_A": spec.get("fixed_A"),
            "extent": [float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1])]}


def worker_taichi(spec: dict) -> dict:
    t0 = time.perf_counter()
    import taichi as ti

    import taichi_vehicle as tv
    t_import = time.perf_counter() - t0
    fp, B = spec["fp"], spec["B"]
    t = time.perf_counter()
    tv.init(fp=fp, offline_cache_file_path=spec["cache"], fast_math=bool(spec.get("fast_math")))
    t_init = time.perf_counter() - t
    ground = spec.get("ground", "expr")
    scene = workload_scene(tv.load_scene, fp, integrator=spec.get("integrator"), dt=spec.get("dt"),
                           ground=spec.get("heightmap") if ground == "heightmap" else None)
    t = time.perf_counter()
    sim = tv.Simulator(scene, n_vehicles=B, per_vehicle=tiled_values(B, ground=ground), lanes=spec.get("lanes"))
    t_build = time.perf_counter() - t
    t = time.perf_counter()
    sim.compile()
    ti.sync()
    t_compile = time.perf_counter() - t
    out = {"import_s": t_import, "init_s": t_init, "build_s": t_build, "compile_s": t_compile,
           "lanes": sim.lanes.L, "integrator": sim.integrator, "dt": sim.dt}
    if spec.get("compile_only"):
        out["peak_rss_mb"] = _peak_rss_mb()
        return out
    state = tiled_state(spec["state_file"], B)
    batch = sim.batch

    def launch(n):
        _load_state(sim, batch, *state)
        ti.sync()
        t = time.perf_counter()
        sim.step(n)
        ti.sync()
        return time.perf_counter() - t

    n_cal = int(max(1, min(spec["window"], 20_000 // B)))
    launch(n_cal)                                     # first launch: lazy runtime set-up
    per_step = launch(n_cal) / n_cal
    n, launches = _plan(per_step, spec["target"], spec["window"])
    reps = []
    for _ in range(spec["repeats"]):
        el = sum(launch(n) for _ in range(launches))
        reps.append(B * n * launches / el)
    st = sim.body_state()
    p = sim.points().astype(np.float64)
    terrain = sim.batch.terrain
    if terrain is not None:         # heightmap: H = z - h(x, y) on each vehicle's terrain
        c = p[..., 2] - terrain.evaluate(sim.batch.terrain_index[:, None], p[..., 0], p[..., 1])[0] < 0
        out.update({"heightmap_shape": list(terrain.heightmaps[0].shape), "n_terrains": terrain.n_terrains,
                    "terrain_index_used": sorted(set(int(i) for i in sim.batch.terrain_index)),
                    "extent_end": [float(p[..., 0].min()), float(p[..., 0].max()),
                                   float(p[..., 1].min()), float(p[..., 1].max())]})
    else:
        H = _reference().ground_functions(scene.ground_expr, np.float64)[0]
        c = H(p[..., 0], p[..., 1], p[..., 2], sim.batch.ground_params[:, None, :]) < 0
    per_obj = {k: _field_bytes(getattr(sim, k)) for k in ("model", "state", "control")}
    out.update({"steps_per_launch": n, "launches_per_repeat": launches, "repeats": reps,
                "rim_contact_end": float(c[:, :4 * sim.n_rim].mean()),
                "diverged": int(st["status"].sum()), "peak_rss_mb": _peak_rss_mb(),
                "state_bytes_per_vehicle": sum(per_obj.values()) / B,
                "state_bytes_detail": {k: v / B for k, v in per_obj.items()}})
    return out


def worker_numpy(spec: dict) -> dict:
    t0 = time.perf_counter()
    load_scene, build_batch = light_import()
    ref_mod = _reference()
    t_import = time.perf_counter() - t0
    fp, B, procs = spec["fp"], spec["B"], spec["procs"]
    dtype = np.float32 if fp == 32 else np.float64
    scene = workload_scene(load_scene, fp)
    t = time.perf_counter()
    batch = build_batch(scene, B, tiled_values(B))
    if procs > 1:
        ref = ref_mod.ChunkedReference(scene, batch, dtype, processes=procs, track_contacts=False)
    else:
        ref = ref_mod.NumpyReference(scene, batch, dtype=dtype, track_contacts=False)
    t_build = time.perf_counter() - t
    state = tiled_state(spec["state_file"], B)

    def launch(n):
        ref.set_state(*state)
        t = time.perf_counter()
        el = ref.step(n)
        return el if procs > 1 else time.perf_counter() - t

    try:
        n_cal = int(max(1, min(20, 2_000 // B)))
        first = launch(n_cal) / n_cal
        if first * (1 + spec["repeats"]) > spec["budget"]:
            return {"skipped": f"one step takes {first:.1f} s: over the --numpy-budget of "
                               f"{spec['budget']:.0f} s for {spec['repeats']} repeats",
                    "import_s": t_import, "build_s": t_build, "peak_rss_mb": _peak_rss_mb()}
        per_step = launch(n_cal) / n_cal if first * n_cal < 2.0 else first
        n, launches = _plan(per_step, spec["target"], spec["window"])
        reps = []
        for _ in range(spec["repeats"]):
            el = sum(launch(n) for _ in range(launches))
            reps.append(B * n * launches / el)
        if procs > 1:
            rss = [r / 2**20 for r in ref.peak_rss_bytes()]
            nbytes, used = ref.state_nbytes(), len(ref.chunks)
        else:
            rss, nbytes, used = [], ref.state_nbytes(), 1
        status = ref.body_state()["status"]
    finally:
        if procs > 1:
            ref.close()
    return {"import_s": t_import, "build_s": t_build, "steps_per_launch": n,
            "launches_per_repeat": launches, "repeats": reps, "diverged": int(np.sum(status)),
            "processes_used": used,
            "peak_rss_mb": _peak_rss_mb() + sum(rss), "peak_rss_mb_processes": [_peak_rss_mb()] + rss,
            "state_bytes_per_vehicle": nbytes / B}


def worker_plain(spec: dict) -> dict:
    """The B = 1 target: the paper's 5 s plain-ground scene (100,000 steps) as advance(250)."""
    import taichi as ti

    import taichi_vehicle as tv
    fp = spec["fp"]
    tv.init(fp=fp, offline_cache_file_path=spec["cache"], fast_math=bool(spec.get("fast_math")))
    scene = tv.load_scene("plain_ground", {"run.precision": f"f{fp}"})
    sim = tv.Simulator(scene, n_vehicles=1, lanes=spec.get("lanes"))
    t = time.perf_counter()
    sim.compile()
    ti.sync()
    t_compile = time.perf_counter() - t
    frames = scene.n_frames
    t = time.perf_counter()
    rec = sim.advance(frames)
    first = time.perf_counter() - t
    steps = sim.step_count
    times = []
    for _ in range(spec["repeats"]):
        sim.reset()
        ti.sync()
        t = time.perf_counter()
        rec = sim.advance(frames)
        times.append(time.perf_counter() - t)
    v_end = float(np.linalg.norm(rec["body_vel"][-1, 0]))
    return {"steps": steps, "frames": frames, "compile_s": t_compile, "first_call_s": first,
            "repeats_s": times, "median_s": float(np.median(times)), "min_s": float(min(times)),
            "max_s": float(max(times)), "final_speed": v_end, "peak_rss_mb": _peak_rss_mb(),
            "lanes": sim.lanes.L, "fast_math": bool(spec.get("fast_math"))}


def prepare_state(c, tmp, persistent, log, fixed_A=None) -> tuple:
    """(warm state file, the prepare worker's result) -- from the persistent cache if there; the
    file is None on failure. ``fixed_A``: every vehicle on that amplitude (its own cache entry)."""
    from pathlib import Path
    import shutil
    prep = {"kind": "prepare", "templates": N_TEMPLATES, "warmup": c["warmup"], "window": c["window"],
            **({"fixed_A": fixed_A} if fixed_A is not None else {})}
    tag = "" if fixed_A is None else f"_A{fixed_A:g}"
    state_file = str(Path(tmp) / f"warm_state{tag}.npz")
    cached = None
    if persistent is not None:
        key = _prepare_key(prep)
        cached = (persistent / f"warm_state_{key}.npz", persistent / f"warm_state_{key}.json")
    if cached and cached[0].exists() and cached[1].exists():
        state_file = str(cached[0])
        w = json.loads(cached[1].read_text())
        log(f"workload{tag}: warm state from {cached[0]}")
    else:
        log(f"preparing the workload ({N_TEMPLATES} vehicles" + (f", all at A = {fixed_A:g}" if tag else "")
            + f", {c['warmup']} warm-up steps, {c['window']}-step window)")
        w = run_worker({**prep, "state_file": state_file})
        if "error" in w:
            log(w["error"])
            return None, w
        if cached:
            shutil.copyfile(state_file, cached[0])
            cached[1].write_text(json.dumps(w))
    log(f"  rim points in contact {100 * w['rim_contact_fraction']:.1f}%, wheels in contact "
        f"{100 * w['wheels_in_contact']:.0f}%, vehicles with a rim contact "
        f"{100 * w['vehicles_with_rim_contact']:.0f}%, mean body speed {w['mean_body_speed']:.2f} m/s")
    return state_file, w


def run_plain(doc, c, args, caches, log) -> None:
    """The B = 1 target (``worker_plain``) in each precision, default and fast-math."""
    doc["b1_target"] = []
    for fp in (c["fp"][:1] if c["quick"] and args.fp is None else c["fp"]):
        for variant in ("default", "fast_math"):
            log(f"B = 1 target: plain_ground f{fp}, 100,000 steps, {variant}")
            ti_c, gr_c = caches(f"plain-f{fp}-{variant}")
            r = run_worker({"kind": "plain", "fp": fp, "cache": ti_c, "fast_math": variant == "fast_math",
                            "repeats": max(3, c["repeats"])}, {"TAICHI_VEHICLE_CACHE": gr_c})
            r["fp"] = fp
            r["variant"] = variant
            doc["b1_target"].append(r)


def prepare_grounds(doc, c, tmp, persistent, log) -> dict | None:
    """Each ground's warm state file (None on failure): expr's; for heightmap the fixed-A
    expression's, shared by the heightmap points (the NumPy reference has no heightmaps), after
    writing the heightmaps and checking that they cover the points."""
    states = {}
    if "expr" in c["grounds"]:
        states["expr"], doc["workload"] = prepare_state(c, tmp, persistent, log)
        if states["expr"] is None:
            return None
    if "heightmap" in c["grounds"]:
        f, w = prepare_state(c, tmp, persistent, log, fixed_A=FIXED_A)
        if f is None:
            return None
        states["expr_fixedA"] = states["heightmap"] = f
        doc["workload_fixedA"] = w
        doc.setdefault("workload", w)
        hm = doc["heightmap"] = write_heightmaps(persistent or tmp, c["heightmap_shape"])
        hm["warm_state"] = ("expr_fixedA's (NumPy reference, expression cosine at A = %g): the NumPy reference "
                            "has no heightmaps; same ground up to the interpolation error" % FIXED_A)
        log(f"heightmap ground: {len(hm['files'])} x {hm['shape'][0]}x{hm['shape'][1]} over "
            f"{hm['size'][0]:g} x {hm['size'][1]:g} m, interpolation error <= {hm['max_interp_error_m']:.1e} m")
        bad = extent_problem(w, hm)
        if bad:
            log(f"bench: --ground heightmap: {bad}")
            return None
    return states


WORKERS = {"prepare": worker_prepare, "taichi": worker_taichi, "numpy": worker_numpy,
           "plain": worker_plain}


def run_worker(spec: dict, env: dict | None = None, timeout: float = 1800.0) -> dict:
    """Run ``spec`` in a fresh ``python tools/bench.py --worker`` process; its JSON result."""
    cmd = [sys.executable, str(BENCH), "--worker", json.dumps(spec)]
    t = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, **(env or {})}, cwd=str(ROOT))
    wall = time.perf_counter() - t
    for line in reversed(proc.stdout.splitlines()):
        if line.startswith(MARK):
            out = json.loads(line[len(MARK):])
            out["process_wall_s"] = wall
            return out
    tail = (proc.stderr or proc.stdout)[-2000:]
    return {"error": f"worker {spec['kind']} exited {proc.returncode}: {tail}", "process_wall_s": wall}

