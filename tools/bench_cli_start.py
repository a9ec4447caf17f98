"""CLI start-up of ``python -m taichi_vehicle run plain_ground --set run.duration=0.02``: launch
to first frame done, and the whole command, on empty (cold) and filled (warm) caches.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def stats(reps: list[float]) -> dict:
    return {"median": float(np.median(reps)), "min": float(min(reps)), "max": float(max(reps))}


def cli_start(repeats: int, log, persistent: Path | None = None) -> dict:
    """Start-up of ``python -m taichi_vehicle run plain_ground --set run.duration=0.02``
    with an empty Taichi offline cache and ground-module cache (cold) and with both warm.

    ``cold_s``/``warm_s``: from launching the process to the end of its first frame of
    400 steps (Python start, imports, init, scene, build, compile, first step), the
    process's ``time.time()`` at that point (``summary.json``, ``timings.
    first_frames_done_unix``) minus the parent's just before the launch.
    ``*_whole_s``: the whole command, writing its outputs (trajectory, summary, the
    speed plot with matplotlib's import) and exiting included.
    With ``persistent`` (``--quick``), only runs on the caches there (warm from the
    second benchmark run on)."""
    def once(ti_cache, gr_cache, out):
        env = {**os.environ, "TI_OFFLINE_CACHE_FILE_PATH": ti_cache, "TAICHI_VEHICLE_CACHE": gr_cache}
        cmd = [sys.executable, "-m", "taichi_vehicle", "run", "plain_ground", "--set", "run.duration=0.02",
               "--quiet", "--out", out]
        t_unix = time.time()
        t = time.perf_counter()
        p = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=str(ROOT), timeout=600)
        el = time.perf_counter() - t
        if p.returncode != 0:
            raise RuntimeError(f"CLI run failed ({p.returncode}): {p.stderr[-1000:]}")
        done = json.loads((Path(out) / "summary.json").read_text())["timings_s"]["first_frames_done_unix"]
        return done - t_unix, el

    res = {"command": "python -m taichi_vehicle run plain_ground --set run.duration=0.02 --quiet --out TMP",
           "cold_s": [], "warm_s": [], "cold_whole_s": [], "warm_whole_s": []}

    def add(kind, pair, what):
        res[f"{kind}_s"].append(pair[0])
        res[f"{kind}_whole_s"].append(pair[1])
        log(f"  CLI {what}: first frame after {pair[0]:.2f} s, whole command {pair[1]:.2f} s")
    if persistent is not None:
        with tempfile.TemporaryDirectory(prefix="tvbench-cli-") as tmp:
            for i in range(repeats):
                add("warm", once(str(persistent / "ticache"), str(persistent / "grcache"),
                                 str(Path(tmp) / f"out{i}")), f"start on the persistent caches {i + 1}/{repeats}")
        res["cold"] = res["cold_whole"] = None
        res["warm"], res["warm_whole"] = stats(res["warm_s"]), stats(res["warm_whole_s"])
        res["caches"] = f"persistent ({persistent}): warm unless the kernels changed since the last run"
        return res
    with tempfile.TemporaryDirectory(prefix="tvbench-cli-") as tmp:
        for i in range(repeats):
            d = Path(tmp) / f"cold{i}"
            add("cold", once(str(d / "ti"), str(d / "gr"), str(d / "out")), f"cold start {i + 1}/{repeats}")
            res["cache_bytes"] = sum(f.stat().st_size for f in (d / "ti").rglob("*") if f.is_file())
        # the last cold run filled its caches: warm runs reuse them
        for i in range(repeats):
            add("warm", once(str(d / "ti"), str(d / "gr"), str(d / f"out{i}")), f"warm start {i + 1}/{repeats}")
    for k in ("cold", "warm", "cold_whole", "warm_whole"):
        res[k] = stats(res[f"{k}_s"])
    return res
