"""The benchmark's report on the terminal and as a plot, from its result document (the JSON
of tools/bench.py): the machine first, then the ratios measured side by side in the run,
then the absolute figures of this machine.

Machines of this project's kind differ by 3-4x in speed between sessions, so a ratio of two
implementations timed in the same run says more than either absolute figure.
"""

from __future__ import annotations

import sys

import numpy as np

from bench_cli_start import stats
from bench_machine import describe
from bench_workload import PAPER_DT, PAPER_INTEGRATOR, is_paper_scheme

CAVEAT = ("Absolute rates differ 3-4x between machines of this kind (same model name): compare "
          "ratios; quote an absolute figure only with the machine lines above.")


def _fmt_rate(r):
    return f"{r:.3g}" if r is not None else "-"


def _ok(r) -> bool:
    return bool(r.get("vehicle_steps_per_s")) and not r.get("skipped") and not r.get("error")


def _ground(r) -> str:
    """A row's ground: "expr" (rows of JSON files that predate ``ground``), "expr_fixedA", "heightmap"."""
    return r.get("ground", "expr")


HM_TARGET = 0.70        # issue 12: heightmap >= 70 % of the expression cosine's vehicle-steps/s


def ground_ratios(doc: dict) -> list[dict]:
    """Per heightmap row: its vehicle-steps/s over the expression cosine's at the same fixed A
    (``expr_fixedA``) at the same integrator, dt, fp and B, timed in the same run."""
    ok = [r for r in doc.get("results", []) if _ok(r)]

    def key(r):
        return (r.get("integrator", PAPER_INTEGRATOR), r.get("dt", PAPER_DT), r["fp"], r["B"])
    base = {key(r): r for r in ok if r["impl"] == "taichi" and _ground(r) == "expr_fixedA"}
    out = []
    for r in ok:
        b = base.get(key(r))
        if r["impl"] == "taichi" and _ground(r) == "heightmap" and b is not None:
            ratio = r["vehicle_steps_per_s"] / b["vehicle_steps_per_s"]
            out.append({"integrator": key(r)[0], "dt": key(r)[1], "fp": r["fp"], "B": r["B"], "ratio": ratio,
                        "heightmap_shape": r.get("heightmap_shape"), "n_terrains": r.get("n_terrains"),
                        "vehicle_steps_per_s": r["vehicle_steps_per_s"],
                        "baseline_vehicle_steps_per_s": b["vehicle_steps_per_s"], "baseline": "expr_fixedA",
                        "target": HM_TARGET, "meets_target": ratio >= HM_TARGET})
    return out


def ground_lines(rows: list[dict]) -> list[str]:
    out = []
    for x in rows:
        shape = "x".join(str(n) for n in x.get("heightmap_shape") or ["?"])
        scheme = "" if is_paper_scheme(x) else f", {x['integrator']} dt={fmt_dt(x['dt'])}"
        out.append(f"heightmap {shape} ({x.get('n_terrains')} terrains, per-vehicle index) / expression cosine "
                   f"(same A): {x['ratio']:.2f} of its vehicle-steps/s (B={x['B']}, f{x['fp']}{scheme}) -- "
                   f"target >= {x['target']:.2f} {'met' if x['meets_target'] else 'MISSED'}")
    return out


