"""Initialising Taichi: done by the CLI's main() or a test fixture, never at import."""

from __future__ import annotations

import taichi as ti

from . import _frontend_cache

ARCHS = {"cpu": "cpu", "cuda": "cuda", "vulkan": "vulkan"}


def init(arch: str = "cpu", fp: int | str = 64, **kwargs) -> None:
    """``ti.init`` with the chosen backend and default float precision (32 or 64)."""
    fp = str(fp).lstrip("f")
    if fp not in ("32", "64"):
        raise ValueError(f"fp = {fp!r}: must be 32 or 64")
    if arch not in ARCHS:
        raise ValueError(f"arch = {arch!r}: must be one of {', '.join(ARCHS)}")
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
    _frontend_cache.apply()          # faster kernel compiles; see its docstring
    ti.init(arch=getattr(ti, ARCHS[arch]), default_fp=ti.f32 if fp == "32" else ti.f64, **kwargs)
