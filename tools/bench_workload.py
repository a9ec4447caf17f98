"""The benchmark's workload (tools/bench.py): the cosine-wave scene with the paper's vehicle,
16 template vehicles (ground amplitude, wheel spin, drive torque drawn per vehicle) tiled to
B, the warm state every timed launch starts from, and the process helpers the workers share
(NumPy-only imports, peak RSS).
"""

from __future__ import annotations

import json
import os
import resource
import sys
from pathlib import Path

import numpy as np

TOOLS = Path(__file__).resolve().parent
ROOT = TOOLS.parent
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

