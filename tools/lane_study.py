"""Lane width and fast-math, side by side: the benchmark's workload (tools/bench.py) at one
B, for each (precision, lanes, fast-math) configuration, in rounds so that every
configuration sees the same machine noise. This is how the defaults were chosen
(``taichi_vehicle.sim.simulator.default_lanes``, ``fast_math=False`` in ``taichi_vehicle.init``).

    python tools/lane_study.py                          # f32 lanes 4, 8 and f64 lanes 2, 4; +- fast-math
    python tools/lane_study.py --B 1 --configs 32:1:0,32:1:1
"""

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench  # noqa: E402

DEFAULT = "32:4:0,32:4:1,32:8:0,32:8:1,64:2:0,64:2:1,64:4:0"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--B", type=int, default=4096)
    ap.add_argument("--configs", default=DEFAULT, help="fp:lanes:fast_math,... (default %(default)s)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--target", type=float, default=0.5, help="seconds of stepping per repeat")
    ap.add_argument("--json", help="write the figures here")
    a = ap.parse_args(argv)
    configs = []
    for c in a.configs.split(","):
        fp, lanes, fm = c.split(":")
        configs.append((int(fp), int(lanes), fm == "1"))
    with tempfile.TemporaryDirectory(prefix="tvlanes-") as tmp:
        state_file = str(Path(tmp) / "warm.npz")
        w = bench.run_worker({"kind": "prepare", "templates": bench.N_TEMPLATES, "warmup": 8000,
                              "window": 10000, "state_file": state_file})
        rates = {c: [] for c in configs}
        compile_s = {}
        for rnd in range(a.rounds):
            for c in configs:
                fp, lanes, fm = c
                cache = str(Path(tmp) / f"ti-{fp}-{lanes}-{int(fm)}")
                r = bench.run_worker({"kind": "taichi", "fp": fp, "B": a.B, "cache": cache,
                                      "state_file": state_file, "target": a.target, "repeats": 3,
                                      "window": 10000, "lanes": lanes, "fast_math": fm},
                                     {"TAICHI_VEHICLE_CACHE": str(Path(tmp) / "gr")})
                if "error" in r:
                    print(c, r["error"])
                    return 1
                rates[c] += r["repeats"]
                compile_s.setdefault(c, r["compile_s"])         # the first round's is cold
                print(f"round {rnd + 1}: f{fp} lanes {lanes} fast_math {fm}: "
                      f"{np.median(r['repeats']) / 1e6:.2f} M vehicle-steps/s", flush=True)
    print(f"\nB = {a.B}, cosine workload ({100 * w['rim_contact_fraction']:.1f}% rim points in contact); "
          f"median [min - max] over {a.rounds} rounds x 3 repeats:")
    print("| fp | lanes | fast-math | M vehicle-steps/s | cold compile s |\n| --- | --- | --- | --- | --- |")
    for c in configs:
        v = np.array(rates[c]) / 1e6
        print(f"| f{c[0]} | {c[1]} | {'on' if c[2] else 'off'} | {np.median(v):.2f} [{v.min():.2f} - {v.max():.2f}] "
              f"| {compile_s[c]:.1f} |")
    if a.json:
        Path(a.json).write_text(json.dumps({f"f{c[0]}:{c[1]}:{int(c[2])}": {"rates": rates[c], "compile_s": compile_s[c]}
                                            for c in configs}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
