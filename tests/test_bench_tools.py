"""The benchmark's tools (tools/bench*.py, tools/peak_flops.py): machine description, ratios,
report formatting and argument parsing, on small synthetic result documents. Fast: only
``test_tiny_run_with_another_scheme_and_dt`` and ``test_tiny_heightmap_run`` compile kernels
(B = 16, a few steps)."""

import io
import json
import subprocess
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


def _with_schemes(doc):
    """``_doc()`` plus Taichi f32 points of other schemes and time steps at B = 4,096."""
    def row(integrator, dt, rate):
        return {"impl": "taichi", "fp": 32, "B": 4096, "integrator": integrator, "dt": dt, "repeats": [rate],
                "vehicle_steps_per_s": rate, "min": rate, "max": rate, "sim_seconds_per_s": rate * dt,
                "peak_rss_mb": 100.0, "state_bytes_per_vehicle": 3536.0, "lanes": 8}
    doc["results"] += [row("split_euler", 2e-3, 8.0e5), row("semi_implicit_euler", 1e-3, 1.0e6)]
    return doc


def test_sim_time_ratios_against_the_paper_scheme():
    doc = _with_schemes(_doc())                 # the paper's rows have no integrator/dt: older JSON
    rt = bench_table.ratios(doc)
    st = {(x["integrator"], x["dt"]): x for x in rt["sim_time"]}
    assert st[("split_euler", 2e-3)]["ratio"] == pytest.approx(0.8 * 2e-3 / 5e-5)        # 32x
    assert st[("split_euler", 2e-3)]["steps_ratio"] == pytest.approx(0.8)
    assert st[("semi_implicit_euler", 1e-3)]["ratio"] == pytest.approx(20.0)
    assert {(x["fp"], x["B"]) for x in rt["sim_time"]} == {(32, 4096)}
    rows = [r for r in rt["rows"] if r["impl"] == "taichi"]
    assert len(rows) == 2 and rows[0]["x_numpy_1p"] == pytest.approx(100.0)        # the paper's rows only
    out = io.StringIO()
    bench_table.print_table(doc, out)
    text = out.getvalue()
    line = ("split_euler dt=2e-3 / paper's scheme dt=5e-5: 32x simulated vehicle-seconds per wall second "
            "(B=4096, f32")
    assert line in text and text.index(line) < text.index("impl        fp")          # first in the ratios
    assert "split_euler           2e-3" in text
    md = bench_report.section([("machine A", doc, {})])                  # the report: the paper's scheme only
    assert md == bench_report.section([("machine A", _doc(), {})])
    assert bench_table.fmt_dt(5e-5) == "5e-5" and bench_table.fmt_dt(1.5e-3) == "1.5e-3"


def test_integrator_and_dt_options():
    c = bench.config(bench.parse_args(["--quick", "--integrator", "split_euler,semi_implicit_euler",
                                       "--dt", "1e-3,5e-5"]))
    assert c["schemes"] == [{"integrator": "semi_implicit_euler", "dt": 5e-5},      # the baseline first, once
                            {"integrator": "split_euler", "dt": 1e-3}, {"integrator": "split_euler", "dt": 5e-5},
                            {"integrator": "semi_implicit_euler", "dt": 1e-3}]
    assert bench.config(bench.parse_args([]))["schemes"] == [{"integrator": "semi_implicit_euler", "dt": 5e-5}]
    assert bench.window_steps(4000, 2e-3) == 100 and bench.window_steps(4000, 5e-5) == 4000
    assert bench.window_steps(10, 1e-2) == 1
    assert bench.check_schemes([{"integrator": "split_euler", "dt": 3e-3}]) is None
    assert "run.dt" in bench.check_schemes([{"integrator": "split_euler", "dt": 0.5}])


