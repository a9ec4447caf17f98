"""Cold and warm compile times of the fused kernel, per integration scheme and lane width:
the wall time from ``Simulator(...)`` to the end of its first step, in a fresh process with an
empty Taichi offline cache (cold), then in another fresh process on the cache the first one
filled, with another batch size (warm: 2 B + 3 vehicles), and a second Simulator of the same
kind in the first process, also with another batch size (second: B + 5 vehicles). Simulators
share one compiled kernel per kind and capacity class (taichi_vehicle/sim/pool.py: batches up
to 64 packs of L vehicles, then powers of two), so with the defaults warm and second are in the
first one's class; ``--vehicles`` from 255 (8 lanes) takes warm into the next class.

    python tools/compile_times.py [--schemes A,B] [--lanes 1,8] [--fp 32] [--vehicles 64]
                                  [--scene downward_slope] [--json out.json]

Run it on a quiet machine: each measurement is one process on one core.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time

SCHEMES = ("semi_implicit_euler", "split_euler", "implicit_spokes", "implicit_friction",
           "implicit_spokes_friction")

_CHILD = r"""
import sys, time, json
t0 = time.perf_counter()
import taichi_vehicle as tv
scheme, lanes, fp, B, scene, cache = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]), sys.argv[5], sys.argv[6]
tv.init(arch="cpu", fp=fp, offline_cache_file_path=cache)
sc = tv.load_scene(scene, {"run.integrator": scheme, "run.precision": f"f{fp}", "run.dt": 1e-3})
t1 = time.perf_counter()
sim = tv.Simulator(sc, n_vehicles=B, lanes=lanes)
sim.step(1)
t2 = time.perf_counter()
again = tv.Simulator(sc, n_vehicles=B + 5, lanes=lanes)
again.step(1)
t3 = time.perf_counter()
print(json.dumps({"first_s": t2 - t1, "second_s": t3 - t2, "import_s": t1 - t0}))
"""


def measure(scheme: str, lanes: int, fp: int, B: int, scene: str, cache: str) -> dict:
    out = subprocess.run([sys.executable, "-c", _CHILD, scheme, str(lanes), str(fp), str(B), scene, cache],
                         capture_output=True, text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--schemes", default=",".join(SCHEMES))
    ap.add_argument("--lanes", default="1,8")
    ap.add_argument("--fp", type=int, default=32, choices=(32, 64))
    ap.add_argument("--vehicles", type=int, default=64)
    ap.add_argument("--scene", default="downward_slope")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    from taichi_vehicle.sim.runtime import cpu_model
    rows = []
    print(f"CPU: {cpu_model()}; scene {args.scene}, B = {args.vehicles}, f{args.fp}")
    print(f"{'scheme':26s} {'lanes':>5s} {'cold s':>8s} {'warm s':>8s} {'second s':>9s}")
    for scheme in args.schemes.split(","):
        for lanes in (int(x) for x in args.lanes.split(",")):
            with tempfile.TemporaryDirectory(prefix="tv-kernel-cache-") as cache:
                t = time.perf_counter()
                cold = measure(scheme, lanes, args.fp, args.vehicles, args.scene, cache)
                warm = measure(scheme, lanes, args.fp, 2 * args.vehicles + 3, args.scene, cache)
                row = {"scheme": scheme, "lanes": lanes, "fp": args.fp, "B": args.vehicles,
                       "cold_s": cold["first_s"], "warm_s": warm["first_s"], "second_s": cold["second_s"],
                       "wall_s": time.perf_counter() - t}
            rows.append(row)
            print(f"{scheme:26s} {lanes:5d} {row['cold_s']:8.1f} {row['warm_s']:8.1f} {row['second_s']:9.1f}", flush=True)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"cpu": cpu_model(), "scene": args.scene, "rows": rows}, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
