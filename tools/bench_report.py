"""Write the *Results* section of docs/PERFORMANCE.md from tools/bench.py JSON files.

    python tools/bench_report.py docs/bench.json [--label "machine A"] [--note TEXT]
        [--also QUICK.json --also-label "machine B" --also-command "python tools/bench.py --quick"
         --also-note TEXT]
        [--doc docs/PERFORMANCE.md]

Machines of this project's kind differ 3-4x in speed between sessions while reporting the
same CPU model name, so the section leads with the ratios measured side by side within each
run (compared across the machines given), names every machine by its CPU line and GEMM peak,
and only then gives each run's absolute figures. It replaces the text from ``## Results`` to
``## What limits``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT / "tools") not in sys.path:
    sys.path.insert(0, str(ROOT / "tools"))

from bench_table import paper_scheme_doc, ratios  # noqa: E402

ALL_SIZES = (1, 16, 256, 4096, 65536)


def _f(x):
    return f"{x:.3g}" if x is not None else "-"


def _rate(d: dict, impl: str, fp: int, B: int):
    for r in d.get("results", []):
        if (r["impl"], r["fp"], r["B"]) == (impl, fp, B) and r.get("vehicle_steps_per_s"):
            return r["vehicle_steps_per_s"]
    return None


def _div(a, b):
    return a / b if a is not None and b else None


def machine_line(d: dict) -> str:
    """The machine in one sentence: CPU model and what else identifies it."""
    m, pk = d["machine"], d.get("peak")
    cpu = m.get("cpu") or "unknown CPU"
    if m.get("cpu_family") is not None:
        cpu += (f" (family {m['cpu_family']}, model {m.get('cpu_model_number')}, stepping "
                f"{m.get('cpu_stepping')}" + (f", {m['cpu_mhz']:.0f} MHz" if m.get("cpu_mhz") else "") + ")")
    if "simd_flags" in m:
        flags = (f"AVX-512F {'present' if m.get('avx512f') else 'absent'}, SIMD flags "
                 f"{' '.join(m['simd_flags']) or 'none'}" + (", virtual (hypervisor flag)" if m.get("hypervisor") else ""))
    else:
        flags = "CPU flags not recorded (the run predates them)"
    peak = (f"GEMM peak f32 {pk['float32']['gflops']:.0f} / f64 {pk['float64']['gflops']:.0f} GFLOP/s "
            f"(n = {pk['float32'].get('n')})" if pk else "GEMM peak not measured")
    mem = f", {m['memory_gib']:.0f} GiB" if m.get("memory_gib") else ""
    load = m.get("load_average_at_start")
    end = m.get("load_average_at_end")
    loads = (f"; load average {load[0]:.2f} at the start" if load else "") + (f", {end[0]:.2f} at the end" if end else "")
    return (f"{cpu}, {m.get('cores')} cores{mem}, no GPU; {flags}; {peak}; Python {m.get('python')}, "
            f"NumPy {m.get('numpy')}, Taichi {m.get('taichi')}{loads}")


def compare_markdown(runs: list[tuple[str, dict]]) -> str:
    """Ratios measured within each run, side by side across the runs, then the machines."""
    labels = [lab for lab, _ in runs]
    rows = []

    def add(name, vals, fmt="{:.3g}"):
        # with several runs, only what at least two of them measured
        if sum(v is not None for v in vals) >= min(2, len(vals)):
            rows.append(f"| {name} | " + " | ".join(fmt.format(v) if v is not None else "-" for v in vals) + " |")
    common = sorted({(r["fp"], r["B"]) for _, d in runs for r in d["results"]
                     if r["impl"] == "taichi" and r.get("vehicle_steps_per_s")}, key=lambda k: (k[1], k[0]))
    for fp, B in common:
        add(f"Taichi f{fp} / NumPy 1 process f64, B = {B:,}",
            [_div(_rate(d, "taichi", fp, B), _rate(d, "numpy-1p", 64, B)) for _, d in runs])
        add(f"Taichi f{fp} / NumPy 2 processes f64, B = {B:,}",
            [_div(_rate(d, "taichi", fp, B), _rate(d, "numpy-2p", 64, B)) for _, d in runs])
    for B in ALL_SIZES:
        add(f"Taichi f32 / Taichi f64, B = {B:,}", [_div(_rate(d, "taichi", 32, B), _rate(d, "taichi", 64, B))
                                                 for _, d in runs])
    for B in ALL_SIZES:
        add(f"NumPy f64, 2 processes / 1, B = {B:,}", [_div(_rate(d, "numpy-2p", 64, B), _rate(d, "numpy-1p", 64, B))
                                                      for _, d in runs])
    for fp, B in common:
        add(f"Taichi f{fp} share of the GEMM peak, B = {B:,}",
            [next((100 * r["share_of_peak"] for r in d["results"] if (r["impl"], r["fp"], r["B"]) == ("taichi", fp, B)
                   and r.get("share_of_peak") is not None), None) for _, d in runs], "{:.1f} %")
    add("B = 1 target (plain_ground, f32): fast-math time / default time",
        [ratios(d).get("b1_fast_math_over_default", {}).get("f32") for _, d in runs], "{:.2f}")
    add("CLI start, warm / cold (launch to first frame)", [ratios(d).get("cli_warm_over_cold") for _, d in runs],
        "{:.2f}")
    absolute = []
    for B in (4096,):
        absolute.append(f"| Taichi f32, B = {B:,}, M vehicle-steps/s | "
                        + " | ".join(_f(_div(_rate(d, "taichi", 32, B), 1e6)) for _, d in runs) + " |")
    absolute.append("| GEMM peak f32 / f64, GFLOP/s | " + " | ".join(
        f"{d['peak']['float32']['gflops']:.0f} / {d['peak']['float64']['gflops']:.0f}" if d.get("peak") else "-"
        for _, d in runs) + " |")
    head = "| ratio, measured within one run | " + " | ".join(labels) + " |"
    sep = "| --- |" + " --- |" * len(runs)
    machines = "\n".join(f"- **{lab}**: {machine_line(d)}; {_run_kind(d)}." for lab, d in runs)
    return f"""### Ratios, measured side by side within each run

