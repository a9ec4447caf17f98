"""Parameter sweeps: many scene variants run as batches of vehicles (docs/SWEEPS.md).

    from taichi_vehicle.sweep import resolve_spec, make_plan, run_sweep
    spec = resolve_spec(scene, ["ground.params.A=0.1:0.8:16", "initial.wheel_spin=0:30:16"])
    summary = run_sweep(make_plan(scene, spec), "runs/my_sweep")   # after taichi_vehicle.init
"""

from .runner import METRICS, Plan, Reducer, SweepDir, make_plan, read_csv, run_chunk, run_sweep
from .spec import Points, SweepError, SweepSpec, VarySpec, parse_spec, resolve_key, resolve_spec, scene_with

__all__ = ["METRICS", "Plan", "Points", "Reducer", "SweepDir", "SweepError", "SweepSpec", "VarySpec",
           "make_plan", "parse_spec", "read_csv", "resolve_key", "resolve_spec", "run_chunk", "run_sweep",
           "scene_with"]
