"""Running the chunks of a sweep: here (:func:`run_local`) or on a Dask cluster
(:func:`run_dask`, every chunk one :func:`dask_task`).

:func:`run_chunk` simulates one chunk with a Simulator from a :class:`SimCache` (one
compiled per kernel and batch size, reloaded for every further chunk) and reduces its
frames to the metrics, ``SLICE_FRAMES`` frames per launch. Both executors hand every
finished chunk to ``SweepDir.save_chunk`` at once, and report it to an optional
progress object (``vehicles(n)`` during a chunk, ``chunk_done(result)`` after it;
see :class:`.progress.SweepProgress`).
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections import OrderedDict

import numpy as np

from ..config.scene import Scene, SceneError, validate
from .metrics import Reducer
from .plan import SLICE_FRAMES, Plan, compile_key
from .spec import SweepError
from .sweepdir import SweepDir


# --------------------------------------------------------------------------- one chunk
class SimCache:
    """Compiled Simulators by (compile key, batch size), reloaded for each chunk."""

    def __init__(self, most: int = 4):
        self.sims: OrderedDict = OrderedDict()
        self.most = most

    def get(self, scene: Scene, batch: int, per_vehicle: dict):
        """A Simulator loaded with ``per_vehicle``; and the compile time (0 if reused)."""
        from ..sim.simulator import Simulator

        key = (compile_key(scene), batch)
        sim = self.sims.get(key)
        if sim is not None:
            self.sims.move_to_end(key)
            try:
                sim.reload(per_vehicle=per_vehicle, scene=scene)
                return sim, 0.0
            except SceneError:
                if not _terrains_outgrew(sim):
                    raise
                # this chunk has more terrain nodes than the chunk the Simulator was made
                # for (its fields are sized then): a new one, sized for this chunk
                del self.sims[key]
                sim = None
        t = time.perf_counter()
        sim = Simulator(scene, n_vehicles=batch, per_vehicle=per_vehicle)
        sim.compile()
        self.sims[key] = sim
        while len(self.sims) > self.most:
            self.sims.popitem(last=False)
        return sim, time.perf_counter() - t


def _terrains_outgrew(sim) -> bool:
    """Whether a failed ``reload`` failed because the new batch's terrains need more grid
    nodes (or tiles) than the Simulator's terrain fields hold (``reload`` has then already
    taken the new batch)."""
    field, terrain = getattr(sim, "terrain", None), getattr(sim.batch, "terrain", None)
    return field is not None and terrain is not None and (
        terrain.data.shape[0] > field.capacity or terrain.tiles.shape[0] > field.tile_capacity)


def _pad(per_vehicle: dict, n: int, batch: int) -> dict:
    if batch == n:
        return per_vehicle
    return {k: np.concatenate([v, np.repeat(v[-1:], batch - n, axis=0)]) for k, v in per_vehicle.items()}


def run_chunk(cache: SimCache, scene: Scene, n: int, batch: int, per_vehicle: dict, cross_x,
              progress=None) -> dict:
    """Simulate one chunk of n <= batch points; return its metrics (n values each),
    ``physics_s``, ``compile_s`` and ``vehicle_steps``. ``progress(fraction)`` is
    called after every slice with the fraction of the chunk's frames just done."""
    sim, compile_s = cache.get(scene, batch, _pad(per_vehicle, n, batch))
    st = sim.body_state()
    n_frames = scene.n_frames
    cx = None if cross_x is None else np.concatenate(
        [np.asarray(cross_x, float), np.full(batch - n, np.nan)])
    g = sim.batch.body                      # the body group
    red = Reducer(st["x"][:, g], st["v"][:, g], cx, sim.steps_per_frame * sim.dt)
    t = time.perf_counter()
    done = 0
    while done < n_frames:
        k = min(SLICE_FRAMES, n_frames - done)
        rec = sim.advance(k)
        red.update(rec["body_com"], rec["body_vel"])
        done += k
        if progress is not None:
            progress(k / n_frames)
    st = sim.body_state()
    physics_s = time.perf_counter() - t
    res = red.result(st["status"], st["diverged_step"])
    res = {k: v[:n] for k, v in res.items()}
    res.update(physics_s=physics_s, compile_s=compile_s,
               vehicle_steps=n * n_frames * sim.steps_per_frame)
    return res


