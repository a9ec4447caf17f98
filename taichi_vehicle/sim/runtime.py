"""Initialising Taichi: done by the CLI's main() or a test fixture, never at import.

:func:`init` refuses what cannot work here with a clear :class:`BackendError` (float64 on
Vulkan), announces a fallback (``arch="cuda"`` without a GPU runs on the CPU, and says
so on stderr), and :func:`runtime_info` tells what actually ran (arch, threads, CPU
model), for ``summary.json``.
"""

from __future__ import annotations

import os
import platform
import sys

from ..errors import BackendError
from . import frontend_cache

ARCHS = ("cpu", "cuda", "vulkan")
_STATE = {"requested": None, "threads": None}




def cpu_model() -> str:
    """The CPU's model name (from /proc/cpuinfo on Linux), or the platform's processor."""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def check_backend(arch: str, fp: str) -> None:
    """Refuse, before anything is started, what cannot run correctly."""
    if arch not in ARCHS:
        raise BackendError(f"arch = {arch!r}: must be one of {', '.join(ARCHS)}")
    if arch == "vulkan" and fp == "64":
        raise BackendError("--arch vulkan with float64: Taichi's Vulkan backend has no float64 "
                           "arithmetic (it fails on cos/sqrt of f64); use --fp 32 or --arch cpu")


#: the size Taichi's offline kernel cache may grow to before it evicts (least recently used)
KERNEL_CACHE_BYTES = 2**30            # Taichi takes a 32-bit int here


def init(arch: str = "cpu", fp: int | str = 64, threads: int | None = None, **kwargs) -> None:
    """``ti.init`` with the chosen backend, default float precision (32 or 64) and, on the
    CPU, at most ``threads`` threads (default: one per core)."""
    import taichi as ti


    fp = str(fp).lstrip("f")
    if fp not in ("32", "64"):
        raise BackendError(f"fp = {fp!r}: must be 32 or 64")
    check_backend(arch, fp)
    if threads is not None:
        if int(threads) < 1:
            raise BackendError(f"threads = {threads}: must be >= 1")
        kwargs["cpu_max_num_threads"] = int(threads)
    kwargs.setdefault("log_level", ti.WARN)
    # Taichi's own "advanced" IR optimisation takes ~10x longer on the fused lane kernel
    # for no measurable speed-up (LLVM still optimises): off by default.
    kwargs.setdefault("advanced_optimization", False)
    # IEEE arithmetic, no fast-math: results are then bit for bit the same at every lane
    # width (fast-math lets LLVM reassociate, and vectorise the rim-point loop across
    # points, which spilled registers: float32 at B = 4,096 and 8 lanes ran 1.96 M
    # vehicle-steps/s with it, 3.98 M without, tools/lane_study.py), and NaN checks are not
    # optimised away. ``fast_math=True`` is faster for a single vehicle (one lane).
    kwargs.setdefault("fast_math", False)
    # Taichi's offline cache of compiled kernels (~/.cache/taichi) evicts past 100 MB by
    # default, less than the kinds of the bundled scenes and tests need (one scheme's kernel
    # is 1-6 MB per lane width and precision): a cold compile costs 10-140 s, so keep 1 GiB
    kwargs.setdefault("offline_cache_max_size_of_files", KERNEL_CACHE_BYTES)
    frontend_cache.apply()          # faster kernel compiles; see its docstring
    ti.init(arch=getattr(ti, arch), default_fp=ti.f32 if fp == "32" else ti.f64, **kwargs)
    _STATE["requested"] = arch
    info = runtime_info()
    if info["fallback"]:
        print(f"taichi-vehicle: --arch {arch} is not available on this machine; running on the "
              f"CPU ({info['arch']}) instead", file=sys.stderr)


def runtime_info() -> dict:
    """What Taichi is running on now: ``arch_requested``, ``arch`` (the one that ran:
    x64, arm64, cuda, vulkan), ``fallback`` (they differ), ``threads``, ``cpu_model``,
    ``fast_math``."""
    import taichi as ti

    cfg = ti.lang.impl.current_cfg()
    arch = str(cfg.arch).split(".")[-1]
    req = _STATE["requested"] or "cpu"
    on_cpu = arch in ("x64", "arm64")
    return {"arch_requested": req, "arch": arch,
            "fallback": (req == "cpu") != on_cpu or (not on_cpu and arch != req),
            "threads": int(cfg.cpu_max_num_threads) if on_cpu else None,
            "cpu_count": os.cpu_count(), "cpu_model": cpu_model(),
            "fast_math": bool(cfg.fast_math)}
