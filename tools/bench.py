"""Throughput benchmark: the Taichi kernels (f32, f64) against the vectorised NumPy
reference (tools/numpy_reference.py) on 1 and 2 processes.

    python tools/bench.py                       # the full run (several minutes; quiet machine!)
    python tools/bench.py --quick               # under a minute: B in {1, 256, 4096}, 1 repeat
    python tools/bench.py --json out.json --plot out.png
    taichi-vehicle bench ...                    # the same, through the CLI

Workload: the cosine-wave scene with the paper's vehicle, 16 different vehicles (ground
amplitude, wheel spin, drive torque drawn per vehicle) tiled to B, all driving. A
warm-up of ``--warmup`` steps (not timed, run once in Taichi f64 and shared by every
implementation) brings them from the drop onto the ground to a driving state with
the wheels in contact; every timed launch starts from that state, so the timed window
is always the same ``--window`` steps of driving (the fraction of rim points in contact
over it is measured and reported).

Every (implementation, precision, B) runs in a fresh subprocess (``--worker``) so that
``ti.init``'s precision, the peak RSS and the compile times are its own. Taichi
compile times: ``cold`` with an empty offline cache (a fresh ``offline_cache_file_path``),
``warm`` from a second process on the same cache. Each repeat runs as many launches
as it takes to fill ``--target`` seconds of stepping; the figure is the median over
``--repeats`` repeats, min and max shown.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

TOOLS = Path(__file__).resolve().parent
ROOT = TOOLS.parent
MARK = "@@BENCH@@ "
SIZES = (1, 16, 256, 4096, 65536)
QUICK_SIZES = (1, 256, 4096)
N_TEMPLATES = 16


# ----------------------------------------------------------------------------- imports
def light_import():
    """Import taichi_vehicle's NumPy-only modules (scene, builder, ground) without running
    the package ``__init__``, which imports Taichi: NumPy workers then neither pay for
    nor count Taichi's memory. Falls back to the normal import."""
    if "taichi_vehicle" not in sys.modules:
        import importlib.util
        import types
        try:
            spec = importlib.util.find_spec("taichi_vehicle")
            pkg = types.ModuleType("taichi_vehicle")
            pkg.__path__ = list(spec.submodule_search_locations)
            pkg.__spec__, pkg.__file__ = spec, spec.origin
            sys.modules["taichi_vehicle"] = pkg
            import taichi_vehicle.builder  # noqa: F401
            import taichi_vehicle.scene  # noqa: F401
        except Exception:
            sys.modules.pop("taichi_vehicle", None)
    from taichi_vehicle.builder import build_batch
    from taichi_vehicle.scene import load_scene
    return load_scene, build_batch


def _reference():
    if str(TOOLS) not in sys.path:
        sys.path.insert(0, str(TOOLS))
    import numpy_reference
    return numpy_reference


# ----------------------------------------------------------------------------- workload
def workload_scene(load_scene, fp: int, scene_name: str = "cosine_wave"):
    return load_scene(scene_name, {"run.precision": f"f{fp}"})


def template_values(k: int = N_TEMPLATES) -> dict:
    """Per-vehicle values of the k template vehicles: all spin their wheels and drive.

    Gentle driving (1-3 rad/s of initial spin, 0.1-0.4 N m per wheel): the paper's vehicle
    has undamped, soft spokes and 20-point polygon wheels, so it bounces; faster it spends
    most of the time in the air (at 8-12 rad/s and 0.3-0.7 N m only ~25% of the wheels
    touch the ground at a given instant), this way about half of them do."""
    rng = np.random.default_rng(2024)
    return {
        "ground.params.A": rng.uniform(0.45, 0.55, k),
        "initial.wheel_spin": rng.uniform(1.0, 3.0, k),
        "control.wheel_torque": rng.uniform(0.1, 0.4, k),
    }


def tiled_values(B: int, k: int = N_TEMPLATES) -> dict:
    idx = np.arange(B) % k
    return {key: v[idx] for key, v in template_values(k).items()}


def tiled_state(state_file: str, B: int) -> tuple:
    d = np.load(state_file)
    idx = np.arange(B) % d["x"].shape[0]
    return tuple(np.ascontiguousarray(d[k][idx]) for k in ("x", "v", "L", "R"))