def _tally(stats: dict, res: dict) -> None:
    stats["chunks"] += 1
    for k in ("vehicle_steps", "physics_s", "compile_s"):
        stats[k] += res[k]


# --------------------------------------------------------------------------- local
def run_local(plan: Plan, sdir: SweepDir, missing: list[int], progress=None) -> dict:
    """Run the missing chunks here, one after another (Taichi already initialised)."""
    cache = SimCache()
    stats = {"chunks": 0, "vehicle_steps": 0, "physics_s": 0.0, "compile_s": 0.0}
    for i in missing:
        c = plan.chunks[i]
        g = plan.groups[c.group]
        n = len(c.rows)
        cb = None if progress is None else (lambda frac, n=n: progress.vehicles(n * frac))
        res = run_chunk(cache, g.scene, n, c.batch, plan.per_vehicle(c),
                        None if plan.cross_x is None else plan.cross_x[c.rows], cb)
        sdir.save_chunk(i, res)
        _tally(stats, res)
        if progress is not None:
            progress.chunk_done(res)
    return stats


# --------------------------------------------------------------------------- dask
_WORKER = {"runtime": None, "cache": None}
_WORKER_LOCK = threading.Lock()


def _ensure_runtime(arch: str, fp: str) -> SimCache:
    """ti.init once per worker process (again only if arch or precision change)."""
    if _WORKER["runtime"] != (arch, fp):
        from ..sim.runtime import init
        init(arch=arch, fp=fp)
        _WORKER["runtime"] = (arch, fp)
        _WORKER["cache"] = SimCache()
    return _WORKER["cache"]


def dask_task(payload: dict) -> dict:
    """Run one chunk in a worker process (module level, so Dask pickles it by name)."""
    with _WORKER_LOCK:          # one Taichi runtime per process: one chunk at a time
        cache = _ensure_runtime(payload["arch"], payload["fp"])
        scene = validate(payload["scene"], payload["source"])
        res = run_chunk(cache, scene, len(payload["rows"]), payload["batch"], payload["per_vehicle"],
                        payload["cross_x"])
        res["index"] = payload["index"]
        res["worker_pid"] = os.getpid()
        return res


def run_dask(plan: Plan, sdir: SweepDir, missing: list[int], progress=None,
             scheduler: str | None = None, workers: int | None = None) -> dict:
    """Run the missing chunks as tasks on a dask.distributed cluster; the results come
    back to this process, which writes each chunk file as soon as it arrives (so the
    workers need no shared file system)."""
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError as exc:
        raise SweepError(f"--executor dask needs dask.distributed ({exc}); install it with "
                         f"pip install 'taichi-vehicle[dask]'") from None
    stats = {"chunks": 0, "vehicle_steps": 0, "physics_s": 0.0, "compile_s": 0.0, "workers": None}
    if not missing:
        return stats
    cluster = None
    if scheduler:
        try:
            client = Client(scheduler, timeout=30)
        except (OSError, TimeoutError) as exc:
            raise SweepError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
    else:
        n = workers or min(os.cpu_count() or 1, len(missing))
        cluster = LocalCluster(n_workers=max(1, n), threads_per_worker=1, processes=True,
                               dashboard_address=None, silence_logs=logging.ERROR)
        client = Client(cluster)
    try:
        stats["workers"] = len(client.scheduler_info().get("workers", {}))
        futures = {client.submit(dask_task, plan.payload(plan.chunks[i]), pure=False): i for i in missing}
        for fut in as_completed(futures):
            i = futures[fut]
            res = fut.result()
            sdir.save_chunk(i, res)
            _tally(stats, res)
            if progress is not None:
                progress.chunk_done(res)      # the whole chunk's vehicles at once
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return stats