def ratios(doc: dict) -> dict:
    """Ratios of figures measured in the same run (also on JSON files of earlier versions):

    - per Taichi point: ``x_numpy_1p`` / ``x_numpy_2p`` (vehicle-steps/s over NumPy's on 1 / 2
      processes at the same B, in the same precision or else the other one: ``*_fp``),
      ``x_f64`` (f32 points: over Taichi f64 at the same B), ``share_of_peak``;
    - per NumPy point on several processes: ``x_numpy_1p`` (over one process, same fp and B);
    - ``b1_fast_math_over_default``: per precision, the B = 1 target's median time with
      fast-math over the default's;
    - ``cli_warm_over_cold`` (launch to first frame) and ``cli_whole_warm_over_cold``;
    - ``sim_time``: per Taichi point of another scheme or time step than the paper's at 5e-5,
      ``ratio`` = its simulated vehicle-seconds per wall second over the paper's at the same fp
      and B (``steps_ratio``: the same for vehicle-steps/s, the cost of a step).

    - ``ground``: :func:`ground_ratios` (heightmap over the expression at the same A).

    ``rows`` (the ratios above) hold the paper's scheme at dt = 5e-5 only; all but ``ground``
    the expression ground with per-vehicle A (``ground`` "expr") only."""
    every = [r for r in doc.get("results", []) if _ok(r) and _ground(r) == "expr"]
    res = [r for r in every if is_paper_scheme(r)]
    by = {(r["impl"], r["fp"], r["B"]): r for r in res}
    rows = []
    for r in res:
        row = {"impl": r["impl"], "fp": r["fp"], "B": r["B"], "share_of_peak": r.get("share_of_peak")}
        rate = r["vehicle_steps_per_s"]
        if r["impl"] == "taichi":
            for procs in (1, 2):
                for fp in (r["fp"], 64 if r["fp"] == 32 else 32):
                    o = by.get((f"numpy-{procs}p", fp, r["B"]))
                    if o is not None:
                        row[f"x_numpy_{procs}p"] = rate / o["vehicle_steps_per_s"]
                        row[f"x_numpy_{procs}p_fp"] = fp
                        break
            o = by.get(("taichi", 64, r["B"]))
            if r["fp"] == 32 and o is not None:
                row["x_f64"] = rate / o["vehicle_steps_per_s"]
        elif r["impl"].startswith("numpy-") and r["impl"] != "numpy-1p":
            o = by.get(("numpy-1p", r["fp"], r["B"]))
            if o is not None:
                row["x_numpy_1p"] = rate / o["vehicle_steps_per_s"]
                row["x_numpy_1p_fp"] = r["fp"]
        rows.append(row)
    out = {"rows": rows, "sim_time": [], "ground": ground_ratios(doc)}
    for r in every:
        base = by.get(("taichi", r["fp"], r["B"]))
        if r["impl"] != "taichi" or is_paper_scheme(r) or base is None:
            continue
        sim, base_sim = (x.get("sim_seconds_per_s") or x["vehicle_steps_per_s"] * x.get("dt", PAPER_DT)
                         for x in (r, base))
        out["sim_time"].append({"integrator": r.get("integrator", PAPER_INTEGRATOR), "dt": r.get("dt", PAPER_DT),
                                "fp": r["fp"], "B": r["B"], "ratio": sim / base_sim,
                                "steps_ratio": r["vehicle_steps_per_s"] / base["vehicle_steps_per_s"],
                                "sim_seconds_per_s": sim, "baseline_sim_seconds_per_s": base_sim,
                                "baseline": {"integrator": PAPER_INTEGRATOR, "dt": PAPER_DT}})
    b1 = {(p["fp"], p.get("variant", "default")): p for p in doc.get("b1_target") or [] if p.get("median_s")}
    fm = {f"f{fp}": b1[(fp, "fast_math")]["median_s"] / b1[(fp, "default")]["median_s"]
          for fp in (32, 64) if (fp, "fast_math") in b1 and (fp, "default") in b1}
    if fm:
        out["b1_fast_math_over_default"] = fm
    c = doc.get("cli_start") or {}
    for key, name in (("", "cli_warm_over_cold"), ("_whole", "cli_whole_warm_over_cold")):
        if c.get("cold" + key) and c.get("warm" + key):
            out[name] = c["warm" + key]["median"] / c["cold" + key]["median"]
    return out


