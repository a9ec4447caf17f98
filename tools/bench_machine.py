"""Which machine a benchmark ran on: the CPU (``/proc/cpuinfo``: model name, family / model /
stepping, clock, SIMD flags), cores, memory, load, software versions, and the GEMM peak of
tools/peak_flops.py measured in the same run.

Machines of this project's kind (virtual, 2 cores) differ by 3-4x in speed between sessions
while reporting the same ``model name`` ("Intel(R) Xeon(R) Processor"), so absolute figures
mean little without these; ratios measured side by side in one run travel better.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import numpy as np

TOOLS = Path(__file__).resolve().parent

# the flags that say which SIMD the kernels (LLVM, -march=native) and BLAS can use
SIMD_FLAGS = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512dq", "avx512bw", "avx512vl",
              "avx512_vnni", "avx512_bf16", "avx512_fp16", "amx_tile")


def parse_cpuinfo(text: str) -> dict:
    """The first processor's entries of a /proc/cpuinfo text: model name, family, model,
    stepping, MHz, cache size, flags (a list; empty if absent)."""
    first: dict[str, str] = {}
    for line in text.splitlines():
        if not line.strip():
            if first:
                break                       # end of the first processor's block
            continue
        if ":" in line:
            k, v = line.split(":", 1)
            first.setdefault(k.strip(), v.strip())

    def num(key, conv=int):
        try:
            return conv(first[key])
        except (KeyError, ValueError):
            return None
    return {"model_name": first.get("model name"), "family": num("cpu family"),
            "model": num("model"), "stepping": num("stepping"), "mhz": num("cpu MHz", float),
            "cache_size": first.get("cache size"), "flags": first.get("flags", "").split()}


def cpu_info(path: str = "/proc/cpuinfo") -> dict:
    """:func:`parse_cpuinfo` of this machine (``platform.processor()`` as the model name where
    there is no /proc/cpuinfo)."""
    try:
        info = parse_cpuinfo(Path(path).read_text())
    except OSError:
        info = parse_cpuinfo("")
    if not info["model_name"]:
        info["model_name"] = platform.processor() or platform.machine()
    return info


def machine_info() -> dict:
    """The ``machine`` entry of the benchmark's JSON. The keys of earlier versions (``cpu``,
    ``cores``, ``cores_usable``, ``memory_gib``, ``load_average_at_start``, versions) keep
    their meaning; ``cpu_*``, ``simd_flags``, ``avx512f``, ``hypervisor`` are new, and
    ``gemm_peak_gflops`` is added by :func:`add_peak` once the peak is measured, and
    ``load_average_at_end`` by tools/bench.py at the end of the run."""
    import importlib.metadata as md
    c = cpu_info()

    def ver(p):
        try:
            return md.version(p)
        except md.PackageNotFoundError:
            return None
    try:
        import psutil
        mem = psutil.virtual_memory().total / 2**30
    except Exception:
        mem = None
    try:
        load = list(os.getloadavg())
    except OSError:
        load = None
    try:
        affinity = len(os.sched_getaffinity(0))
    except AttributeError:
        affinity = os.cpu_count()
    flags = set(c["flags"])
    return {"cpu": c["model_name"], "cpu_family": c["family"], "cpu_model_number": c["model"],
            "cpu_stepping": c["stepping"], "cpu_mhz": c["mhz"], "cpu_cache": c["cache_size"],
            "simd_flags": [f for f in SIMD_FLAGS if f in flags], "avx512f": "avx512f" in flags,
            "hypervisor": "hypervisor" in flags,
            "cores": os.cpu_count(), "cores_usable": affinity,
            "memory_gib": mem, "load_average_at_start": load, "platform": platform.platform(),
            "python": platform.python_version(), "numpy": np.__version__, "taichi": ver("taichi"),
            "taichi_vehicle": ver("taichi-vehicle"), "sympy": ver("sympy")}


def measure_peak(quick: bool, timeout: float = 600.0) -> dict | None:
    """tools/peak_flops.py in a fresh process (its own BLAS threads): n = 2048 x 2 repeats with
    ``quick``, else 4096 x 5. None if it failed."""
    p = subprocess.run([sys.executable, str(TOOLS / "peak_flops.py"), "--json",
                        "--n", "2048" if quick else "4096", "--repeats", "2" if quick else "5"],
                       capture_output=True, text=True, timeout=timeout)
    return json.loads(p.stdout) if p.returncode == 0 else None


def add_peak(machine: dict, peak: dict | None) -> None:
    """Record the GEMM peak (median GFLOP/s per precision) in ``machine`` too."""
    if peak:
        machine["gemm_peak_gflops"] = {k: v["gflops"] for k, v in peak.items()}
        machine["gemm_peak_n"] = next(iter(peak.values())).get("n")
        machine["gemm_threads"] = next(iter(peak.values())).get("threads")


def describe(m: dict, peak: dict | None = None, with_peak: bool = True) -> list[str]:
    """A few lines naming the machine, for the top of the benchmark's output (the GEMM peak
    line only ``with_peak``). Works on the ``machine`` entry of older JSON files too (they
    lack the flags)."""
    cpu = m.get("cpu") or "unknown CPU"
    fam = ""
    if m.get("cpu_family") is not None:
        fam = f" (family {m['cpu_family']} model {m.get('cpu_model_number')} stepping {m.get('cpu_stepping')}"
        fam += f", {m['cpu_mhz']:.0f} MHz)" if m.get("cpu_mhz") else ")"
    if "simd_flags" in m:
        simd = (" ".join(m["simd_flags"]) or "none of " + ", ".join(SIMD_FLAGS[:3])) \
            + f"; AVX-512F {'yes' if m.get('avx512f') else 'no'}" + ("; virtual (hypervisor flag)" if m.get("hypervisor") else "")
    else:
        simd = "not recorded"
    mem = f", {m['memory_gib']:.0f} GiB" if m.get("memory_gib") else ""
    lines = [f"Machine: {cpu}{fam}, {m.get('cores', '?')} cores ({m.get('cores_usable', '?')} usable){mem}",
             f"  SIMD flags: {simd}"]
    if with_peak:
        lines.append(peak_line(m, peak))
    load, end = m.get("load_average_at_start"), m.get("load_average_at_end")
    lines.append(f"  Python {m.get('python')}, NumPy {m.get('numpy')}, Taichi {m.get('taichi')}"
                 + (f"; load average {load[0]:.2f} at the start" if load else "")
                 + (f", {end[0]:.2f} at the end" if end else ""))
    return lines


def peak_line(m: dict, peak: dict | None = None) -> str:
    """The GEMM-peak line of :func:`describe`, from ``machine`` or else the ``peak`` entry."""
    g = m.get("gemm_peak_gflops") or ({k: v["gflops"] for k, v in peak.items()} if peak else None)
    if not g:
        return "  GEMM peak: not measured"
    first = next(iter(peak.values())) if peak else {}
    th = m.get("gemm_threads") or first.get("threads")
    n = m.get("gemm_peak_n") or first.get("n")
    return (f"  GEMM peak (tools/peak_flops.py, n = {n}, {th} BLAS threads): "
            f"f32 {g.get('float32', float('nan')):.0f} GFLOP/s, f64 {g.get('float64', float('nan')):.0f} GFLOP/s")
