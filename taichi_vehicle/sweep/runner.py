"""Running a sweep from start to end: open (or resume) the output folder, run the missing
chunks with an executor, then assemble ``results.csv``/``.parquet``, ``phase.png`` and
``summary.json`` from the chunk files.

The parts live in their own modules: :mod:`.plan` (groups, chunks, identity, memory
estimate), :mod:`.metrics` (the per-vehicle reductions), :mod:`.executors` (running
chunks here or on Dask), :mod:`.sweepdir` (the output folder and resuming),
:mod:`.table` (CSV and Parquet) and :mod:`.progress`.
"""

from __future__ import annotations

import time
from pathlib import Path

from ..io import save_json
from .executors import run_dask, run_local
from .metrics import METRICS, default_cross_x_text
from .plan import Plan
from .progress import SweepProgress
from .spec import SweepError
from .sweepdir import SweepDir
from .table import write_csv, write_parquet


def run_sweep(plan: Plan, out, executor: str = "local", scheduler: str | None = None,
              workers: int | None = None, quiet: bool = True, metric: str | None = None) -> dict:
    """Run (or resume) ``plan`` into folder ``out`` and write the results; return the summary.

    The local executor needs Taichi initialised (``taichi_vehicle.init``) with the
    scene's precision. Unless ``quiet``, progress goes to stderr (a bar on a terminal,
    plain lines elsewhere)."""
    t0 = time.perf_counter()
    sdir = SweepDir(out, plan)
    missing = sdir.open()
    done = plan.points.n - sum(len(plan.chunks[i].rows) for i in missing)
    progress = SweepProgress(plan.points.n, done, quiet, desc=Path(plan.scene.source).stem,
                             chunks=len(plan.chunks), chunks_done=len(plan.chunks) - len(missing))
    try:
        if executor == "local":
            stats = run_local(plan, sdir, missing, progress)
        elif executor == "dask":
            stats = run_dask(plan, sdir, missing, progress, scheduler, workers)
        else:
            raise SweepError(f"--executor {executor!r}: must be local or dask")
    finally:
        progress.close()
    stats["wall_s"] = time.perf_counter() - t0
    stats["executor"] = executor
    return finish(plan, sdir, stats, metric)


def finish(plan: Plan, sdir: SweepDir, stats: dict, metric: str | None = None) -> dict:
    """Assemble results.csv/.parquet, phase.png and summary.json from the chunk files."""
    from .plots import phase_plot

    cols, tot = sdir.assemble()
    out = sdir.path
    write_csv(out / "results.csv", cols)
    parquet = write_parquet(out / "results.parquet", cols)
    metric = metric or plan.spec.metric
    phase_plot(out / "phase.png", plan, cols, metric)
    crossed = int(cols["crossed"].sum()) if plan.has_cross else None
    summary = {
        "scene": plan.scene.to_dict(), "scene_file": plan.scene.source,
        "spec": plan.spec.to_dict(), "n_vehicles": plan.points.n, "grid_shape": plan.points.shape,
        "chunks": len(plan.chunks), "chunk": plan.spec.chunk,
        "groups": [{"values": g.fixed, "vehicles": len(g.rows)} for g in plan.groups],
        "cross_x": default_cross_x_text(plan), "metrics": {m: METRICS[m] for m in plan.metrics},
        "counts": {"diverged": int(cols["diverged"].sum()), "crossed": crossed},
        "totals": {**tot, "vehicle_steps_per_s": tot["vehicle_steps"] / max(tot["physics_s"], 1e-12),
                   "note": "summed over every chunk file (all runs, all workers)"},
        "this_run": {**stats, "vehicle_steps_per_wall_s":
                     stats.get("vehicle_steps", 0) / max(stats.get("wall_s", 0.0), 1e-12)},
        "outputs": ["results.csv"] + (["results.parquet"] if parquet else []) + ["phase.png", "summary.json"],
        "identity": plan.identity(),
    }
    save_json(out / "summary.json", summary)
    return summary


# names that lived here before the split, for code that still imports them from here
_MOVED = {
    "plan": ("SLICE_FRAMES", "FORMAT", "Group", "Chunk", "compile_key", "make_plan", "estimate",
             "estimate_text"),
    "metrics": ("CROSS_METRICS", "INT_METRICS", "metric_names", "Reducer"),
    "executors": ("SimCache", "run_chunk", "dask_task"),
    "sweepdir": ("describe_difference", "stored_identity"),
    "table": ("read_csv",),
}


def __getattr__(name):
    import importlib
    import warnings

    for mod, names in _MOVED.items():
        if name in names:
            warnings.warn(f"taichi_vehicle.sweep.runner.{name} moved to taichi_vehicle.sweep.{mod}",
                          DeprecationWarning, stacklevel=2)
            return getattr(importlib.import_module(f"{__package__}.{mod}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["finish", "run_sweep"]