def derive(doc, dt: float) -> None:
    """Rates (median, min, max), simulated vehicle-seconds per wall second (at each row's dt,
    else ``dt``), share of the GEMM peak (the paper's scheme: its flop count), and the ratios
    between points (``speedup_vs_numpy_*`` on the Taichi rows, ``doc['ratios']``, and the
    schemes over the baseline, ``doc['sim_time_ratios']``)."""
    flops = doc["flops"]
    for r in doc["results"]:
        if r.get("repeats") and not r.get("skipped") and not r.get("error"):
            s = stats(r["repeats"])
            r["vehicle_steps_per_s"], r["min"], r["max"] = s["median"], s["min"], s["max"]
            r["sim_seconds_per_s"] = s["median"] * r.get("dt", dt)
            if doc.get("peak") and r.get("integrator", PAPER_INTEGRATOR) == PAPER_INTEGRATOR \
                    and _ground(r) != "heightmap":      # the flop count is the expression's
                pk = doc["peak"]["float32" if r["fp"] == 32 else "float64"]["gflops"]
                r["share_of_peak"] = s["median"] * flops["per_vehicle_step"] / (pk * 1e9)
                r["gflops"] = s["median"] * flops["per_vehicle_step"] / 1e9
    doc["ratios"] = ratios(doc)
    doc["sim_time_ratios"] = doc["ratios"]["sim_time"]
    doc["ground_ratios"] = doc["ratios"]["ground"]
    by_key = {(r["impl"], r["fp"], r["B"]): r for r in doc["results"] if is_paper_scheme(r) and _ground(r) == "expr"}
    for row in doc["ratios"]["rows"]:
        if row["impl"] == "taichi":
            r = by_key[(row["impl"], row["fp"], row["B"])]
            for procs in (1, 2):
                if f"x_numpy_{procs}p" in row:
                    r[f"speedup_vs_numpy_{procs}p"] = row[f"x_numpy_{procs}p"]
                    r[f"speedup_vs_numpy_{procs}p_fp"] = row[f"x_numpy_{procs}p_fp"]


def _x(row, key):
    v = row.get(key)
    if v is None:
        return "-"
    return f"{v:.3g}" + ("*" if key.startswith("x_numpy") and row.get(key + "_fp") != row["fp"] else "")


def fmt_dt(dt: float) -> str:
    """A time step as ``5e-5``, ``1.5e-3``."""
    m, e = f"{dt:.6e}".split("e")
    return f"{m.rstrip('0').rstrip('.')}e{int(e)}"


def sim_time_lines(rt: dict) -> list[str]:
    """One line per scheme and time step timed beside the paper's scheme at 5e-5."""
    out = [f"{x['integrator']} dt={fmt_dt(x['dt'])} / paper's scheme dt={fmt_dt(x['baseline']['dt'])}: "
           f"{x['ratio']:.3g}x simulated vehicle-seconds per wall second (B={x['B']}, f{x['fp']}; "
           f"vehicle-steps/s {x['steps_ratio']:.3g}x)" for x in rt.get("sim_time") or []]
    return out + (["(the ratios below: the paper's scheme at dt = 5e-5)"] if out else [])


def print_ratios(doc: dict, out=sys.stdout) -> None:
    rt = doc.get("ratios") or ratios(doc)
    print("\nRatios, measured side by side in this run:", file=out)
    for line in ground_lines(rt.get("ground") or ground_ratios(doc)):
        print(line, file=out)
    for line in sim_time_lines(rt):
        print(line, file=out)
    hdr = f"{'impl':<10} {'fp':>3} {'B':>6} {'xNP1':>7} {'xNP2':>7} {'xf64':>6} {'%peak':>6}"
    print(hdr, file=out)
    print("-" * len(hdr), file=out)
    for r in rt["rows"]:
        pk = f"{100 * r['share_of_peak']:.2f}" if r.get("share_of_peak") is not None else "-"
        print(f"{r['impl']:<10} {r['fp']:>3} {r['B']:>6} {_x(r, 'x_numpy_1p'):>7} {_x(r, 'x_numpy_2p'):>7} "
              f"{_x(r, 'x_f64'):>6} {pk:>6}", file=out)
    print("xNP1, xNP2: over NumPy on 1, 2 processes at the same B (* NumPy in the other precision; for "
          "numpy-2p rows xNP1 is 2 processes over 1); xf64: Taichi f32 over f64; %peak: share of this "
          "run's GEMM peak in the same precision.", file=out)
    for fp, v in (rt.get("b1_fast_math_over_default") or {}).items():
        print(f"B = 1 target, plain_ground {fp}: fast-math takes {v:.2f} x the default's time", file=out)
    if rt.get("cli_warm_over_cold"):
        print(f"CLI start (launch to first frame): warm {rt['cli_warm_over_cold']:.2f} x cold"
              + (f"; whole command {rt['cli_whole_warm_over_cold']:.2f} x" if rt.get("cli_whole_warm_over_cold") else ""),
              file=out)


