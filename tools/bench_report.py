"""Write the *Results* section of docs/PERFORMANCE.md from a tools/bench.py JSON file.

    python tools/bench_report.py docs/bench.json [--doc docs/PERFORMANCE.md] [--note TEXT]
"""

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _f(x):
    return f"{x:.3g}" if x is not None else "-"


def results_markdown(d: dict, note: str = "") -> str:
    R, m, pk, cl, w = d["results"], d["machine"], d["peak"], d["cli_start"], d["workload"]

    def span(v):
        return f"{v['median']:.2f} s [{v['min']:.2f} - {v['max']:.2f}]" if v else "-"
    rows = {}
    for r in R:
        rows.setdefault((r["impl"], r["fp"]), {})[r["B"]] = r
    thr = ["| impl | fp | B = 1 | 16 | 256 | 4,096 | 65,536 |", "| --- | --- | --- | --- | --- | --- | --- |"]
    for (impl, fp), bs in rows.items():
        cells = [f"{bs[B]['vehicle_steps_per_s']:.3g} [{bs[B]['min']:.3g} - {bs[B]['max']:.3g}]"
                 if B in bs and bs[B].get("vehicle_steps_per_s") else "skipped"
                 for B in (1, 16, 256, 4096, 65536)]
        thr.append(f"| {impl} | f{fp} | " + " | ".join(cells) + " |")
    per = ["| impl | fp | B | lanes | sim-s/s | build cold/warm s | compile cold/warm s | peak RSS MB | state B/vehicle | x NumPy 1p | x NumPy 2p | % of peak |",
           "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in R:
        if not r.get("vehicle_steps_per_s"):
            continue
        b = f"{r['build_s_cold']:.2f} / {r['build_s_warm']:.2f}" if r.get("build_s_cold") is not None else "-"
        c = f"{r['compile_s_cold']:.2f} / {r['compile_s_warm']:.2f}" if r.get("compile_s_cold") is not None else "-"
        share = r.get("share_of_peak") or 0.0
        per.append(f"| {r['impl']} | f{r['fp']} | {r['B']} | {r.get('lanes', '-')} | {r['sim_seconds_per_s']:.3g} | {b} | {c} | "
                   f"{r['peak_rss_mb']:.0f} | {r['state_bytes_per_vehicle']:.0f} | "
                   f"{_f(r.get('speedup_vs_numpy_1p'))} | {_f(r.get('speedup_vs_numpy_2p'))} | "
                   f"{100 * share if share < 1 else share:.2f} |")
    b1 = {(p["fp"], p.get("variant", "default")): p for p in d.get("b1_target", [])}

    def b1s(fp, variant, key="median_s"):
        p = b1.get((fp, variant))
        if not p:
            return "-"
        if key == "first_call_s":
            return f"{p[key]:.3f} s"
        return f"{p['median_s']:.3f} s [{p['min_s']:.3f} - {p['max_s']:.3f}]"

    t32 = rows[("taichi", 32)]
    return f"""## Results

Measured with `python tools/bench.py --json docs/bench.json --plot docs/img/bench.png`
({d['total_wall_s']:.0f} s wall) on this project's development machine: {m['cpu']}, {m['cores']} cores,
{m['memory_gib']:.0f} GiB, no GPU, Python {m['python']}, NumPy {m['numpy']}, Taichi {m['taichi']}; load
average {m['load_average_at_start'][0]:.2f} at the start. Raw figures: [`bench.json`](bench.json).
Taichi runs with its defaults: IEEE arithmetic (no fast-math) and the lane width chosen from B
(`default_lanes`: 1 for one vehicle, then up to 8 vehicles per thread in float32 and 2 in float64;
the *lanes* column).
{note}

### Workload figures

| workload figure | value |
| --- | --- |
| rim points in contact (mean over the window) | {100 * w['rim_contact_fraction']:.1f} % |
| wheels touching the ground | {100 * w['wheels_in_contact']:.0f} % |
| vehicles with a wheel on the ground | {100 * w['vehicles_with_rim_contact']:.0f} % |
| contact points per vehicle-step | {w['contacts_per_vehicle_step']:.2f} |
| mean body speed | {w['mean_body_speed']:.2f} m/s |
| flops per vehicle-step, this workload | {d['flops']['per_vehicle_step']:.0f} |
| GEMM peak, GFLOP/s, f32 / f64 (median [min - max]) | {pk['float32']['gflops']:.0f} [{pk['float32']['min']:.0f} - {pk['float32']['max']:.0f}] / {pk['float64']['gflops']:.0f} [{pk['float64']['min']:.0f} - {pk['float64']['max']:.0f}] |

### Throughput

vehicle-steps/s, median [min - max] of the repeats:

{chr(10).join(thr)}

![throughput against B](img/bench.png)

### Per point

{chr(10).join(per)}

### B = 1 target and start-up

| plain_ground, 100,000 steps, `advance(250)` after `compile()` (target < 0.1 s) | f32 | f64 |
| --- | --- | --- |
| defaults (one lane, IEEE arithmetic) | {b1s(32, 'default')} | {b1s(64, 'default')} |
| `tv.init(fast_math=True)` (not bit-reproducible across lane widths) | {b1s(32, 'fast_math')} | {b1s(64, 'fast_math')} |
| the first `advance(250)` after `compile()`, defaults | {b1s(32, 'default', 'first_call_s')} | {b1s(64, 'default', 'first_call_s')} |

| CLI `run plain_ground --set run.duration=0.02`, median [min - max] | launch to first frame done (the target) | whole command (outputs, speed plot, exit) |
| --- | --- | --- |
| cold (empty caches), target < 5 s | {span(cl['cold'])} | {span(cl.get('cold_whole'))} |
| warm, target < 2 s | {span(cl['warm'])} | {span(cl.get('warm_whole'))} |

### Against the targets

| target | reached |
| --- | --- |
| B = 4,096, f32: >= 2.5 M vehicle-steps/s | {t32[4096]['vehicle_steps_per_s'] / 1e6:.2f} M median ({t32[4096]['min'] / 1e6:.2f} - {t32[4096]['max'] / 1e6:.2f}) |
| B = 4,096, f32: >= 6 x NumPy on 2 processes | {t32[4096]['speedup_vs_numpy_2p']:.1f} x |
| B = 65,536 >= 80 % of the B = 4,096 rate | {100 * t32[65536]['vehicle_steps_per_s'] / t32[4096]['vehicle_steps_per_s']:.0f} %; state per vehicle {t32[4096]['state_bytes_per_vehicle']:.0f} bytes at both |
| B = 1 plain-ground scene < 0.1 s | {b1.get((32, 'default'), {}).get('median_s', float('nan')):.3f} s (f32, defaults); {b1.get((32, 'fast_math'), {}).get('median_s', float('nan')):.3f} s with fast-math |
| CLI cold start < 5 s, warm < 2 s (launch to first frame) | {cl['cold']['median']:.2f} s / {cl['warm']['median']:.2f} s |

"""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("json")
    ap.add_argument("--doc", default=str(ROOT / "docs" / "PERFORMANCE.md"))
    ap.add_argument("--note", default="")
    a = ap.parse_args(argv)
    d = json.loads(Path(a.json).read_text())
    doc = Path(a.doc)
    s = doc.read_text()
    i, j = s.index("## Results"), s.index("## What limits")
    doc.write_text(s[:i] + results_markdown(d, a.note) + s[j:])
    return 0


if __name__ == "__main__":
    sys.exit(main())
