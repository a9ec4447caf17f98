"""Resetting some vehicles of a batch: :meth:`Simulator.reset_vehicles
<taichi_vehicle.sim.simulator.Simulator.reset_vehicles>`, with new per-vehicle values if given,
writing only those vehicles' rows (one launch each for their parameters and their state)."""

import numpy as np

from ..config.scene import SceneError
from ..errors import suggest
from ..model.build import Batch, build_batch, pad_knots
from .limits import check_positions_resolve, far_keys


def reset_vehicles(sim, mask, per_vehicle: dict | None = None) -> None:
    """See :meth:`Simulator.reset_vehicles`."""
    mask = np.asarray(mask, dtype=bool)
    B = sim.n_vehicles
    if mask.shape != (B,):
        raise ValueError(f"reset_vehicles: mask of shape {mask.shape}, expected ({B},)")
    rows = np.flatnonzero(mask)
    if rows.size == 0 and not per_vehicle:
        return
    if per_vehicle is not None and not isinstance(per_vehicle, dict):
        raise TypeError(f"reset_vehicles: per_vehicle must be a dict of key -> values, got {type(per_vehicle).__name__}")
    allowed = sim.scene.per_vehicle_keys()
    values = {k: v.copy() for k, v in sim._per_vehicle.items()}   # kept only if all is well
    for k, v in (per_vehicle or {}).items():
        k = sim.scene.canonical_key(k)                 # a wheel, body or joint by name too
        if k not in allowed:
            raise SceneError(f"reset_vehicles: per-vehicle key {k!r} cannot vary per vehicle"
                             f"{suggest(str(k), allowed)}; keys that can: {', '.join(allowed)}")
        try:
            given = np.asarray(v, dtype=float)
        except (TypeError, ValueError):
            raise SceneError(f"reset_vehicles: per-vehicle {k} = {v!r}: expected numbers") from None
        if given.shape[:1] not in ((B,), (rows.size,)):
            raise ValueError(f"reset_vehicles: per-vehicle {k} must have {B} or {rows.size} rows, "
                             f"got shape {given.shape}")
        if k not in values:
            old = sim.batch.values[k]
            values[k] = np.array(old["value"] if isinstance(old, dict) else old, dtype=float)
        values[k][rows] = given[rows] if given.shape[0] == B else given
    if rows.size == 0:
        sim._per_vehicle = values
        return
    sub = pad_knots(build_batch(sim.scene, rows.size, {k: v[rows] for k, v in values.items()}),
                    sim.control.n_knots)
    check_positions_resolve(sub.x, sim.dt, sim.dtype, sim.scene.source, far_keys(sim.scene))
    if sim.terrain is not None:
        _terrain_rows(sim, sub)
    sim._per_vehicle = values
    _set_batch_rows(sim, sub, rows)
    if per_vehicle:
        sim.model.load_rows(sub, rows)
        if sim.terrain is not None:
            sim.terrain.load_rows(sim.batch.terrain, sub.terrain_index, rows)
        if sim.spokes is not None:
            sim.spokes.load_rows(sub, sim.dt, rows)
    sim.state.load_rows(sub, rows)


def _terrain_rows(sim, sub: Batch) -> None:
    """Point a sub-batch's vehicles at this batch's copies of their terrains (its
    ``terrain_index`` and the parameters' index column); a terrain this batch does not
    have (e.g. a new roughness) cannot be added to the compiled node table."""
    mine = sim.batch.terrain.heightmaps
    where = []
    for hm in sub.terrain.heightmaps:
        k = next((i for i, h in enumerate(mine) if h.shape == hm.shape and h.size == hm.size
                  and h.origin == hm.origin and np.array_equal(h.heights, hm.heights)), None)
        if k is None:
            raise SceneError(f"reset_vehicles: terrain {hm.source} is not one of this batch's "
                             f"{len(mine)} terrains; use reload() for new terrains")
        where.append(k)
    sub.terrain_index = np.asarray(where, dtype=np.int64)[sub.terrain_index]
    sub.ground_params[:, -1] = sub.terrain_index
    sub.terrain = sim.batch.terrain


def _set_batch_rows(sim, sub: Batch, rows: np.ndarray) -> None:
    """Copy a batch of ``len(rows)`` vehicles into rows ``rows`` of this one's arrays."""
    b = sim.batch
    for name, full in b.per_vehicle_arrays().items():
        full[rows] = getattr(sub, name)
    for key, v in sub.values.items():
        if isinstance(v, dict):
            b.values[key]["value"][rows] = v["value"]
        else:
            b.values[key][rows] = v
