"""What a run can resolve and hold, checked before it starts: a time step long enough for the
precision, records that fit in memory, positions the precision resolves (a float32 vehicle far
from the origin would not move)."""

import numpy as np
import taichi as ti

from ..memory import MemoryLimitError, available_bytes, format_bytes
from ..config.scene import SceneError
from .kernel import n_record_columns


def check_dt_resolves(dt: float, fp, source: str = "<scene>") -> None:
    """Refuse a time step too short for the precision: at 1 m/s a metre from the origin a
    step moves a point by dt metres, lost to round-off once dt is below about the
    precision's epsilon (1.2e-7 in float32, 2.2e-16 in float64): the vehicles would not
    move while the run reported steps. The bound is 10 epsilon seconds."""
    eps = float(np.finfo(np.float32 if fp == ti.f32 else np.float64).eps)
    if dt < 10 * eps:
        raise SceneError(f"{source}: run.dt = {dt:g} is too short for {'float32' if fp == ti.f32 else 'float64'}: "
                         f"a step of a point moving at 1 m/s a metre from the origin would be below "
                         f"the precision's resolution (epsilon {eps:.2g}); use run.dt >= {10 * eps:.2g}"
                         f"{' or run.precision = f64' if fp == ti.f32 else ''}")


def check_records_memory(n_frames: int, n_vehicles: int, n_points: int = 0, where: str = "",
                         n_wheels: int = 4) -> None:
    """Refuse a run whose records (every frame kept in memory, float64) would not fit in
    the memory available now, with both figures."""
    per_frame = 8 * n_vehicles * (n_record_columns(n_wheels) + 3 * n_points)
    need, have = n_frames * per_frame, available_bytes()
    if have is not None and need > have:
        raise MemoryLimitError(
            f"{where}{n_frames:,} frames of {n_vehicles:,} vehicle(s) need about {format_bytes(need)} of "
            f"records, but {format_bytes(have)} of memory is available; shorten run.duration, "
            f"lengthen run.frame_interval or run fewer vehicles")


#: the slowest motion a run must resolve, m/s: a step of it must span at least two units in
#: the last place of the positions (below, a car at walking pace moves 0 or 1 ulp a step)
RESOLVED_SPEED = 1.0


def check_positions_resolve(x: np.ndarray, dt: float, fp, source: str = "<scene>", what: str = "") -> None:
    """Refuse a float32 batch whose vehicles start where float32 cannot resolve a step's
    motion: at |x| the positions' spacing is eps |x| (float32: 1.2e-7 |x|), and a vehicle at
    :data:`RESOLVED_SPEED` moves ``RESOLVED_SPEED * dt`` a step; below two spacings the run
    would report steps (and speeds) of a vehicle that barely moves, or not at all (a map at
    GIS coordinates, origin = [500000, 4000000], or a height offset of 1e10). ``x``: the
    groups' world positions (B, G, 3); ``what``: the scene keys that put them there."""
    eps = float(np.finfo(np.float32 if fp == ti.f32 else np.float64).eps)
    far = float(np.max(np.abs(x))) if np.size(x) else 0.0
    step = RESOLVED_SPEED * dt
    if not np.isfinite(far) or eps * far * 2.0 > step:
        name = "float32" if fp == ti.f32 else "float64"
        limit = step / (2.0 * eps)
        raise SceneError(
            f"{source}: a vehicle starts {far:.4g} m from the origin{what}, where {name} spaces "
            f"positions {eps * far:.2g} m apart, but a vehicle at {RESOLVED_SPEED:g} m/s moves only "
            f"{step:.2g} m a step (run.dt = {dt:g}): it would not move. Keep the vehicles within "
            f"{limit:.4g} m of the origin at this run.dt (move the map's ground.origin and "
            f"ground.height_offset near 0, or initial.position)"
            + (", or use run.precision = \"f64\"" if fp == ti.f32 else ""))


def far_keys(scene) -> str:
    """The scene keys that can put a vehicle far from the origin, as given (for messages)."""
    g = scene.values["ground"]
    keys = [f"initial.position = {list(scene['initial.position'])}"]
    if g.get("file") or g.get("terrain"):
        keys += [f"ground.origin = {list(g['origin'])}", f"ground.height_offset = {g.get('height_offset', 0.0)}"]
    return " (" + ", ".join(keys) + ")"
