"""The benchmark's tools (tools/bench*.py, tools/peak_flops.py): machine description, ratios,
report formatting and argument parsing, on small synthetic result documents. Fast: nothing
here benchmarks or compiles a kernel."""

import argparse
import io
import sys
from pathlib import Path

import pytest

TOOLS = Path(__file__).resolve().parent.parent / "tools"
sys.path.insert(0, str(TOOLS))

import bench  # noqa: E402
import bench_flops  # noqa: E402
import bench_machine  # noqa: E402
import bench_report  # noqa: E402
import bench_table  # noqa: E402
import bench_workers  # noqa: E402

CPUINFO = """processor\t: 0
vendor_id\t: GenuineIntel
cpu family\t: 6
model\t\t: 143
model name\t: Intel(R) Xeon(R) Platinum 8480C
stepping\t: 8
cpu MHz\t\t: 2000.000
cache size\t: 107520 KB
flags\t\t: fpu sse4_2 avx avx2 fma avx512f avx512bw hypervisor

processor\t: 1
model name\t: Something Else
"""


def test_parse_cpuinfo_first_processor():
    c = bench_machine.parse_cpuinfo(CPUINFO)
    assert c["model_name"] == "Intel(R) Xeon(R) Platinum 8480C"
    assert (c["family"], c["model"], c["stepping"]) == (6, 143, 8)
    assert c["mhz"] == 2000.0
    assert "avx512f" in c["flags"] and "fpu" in c["flags"]
    assert bench_machine.parse_cpuinfo("")["flags"] == []


def test_machine_info_has_the_cpu_model():
    m = bench_machine.machine_info()
    assert m["cpu"]
    p = Path("/proc/cpuinfo")
    if p.exists():
        names = [ln.split(":", 1)[1].strip() for ln in p.read_text().splitlines() if ln.startswith("model name")]
        if names:
            assert m["cpu"] == names[0]
        flags = next((ln.split(":", 1)[1].split() for ln in p.read_text().splitlines()
                      if ln.startswith("flags")), [])
        assert m["avx512f"] == ("avx512f" in flags)
        assert set(m["simd_flags"]) <= set(flags)
    assert m["cores"] >= 1 and m["cores_usable"] >= 1
    for key in ("memory_gib", "load_average_at_start", "python", "numpy", "taichi"):   # older keys stay
        assert key in m


def _doc(quick=False):
    """A small result document as tools/bench.py writes it."""
    def row(impl, fp, B, rate, **kw):
        r = {"impl": impl, "fp": fp, "B": B, "repeats": [rate], "vehicle_steps_per_s": rate, "min": rate * 0.9,
             "max": rate * 1.1, "sim_seconds_per_s": rate * 5e-5, "peak_rss_mb": 100.0,
             "state_bytes_per_vehicle": 3536.0, "share_of_peak": 0.1}
        r.update(kw)
        return r
    peak = {"float32": {"gflops": 200.0, "min": 190.0, "max": 210.0, "n": 2048, "threads": 2},
            "float64": {"gflops": 100.0, "min": 95.0, "max": 105.0, "n": 2048, "threads": 2}}
    m = bench_machine.parse_cpuinfo(CPUINFO)
    machine = {"cpu": m["model_name"], "cpu_family": 6, "cpu_model_number": 143, "cpu_stepping": 8,
               "cpu_mhz": 2000.0, "simd_flags": ["avx2", "fma", "avx512f"], "avx512f": True, "hypervisor": True,
               "cores": 2, "cores_usable": 2, "memory_gib": 24.0, "load_average_at_start": [0.1, 0.1, 0.1],
               "python": "3.11.7", "numpy": "2.4.6", "taichi": "1.7.4"}
    bench_machine.add_peak(machine, peak)
    cw = dict(compile_s_cold=5.0, compile_s_warm=1.0, build_s_cold=1.0, build_s_warm=0.5, lanes=8)
    results = [row("taichi", 32, 4096, 1.0e6, **cw), row("taichi", 64, 4096, 5.0e5, **cw),
               row("numpy-1p", 64, 4096, 1.0e4), row("numpy-2p", 64, 4096, 2.0e4),
               {"impl": "numpy-1p", "fp": 64, "B": 65536, "skipped": "over budget"}]
    return {"machine": machine, "peak": peak, "config": {"quick": quick, "repeats": 1, "target_s": 0.15},
            "results": results, "notes": ["a note"], "total_wall_s": 60.0,
            "workload": {"n_rim": 20, "templates": 16, "window_steps": 4000, "warmup_steps": 6000,
                         "rim_contact_fraction": 0.03, "wheels_in_contact": 0.6, "vehicles_with_rim_contact": 0.8,
                         "mean_body_speed": 0.8, "contacts_per_vehicle_step": 2.5},
            "flops": bench_flops.flop_count(20, (4, 7), 2.5),
            "b1_target": [{"fp": 32, "variant": "default", "median_s": 0.2, "min_s": 0.19, "max_s": 0.21,
                           "first_call_s": 0.2, "steps": 100000, "frames": 250, "compile_s": 2.0, "lanes": 1},
                          {"fp": 32, "variant": "fast_math", "median_s": 0.1, "min_s": 0.09, "max_s": 0.11,
                           "first_call_s": 0.1, "steps": 100000, "frames": 250, "compile_s": 2.0, "lanes": 1}],
            "cli_start": {"command": "python -m taichi_vehicle run ...", "cold": {"median": 4.0, "min": 4.0, "max": 4.0},
                          "warm": {"median": 2.0, "min": 2.0, "max": 2.0}, "cold_whole": None, "warm_whole": None}}


