"""Parameter sweeps: many scene variants run as batches of vehicles (docs/SWEEPS.md).

    from taichi_vehicle.sweep import resolve_spec, make_plan, run_sweep
    spec = resolve_spec(scene, ["ground.params.A=0.1:0.8:16", "initial.wheel_spin=0:30:16"])
    summary = run_sweep(make_plan(scene, spec), "runs/my_sweep")   # after taichi_vehicle.init

Modules: spec (what is varied, expanding the points), plan (groups, chunks, identity,
memory estimate), metrics (per-vehicle reductions), executors (running the chunks here
or on Dask), sweepdir (the output folder, resuming), table (CSV and Parquet), plots
(phase.png), progress (progress bar or plain lines), runner (run_sweep: all of it in
order), command (the ``taichi-vehicle sweep`` command).
"""

from .executors import run_chunk
from .metrics import METRICS, Reducer
from .plan import Plan, make_plan
from .progress import Progress
from .runner import run_sweep
from .spec import Points, SweepError, SweepSpec, VarySpec, parse_spec, resolve_key, resolve_spec, scene_with
from .sweepdir import SweepDir
from .table import read_csv, read_parquet

__all__ = ["METRICS", "Plan", "Points", "Progress", "Reducer", "SweepDir", "SweepError", "SweepSpec",
           "VarySpec", "make_plan", "parse_spec", "read_csv", "read_parquet", "resolve_key", "resolve_spec",
           "run_chunk", "run_sweep", "scene_with"]
