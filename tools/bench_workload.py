"""The benchmark's workload (tools/bench.py): the cosine-wave scene with the paper's vehicle,
16 template vehicles (ground amplitude, wheel spin, drive torque drawn per vehicle) tiled to
B, the warm state every timed launch starts from, the integration scheme and time step of a
point (``run.integrator``, ``run.dt``), the heightmap ground of ``--ground heightmap`` (the
cosine at one amplitude in N_HM_TERRAINS .npy files, per-vehicle terrain index), and the
process helpers the workers share (NumPy-only imports, peak RSS).

The warm state is always the NumPy reference's, run with the paper's scheme at its time step
(``PAPER_DT``): a point with another scheme or time step starts from the same physical state
and times a window of the same *simulated* time (:func:`window_steps`).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
from pathlib import Path

import numpy as np

TOOLS = Path(__file__).resolve().parent
ROOT = TOOLS.parent
N_TEMPLATES = 16
# the baseline of every scheme comparison: the paper's scheme at cosine_wave's run.dt
PAPER_INTEGRATOR = "semi_implicit_euler"
PAPER_DT = 5e-5
# --ground: the expression cosine (per-vehicle A), and that cosine sampled into heightmaps
GROUNDS = ("expr", "heightmap")
FIXED_A = 0.5                   # the one amplitude of the heightmap (and of its expression baseline)
HM_SIZE = (64.0, 64.0)          # metres, centred on the start
HM_SHAPE = (1024, 1024)
N_HM_TERRAINS = 2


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
            import taichi_vehicle.model.build  # noqa: F401
            import taichi_vehicle.config.scene  # noqa: F401
        except Exception:
            sys.modules.pop("taichi_vehicle", None)
    from taichi_vehicle.model.build import build_batch
    from taichi_vehicle.config.scene import load_scene
    return load_scene, build_batch


def _reference():
    import taichi_vehicle.reference as reference
    return reference


# ----------------------------------------------------------------------------- workload
def integrator_names() -> tuple[str, ...]:
    """The values ``run.integrator`` accepts (taichi_vehicle/config/integrators.py, read as a file so
    that neither the package ``__init__`` nor Taichi is imported)."""
    mod = sys.modules.get("taichi_vehicle.config.integrators")
    if mod is None:
        import importlib.util
        spec = importlib.util.spec_from_file_location("_tv_bench_integrators",
                                                      ROOT / "taichi_vehicle" / "config" / "integrators.py")
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
    return tuple(mod.INTEGRATORS)


def is_paper_scheme(r: dict) -> bool:
    """Whether a result row (or point) is the paper's scheme at its time step; rows of JSON files
    that predate ``integrator``/``dt`` are."""
    dt = r.get("dt", PAPER_DT)
    return (r.get("integrator", PAPER_INTEGRATOR) == PAPER_INTEGRATOR
            and abs(dt - PAPER_DT) <= 1e-9 * PAPER_DT)


def window_steps(window: int, dt: float) -> int:
    """Steps of a timed window at ``dt`` covering the simulated time of ``window`` steps at
    ``PAPER_DT`` (at least one step)."""
    return max(1, int(round(window * PAPER_DT / dt)))


def scheme_overrides(integrator: str | None = None, dt: float | None = None,
                     frame_interval: float = 0.02) -> dict:
    """Scene overrides for a scheme and time step; the frame interval becomes the nearest whole
    number of steps of ``dt`` (the scene requires one; the benchmark records no frames)."""
    o = {}
    if integrator is not None:
        o["run.integrator"] = integrator
    if dt is not None:
        o["run.dt"] = float(dt)
        o["run.frame_interval"] = float(dt) * max(1, round(frame_interval / dt))
    return o


def _integrator_list(text: str) -> list[str]:
    names, valid = [n.strip() for n in text.split(",") if n.strip()], integrator_names()
    for n in names or [text]:
        if n not in valid:
            raise argparse.ArgumentTypeError(f"unknown integrator {n!r}: run.integrator is one of "
                                             + ", ".join(valid))
    return names


def _dt_list(text: str) -> list[float]:
    try:
        dts = [float(d) for d in text.split(",") if d.strip()]
    except ValueError:
        dts = []
    if not dts or not all(0 < d < float("inf") for d in dts):
        raise argparse.ArgumentTypeError(f"{text!r}: expected positive time steps, e.g. 1e-3,2e-3")
    return dts


def check_schemes(schemes: list[dict]) -> str | None:
    """Why the cosine-wave scene refuses one of the (integrator, dt) points (the scene's limits
    on run.dt), or None."""
    load_scene, _ = light_import()
    base = load_scene("cosine_wave")
    for sc in schemes:
        try:
            load_scene("cosine_wave", scheme_overrides(sc["integrator"], sc["dt"], base["run.frame_interval"]))
        except Exception as exc:
            return f"--integrator {sc['integrator']} --dt {sc['dt']:g}: {exc}"
    return None


def workload_scene(load_scene, fp: int, scene_name: str = "cosine_wave",
                   integrator: str | None = None, dt: float | None = None, ground: dict | None = None):
    """The scene of a point; ``ground``: a heightmap point's spec (:func:`ground_overrides`)."""
    return load_scene(scene_name, {"run.precision": f"f{fp}", **scheme_overrides(integrator, dt),
                                   **ground_overrides(ground)})