def test_ratios_side_by_side():
    rt = bench_table.ratios(_doc())
    rows = {(r["impl"], r["fp"], r["B"]): r for r in rt["rows"]}
    t32 = rows[("taichi", 32, 4096)]
    assert t32["x_numpy_1p"] == pytest.approx(100.0) and t32["x_numpy_1p_fp"] == 64   # other precision
    assert t32["x_numpy_2p"] == pytest.approx(50.0)
    assert t32["x_f64"] == pytest.approx(2.0)
    assert rows[("numpy-2p", 64, 4096)]["x_numpy_1p"] == pytest.approx(2.0)
    assert ("numpy-1p", 64, 65536) not in rows                      # skipped points have no ratios
    assert rt["b1_fast_math_over_default"]["f32"] == pytest.approx(0.5)
    assert rt["cli_warm_over_cold"] == pytest.approx(0.5)


def test_table_leads_with_machine_then_ratios():
    out = io.StringIO()
    bench_table.print_table(_doc(), out)
    text = out.getvalue()
    assert text.lstrip().startswith("Machine: Intel(R) Xeon(R) Platinum 8480C (family 6 model 143 stepping 8")
    assert "AVX-512F yes" in text and "f32 200 GFLOP/s" in text
    i_ratio, i_abs = text.index("Ratios, measured side by side"), text.index("Absolute figures")
    assert i_ratio < i_abs
    assert "100*" in text[i_ratio:i_abs]                            # flagged: NumPy in float64
    assert "skipped: over budget" in text and "note: a note" in text


def test_describe_old_json_without_flags():
    m = {"cpu": "Intel(R) Xeon(R) Processor", "cores": 2, "cores_usable": 2, "memory_gib": 23.5,
         "load_average_at_start": [0.8, 0.8, 0.8], "python": "3.11.7", "numpy": "2.4.6", "taichi": "1.7.4"}
    lines = bench_machine.describe(m, _doc()["peak"])
    assert lines[0].startswith("Machine: Intel(R) Xeon(R) Processor, 2 cores")
    assert "not recorded" in lines[1] and "f64 100 GFLOP/s" in lines[2]
    assert not any("GEMM" in ln for ln in bench_machine.describe(m, with_peak=False))


def test_report_markdown_ratios_first():
    full, quick = _doc(), _doc(quick=True)
    md = bench_report.section([("machine A", full, {}), ("machine B", quick, {"command": "python tools/bench.py --quick",
                                                                             "raw": None, "plot": None})])
    assert md.startswith("## Results")
    assert md.index("### Ratios, measured side by side") < md.index("#### Absolute throughput")
    assert "| Taichi f32 / NumPy 1 process f64, B = 4,096 | 100 | 100 |" in md
    assert "Intel(R) Xeon(R) Platinum 8480C (family 6, model 143, stepping 8, 2000 MHz)" in md
    assert "### Machine B: `--quick` run" in md
    assert "| B = 4,096, f32: >= 6 x NumPy on 2 processes | 50 x (against NumPy float64) |" in md


def test_report_on_the_committed_full_run():
    import json
    path = Path(__file__).resolve().parent.parent / "docs" / "bench.json"
    if not path.exists():
        pytest.skip("no docs/bench.json")
    md = bench_report.section([("machine A", json.loads(path.read_text()), {})])
    assert "CPU flags not recorded" in md and "Intel(R) Xeon(R) Processor" in md


def test_argument_parsing_and_config():
    c = bench.config(bench.parse_args(["--quick", "--sizes", "1,16", "--numpy-procs", "1"]))
    assert c["quick"] and c["sizes"] == [1, 16] and c["repeats"] == 1 and c["target_s"] == 0.15
    assert (c["warmup"], c["window"]) == (6000, 4000) and c["numpy_fp"] == [64] and c["numpy_procs"] == [1]
    c = bench.config(bench.parse_args([]))
    assert c["sizes"] == list(bench.SIZES) and c["repeats"] == 5 and c["numpy_fp"] == [64, 32]
    assert c["fp"] == [32, 64] and c["impls"] == ["numpy", "taichi"]


def test_cli_bench_subcommand_uses_the_same_options():
    from taichi_vehicle import benchcmd
    p = argparse.ArgumentParser()
    benchcmd.add_arguments(p)
    a = p.parse_args(["--quick", "--no-cli", "--json", "x.json"])
    assert a.quick and a.no_cli and a.json_out == "x.json" and not getattr(a, "_bench_error", None)


def test_workers_and_flops():
    assert bench_workers.BENCH.name == "bench.py" and bench_workers.BENCH.exists()
    assert set(bench.WORKERS) == {"prepare", "taichi", "numpy", "plain"}
    assert bench_workers._plan(1e-3, 0.15, 4000) == (150, 1)
    f = bench_flops.flop_count(20, (4, 7), 0.0)
    assert f["no_contact"] == 10950 == f["per_vehicle_step"]           # docs/PERFORMANCE.md
    assert bench_flops.flop_count(20, (4, 7), 2.0)["per_vehicle_step"] == 10950 + 2 * 54


def test_bench_files_stay_small():
    for f in [TOOLS / "bench.py", *TOOLS.glob("bench_*.py")]:
        assert len(f.read_text().splitlines()) < 400, f.name
