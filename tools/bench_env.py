"""Env-steps per second of the Gymnasium environments with a random policy.

    python tools/bench_env.py [--json FILE] [--quick] [--task CrossCrest]

Three implementations of the same physics (the task's scene, dt and physics steps per
control step), each counted in vehicle physics steps per second (control steps x B x
substeps / wall time):

- ``env``:  :class:`taichi_vehicle.envs.VehicleVectorEnv` of B vehicles, random actions
  (control.set, one Simulator.step launch, observation with ground-height samples,
  reward, autoreset);
- ``raw``:  ``Simulator.step(substeps)`` alone on the same env's simulator (same B, same
  compiled kernel), nothing else;
- ``sync``: Gymnasium's ``SyncVectorEnv`` over B one-vehicle ``VehicleEnv`` s (one
  Simulator, one kernel launch and one observation per vehicle), small B only.

``env`` and ``raw`` are timed in alternating blocks on the same warm simulator and the
median block rate of each is reported, so that a machine shared with other work (its load
changes from second to second) affects both alike. Also timed: ``reset_vehicles`` of 1 %
of the batch (what an autoreset costs, once per control step when any episode ended),
and ``env_staggered``: the largest B with episodes desynchronised, as in a long training
run, so that some vehicle is reset at almost every control step.
JSON: ``{"machine": {"cpu_model", "cores", ...}, "results": [{"impl", "B",
"vehicle_steps_per_s", ...}], "summary": {...}}``.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


# the physics the documented figures were measured with (docs/ENVS.md): the paper's scheme at
# dt = 1e-3, 20 steps per 50 Hz control step (the environments' defaults are now the
# recommended split_euler at 2.5e-4, 80 steps: 4 times the work per control step)
PHYSICS = {"dt": 1e-3, "substeps": 20, "integrator": "semi_implicit_euler"}


def machine() -> dict:
    from taichi_vehicle.sim.runtime import cpu_model

    info = {"cpu_model": cpu_model(), "cores": os.cpu_count(), "python": platform.python_version()}
    try:
        info["load_average_at_start"] = [round(v, 2) for v in os.getloadavg()]
    except OSError:
        pass
    import gymnasium
    import taichi
    info["gymnasium"] = gymnasium.__version__
    info["taichi"] = ".".join(str(v) for v in taichi.__version__)
    return info


def random_actions(space, B, n, seed=0):
    rng = np.random.default_rng(seed)
    lo, hi = space.low[0], space.high[0]
    return [rng.uniform(lo, hi, (B, 3)).astype(np.float32) for _ in range(n)]


def bench_env_raw(task: str, B: int, rounds: int, block_steps: int, fp: int | None,
                  stagger: bool = False) -> list[dict]:
    """``env`` and ``raw`` rates at B; with ``stagger`` only ``env_staggered``: episodes
    of the batch desynchronised (each vehicle starts part-way through its time limit), so
    that, as in a long training run, about B / max_episode_steps vehicles end and are
    reset at every control step."""
    from taichi_vehicle.envs import VehicleVectorEnv

    t0 = time.perf_counter()
    env = VehicleVectorEnv(num_envs=B, task=task, fp=fp, **PHYSICS)
    setup = time.perf_counter() - t0
    env.reset(seed=0)
    if stagger:
        env._elapsed[:] = np.random.default_rng(1).integers(0, env.max_episode_steps, B)
    acts = random_actions(env.action_space, B, 16)
    sub = env.substeps
    for k in range(3):                                   # warm-up (first launches, caches)
        env.step(acts[k])
        env.sim.step(sub)
    env_rates, raw_rates, resets, reset_steps = [], [], 0, 0
    k = 0
    for _ in range(rounds):
        t = time.perf_counter()
        for _ in range(block_steps):
            _o, _r, term, trunc, _i = env.step(acts[k % len(acts)])
            resets += int((term | trunc).sum())
            reset_steps += bool((term | trunc).any())
            k += 1
        env_rates.append(block_steps * B * sub / (time.perf_counter() - t))
        if stagger:
            continue
        t = time.perf_counter()
        for _ in range(block_steps):
            env.sim.step(sub)
        raw_rates.append(block_steps * B * sub / (time.perf_counter() - t))
    # what one autoreset of 1 % of the batch costs (reset_vehicles with new starts)
    mask = np.zeros(B, dtype=bool)
    mask[:: max(1, B // max(1, B // 100))] = True
    env._reset_rows(mask)                      # the first call compiles the row-copy kernels
    t = time.perf_counter()
    env._reset_rows(mask)
    reset_s = time.perf_counter() - t
    env.close()
    common = {"B": B, "task": task, "substeps": sub, "dt": env.dt, "fp": env.fp,
              "lanes": env.sim.lanes.L, "rounds": rounds, "steps_per_round": block_steps}
    env_row = {"impl": "env_staggered" if stagger else "env", **common,
               "vehicle_steps_per_s": statistics.median(env_rates),
               "env_steps_per_s": statistics.median(env_rates) / sub,
               "block_rates": [round(r) for r in env_rates], "setup_s": round(setup, 2),
               "episode_ends": resets, "control_steps_with_a_reset": reset_steps,
               "control_steps": rounds * block_steps,
               "reset_vehicles_s": round(reset_s, 4), "reset_rows": int(mask.sum())}
    if stagger:
        return [env_row]
    # the blocks are paired (each env block is followed by a raw block): the median of
    # the pairs' ratios is less sensitive to the machine's load changing between blocks
    env_row["over_raw_paired_median"] = round(statistics.median(
        e / r for e, r in zip(env_rates, raw_rates)), 3)
    return [
        env_row,
        {"impl": "raw", **common, "vehicle_steps_per_s": statistics.median(raw_rates),
         "block_rates": [round(r) for r in raw_rates]},
    ]


def bench_sync(task: str, B: int, steps: int, fp: int | None) -> dict:
    import gymnasium as gym

    from taichi_vehicle.envs import VehicleEnv

    t0 = time.perf_counter()
    envs = gym.vector.SyncVectorEnv([functools.partial(VehicleEnv, task=task, vehicle_id=i, fp=fp, **PHYSICS)
                                     for i in range(B)])
    setup = time.perf_counter() - t0
    envs.reset(seed=0)
    sub = envs.envs[0].unwrapped.vector_env.substeps
    acts = random_actions(envs.action_space, B, 16)
    for k in range(2):
        envs.step(acts[k])
    t = time.perf_counter()
    for k in range(steps):
        envs.step(acts[k % len(acts)])
    el = time.perf_counter() - t
    envs.close()
    return {"impl": "sync", "B": B, "task": task, "substeps": sub, "steps": steps,
            "vehicle_steps_per_s": steps * B * sub / el, "env_steps_per_s": steps * B / el,
            "setup_s": round(setup, 2)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", help="write the results here")
    ap.add_argument("--quick", action="store_true", help="small sizes, few steps (a smoke test)")
    ap.add_argument("--task", default="CrossCrest")
    ap.add_argument("--fp", type=int, default=None, choices=(32, 64))
    ap.add_argument("--sizes", type=lambda s: tuple(int(v) for v in s.split(",")), default=None,
                    help="env/raw batch sizes, comma separated (default 1,16,64,256,4096; --quick 1,16,256)")
    ap.add_argument("--sync-sizes", type=lambda s: tuple(int(v) for v in s.split(",")), default=None,
                    help="SyncVectorEnv sizes (default 1,16,64; --quick 1,4); each sub-env compiles "
                         "its own Simulator, ~3-8 s on the 2-core development machine")
    ap.add_argument("--no-stagger", action="store_true", help="skip the staggered-episodes run")
    args = ap.parse_args(argv)

    if args.quick:
        env_sizes, sync_sizes, rounds, block, sync_steps = (1, 16, 256), (1, 4), 3, 5, 10
    else:
        env_sizes, sync_sizes, rounds, block, sync_steps = (1, 16, 64, 256, 4096), (1, 16, 64), 7, 10, 40
    env_sizes = args.sizes or env_sizes
    sync_sizes = args.sync_sizes or sync_sizes
    out = {"machine": machine(), "command": "python tools/bench_env.py " + " ".join(argv or sys.argv[1:]),
           "results": []}
    for B in env_sizes:
        for r in bench_env_raw(args.task, B, rounds, block, args.fp):
            out["results"].append(r)
            print(f"{r['impl']:4s} B={B:5d}  {r['vehicle_steps_per_s']:12,.0f} vehicle-steps/s", flush=True)
    if not args.no_stagger:
        for r in bench_env_raw(args.task, max(env_sizes), rounds, block, args.fp, stagger=True):
            out["results"].append(r)
            print(f"env (staggered episodes) B={r['B']:5d}  {r['vehicle_steps_per_s']:12,.0f} vehicle-steps/s  "
                  f"({r['episode_ends']} episode ends in {r['control_steps']} control steps; "
                  f"reset_vehicles of {r['reset_rows']} rows {r['reset_vehicles_s']} s)", flush=True)
    for B in sync_sizes:
        r = bench_sync(args.task, B, sync_steps, args.fp)
        out["results"].append(r)
        print(f"sync B={B:5d}  {r['vehicle_steps_per_s']:12,.0f} vehicle-steps/s  (setup {r['setup_s']} s)",
              flush=True)
    rate = {(r["impl"], r["B"]): r["vehicle_steps_per_s"] for r in out["results"]}
    Bmax = max(env_sizes)
    best_sync = max(rate[("sync", B)] for B in sync_sizes)
    summary = {f"env_over_raw_B{B}": round(rate[("env", B)] / rate[("raw", B)], 3) for B in env_sizes}
    summary.update({f"env_over_raw_paired_median_B{r['B']}": r["over_raw_paired_median"]
                    for r in out["results"] if r["impl"] == "env"})
    summary.update({f"env_over_sync_B{B}": round(rate[("env", B)] / rate[("sync", B)], 1)
                    for B in sync_sizes if ("env", B) in rate})
    summary[f"env_B{Bmax}_over_best_sync"] = round(rate[("env", Bmax)] / best_sync, 1)
    if ("env_staggered", Bmax) in rate:
        summary[f"env_staggered_over_raw_B{Bmax}"] = round(rate[("env_staggered", Bmax)] / rate[("raw", Bmax)], 3)
    out["summary"] = summary
    for k, v in summary.items():
        print(f"{k}: {v}")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