def _scheme(r: dict) -> str:
    return f"{r.get('integrator', PAPER_INTEGRATOR):<19} {fmt_dt(r.get('dt', PAPER_DT)):>6}"


def print_absolute(doc: dict, out=sys.stdout) -> None:
    rows = doc["results"]
    w = doc.get("workload", {})
    cpu = doc.get("machine", {}).get("cpu", "?")
    print("\nWorkload: cosine_wave, paper's vehicle (%d rim points), %d template vehicles tiled to B, "
          "driving; timed window = %d steps after a %d-step warm-up; rim points in contact %.1f%%, "
          "wheels touching %.0f%%, vehicles with a rim contact %.0f%%; mean body speed %.2f m/s."
          % (w.get("n_rim", 0), w.get("templates", 0), w.get("window_steps", 0), w.get("warmup_steps", 0),
             100 * w.get("rim_contact_fraction", float("nan")), 100 * w.get("wheels_in_contact", float("nan")),
             100 * w.get("vehicles_with_rim_contact", float("nan")),
             w.get("mean_body_speed", float("nan"))), file=out)
    if not all(is_paper_scheme(r) for r in rows):
        print("Other schemes and time steps start from the same warm state (the NumPy reference's, paper's "
              "scheme at dt = 5e-5) and time a window of the same simulated time (window steps x 5e-5 / dt); "
              "sim-s/s = veh-steps/s x dt.", file=out)
    hm = doc.get("heightmap")
    if hm:
        print(f"Heightmap ground: {hm['function']} in {hm['n_terrains']} heightmaps of {hm['shape'][0]}x{hm['shape'][1]} "
              f"nodes over {hm['size'][0]:g} x {hm['size'][1]:g} m (interpolation error <= "
              f"{hm['max_interp_error_m']:.1e} m), vehicles alternating terrain 0/1; it and expr_fixedA (the "
              f"expression at the same A) start from expr_fixedA's warm state (NumPy reference: no heightmaps).",
              file=out)
    print(f"\nAbsolute figures, this machine only ({cpu}):", file=out)
    if any(r.get("compile_s_persistent_cache") is not None for r in rows):
        print("(build/compile times in parentheses: on the persistent cache, neither cold nor surely warm)",
              file=out)
    gw = 11 if any(_ground(r) != "expr" for r in rows) else 0       # a ground column, if several

    def gc(r):
        return f" {_ground(r):<{gw}}" if gw else ""
    hdr = (f"{'impl':<10}{gc({'ground': 'ground'})} {'fp':>3} {'B':>6} {'integrator':<19} {'dt':>6} {'lanes':>5} {'veh-steps/s':>11} {'[min - max]':>21} {'sim-s/s':>9} "
           f"{'build c/w s':>11} {'compile c/w s':>13} {'RSS MB':>7} {'B/veh':>6}")
    print(hdr, file=out)
    print("-" * len(hdr), file=out)
    for r in rows:
        if r.get("skipped") or r.get("error"):
            what = ("skipped: " + r["skipped"]) if r.get("skipped") else "ERROR: " + r["error"][:80]
            print(f"{r['impl']:<10}{gc(r)} {r['fp']:>3} {r['B']:>6} {_scheme(r)}  {what}", file=out)
            continue

        def pair(a, b):
            if r.get(a) is None:
                return "-"
            return f"{r[a]:.2f}/" + (f"{r[b]:.2f}" if r.get(b) is not None else "-")
        build, comp = pair("build_s_cold", "build_s_warm"), pair("compile_s_cold", "compile_s_warm")
        if r.get("compile_s_persistent_cache") is not None:     # --quick: neither cold nor surely warm
            build = f"({r['build_s_persistent_cache']:.2f})"
            comp = f"({r['compile_s_persistent_cache']:.2f})"
        print(f"{r['impl']:<10}{gc(r)} {r['fp']:>3} {r['B']:>6} {_scheme(r)} {str(r.get('lanes', '-')):>5} "
              f"{_fmt_rate(r['vehicle_steps_per_s']):>11} "
              f"[{_fmt_rate(r['min']):>9} - {_fmt_rate(r['max']):>9}] {r['sim_seconds_per_s']:>9.3g} "
              f"{build:>11} {comp:>13} {r['peak_rss_mb']:>7.0f} {r['state_bytes_per_vehicle']:>6.0f}", file=out)
    for p in doc.get("b1_target") or []:
        if p.get("error"):
            print(f"plain_ground f{p['fp']}: ERROR {p['error'][:200]}", file=out)
            continue
        ok = "meets" if p["median_s"] < 0.1 else "misses"
        print(f"\nB = 1 target, plain_ground f{p['fp']} {p.get('variant', 'default')} (lanes {p.get('lanes')}): "
              f"{p['steps']} steps (advance({p['frames']})) in "
              f"{p['median_s']:.3f} s median [{p['min_s']:.3f} - {p['max_s']:.3f}] -> {ok} the 0.1 s target; "
              f"first call after compile() {p['first_call_s']:.3f} s; compile {p['compile_s']:.2f} s",
              file=out, end="")
    print(file=out)
    c = doc.get("cli_start")
    if c:
        def span(k):
            v = c.get(k)
            return f"{v['median']:.2f} s [{v['min']:.2f} - {v['max']:.2f}]" if v else "not measured (--quick)"
        print(f"CLI start ({c['command']}), launch to first frame done: cold {span('cold')} (target 5 s), "
              f"warm {span('warm')} (target 2 s); whole command: cold {span('cold_whole')}, "
              f"warm {span('warm_whole')}" + (f" -- {c['caches']}" if c.get("caches") else ""), file=out)
    pk = doc.get("peak")
    fl = doc.get("flops")
    if fl:
        print(f"One vehicle-step = {fl['per_vehicle_step']:.0f} flops ({fl['no_contact']} + "
              f"{fl['contacts_per_step']:.2f} contacts x {fl['per_part']['contact_point_extra']})"
              + (f"; GEMM peak f32 {pk['float32']['gflops']:.1f}, f64 {pk['float64']['gflops']:.1f} GFLOP/s "
                 f"({pk['float32']['threads']} threads)." if pk else "."), file=out)