def template_values(k: int = N_TEMPLATES, fixed_A: float | None = None) -> dict:
    """Per-vehicle values of the k template vehicles: all spin their wheels and drive.

    Gentle driving (1-3 rad/s of initial spin, 0.1-0.4 N m per wheel): the paper's vehicle
    has undamped, soft spokes and 20-point polygon wheels, so it bounces; faster it spends
    most of the time in the air (at 8-12 rad/s and 0.3-0.7 N m only ~25% of the wheels
    touch the ground at a given instant), this way about half of them do."""
    rng = np.random.default_rng(2024)
    v = {
        "ground.params.A": rng.uniform(0.45, 0.55, k),
        "initial.wheel_spin": rng.uniform(1.0, 3.0, k),
        "control.wheel_torque": rng.uniform(0.1, 0.4, k),
    }
    if fixed_A is not None:         # the same vehicles on one amplitude (the heightmap comparison)
        v["ground.params.A"] = np.full(k, float(fixed_A))
    return v


def tiled_values(B: int, k: int = N_TEMPLATES, ground: str = "expr") -> dict:
    """Per-vehicle values of B vehicles; ``ground``: "expr" (per-vehicle A), "expr_fixedA"
    (A = FIXED_A for all) or "heightmap" (no A: the terrain is the cosine at FIXED_A; vehicles
    alternate between the N_HM_TERRAINS terrains, ``ground.terrain_index`` 0, 1, 0, ...)."""
    idx = np.arange(B) % k
    v = {key: x[idx] for key, x in template_values(k, None if ground == "expr" else FIXED_A).items()}
    if ground == "heightmap":
        del v["ground.params.A"]
        v["ground.terrain_index"] = np.arange(B) % N_HM_TERRAINS
    return v