{head}
{sep}
{chr(10).join(rows)}

Absolute figures of the same runs, for scale only (they depend on the machine and its load):

| absolute figure | {' | '.join(labels)} |
{sep}
{chr(10).join(absolute)}

The machines (both report the same model name, so the name alone does not tell them apart):

{machines}
"""


def _run_kind(d: dict) -> str:
    c = d.get("config", {})
    kind = "`--quick` run" if c.get("quick") else "full run"
    return f"{kind}, {c.get('repeats')} repeat(s) of {c.get('target_s')} s per point, {d.get('total_wall_s', 0):.0f} s wall"


def results_markdown(d: dict, note: str = "", label: str = "machine A",
                     command: str = "python tools/bench.py --json docs/bench.json --plot docs/img/bench.png",
                     raw: str | None = "bench.json", plot: str | None = "img/bench.png") -> str:
    """One run's figures: how it was measured, its ratios, then its absolute figures."""
    R, pk, cl, w = d["results"], d.get("peak"), d.get("cli_start") or {}, d["workload"]
    sizes = [B for B in ALL_SIZES if any(r["B"] == B for r in R)] or sorted({r["B"] for r in R})

    def span(v):
        return f"{v['median']:.2f} s [{v['min']:.2f} - {v['max']:.2f}]" if v else "-"
    rows = {}
    for r in R:
        rows.setdefault((r["impl"], r["fp"]), {})[r["B"]] = r
    rt = {(x["impl"], x["fp"], x["B"]): x for x in (d.get("ratios") or ratios(d))["rows"]}

    def x(row, key):
        v = row.get(key) if row else None
        if v is None:
            return "-"
        return f"{v:.3g}" + (" *" if key.startswith("x_numpy") and row.get(key + "_fp") != row["fp"] else "")
    rat = ["| impl | fp | B | lanes | x NumPy 1p | x NumPy 2p | x Taichi f64 | % of GEMM peak |",
           "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in R:
        if r["impl"] != "taichi" or not r.get("vehicle_steps_per_s"):
            continue
        row = rt.get((r["impl"], r["fp"], r["B"]))
        share = r.get("share_of_peak")
        rat.append(f"| taichi | f{r['fp']} | {r['B']} | {r.get('lanes', '-')} | {x(row, 'x_numpy_1p')} | "
                   f"{x(row, 'x_numpy_2p')} | {x(row, 'x_f64')} | {100 * share:.1f} |" if share is not None else
                   f"| taichi | f{r['fp']} | {r['B']} | {r.get('lanes', '-')} | {x(row, 'x_numpy_1p')} | "
                   f"{x(row, 'x_numpy_2p')} | {x(row, 'x_f64')} | - |")
    thr = ["| impl | fp | " + " | ".join(f"B = {B:,}" for B in sizes) + " |", "| --- | --- |" + " --- |" * len(sizes)]
    for (impl, fp), bs in rows.items():
        cells = [f"{bs[B]['vehicle_steps_per_s']:.3g} [{bs[B]['min']:.3g} - {bs[B]['max']:.3g}]"
                 if B in bs and bs[B].get("vehicle_steps_per_s") else ("skipped" if B in bs else "-")
                 for B in sizes]
        thr.append(f"| {impl} | f{fp} | " + " | ".join(cells) + " |")
    per = ["| impl | fp | B | lanes | sim-s/s | build cold/warm s | compile cold/warm s | peak RSS MB | state B/vehicle |",
           "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in R:
        if not r.get("vehicle_steps_per_s"):
            continue

        def cw(a, b, p):
            if r.get(a) is not None:
                return f"{r[a]:.2f} / " + (f"{r[b]:.2f}" if r.get(b) is not None else "-")
            return f"({r[p]:.2f}, persistent cache)" if r.get(p) is not None else "-"
        per.append(f"| {r['impl']} | f{r['fp']} | {r['B']} | {r.get('lanes', '-')} | {r['sim_seconds_per_s']:.3g} | "
                   f"{cw('build_s_cold', 'build_s_warm', 'build_s_persistent_cache')} | "
                   f"{cw('compile_s_cold', 'compile_s_warm', 'compile_s_persistent_cache')} | "
                   f"{r['peak_rss_mb']:.0f} | {r['state_bytes_per_vehicle']:.0f} |")
    b1 = {(p["fp"], p.get("variant", "default")): p for p in d.get("b1_target") or [] if p.get("median_s")}

    def b1s(fp, variant, key="median_s"):
        p = b1.get((fp, variant))
        if not p:
            return "-"
        if key == "first_call_s":
            return f"{p[key]:.3f} s"
        return f"{p['median_s']:.3f} s [{p['min_s']:.3f} - {p['max_s']:.3f}]"

    t32 = rows.get(("taichi", 32), {})
    t4, t64k = t32.get(4096, {}), t32.get(65536, {})
    r4 = rt.get(("taichi", 32, 4096), {})

    def fm(v, f="{:.2f}"):
        return f.format(v) if v is not None else "not measured"
    targets = [
        "| B = 4,096, f32: >= 2.5 M vehicle-steps/s | " + (
            f"{t4['vehicle_steps_per_s'] / 1e6:.2f} M median ({t4['min'] / 1e6:.2f} - {t4['max'] / 1e6:.2f})"
            if t4.get("vehicle_steps_per_s") else "not measured") + " |",
        "| B = 4,096, f32: >= 6 x NumPy on 2 processes | " + (
            f"{r4['x_numpy_2p']:.3g} x" + (" (against NumPy float64)" if r4.get("x_numpy_2p_fp") != 32 else "")
            if r4.get("x_numpy_2p") else "not measured") + " |",
        "| B = 65,536 >= 80 % of the B = 4,096 rate | " + (
            f"{100 * t64k['vehicle_steps_per_s'] / t4['vehicle_steps_per_s']:.0f} %; state per vehicle "
            f"{t4['state_bytes_per_vehicle']:.0f} bytes at both" if t64k.get("vehicle_steps_per_s") and
            t4.get("vehicle_steps_per_s") else "not measured") + " |",
        f"| B = 1 plain-ground scene < 0.1 s | {fm(b1.get((32, 'default'), {}).get('median_s'), '{:.3f} s')} (f32, "
        f"defaults); {fm(b1.get((32, 'fast_math'), {}).get('median_s'), '{:.3f} s')} with fast-math |",
        "| CLI cold start < 5 s, warm < 2 s (launch to first frame) | "
        f"{fm((cl.get('cold') or {}).get('median'), '{:.2f} s')} / {fm((cl.get('warm') or {}).get('median'), '{:.2f} s')} |"]
    warm_label = ("on `--quick`'s persistent caches (warm only if these kernels ran on them before)"
                  if cl.get("caches") else "warm, target < 2 s")
    rr = ratios(d)
    extra = []
    for fp, v in (rr.get("b1_fast_math_over_default") or {}).items():
        extra.append(f"B = 1 target ({fp}): fast-math takes {v:.2f} x the default's time.")
    if rr.get("cli_warm_over_cold"):
        extra.append(f"CLI start: warm {rr['cli_warm_over_cold']:.2f} x cold (whole command "
                     f"{rr.get('cli_whole_warm_over_cold', float('nan')):.2f} x).")
    np2 = [f"{B:,}: {x2['x_numpy_1p']:.2f}" for (impl, fp, B), x2 in sorted(rt.items(), key=lambda kv: kv[0][2])
           if impl == "numpy-2p" and fp == 64 and x2.get("x_numpy_1p")]
    if np2:
        extra.append("NumPy f64 on 2 processes over 1: " + ", ".join(f"B = {s}" for s in np2) + ".")
    quick = d.get("config", {}).get("quick")
    rawtxt = f" Raw figures: [`{raw}`]({raw})." if raw else ""
    plottxt = f"\n![throughput against B, {label}]({plot})\n" if plot else ""
    return f"""### {label[:1].upper() + label[1:]}: {'`--quick` run' if quick else 'full run'}

Measured with `{command}` ({d.get('total_wall_s', 0):.0f} s wall) on {label}: {machine_line(d)}.{rawtxt}
Taichi runs with its defaults: IEEE arithmetic (no fast-math) and the lane width chosen from B
(`default_lanes`: 1 for one vehicle, then up to 8 vehicles per thread in float32 and 2 in float64;
the *lanes* column).{(chr(10) + note) if note else ''}

#### Ratios, {label} (measured side by side in this run)

{chr(10).join(rat)}

`*`: against NumPy in the other precision (float64), this run having none in the same one.
{' '.join(extra)}

#### Workload figures, {label}

| workload figure | value |
| --- | --- |
| rim points in contact (mean over the window) | {100 * w['rim_contact_fraction']:.1f} % |
| wheels touching the ground | {100 * w['wheels_in_contact']:.0f} % |
| vehicles with a wheel on the ground | {100 * w['vehicles_with_rim_contact']:.0f} % |
| contact points per vehicle-step | {w['contacts_per_vehicle_step']:.2f} |
| mean body speed | {w['mean_body_speed']:.2f} m/s |
| flops per vehicle-step, this workload | {d['flops']['per_vehicle_step']:.0f} |
| GEMM peak, GFLOP/s, f32 / f64 (median [min - max]) | {_peak(pk)} |

#### Absolute throughput, {label} only

vehicle-steps/s, median [min - max] of the repeats:

{chr(10).join(thr)}
{plottxt}
#### Per point, {label} only

{chr(10).join(per)}

#### B = 1 target and start-up, {label} only

| plain_ground, 100,000 steps, `advance(250)` after `compile()` (target < 0.1 s) | f32 | f64 |
| --- | --- | --- |
| defaults (one lane, IEEE arithmetic) | {b1s(32, 'default')} | {b1s(64, 'default')} |
| `tv.init(fast_math=True)` (not bit-reproducible across lane widths) | {b1s(32, 'fast_math')} | {b1s(64, 'fast_math')} |
| the first `advance(250)` after `compile()`, defaults | {b1s(32, 'default', 'first_call_s')} | {b1s(64, 'default', 'first_call_s')} |

| CLI `run plain_ground --set run.duration=0.02`, median [min - max] | launch to first frame done (the target) | whole command (outputs, speed plot, exit) |
| --- | --- | --- |
| cold (empty caches), target < 5 s | {span(cl.get('cold'))} | {span(cl.get('cold_whole'))} |
| {warm_label} | {span(cl.get('warm'))} | {span(cl.get('warm_whole'))} |

#### Against the targets, {label}

| target | reached |
| --- | --- |
{chr(10).join(targets)}

"""


def _peak(pk):
    if not pk:
        return "not measured"
    return " / ".join(f"{pk[k]['gflops']:.0f} [{pk[k]['min']:.0f} - {pk[k]['max']:.0f}]" for k in ("float32", "float64"))


INTRO = """## Results

Machines of this project's kind (virtual, 2 cores, reporting the CPU model name
"Intel(R) Xeon(R) Processor" whatever the hardware behind it) differ by 3-4x in speed from one
session to the next. So the ratios of implementations timed side by side in one run come
first; every absolute figure is given with the machine it came from (its CPU line, flags and
the GEMM peak measured in the same run) and compares only with figures of the same machine.
Even the ratios move when the machine's load changes during a run (its points are timed one
after another, not interleaved).

"""


def section(runs: list[tuple[str, dict, dict]]) -> str:
    """The whole Results section: intro, the ratios across the runs, then each run.
    ``runs``: (label, result document, keyword arguments of :func:`results_markdown`). Of the
    results, the paper's scheme at dt = 5e-5 only (``--integrator``/``--dt`` time others too)."""
    runs = [(lab, paper_scheme_doc(d), kw) for lab, d, kw in runs]
    return (INTRO + compare_markdown([(lab, d) for lab, d, _ in runs]) + "\n"
            + "".join(results_markdown(d, label=lab, **kw) for lab, d, kw in runs))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("json", help="the full run's JSON (docs/bench.json)")
    ap.add_argument("--doc", default=str(ROOT / "docs" / "PERFORMANCE.md"))
    ap.add_argument("--label", default="machine A", help="what to call the machine of JSON (default %(default)s)")
    ap.add_argument("--note", default="", help="a line added under the full run's description")
    ap.add_argument("--also", default=None, metavar="JSON", help="a second run, e.g. a --quick run elsewhere")
    ap.add_argument("--also-label", default="machine B")
    ap.add_argument("--also-command", default="python tools/bench.py --quick")
    ap.add_argument("--also-note", default="", help="a line added under the second run's description")
    a = ap.parse_args(argv)
    runs = [(a.label, json.loads(Path(a.json).read_text()), {"note": a.note})]
    if a.also:
        runs.append((a.also_label, json.loads(Path(a.also).read_text()),
                     {"command": a.also_command, "raw": None, "plot": None, "note": a.also_note}))
    doc = Path(a.doc)
    s = doc.read_text()
    i, j = s.index("## Results"), s.index("## What limits")
    doc.write_text(s[:i] + section(runs) + s[j:])
    return 0


if __name__ == "__main__":
    sys.exit(main())
