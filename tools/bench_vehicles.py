"""Cost per vehicle-step against the vehicle's size: the bundled vehicles (and the paper's car
from the scene keys) stepped side by side in one process, the same scene, batch and precision.

    python tools/bench_vehicles.py [--vehicles car,car4,trike,truck6,car_trailer,rover6] [--B 4096] [--fp 32]
                                   [--steps 2000] [--repeats 5] [--scene plain_ground]

Prints, per vehicle: wheels, bodies, joints, rim points + body points (axle and contact
points), vehicle-steps/s (median of the repeats,
alternating the vehicles so that a machine's drift spreads over all), the nanoseconds per
vehicle-step and per point-step, and the rate relative to the first vehicle. Run it on a
quiet machine; the compile of each kind is not timed.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--vehicles", default="car,car4,trike,truck6,car_trailer,rover6",
                    help="comma-separated: car (the scene's own car) or bundled vehicle files")
    ap.add_argument("--B", type=int, default=4096)
    ap.add_argument("--fp", type=int, choices=(32, 64), default=32)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--scene", default="plain_ground")
    a = ap.parse_args(argv)
    import taichi_vehicle as tv
    from taichi_vehicle.sim.runtime import cpu_model
    tv.init(arch="cpu", fp=a.fp)
    names = a.vehicles.split(",")
    sims = {}
    for name in names:
        over = {"run.precision": f"f{a.fp}", "run.dt": 5e-5}
        if name != "car":
            over["vehicle.file"] = name
        sim = tv.Simulator(tv.load_scene(a.scene, over), n_vehicles=a.B)
        sim.step(200)                           # compile and warm up
        sims[name] = sim
    rates = {n: [] for n in names}
    for _ in range(a.repeats):
        for n, sim in sims.items():
            t = time.perf_counter()
            sim.step(a.steps)
            rates[n].append(a.B * a.steps / (time.perf_counter() - t))
    print(f"CPU: {cpu_model()}; {a.scene}, B = {a.B}, f{a.fp}, {a.steps} steps x {a.repeats} (median)")
    print(f"{'vehicle':12s} {'wheels':>6s} {'bodies':>6s} {'joints':>6s} {'points':>6s} {'veh-steps/s':>12s} "
          f"{'ns/veh-step':>12s} {'ns/point-step':>14s} {'rel':>6s}")
    first = None
    for n, sim in sims.items():
        r = statistics.median(rates[n])
        first = first or r
        b = sim.batch
        pts = b.n_points + b.n_contacts
        print(f"{n:12s} {sim.n_wheels:6d} {b.n_bodies:6d} {b.n_joints:6d} {pts:6d} {r:12.3g} {1e9 / r:12.1f} "
              f"{1e9 / r / pts:14.2f} {r / first:6.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