def _peak_rss_mb() -> float:
    """Peak resident memory of this process: VmHWM of /proc/self/status (reset by exec),
    else ``ru_maxrss`` -- which on Linux keeps the parent's RSS at the fork that started
    the process, so a worker launched from a big parent would inherit its size."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0   # Linux: kB


# ----------------------------------------------------------------------------- flop count
def ground_ops(expr) -> tuple[int, int]:
    """Operations of the generated ground code: (H alone, H and gradient), after CSE."""
    import sympy as sp

    def count(exprs):
        subs, red = sp.cse(list(exprs))
        return int(sum(sp.count_ops(e) for _, e in subs) + sum(sp.count_ops(e) for e in red))
    return count([expr.H]), count([expr.H, *expr.grad])


def ground_calls(expr) -> tuple[int, int]:
    """Function calls (cos, sin, exp, sqrt, ...) in the same code: (H alone, H and gradient)."""
    import sympy as sp

    def count(exprs):
        subs, red = sp.cse(list(exprs))
        allx = [e for _, e in subs] + list(red)
        n = 0
        for e in allx:
            n += sum(1 for a in sp.preorder_traversal(e) if isinstance(a, sp.Function)
                     or (isinstance(a, sp.Pow) and a.exp in (sp.Rational(1, 2), sp.Rational(-1, 2))))
        return n
    return count([expr.H]), count([expr.H, *expr.grad])


def flop_count(n_rim: int, ground: tuple[int, int], contacts_per_step: float,
               calls: tuple[int, int] = (1, 2)) -> dict:
    """Floating-point operations of one vehicle-step of the fused kernel, counted by hand
    from simulator.py / passes/*.py (docs/PERFORMANCE.md shows the derivation).

    Convention: +, -, *, /, sqrt, max, sin, cos count 1 each; comparisons 0. ``ground``:
    (ops of H, ops of H and its gradient) from :func:`ground_ops`; ``contacts_per_step``:
    points (rim and body) with H < 0 per vehicle-step."""
    h, hg = ground
    spring = 3 + 5 + 1 + 3 + 3 + 5 + 4 + 3                  # d, |d|^2, sqrt, n, du, n.du, T, T n = 27
    rim = (15 + 3 + 12                                        # R r0, X = x + R r0, U = u + w x r
           + 2 * spring                                       # two spokes
           + h                                                # H(X) (branch test)
           + 6 + 3 + 12 + 6)                                  # f0+f1+fg, F +=, T += r x f, axle ends -=
    contact = hg + 47                                         # H and grad, normal, depth, friction
    body_point = 15 + 3 + 12 + h + 3 + 12                     # a = Rb a0, X, U, H, F +=, T += a x f
    rotate = 3 + 6 + 3 + 2 + 3 * 31                           # w dt, |.|, k, cos+sin, 3 Rodrigues columns
    integrate = 19 + 45                                       # U, X, L; Omega = R I0^-1 R^T L
    wheel = (rotate + 30 + 6 + 24                             # rotate, axle ends: offsets, X, U
             + 2 + 15 + 3 + 3 + 3                             # gravity, axle axis, drive, reaction, T +=
             + integrate + 27 + 6 + 5)                        # integrate, reaction on the body, |U|^2
    body = rotate + 2 + integrate + 5
    parts = {"rim_point": rim, "body_point": body_point, "wheel_group": wheel, "body_group": body,
             "contact_point_extra": contact}
    base = 4 * n_rim * rim + 8 * body_point + 4 * wheel + body
    npts, c = 4 * n_rim + 8, contacts_per_step
    # the slow ones among them (each tens of cycles, not pipelined like +, *)
    slow = {"div": 4 * n_rim * 6 + 5 * (3 + 1) + c * 2,          # n = d/|d|; k = w/th, gravity; 1/|g|, friction
            "sqrt": 4 * n_rim * 2 + 5 + c * 2,                     # |d|; theta; |g|, |U_t|
            "ground_calls": npts * calls[0] + c * calls[1],        # cos in H(X), cos+sin in the gradient
            "sin_cos_rotation": 5 * 2}
    return {"per_part": parts, "n_rim": n_rim, "ground_ops": {"H": h, "H_and_grad": hg},
            "no_contact": base, "contacts_per_step": c, "slow_ops_per_vehicle_step": slow,
            "per_vehicle_step": base + c * contact}


# ----------------------------------------------------------------------------- workers
def _emit(obj) -> None:
    sys.stdout.write(MARK + json.dumps(obj) + "\n")
    sys.stdout.flush()


def _plan(per_step: float, target: float, window: int) -> tuple[int, int]:
    """(steps per launch, launches per repeat) for a repeat of about ``target`` seconds."""
    n = int(max(1, min(window, math.ceil(target / max(per_step, 1e-12)))))
    launches = int(max(1, math.ceil(target / max(n * per_step, 1e-12))))
    return n, launches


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
    batch = build_batch(scene, k, template_values(k))
    ref = ref_mod.NumpyReference(scene, batch, dtype=np.float64, track_contacts=True)
    ref.step(spec["warmup"])
    st = ref.body_state()
    np.savez(spec["state_file"], **{key: st[key] for key in ("x", "v", "L", "R")})
    speed_start = float(ref.body_speed().mean())
    ref.set_state(st["x"], st["v"], st["L"], st["R"])          # resets the contact counters
    every = max(1, spec["window"] // 50)
    speed = []
    for _ in range(spec["window"] // every):
        ref.step(every)
        speed.append(ref.body_speed().mean())
    c = ref.contact_stats()
    n_rim4 = 4 * ref.n_rim
    return {"rim_contact_fraction": c["rim_fraction"], "body_contact_fraction": c["body_fraction"],
            "wheels_in_contact": c["wheels_in_contact"], "vehicles_with_rim_contact": c["vehicles_in_contact"],
            "contacts_per_vehicle_step": c["rim_fraction"] * n_rim4 + c["body_fraction"] * 8,
            "mean_body_speed": float(np.mean(speed)), "speed_start": speed_start,
            "diverged": int(ref.status.sum()), "n_rim": int(ref.n_rim), "warmup_steps": spec["warmup"],
            "window_steps": spec["window"], "templates": k, "counted_steps": c["steps"],
            "warmed_up_with": "numpy_reference float64"}


def worker_taichi(spec: dict) -> dict:
    t0 = time.perf_counter()
    import taichi as ti

    import taichi_vehicle as tv
    t_import = time.perf_counter() - t0
    fp, B = spec["fp"], spec["B"]
    t = time.perf_counter()
    tv.init(fp=fp, offline_cache_file_path=spec["cache"], fast_math=bool(spec.get("fast_math")))
    t_init = time.perf_counter() - t
    scene = workload_scene(tv.load_scene, fp)
    t = time.perf_counter()
    sim = tv.Simulator(scene, n_vehicles=B, per_vehicle=tiled_values(B), lanes=spec.get("lanes"))
    t_build = time.perf_counter() - t
    t = time.perf_counter()
    sim.compile()
    ti.sync()
    t_compile = time.perf_counter() - t
    out = {"import_s": t_import, "init_s": t_init, "build_s": t_build, "compile_s": t_compile,
           "lanes": sim.lanes.L}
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
    ref = _reference()
    H = ref.ground_functions(scene.ground_expr, np.float64)[0]
    p = sim.points().astype(np.float64)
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


WORKERS = {"prepare": worker_prepare, "taichi": worker_taichi, "numpy": worker_numpy,
           "plain": worker_plain}


def run_worker(spec: dict, env: dict | None = None, timeout: float = 1800.0) -> dict:
    """Run ``spec`` in a fresh ``python tools/bench.py --worker`` process; its JSON result."""
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", json.dumps(spec)]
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


# ----------------------------------------------------------------------------- parent
def machine_info() -> dict:
    import importlib.metadata as md
    cpu = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass

    def ver(p):
        try:
            return md.version(p)
        except md.PackageNotFoundError:
            return None
    try:
        import psutil
        mem = psutil.virtual_memory().total / 2**30
        load = os.getloadavg()
    except Exception:
        mem, load = None, None
    try:
        affinity = len(os.sched_getaffinity(0))
    except AttributeError:
        affinity = os.cpu_count()
    return {"cpu": cpu, "cores": os.cpu_count(), "cores_usable": affinity,
            "memory_gib": mem, "load_average_at_start": load, "platform": platform.platform(),
            "python": platform.python_version(), "numpy": np.__version__, "taichi": ver("taichi"),
            "taichi_vehicle": ver("taichi-vehicle"), "sympy": ver("sympy")}


def default_cache_dir() -> Path:
    root = os.environ.get("TAICHI_VEHICLE_CACHE") or Path.home() / ".cache" / "taichi_vehicle"
    return Path(root) / "bench"


def _prepare_key(spec: dict) -> str:
    """Names a cached warm state: the workload spec and the sources that determine it."""
    import hashlib
    h = hashlib.sha256(json.dumps(spec, sort_keys=True).encode())
    h.update(repr(sorted(template_values().items(), key=lambda kv: kv[0])).encode())
    for f in (TOOLS / "numpy_reference.py", ROOT / "taichi_vehicle" / "builder.py",
              ROOT / "taichi_vehicle" / "scene.py", ROOT / "scenes" / "cosine_wave.toml"):
        try:
            h.update(f.read_bytes())
        except OSError:
            pass
    return h.hexdigest()[:16]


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


def _stats(reps: list[float]) -> dict:
    return {"median": float(np.median(reps)), "min": float(min(reps)), "max": float(max(reps))}


def cli_start(repeats: int, log, persistent: Path | None = None) -> dict:
    """Start-up of ``python -m taichi_vehicle run plain_ground --set run.duration=0.02``
    with an empty Taichi offline cache and ground-module cache (cold) and with both warm.

    ``cold_s``/``warm_s``: from launching the process to the end of its first frame of
    400 steps (Python start, imports, init, scene, build, compile, first step), the
    process's ``time.time()`` at that point (``summary.json``, ``timings.
    first_frames_done_unix``) minus the parent's just before the launch.
    ``*_whole_s``: the whole command, writing its outputs (trajectory, summary, the
    speed plot with matplotlib's import) and exiting included.
    With ``persistent`` (``--quick``), only runs on the caches there (warm from the
    second benchmark run on)."""
    def once(ti_cache, gr_cache, out):
        env = {**os.environ, "TI_OFFLINE_CACHE_FILE_PATH": ti_cache, "TAICHI_VEHICLE_CACHE": gr_cache}
        cmd = [sys.executable, "-m", "taichi_vehicle", "run", "plain_ground", "--set", "run.duration=0.02",
               "--quiet", "--out", out]
        t_unix = time.time()
        t = time.perf_counter()
        p = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=str(ROOT), timeout=600)
        el = time.perf_counter() - t
        if p.returncode != 0:
            raise RuntimeError(f"CLI run failed ({p.returncode}): {p.stderr[-1000:]}")
        done = json.loads((Path(out) / "summary.json").read_text())["timings_s"]["first_frames_done_unix"]
        return done - t_unix, el

    res = {"command": "python -m taichi_vehicle run plain_ground --set run.duration=0.02 --quiet --out TMP",
           "cold_s": [], "warm_s": [], "cold_whole_s": [], "warm_whole_s": []}

    def add(kind, pair, what):
        res[f"{kind}_s"].append(pair[0])
        res[f"{kind}_whole_s"].append(pair[1])
        log(f"  CLI {what}: first frame after {pair[0]:.2f} s, whole command {pair[1]:.2f} s")
    if persistent is not None:
        with tempfile.TemporaryDirectory(prefix="tvbench-cli-") as tmp:
            for i in range(repeats):
                add("warm", once(str(persistent / "ticache"), str(persistent / "grcache"),
                                 str(Path(tmp) / f"out{i}")), f"start on the persistent caches {i + 1}/{repeats}")
        res["cold"] = res["cold_whole"] = None
        res["warm"], res["warm_whole"] = _stats(res["warm_s"]), _stats(res["warm_whole_s"])
        res["caches"] = f"persistent ({persistent}): warm unless the kernels changed since the last run"
        return res
    with tempfile.TemporaryDirectory(prefix="tvbench-cli-") as tmp:
        for i in range(repeats):
            d = Path(tmp) / f"cold{i}"
            add("cold", once(str(d / "ti"), str(d / "gr"), str(d / "out")), f"cold start {i + 1}/{repeats}")
            res["cache_bytes"] = sum(f.stat().st_size for f in (d / "ti").rglob("*") if f.is_file())
        # the last cold run filled its caches: warm runs reuse them
        for i in range(repeats):
            add("warm", once(str(d / "ti"), str(d / "gr"), str(d / f"out{i}")), f"warm start {i + 1}/{repeats}")
    for k in ("cold", "warm", "cold_whole", "warm_whole"):
        res[k] = _stats(res[f"{k}_s"])
    return res


def _fmt_rate(r):
    return f"{r:.3g}" if r is not None else "-"


def print_table(doc: dict, out=sys.stdout) -> None:
    rows = doc["results"]
    w = doc.get("workload", {})
    print("\nWorkload: cosine_wave, paper's vehicle (%d rim points), %d template vehicles tiled to B, "
          "driving; timed window = %d steps after a %d-step warm-up; rim points in contact %.1f%%, "
          "wheels touching %.0f%%, vehicles with a rim contact %.0f%%; mean body speed %.2f m/s."
          % (w.get("n_rim", 0), w.get("templates", 0), w.get("window_steps", 0), w.get("warmup_steps", 0),
             100 * w.get("rim_contact_fraction", float("nan")), 100 * w.get("wheels_in_contact", float("nan")),
             100 * w.get("vehicles_with_rim_contact", float("nan")),
             w.get("mean_body_speed", float("nan"))), file=out)
    if any(r.get("compile_s_persistent_cache") is not None for r in rows):
        print("(build/compile times in parentheses: on the persistent cache, neither cold nor surely warm)",
              file=out)
    hdr = (f"{'impl':<10} {'fp':>3} {'B':>6} {'veh-steps/s':>11} {'[min - max]':>21} {'sim-s/s':>9} "
           f"{'build c/w s':>11} {'compile c/w s':>13} {'RSS MB':>7} {'B/veh':>6} {'xNP1':>7} {'xNP2':>7} {'%peak':>6}")
    print(hdr, file=out)
    print("-" * len(hdr), file=out)
    for r in rows:
        if r.get("skipped") or r.get("error"):
            print(f"{r['impl']:<10} {r['fp']:>3} {r['B']:>6}  {('skipped: ' + r['skipped']) if r.get('skipped') else 'ERROR: ' + r['error'][:80]}",
                  file=out)
            continue
        def pair(a, b):
            if r.get(a) is None:
                return "-"
            return f"{r[a]:.2f}/" + (f"{r[b]:.2f}" if r.get(b) is not None else "-")
        build, comp = pair("build_s_cold", "build_s_warm"), pair("compile_s_cold", "compile_s_warm")
        if r.get("compile_s_persistent_cache") is not None:     # --quick: neither cold nor surely warm
            build = f"({r['build_s_persistent_cache']:.2f})"
            comp = f"({r['compile_s_persistent_cache']:.2f})"
        def ratio(procs):
            v = r.get(f"speedup_vs_numpy_{procs}p")
            if not v:
                return "-"
            return f"{v:.1f}" + ("*" if r.get(f"speedup_vs_numpy_{procs}p_fp") != r["fp"] else "")
        x1, x2 = ratio(1), ratio(2)
        pk = f"{100 * r['share_of_peak']:.2f}" if r.get("share_of_peak") is not None else "-"
        print(f"{r['impl']:<10} {r['fp']:>3} {r['B']:>6} {_fmt_rate(r['vehicle_steps_per_s']):>11} "
              f"[{_fmt_rate(r['min']):>9} - {_fmt_rate(r['max']):>9}] {r['sim_seconds_per_s']:>9.3g} "
              f"{build:>11} {comp:>13} {r['peak_rss_mb']:>7.0f} {r['state_bytes_per_vehicle']:>6.0f} "
              f"{x1:>7} {x2:>7} {pk:>6}", file=out)
    for p in doc.get("b1_target", []):
        if p.get("error"):
            print(f"plain_ground f{p['fp']}: ERROR {p['error'][:200]}", file=out)
            continue
        ok = "meets" if p["median_s"] < 0.1 else "misses"
        print(f"\nB = 1 target, plain_ground f{p['fp']} {p.get('variant', 'default')} (lanes {p.get('lanes')}): {p['steps']} steps (advance({p['frames']})) in "
              f"{p['median_s']:.3f} s median [{p['min_s']:.3f} - {p['max_s']:.3f}] -> {ok} the 0.1 s target; "
              f"first call after compile() {p['first_call_s']:.3f} s; compile {p['compile_s']:.2f} s",
              file=out, end="")
    print(file=out)
    c = doc.get("cli_start")
    if c:
        def span(k):
            v = c.get(k)
            return f"{v['median']:.2f} s [{v['min']:.2f} - {v['max']:.2f}]" if v else "not measured (--quick)"
        print(f"CLI start ({c['command']}), launch to first frame done: cold {span('cold')} (target 5 s), "
              f"warm {span('warm')} (target 2 s); whole command: cold {span('cold_whole')}, "
              f"warm {span('warm_whole')}" + (f" -- {c['caches']}" if c.get("caches") else ""), file=out)
    pk = doc.get("peak")
    fl = doc.get("flops")
    if pk and fl:
        print(f"Machine peak (NumPy GEMM, {pk['float32']['threads']} threads): f32 {pk['float32']['gflops']:.1f} "
              f"GFLOP/s, f64 {pk['float64']['gflops']:.1f} GFLOP/s; one vehicle-step = "
              f"{fl['per_vehicle_step']:.0f} flops ({fl['no_contact']} + {fl['contacts_per_step']:.2f} "
              f"contacts x {fl['per_part']['contact_point_extra']}).", file=out)
    for note in doc.get("notes", []):
        print(f"note: {note}", file=out)


def plot(doc: dict, path: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 4.5))
    series = {}
    for r in doc["results"]:
        if r.get("vehicle_steps_per_s"):
            series.setdefault(f"{r['impl']} f{r['fp']}", []).append(r)
    for label, rs in sorted(series.items()):
        rs = sorted(rs, key=lambda r: r["B"])
        Bs = [r["B"] for r in rs]
        med = np.array([r["vehicle_steps_per_s"] for r in rs])
        lo = med - np.array([r["min"] for r in rs])
        hi = np.array([r["max"] for r in rs]) - med
        ax.errorbar(Bs, med, yerr=[lo, hi], marker="o", capsize=3, label=label)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("vehicles in the batch, B")
    ax.set_ylabel("vehicle-steps per second")
    m = doc.get("machine", {})
    ax.set_title(f"cosine_wave, driving; {m.get('cpu', '')[:40]}, {m.get('cores', '?')} cores", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quick", action="store_true",
                   help="B in {1, 256, 4096}, 1 repeat, short repeats: under a minute")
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


def main(args) -> int:
    if isinstance(args, (list, tuple)) or args is None:
        ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
        add_arguments(ap)
        args = ap.parse_args(args)
    if args.worker:
        spec = json.loads(args.worker)
        _emit(WORKERS[spec["kind"]](spec))
        return 0
    return run(args)


def run(args) -> int:
    t_start = time.perf_counter()
    quick = args.quick
    sizes = [int(s) for s in args.sizes.split(",")] if args.sizes else list(QUICK_SIZES if quick else SIZES)
    repeats = args.repeats or (1 if quick else 5)
    target = args.target or (0.15 if quick else 1.0)
    impls = {s.strip() for s in args.impls.split(",")}
    args.fp_given = args.fp is not None
    fps = [int(s) for s in (args.fp or "32,64").split(",") if s]
    np_fps = [int(s) for s in (args.numpy_fp or ("64" if quick else "64,32")).split(",") if s]
    np_procs = [int(s) for s in args.numpy_procs.split(",") if s]
    warmup, window = args.warmup, args.window
    if quick:
        warmup, window = min(warmup, 6000), min(window, 4000)

    def log(msg):
        print(msg, file=sys.stderr, flush=True)

    doc = {"machine": machine_info(), "config": {
        "quick": quick, "sizes": sizes, "repeats": repeats, "target_s": target, "warmup": warmup,
        "window": window, "impls": sorted(impls), "fp": fps, "numpy_fp": np_fps, "numpy_procs": np_procs},
        "results": [], "notes": []}
    if doc["machine"]["load_average_at_start"] and doc["machine"]["load_average_at_start"][0] > 0.5:
        doc["notes"].append(f"load average {doc['machine']['load_average_at_start'][0]:.2f} at start: "
                            "the machine was not idle, timings are noisy")
    tmp = tempfile.mkdtemp(prefix="tvbench-")
    persistent = None
    if args.cache_dir or (quick and not args.cold):
        persistent = Path(args.cache_dir) if args.cache_dir else default_cache_dir()
        persistent.mkdir(parents=True, exist_ok=True)
        doc["notes"].append(f"Taichi caches in {persistent} kept between runs: compile times are not "
                            "cold (warm from the second run on); --cold measures them cold")
    doc["config"]["persistent_cache"] = str(persistent) if persistent else None

    def caches(tag):
        """(offline cache, ground-module cache) of one point: fresh, or the persistent ones."""
        if persistent is not None:
            return str(persistent / "ticache"), str(persistent / "grcache")
        return str(Path(tmp) / f"ticache-{tag}"), str(Path(tmp) / f"grcache-{tag}")

    try:
        prep = {"kind": "prepare", "templates": N_TEMPLATES, "warmup": warmup, "window": window}
        state_file = str(Path(tmp) / "warm_state.npz")
        cached = None
        if persistent is not None:
            key = _prepare_key(prep)
            cached = (persistent / f"warm_state_{key}.npz", persistent / f"warm_state_{key}.json")
        if cached and cached[0].exists() and cached[1].exists():
            state_file = str(cached[0])
            w = json.loads(cached[1].read_text())
            log(f"workload: warm state from {cached[0]}")
        else:
            log(f"preparing the workload ({N_TEMPLATES} vehicles, {warmup} warm-up steps, {window}-step window)")
            w = run_worker({**prep, "state_file": state_file})
            if "error" in w:
                log(w["error"])
                return 1
            if cached:
                shutil.copyfile(state_file, cached[0])
                cached[1].write_text(json.dumps(w))
        doc["workload"] = w
        log(f"  rim points in contact {100 * w['rim_contact_fraction']:.1f}%, wheels in contact "
            f"{100 * w['wheels_in_contact']:.0f}%, vehicles with a rim contact "
            f"{100 * w['vehicles_with_rim_contact']:.0f}%, mean body speed {w['mean_body_speed']:.2f} m/s")
        light_import()
        from taichi_vehicle.scene import load_scene
        sc = load_scene("cosine_wave")
        dt = float(sc["run.dt"])
        flops = flop_count(w["n_rim"], ground_ops(sc.ground_expr), w["contacts_per_vehicle_step"],
                           ground_calls(sc.ground_expr))
        doc["flops"] = flops
        if not args.no_peak:
            log("machine peak (NumPy GEMM)")
            p = subprocess.run([sys.executable, str(TOOLS / "peak_flops.py"), "--json",
                                "--n", "2048" if quick else "4096", "--repeats", "2" if quick else "5"],
                               capture_output=True, text=True, timeout=600)
            doc["peak"] = json.loads(p.stdout) if p.returncode == 0 else None

        results = doc["results"]
        if "taichi" in impls:
            points = [(fp, B) for fp in fps for B in sizes]
            if quick and not args.fp_given:
                # a minute does not hold 6 cold compiles: f64 only at the middle size
                mid = sizes[len(sizes) // 2]
                points = [(fp, B) for fp, B in points if fp == 32 or B == mid]
                doc["notes"].append(f"--quick: Taichi f64 measured at B = {mid} only, plain_ground in f32 only"
                                    + ("" if persistent else f", the warm compile at B = {mid} only"))
            for fp, B in points:
                cache, gcache = caches(f"f{fp}-{B}")
                env = {"TAICHI_VEHICLE_CACHE": gcache}
                log(f"taichi f{fp} B={B}: {'compile' if persistent else 'cold compile'} + timing")
                r = run_worker({"kind": "taichi", "fp": fp, "B": B, "cache": cache, "state_file": state_file,
                                "target": target, "repeats": repeats, "window": window}, env)
                row = {"impl": "taichi", "fp": fp, "B": B}
                if "error" in r:
                    row["error"] = r["error"]
                    log(r["error"])
                    results.append(row)
                    continue
                warm = warm_build = None
                if persistent is None and (not quick or (B == sizes[len(sizes) // 2] and fp == fps[0])):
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
                results.append(row)
                log(f"  {np.median(r['repeats']):.3g} vehicle-steps/s, compile "
                    f"{'(persistent cache) ' if persistent else 'cold '}{r['compile_s']:.2f} s"
                    + (f", warm {warm:.2f} s" if warm is not None else ""))
        if "numpy" in impls:
            for fp in np_fps:
                for procs in np_procs:
                    done = []                 # (B, peak RSS MB) measured so far
                    for B in sizes:
                        row = {"impl": f"numpy-{procs}p", "fp": fp, "B": B, "processes": procs}
                        avail = _available_mb()
                        if done and avail is not None:
                            need = _predict_rss_mb(done, B, fp)
                            if need > 0.7 * avail:
                                row["skipped"] = (f"predicted peak RSS {need:.0f} MB is over 70% of the "
                                                  f"{avail:.0f} MB available")
                                log(f"numpy f{fp} {procs}p B={B} skipped: {row['skipped']}")
                                doc["notes"].append(f"numpy-{procs}p f{fp} B={B} skipped: {row['skipped']}")
                                results.append(row)
                                continue
                        log(f"numpy f{fp} {procs} process(es) B={B}")
                        r = run_worker({"kind": "numpy", "fp": fp, "B": B, "procs": procs,
                                        "state_file": state_file, "target": target, "repeats": repeats,
                                        "window": window, "budget": args.numpy_budget})
                        row.update(r)
                        row["compile_s_cold"] = row["compile_s_warm"] = None
                        results.append(row)
                        if r.get("skipped"):
                            log(f"  skipped: {r['skipped']}")
                            doc["notes"].append(f"numpy-{procs}p f{fp} B={B} skipped: {r['skipped']}")
                        elif r.get("error"):
                            log(r["error"])
                        else:
                            log(f"  {np.median(r['repeats']):.3g} vehicle-steps/s")
                            done.append((B, r["peak_rss_mb"]))
                            if r.get("processes_used", procs) < procs:
                                doc["notes"].append(f"numpy-{procs}p B={B}: only {r['processes_used']} "
                                                    "process(es) had vehicles to step")
        # derived figures
        by_key = {(r["impl"], r["fp"], r["B"]): r for r in results}
        for r in results:
            if r.get("repeats") and not r.get("skipped") and not r.get("error"):
                s = _stats(r["repeats"])
                r["vehicle_steps_per_s"], r["min"], r["max"] = s["median"], s["min"], s["max"]
                r["sim_seconds_per_s"] = s["median"] * dt
                if doc.get("peak"):
                    pk = doc["peak"]["float32" if r["fp"] == 32 else "float64"]["gflops"]
                    r["share_of_peak"] = s["median"] * flops["per_vehicle_step"] / (pk * 1e9)
                    r["gflops"] = s["median"] * flops["per_vehicle_step"] / 1e9
        for r in results:
            if r.get("vehicle_steps_per_s") and r["impl"] == "taichi":
                for procs in (1, 2):
                    # against NumPy in the same precision, else the other one (flagged)
                    for fp in (r["fp"], 64 if r["fp"] == 32 else 32):
                        o = by_key.get((f"numpy-{procs}p", fp, r["B"]))
                        if o is not None and o.get("vehicle_steps_per_s"):
                            r[f"speedup_vs_numpy_{procs}p"] = r["vehicle_steps_per_s"] / o["vehicle_steps_per_s"]
                            r[f"speedup_vs_numpy_{procs}p_fp"] = fp
                            break
        if "taichi" in impls and not args.no_plain:
            doc["b1_target"] = []
            for fp in (fps[:1] if quick and not args.fp_given else fps):
                # the defaults (IEEE arithmetic, one lane), and tv.init(fast_math=True)
                for variant in ("default", "fast_math"):
                    log(f"B = 1 target: plain_ground f{fp}, 100,000 steps, {variant}")
                    ti_c, gr_c = caches(f"plain-f{fp}-{variant}")
                    r = run_worker({"kind": "plain", "fp": fp, "cache": ti_c, "fast_math": variant == "fast_math",
                                    "repeats": max(3, repeats)}, {"TAICHI_VEHICLE_CACHE": gr_c})
                    r["fp"] = fp
                    r["variant"] = variant
                    doc["b1_target"].append(r)
        if not args.no_cli:
            log("CLI start-up")
            doc["cli_start"] = cli_start(1 if quick else 3, log, persistent)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    doc["total_wall_s"] = time.perf_counter() - t_start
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