def test_unknown_integrator_is_a_clear_error(capsys):
    with pytest.raises(SystemExit) as e:
        bench.parse_args(["--integrator", "split_euler,leapfrog"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "leapfrog" in err and "split_euler" in err and "implicit_spokes" in err
    with pytest.raises(SystemExit) as e:
        bench.parse_args(["--dt", "-1e-3"])
    assert e.value.code == 2


def test_tiny_run_with_another_scheme_and_dt(tmp_path):
    """The whole tool on 16 vehicles, a few steps: split_euler at dt = 1e-3 beside the paper's
    scheme at 5e-5 (Taichi f64; NumPy on one process, the paper's scheme only)."""
    out = tmp_path / "bench.json"
    cmd = [sys.executable, str(TOOLS / "bench.py"), "--quick", "--sizes", "16", "--fp", "64", "--numpy-procs", "1",
           "--integrator", "split_euler", "--dt", "1e-3", "--warmup", "20", "--window", "100", "--target", "0.01",
           "--no-cli", "--no-peak", "--no-plain", "--cache-dir", str(tmp_path / "cache"), "--json", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    doc = json.loads(out.read_text())
    res = {(r["impl"], r.get("integrator"), r.get("dt")): r for r in doc["results"]}
    assert not [r for r in doc["results"] if r.get("error")], doc["results"]
    base, new = res[("taichi", "semi_implicit_euler", 5e-5)], res[("taichi", "split_euler", 1e-3)]
    for r in (base, new, res[("numpy-1p", "semi_implicit_euler", 5e-5)]):
        assert r["sim_seconds_per_s"] == pytest.approx(r["vehicle_steps_per_s"] * r["dt"])
    assert (base["window_steps"], new["window_steps"]) == (100, 5)          # the same simulated time
    assert not any(r["impl"].startswith("numpy") and r.get("integrator") == "split_euler" for r in doc["results"])
    (st,) = doc["sim_time_ratios"]
    assert (st["integrator"], st["dt"], st["fp"], st["B"]) == ("split_euler", 1e-3, 64, 16)
    assert st["ratio"] == pytest.approx(new["sim_seconds_per_s"] / base["sim_seconds_per_s"])
    assert doc["ratios"]["sim_time"] == doc["sim_time_ratios"]
    assert "split_euler dt=1e-3 / paper's scheme dt=5e-5: " in proc.stdout
    assert "NumPy reference: the paper's scheme at dt = 5e-5 only" in proc.stdout
    assert {r.get("ground") for r in doc["results"]} == {"expr"}                 # the default: no heightmap
    assert doc["ground_ratios"] == [] and "heightmap" not in doc and doc["config"]["grounds"] == ["expr"]
    assert "heightmap" not in proc.stdout


def test_ground_options():
    c = bench.config(bench.parse_args(["--quick", "--ground", "heightmap", "--heightmap-shape", "64"]))
    assert c["grounds"] == ["expr_fixedA", "heightmap"] and c["heightmap_shape"] == [64, 64]
    c = bench.config(bench.parse_args(["--ground", "heightmap,expr"]))
    assert c["grounds"] == ["expr", "expr_fixedA", "heightmap"] and c["heightmap_shape"] == [1024, 1024]
    assert bench.config(bench.parse_args([]))["grounds"] == ["expr"]
    assert bench.parse_args(["--heightmap-shape", "256x128"]).heightmap_shape == [256, 128]
    for bad in (["--ground", "png"], ["--heightmap-shape", "2"], ["--heightmap-shape", "ax3"]):
        with pytest.raises(SystemExit):
            bench.parse_args(bad)
    v = bench.tiled_values(5, ground="heightmap")
    assert "ground.params.A" not in v and list(v["ground.terrain_index"]) == [0, 1, 0, 1, 0]
    assert list(bench.tiled_values(3, ground="expr_fixedA")["ground.params.A"]) == [0.5] * 3
    assert len(set(bench.tiled_values(16)["ground.params.A"])) == 16               # expr: per-vehicle A


def test_heightmap_files_and_extent(tmp_path):
    import numpy as np
    import bench_workload
    hm = bench_workload.write_heightmaps(tmp_path, [33, 17])
    assert hm["n_terrains"] == 2 and len(hm["files"]) == 2 and hm["shape"] == [33, 17]
    h = np.load(hm["files"][1])
    assert h.shape == (33, 17) and np.array_equal(h, np.load(hm["files"][0]))
    x0, y0 = hm["origin"]
    assert h[0, 0] == pytest.approx(0.5 * np.cos(x0)) and h[32, 0] == pytest.approx(0.5 * np.cos(x0 + 64.0))
    assert x0 + 32.0 == pytest.approx(np.pi) and y0 == -32.0                        # centred on the start
    assert bench_workload.write_heightmaps(tmp_path, [33, 17])["files"] == hm["files"]    # written once
    assert bench_workload.extent_problem({"extent": [0.0, 8.0, -2.0, 2.0]}, hm) is None
    assert "not within the heightmap" in bench_workload.extent_problem({"extent": [0.0, 34.0, -2.0, 2.0]}, hm)


def _with_grounds(doc):
    """``_doc()`` plus expr_fixedA and heightmap Taichi f32 rows at B = 4,096."""
    def row(ground, rate, **kw):
        return {"impl": "taichi", "fp": 32, "B": 4096, "ground": ground, "repeats": [rate], "vehicle_steps_per_s": rate,
                "min": rate, "max": rate, "sim_seconds_per_s": rate * 5e-5, "peak_rss_mb": 100.0,
                "state_bytes_per_vehicle": 3536.0, "lanes": 8, **kw}
    doc["results"] += [row("expr_fixedA", 9.0e5), row("heightmap", 7.2e5, heightmap_shape=[1024, 1024], n_terrains=2)]
    return doc


def test_ground_ratios_and_table():
    doc = _with_grounds(_doc())
    rt = bench_table.ratios(doc)
    (g,) = rt["ground"]
    assert g["ratio"] == pytest.approx(0.8) and g["meets_target"] and (g["fp"], g["B"]) == (32, 4096)
    rows = [r for r in rt["rows"] if r["impl"] == "taichi"]
    assert len(rows) == 2 and rows[0]["x_numpy_1p"] == pytest.approx(100.0)      # the expr rows only
    out = io.StringIO()
    bench_table.print_table(doc, out)
    text = out.getvalue()
    line = ("heightmap 1024x1024 (2 terrains, per-vehicle index) / expression cosine (same A): 0.80 of its "
            "vehicle-steps/s (B=4096, f32)")
    assert line in text and text.index(line) < text.index("impl        fp")          # first in the ratios
    assert "expr_fixedA" in text
    assert bench_report.section([("machine A", doc, {})]) == bench_report.section([("machine A", _doc(), {})])


def test_tiny_heightmap_run(tmp_path):
    """--ground heightmap on 16 vehicles, a 64 x 64 heightmap, a few steps (Taichi f32): the
    heightmap and expr_fixedA rows side by side, and their ratio."""
    out = tmp_path / "bench.json"
    cmd = [sys.executable, str(TOOLS / "bench.py"), "--quick", "--sizes", "16", "--fp", "32", "--impls", "taichi",
           "--ground", "heightmap", "--heightmap-shape", "64", "--warmup", "20", "--window", "100",
           "--target", "0.01", "--no-cli", "--no-peak", "--no-plain", "--cache-dir", str(tmp_path / "cache"),
           "--json", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    doc = json.loads(out.read_text())
    assert not [r for r in doc["results"] if r.get("error")], [r["error"][-2000:] for r in doc["results"]
                                                               if r.get("error")]
    res = {r["ground"]: r for r in doc["results"]}
    assert set(res) == {"expr_fixedA", "heightmap"}                               # no expr: not asked
    hm = res["heightmap"]
    assert hm["heightmap_shape"] == [64, 64] and hm["n_terrains"] == 2 and hm["terrain_index_used"] == [0, 1]
    assert "heightmap_shape" not in res["expr_fixedA"]
    (g,) = doc["ground_ratios"]
    assert g["ratio"] == pytest.approx(hm["vehicle_steps_per_s"] / res["expr_fixedA"]["vehicle_steps_per_s"])
    assert (g["fp"], g["B"], g["heightmap_shape"], g["n_terrains"]) == (32, 16, [64, 64], 2)
    assert doc["heightmap"]["shape"] == [64, 64] and doc["workload_fixedA"]["fixed_A"] == 0.5
    assert doc["workload"] == doc["workload_fixedA"]
    i = proc.stdout.index("heightmap 64x64 (2 terrains, per-vehicle index) / expression cosine (same A): ")
    assert i < proc.stdout.index("Absolute figures")