def print_table(doc: dict, out=sys.stdout) -> None:
    """The whole report: machine, ratios, absolute figures, notes."""
    print(file=out)
    for line in describe(doc.get("machine", {}), doc.get("peak")):
        print(line, file=out)
    print(CAVEAT, file=out)
    print_ratios(doc, out)
    print_absolute(doc, out)
    for note in doc.get("notes", []):
        print(f"note: {note}", file=out)


def paper_scheme_doc(d: dict) -> dict:
    """The document with only the paper's scheme at dt = 5e-5 on the expression ground with
    per-vehicle A in its results (what docs/PERFORMANCE.md reports; tools/bench_report.py)."""
    return {**d, "results": [r for r in d.get("results", []) if is_paper_scheme(r) and _ground(r) == "expr"]}


def plot(doc: dict, path: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 4.5))
    series = {}
    for r in doc["results"]:
        if r.get("vehicle_steps_per_s"):
            scheme = ("" if is_paper_scheme(r) else f" {r['integrator']} dt={fmt_dt(r['dt'])}") \
                + ("" if _ground(r) == "expr" else f" {_ground(r)}")
            series.setdefault(f"{r['impl']} f{r['fp']}{scheme}", []).append(r)
    for label, rs in sorted(series.items()):
        rs = sorted(rs, key=lambda r: r["B"])
        Bs = [r["B"] for r in rs]
        med = np.array([r["vehicle_steps_per_s"] for r in rs])
        lo = med - np.array([r["min"] for r in rs])
        hi = np.array([r["max"] for r in rs]) - med
        ax.errorbar(Bs, med, yerr=[lo, hi], marker="o", capsize=3, label=label)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("vehicles in the batch, B")
    ax.set_ylabel("vehicle-steps per second")
    m = doc.get("machine", {})
    g = m.get("gemm_peak_gflops")
    peak = f", GEMM f32 {g['float32']:.0f} GFLOP/s" if g and g.get("float32") else ""
    ax.set_title(f"cosine_wave, driving; {m.get('cpu', '')[:40]}, {m.get('cores', '?')} cores{peak}", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