# ----------------------------------------------------------------------------- heightmap ground
def _ground_list(text: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    bad = [n for n in names or [text] if n not in GROUNDS]
    if bad:
        raise argparse.ArgumentTypeError(f"unknown ground {bad[0]!r}: one or more of " + ", ".join(GROUNDS))
    return names


def _shape_arg(text: str) -> list[int]:
    try:
        shape = [int(n) for n in text.lower().split("x")]
    except ValueError:
        shape = []
    if len(shape) == 1:
        shape *= 2
    if len(shape) != 2 or min(shape) < 4:
        raise argparse.ArgumentTypeError(f"{text!r}: expected N or NXxNY nodes (at least 4), e.g. 1024 or 256x512")
    return shape


def grounds(asked: list[str]) -> list[str]:
    """The grounds timed for ``--ground``: "expr" if asked; for "heightmap" also "expr_fixedA",
    the expression at the heightmap's one amplitude (its like-for-like baseline), just before it."""
    out = ["expr"] if "expr" in asked else []
    return out + (["expr_fixedA", "heightmap"] if "heightmap" in asked else [])


def ground_overrides(hm: dict | None) -> dict:
    """Scene overrides of a heightmap point (``hm``: :func:`write_heightmaps`' spec), else {}."""
    if not hm:
        return {}
    return {"ground.kind": "heightmap", "ground.file": list(hm["files"]), "ground.size": list(hm["size"]),
            "ground.origin": list(hm["origin"])}


def write_heightmaps(folder, shape) -> dict:
    """The cosine of cosine_wave at A = FIXED_A sampled into N_HM_TERRAINS identical (nx, ny)
    .npy files in ``folder`` (kept: written once), HM_SIZE metres centred on the start; the
    spec the points take, with the interpolation's largest error against the cosine."""
    load_scene, _ = light_import()
    from taichi_vehicle.terrain import evaluate, sample_function
    sc = load_scene("cosine_wave")
    k, (x_s, y_s) = float(sc["ground.params"]["k"]), sc["initial.position"][:2]
    size = HM_SIZE
    origin = (x_s - size[0] / 2, y_s - size[1] / 2)

    def f(X, Y):
        return FIXED_A * np.cos(k * X) + 0.0 * Y
    hm = sample_function(f, size, origin, tuple(shape), source="bench cosine")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    files = []
    for i in range(N_HM_TERRAINS):
        p = folder / (f"heightmap_cos_A{FIXED_A:g}_k{k:g}_{size[0]:g}x{size[1]:g}m_at_{origin[0]:.6f}_"
                      f"{origin[1]:.6f}_{shape[0]}x{shape[1]}_{i}.npy")
        if not p.exists():
            tmp = p.with_name(p.name + f".{os.getpid()}.tmp.npy")
            np.save(tmp, hm.heights)
            os.replace(tmp, p)
        files.append(str(p))
    rng = np.random.default_rng(0)
    x = origin[0] + rng.uniform(0, size[0], 20000)
    y = origin[1] + rng.uniform(0, size[1], 20000)
    err = float(np.max(np.abs(evaluate(hm, x, y)[0] - f(x, y))))
    return {"files": files, "size": list(size), "origin": list(origin), "shape": list(shape),
            "n_terrains": N_HM_TERRAINS, "function": f"{FIXED_A:g}*cos({k:g}*x)", "max_interp_error_m": err}


def extent_problem(w: dict, hm: dict, margin: float = 2.0) -> str | None:
    """Why the heightmap does not cover the points' extent over warm-up and window (``w``: the
    fixed-A prepare's result) with ``margin`` metres to spare, or None."""
    e = w.get("extent")
    if not e:
        return "the warm-up recorded no extent of the points"
    (x0, y0), (lx, ly) = hm["origin"], hm["size"]
    if e[0] - margin < x0 or e[1] + margin > x0 + lx or e[2] - margin < y0 or e[3] + margin > y0 + ly:
        return (f"the vehicles' points span x {e[0]:.2f}..{e[1]:.2f}, y {e[2]:.2f}..{e[3]:.2f} over warm-up and "
                f"window: not within the heightmap x {x0:.2f}..{x0 + lx:.2f}, y {y0:.2f}..{y0 + ly:.2f} "
                f"less {margin:g} m")
    return None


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


def default_cache_dir() -> Path:
    root = os.environ.get("TAICHI_VEHICLE_CACHE") or Path.home() / ".cache" / "taichi_vehicle"
    return Path(root) / "bench"


def _prepare_key(spec: dict) -> str:
    """Names a cached warm state: the workload spec and the sources that determine it."""
    import hashlib
    h = hashlib.sha256(json.dumps(spec, sort_keys=True).encode())
    h.update(repr(sorted(template_values().items(), key=lambda kv: kv[0])).encode())
    for f in (ROOT / "taichi_vehicle" / "reference" / "numpy_step.py", ROOT / "taichi_vehicle" / "model" / "build.py",
              ROOT / "taichi_vehicle" / "config" / "scene.py", ROOT / "scenes" / "cosine_wave.toml"):
        try:
            h.update(f.read_bytes())
        except OSError:
            pass
    return h.hexdigest()[:16]

