"""Accuracy of the time integration: speed-curve and position errors against a reference, per
scene, time step, integrator and precision, with the reference's own spread, the physical
figures the tests check, divergence and cost; a work-precision diagram (docs/ACCURACY.md).

    python tools/accuracy.py [--quick] [--manoeuvres] [--integrators NAME ...] [--fps 64 32]
                             [--dts 1e-4 1e-3 ...] [--starts K] [--json FILE] [--plot FILE]

The reference is the default scheme (semi-implicit Euler, the paper's) at dt = 5e-5 s in
float64. Stick-slip friction makes single trajectories chaotic, so every run is a batch of K
starts, start 0 the scene as it is and the others moved by ``--perturb`` m (default 1e-6) in
a random direction (one Simulator, per-vehicle ``initial.position``); the reference runs 2K
starts, the first K paired with the candidates' and the other K giving its own spread. Each
precision runs in its own subprocess (Taichi's default float is fixed by ``ti.init``).

Errors of a candidate against the reference, per start k, averaged over the K starts:

* ``speed_error``: RMS over the recorded frames of |v_cand,k(t) - v_ref,k(t)| (speed of the
  body's centre of mass) over the mean reference speed, over the whole run;
* ``speed_error_window``: the same over the scene's *predictable window* [0, t_p): t_p is the
  first recorded frame at which one of the reference's perturbed starts differs in speed from
  its pair (below) by more than 1 % of the mean reference speed. Beyond t_p a 1e-6 m change of
  the start alone changes the curve, so no integrator can be asked to reproduce it there;
* ``position_error``: |x_cand,k(T) - x_ref,k(T)| over the reference's distance travelled
  (path length of the centre of mass over the recorded frames);
* ``reference_spread`` (``_window``, ``reference_position_spread``): the same measures between
  the reference's start K + k and its start k: what the 1e-6 m change of the start does;
* ``figures``: the physical figures the tests check (mean over the starts), with their relative
  errors against the reference's first K starts and the reference's standard deviation over
  its 2K starts.

A candidate is *within tolerance* on a scene when every vehicle stayed finite and its
speed_error_window is at most 2 % (on a scene whose predictable window is under 5 % of the
run, a parked car, the speed curve says nothing: every figure within 2 %, or within twice
the reference's own relative standard deviation over its starts where that is larger; the
parked car's creep, whose true value is 0 and whose reference value shrinks in proportion to
the reference's dt, only has to be no larger than the reference's, ``ONE_SIDED``);
``recommended`` is the largest dt (and its integrator) within tolerance on every scene run, in
float64, and at every smaller dt tested (``recommended_by_fp``: per precision;
``recommended_whole_run``: with the whole-run speed_error instead). Integrators
other than the default are passed as the scene override ``run.integrator=NAME``; one the scene
schema (or the Simulator) refuses is reported as not available.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_INTEGRATOR = "semi_implicit_euler"
REF_DT = 5e-5
REF_FP = 64
TOLERANCE = 0.02
WINDOW_LIMIT = 0.01      # the predictable window ends where reference starts differ by 1 % of the mean speed
MIN_WINDOW = 0.05        # a window shorter than this fraction of the run is no window: figures decide
# Figures whose true value is 0, where the reference's own value is an artefact of its step:
# the parked car's creep (5.3 mm in 5 s at the reference's dt = 5e-5, 2.6 mm at 2.5e-5, 1.0 mm at
# 1e-5: proportional to dt, docs/ACCURACY.md). A candidate is within tolerance when its figure is
# at most the reference's (plus the tolerance), holding at least as well; less is closer to 0.
ONE_SIDED = {"creep"}
PAPER = ["plain_ground", "downward_slope", "upward_slope", "cosine_wave"]
MANOEUVRES = ["braking", "circle", "step_steer", "park_on_slope"]
# every one divides the common frame interval of 0.02 s into a whole number of steps
DTS = [5e-5, 1e-4, 2e-4, 2.5e-4, 3.125e-4, 4e-4, 5e-4, 1e-3, 2e-3, 2.5e-3, 4e-3, 5e-3, 1e-2]
QUICK_DTS = [1e-4, 1e-3]
QUICK_DURATION = 1.5
QUICK_MANOEUVRE_DURATION = {"braking": 3.0, "circle": 3.0, "step_steer": 3.0, "park_on_slope": 2.0}
FRAME_INTERVAL = 0.02
RAW_KEYS = ("t", "body_com", "body_vel", "body_R", "body_omega")


# ------------------------------------------------------------------ worker (one precision)
def perturbed_starts(p0, n: int, eps: float, seed: int = 12345) -> np.ndarray:
    """(n, 3): start 0 is p0, start k > 0 is p0 moved by eps in a random direction."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d[0] = 0.0
    return np.asarray(p0, dtype=float)[None, :] + eps * d


def _overrides(dt, fp, integrator, duration, frame_interval):
    o = {"run.dt": float(dt), "run.frame_interval": float(frame_interval),
         "run.precision": f"f{fp}"}
    if duration is not None:
        o["run.duration"] = float(duration)
    if integrator != DEFAULT_INTEGRATOR:
        o["run.integrator"] = integrator
    return o


def _run_batch(tv, sim, scene, starts, repeats: int) -> dict:
    """Run the scene (reloading ``sim``) ``repeats`` times; records of the first run, the
    shortest physics time."""
    best, out = math.inf, None
    for _ in range(max(1, repeats)):
        sim.reload(per_vehicle={"initial.position": starts}, scene=scene)
        rec = sim.run()
        best = min(best, rec.physics_s)
        if out is None:
            a = rec.as_arrays()
            st = sim.body_state()
            out = {k: np.asarray(a[k], dtype=np.float64) for k in RAW_KEYS}
            out["status"] = np.asarray(st["status"]).astype(np.int64)
            out["max_penetration"] = np.asarray(st["max_penetration"], dtype=np.float64)
            out["diverged_step"] = np.asarray(st["diverged_step"]).astype(np.int64)
        if not np.all(out["status"] == 0):
            break                      # a diverged run's time means nothing: do not repeat
    out["physics_s"] = np.float64(best)
    out["n_steps"] = np.int64(scene.steps_per_frame * scene.n_frames)
    return out


def worker(cfg: dict) -> int:
    import taichi_vehicle as tv

    fp = int(cfg["fp"])
    tv.init(arch="cpu", fp=fp)
    out = Path(cfg["out"])
    K = int(cfg["starts"])
    index = []
    for name in cfg["scenes"]:
        duration = cfg["durations"].get(name)
        base = tv.load_scene(name, _overrides(REF_DT, fp, DEFAULT_INTEGRATOR, duration, cfg["frame_interval"]))
        starts = perturbed_starts(base["initial.position"], 2 * K, cfg["perturb"])
        jobs = []
        if fp == REF_FP:
            jobs.append(("reference", DEFAULT_INTEGRATOR, REF_DT, 2 * K))
        for integ in cfg["integrators"]:
            for dt in cfg["dts"]:
                jobs.append(("candidate", integ, dt, K))
        sims = {}
        for role, integ, dt, n in jobs:
            entry = {"scene": name, "role": role, "integrator": integ, "dt": dt, "fp": fp}
            try:
                scene = tv.load_scene(name, _overrides(dt, fp, integ, duration, cfg["frame_interval"]))
            except tv.SceneError as exc:
                entry.update(available=False, reason=str(exc))
                index.append(entry)
                continue
            try:
                key = (integ, n)
                if key not in sims:
                    t = time.perf_counter()
                    sims[key] = tv.Simulator(scene, n_vehicles=n, per_vehicle={"initial.position": starts[:n]})
                    sims[key].compile()
                    entry["compile_s"] = time.perf_counter() - t
                t = time.perf_counter()
                data = _run_batch(tv, sims[key], scene, starts[:n], cfg["repeats"] if role == "candidate" else 1)
            except (tv.SceneError, NotImplementedError, ValueError) as exc:
                entry.update(available=False, reason=f"{type(exc).__name__}: {exc}")
                index.append(entry)
                continue
            fname = f"{name}__{role}__{integ}__{dt:.6g}__f{fp}.npz"
            np.savez(out / fname, **data)
            entry.update(available=True, file=fname, wall_s=time.perf_counter() - t,
                         physics_s=float(data["physics_s"]), n_vehicles=n,
                         duration=float(scene["run.duration"]), steps=int(data["n_steps"]),
                         diverged=int((data["status"] != 0).sum()),
                         diverged_at_s=(float(data["diverged_step"][data["status"] != 0].min() * dt)
                                        if np.any(data["status"] != 0) else None))
            index.append(entry)
            print(f"  f{fp} {name:15s} {role:9s} {integ} dt={dt:.6g}: physics {data['physics_s']:.3f} s"
                  f"{'' if entry['diverged'] == 0 else ', %d of %d diverged' % (entry['diverged'], n)}",
                  file=sys.stderr, flush=True)
    (out / f"index_f{fp}.json").write_text(json.dumps(index, indent=1))
    return 0


# ------------------------------------------------------------------ metrics (parent)
def speed(d) -> np.ndarray:
    return np.linalg.norm(d["body_vel"], axis=-1)             # (F, B)


def curve_error(s_c: np.ndarray, s_r: np.ndarray) -> np.ndarray:
    """Per column: RMS over frames of |s_c - s_r| over the mean of s_r (NaN if s_c is)."""
    return np.sqrt(np.mean((s_c - s_r) ** 2, axis=0)) / np.mean(s_r, axis=0)


def path_length(com: np.ndarray) -> np.ndarray:
    return np.linalg.norm(np.diff(com, axis=0), axis=-1).sum(0)


def position_error(com_c: np.ndarray, com_r: np.ndarray) -> np.ndarray:
    return np.linalg.norm(com_c[-1] - com_r[-1], axis=-1) / path_length(com_r)


def _slope_dir(scene_values: dict) -> np.ndarray:
    th = math.radians(scene_values["angle"])
    return np.array([math.cos(th), 0.0, math.sin(th)])


def figures(name: str, d: dict, info: dict) -> dict:
    """Per-start physical figures (arrays of B values) of one run."""
    t, com, vel = d["t"], d["body_com"], d["body_vel"]
    T = t[-1]
    s = speed(d)
    out = {}
    if name == "plain_ground":
        sel = t > T - 1.0
        out["spin_up_speed"] = s[sel].mean(0)                 # mean speed over the last second
    elif name in ("downward_slope", "upward_slope"):
        v = vel @ _slope_dir(info["params"])
        sel = (t >= 0.2) & (t <= 1.2)
        out["acceleration"] = np.polyfit(t[sel], v[sel], 1)[0] if sel.sum() > 2 else np.full(s.shape[1], np.nan)
    elif name == "cosine_wave":
        out["turning_point_x"] = com[..., 0].max(0)
    elif name == "braking":
        i = int(np.searchsorted(t, info["brake_t"]))
        vx = vel[..., 0]
        dist = np.full(s.shape[1], np.nan)
        for b in range(s.shape[1]):
            stop = np.nonzero(vx[i:, b] <= 0.0)[0]
            if len(stop):
                dist[b] = com[i + stop[0], b, 0] - com[i, b, 0]
        out["stopping_distance"] = dist
    elif name == "circle":
        hl = info["half_length"]
        rear = com + np.einsum("fbij,j->fbi", d["body_R"], [-hl, 0.0, 0.0])
        sel = t > (2.0 if T > 3.0 else T / 2)
        rad = np.full(s.shape[1], np.nan)
        for b in range(s.shape[1]):
            P = rear[sel, b, :2]
            if np.all(np.isfinite(P)):
                A = np.c_[2 * P, np.ones(len(P))]
                cx, cy, c = np.linalg.lstsq(A, (P ** 2).sum(1), rcond=None)[0]
                rad[b] = math.sqrt(max(c + cx * cx + cy * cy, 0.0))
        out["rear_axle_radius"] = rad
    elif name == "step_steer":
        out["steady_yaw_rate"] = d["body_omega"][t > T - 1.0, :, 2].mean(0)
    elif name == "park_on_slope":
        i = int(np.searchsorted(t, min(1.0, T / 2)))
        out["creep"] = np.linalg.norm(com[-1] - com[i], axis=-1)
    return out


def _mean(x) -> float | None:
    x = np.asarray(x, dtype=float)
    return float(x.mean()) if x.size and np.all(np.isfinite(x)) else None


def _clean(x):
    """JSON-safe: non-finite floats to None, NumPy scalars to Python."""
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def scene_info(name: str, duration) -> dict:
    import taichi_vehicle as tv    # no Taichi import: load_scene is pure Python

    sc = tv.load_scene(name, {"run.duration": duration} if duration is not None else None)
    info = {"params": dict(sc.values["ground"]["params"]), "half_length": sc["vehicle.half_length"],
            "spring_damping": sc["vehicle.spring_damping"], "spring_stiffness": sc["vehicle.spring_stiffness"],
            "ground_damping": sc["ground.damping"],
            "duration": sc["run.duration"], "brake_t": 2.0}
    if name == "braking":
        b = sc["control.brake"]
        if isinstance(b, dict):                   # first knot where the brake comes on
            on = [t for t, v in zip(b["t"], b["value"]) if v > 0]
            info["brake_t"] = float(on[0]) if on else 2.0
    return info


def predictable_frames(sA: np.ndarray, sB: np.ndarray, limit: float) -> int:
    """Frames [0, n) before the first frame at which a reference start's speed differs from
    its pair's by more than ``limit`` times the mean reference speed: the horizon over which
    the reference is reproducible under the 1e-6 m change of the start. At least 2 frames;
    all of them if the starts never part."""
    dev = np.abs(sB - sA).max(1)
    over = np.nonzero(dev > limit * sA.mean())[0]
    return max(2, int(over[0]) if len(over) else len(sA))


def _rel(x, ref):
    return None if x is None or ref is None or ref == 0 else (x - ref) / abs(ref)


def figures_within(errors: dict, tol: dict) -> bool:
    """Every figure's relative error within its tolerance: |e| <= tol, or for a figure whose
    true value is 0 (``ONE_SIDED``: only the reference's own discretisation artefact makes it
    non-zero) e <= tol, no larger than the reference's."""
    return bool(errors) and all(e is not None and (e <= tol[k] if k in ONE_SIDED else abs(e) <= tol[k])
                                for k, e in errors.items())


def evaluate(index: list, raw: Path, K: int, scenes: list, durations: dict) -> tuple[list, dict]:
    """Rows of the results (one per scene and candidate) and, per scene, the reference's
    figures and predictable window."""
    load = lambda e: dict(np.load(raw / e["file"]))
    refs = {e["scene"]: e for e in index if e.get("role") == "reference" and e.get("available")}
    ref_info, results, cache = {}, [], {}
    A, B = slice(0, K), slice(K, 2 * K)
    for name in scenes:
        if name not in refs:
            raise SystemExit(f"accuracy: no reference run for {name}: {[e.get('reason') for e in index if e['scene'] == name][:1]}")
        info = scene_info(name, durations.get(name))
        R = load(refs[name])
        if not np.all(R["status"] == 0):
            raise SystemExit(f"accuracy: the reference diverged on {name}")
        sR = speed(R)
        nw = predictable_frames(sR[:, A], sR[:, B], WINDOW_LIMIT)
        f_all = figures(name, R, info)
        usable = R["t"][nw - 1] >= MIN_WINDOW * R["t"][-1]
        ref_info[name] = {
            "criterion": "speed_error_window" if usable else "figures",
            "figures": {k: {"mean": float(np.mean(v)), "sd": float(np.std(v, ddof=1)),
                            "mean_first_K": float(np.mean(v[A]))} for k, v in f_all.items()},
            "predictable_window_s": float(R["t"][nw - 1]),
            "duration_s": float(R["t"][-1]),
            "mean_speed": float(sR.mean()),
            "spread": float(curve_error(sR[:, B], sR[:, A]).mean()),
            "spread_window": float(curve_error(sR[:nw, B], sR[:nw, A]).mean()),
            "position_spread": float(position_error(R["body_com"][:, B], R["body_com"][:, A]).mean()),
            "spring_damping": info["spring_damping"], "spring_stiffness": info["spring_stiffness"],
            "ground_damping": info["ground_damping"],
            "physics_s": refs[name]["physics_s"]}
        cache[name] = (info, R, sR, nw, f_all)
    for e in index:
        if e.get("role") != "candidate" or e["scene"] not in cache:
            continue
        name = e["scene"]
        info, R, sR, nw, f_ref = cache[name]
        ri = ref_info[name]
        usable = ri["criterion"] == "speed_error_window"
        row = {"scene": name, "integrator": e["integrator"], "dt": e["dt"], "fp": e["fp"]}
        if not e.get("available"):
            row.update(available=False, status="not available", reason=e.get("reason", ""),
                       speed_error=None, speed_error_window=None, position_error=None, figures={},
                       reference_spread=ri["spread"], finite=None, wall_per_vehicle_second=None,
                       within_tolerance=False, within_2pct_whole_run=False)
            results.append(row)
            continue
        C = load(e)
        sC = speed(C)
        finite = bool(np.all(C["status"] == 0) and np.all(np.isfinite(sC)))
        figs = {k: _mean(v) for k, v in figures(name, C, info).items()} if finite else {}
        figs_ref = {k: float(np.mean(v[A])) for k, v in f_ref.items()}
        row.update(
            available=True, status="ok" if finite else "diverged",
            speed_error=_mean(curve_error(sC, sR[:, A])) if finite else None,
            speed_error_window=_mean(curve_error(sC[:nw], sR[:nw, A])) if finite and usable else None,
            position_error=_mean(position_error(C["body_com"], R["body_com"][:, A])) if finite else None,
            figures=figs,
            figure_errors={k: _rel(figs.get(k), v) for k, v in figs_ref.items()} if finite else {},
            figures_reference=figs_ref,
            reference_spread=ri["spread"],
            reference_spread_window=ri["spread_window"],
            reference_position_spread=ri["position_spread"],
            predictable_window_s=ri["predictable_window_s"],
            criterion=ri["criterion"],
            finite=finite,
            diverged_vehicles=int((C["status"] != 0).sum()),
            diverged_at_s=e.get("diverged_at_s"),
            max_penetration=float(np.nanmax(C["max_penetration"])) if finite else None,
            wall_per_vehicle_second=e["physics_s"] / (e["n_vehicles"] * e["duration"]),
            physics_s=e["physics_s"], steps=e["steps"], n_vehicles=e["n_vehicles"], duration=e["duration"])
        if usable:
            row["within_tolerance"] = bool(finite and row["speed_error_window"] <= TOLERANCE)
        else:                          # no predictable window (a parked car): its figures decide
            tol = {k: max(TOLERANCE, 2 * v["sd"] / abs(v["mean"]) if v["mean"] else TOLERANCE)
                   for k, v in ri["figures"].items()}
            row["figure_tolerance"] = tol
            fe = row["figure_errors"]
            row["within_tolerance"] = bool(finite and figures_within(fe, tol))
        row["within_2pct_whole_run"] = bool(finite and row["speed_error"] <= TOLERANCE)
        results.append(row)
    return results, ref_info


def recommend(results: list, scenes: list, key: str = "within_tolerance", fps: list | None = None):
    """The largest dt (and its integrator) such that its rows and those of every smaller dt
    tested with that integrator pass ``key`` on every scene in ``scenes`` at every precision
    in ``fps`` (default: every precision in ``results``), or None. A row that is not
    available never passes. Asking the smaller steps to pass too keeps a lucky pass of a
    chaotic scene at one large dt from being recommended."""
    fps = sorted({r["fp"] for r in results}) if fps is None else list(fps)
    best = None
    cost = {}
    for r in results:
        if r.get("wall_per_vehicle_second") is not None:
            cost.setdefault((r["integrator"], r["dt"]), []).append(r["wall_per_vehicle_second"])
    for integ in sorted({r["integrator"] for r in results}):
        for dt in sorted({r["dt"] for r in results if r["integrator"] == integ}):
            rows = {(r["scene"], r["fp"]): r for r in results
                    if (r["integrator"], r["dt"]) == (integ, dt) and r["scene"] in scenes and r["fp"] in fps}
            if not all((s, f) in rows and rows[s, f].get("available") and rows[s, f].get(key)
                       for s in scenes for f in fps):
                break
            c = float(np.mean(cost.get((integ, dt), [np.inf])))
            # the largest dt; of schemes reaching the same dt, the cheapest
            if best is None or dt > best["dt"] or (dt == best["dt"] and c < best["_cost"]):
                best = {"integrator": integ, "dt": dt, "_cost": c}
    if best is not None:
        best.pop("_cost")
    return best


# ------------------------------------------------------------------ plot
def _worst(results, scenes, g, key):
    """(dt, mean cost, worst error over scenes) of group g = (integrator, fp), where every
    scene ran and stayed finite."""
    pts = []
    for dt in sorted({r["dt"] for r in results if (r["integrator"], r["fp"]) == g}):
        rows = [r for r in results if (r["integrator"], r["fp"], r["dt"]) == (*g, dt)
                and r["scene"] in scenes and r.get("available")]
        errs = [r[key] for r in rows if r.get(key) is not None and r.get("criterion") != "figures"]
        if len(rows) == len(scenes) and all(r["finite"] for r in rows) and errs:
            pts.append((dt, float(np.mean([r["wall_per_vehicle_second"] for r in rows])), max(errs)))
    return pts


def plot(results: list, scenes: list, path: Path) -> None:
    """Work-precision diagram: per scene (and the worst scene), the speed-curve error in the
    predictable window (solid) and over the whole run (faint, dashed) against the wall time
    per simulated vehicle-second, one line per (integrator, precision), points labelled by dt."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    results = [r for r in results if r.get("available")]
    panels = scenes + ["worst scene"]
    ncol = 3
    nrow = -(-len(panels) // ncol)
    fig, axs = plt.subplots(nrow, ncol, figsize=(4.8 * ncol, 3.9 * nrow), dpi=110, squeeze=False)
    groups = sorted({(r["integrator"], r["fp"]) for r in results}, key=lambda g: (g[0], -g[1]))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    style = {g: dict(color=colors[i % len(colors)], marker="os^Dv<>"[i % 7]) for i, g in enumerate(groups)}
    for ax, panel in zip(axs.flat, panels):
        for gi, g in enumerate(groups):
            for key, faint in (("speed_error_window", False), ("speed_error", True)):
                if panel == "worst scene":
                    pts = _worst(results, scenes, g, key)
                else:
                    pts = [(r["dt"], r["wall_per_vehicle_second"], r[key]) for r in results
                           if (r["integrator"], r["fp"]) == g and r["scene"] == panel and r["finite"]]
                pts = sorted((p for p in pts if p[2] and p[2] > 0 and p[1] > 0), key=lambda p: p[0])
                if not pts:
                    continue
                kw = dict(style[g])
                if faint:
                    kw.update(alpha=0.35, ls="--", ms=2.5, lw=0.8)
                else:
                    kw.update(lw=1.3, ms=4, label=f"{g[0]}, f{g[1]}")
                ax.loglog([p[1] for p in pts], [p[2] for p in pts], **kw)
                if not faint:
                    for dt, x, y in pts:
                        ax.annotate(f"{dt:g}", (x, y), fontsize=5.5, xytext=(3, 2), textcoords="offset points",
                                    color=style[g]["color"])
            if panel != "worst scene":
                bad = [r["dt"] for r in results if (r["integrator"], r["fp"]) == g and r["scene"] == panel
                       and not r["finite"]]
                if bad:
                    ax.text(0.02, 0.03 + 0.07 * gi, f"{g[0]} f{g[1]}: diverges at dt >= {min(bad):g}",
                            transform=ax.transAxes, fontsize=6.5, color=style[g]["color"])
        ax.axhline(TOLERANCE, color="k", lw=0.8, ls="--")
        if panel != "worst scene":
            sp = [r["reference_spread"] for r in results if r["scene"] == panel]
            win = [r["predictable_window_s"] for r in results if r["scene"] == panel]
            crit = [r.get("criterion") for r in results if r["scene"] == panel]
            if sp:
                ax.axhline(sp[0], color="0.45", lw=0.8, ls=":")
                ax.set_title(f"{panel} (window 0-{win[0]:.2f} s)", fontsize=9)
            if crit and crit[0] == "figures":
                ax.set_title(f"{panel} (no predictable window: whole run only)", fontsize=9)
        else:
            ax.set_title("worst scene (max error over the scenes, mean cost;\nonly dt finite on every scene)",
                         fontsize=8.5)
        ax.set_xlabel("wall s per simulated vehicle-second", fontsize=8)
        ax.set_ylabel("speed-curve error (fraction)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3, which="both")
    for ax in list(axs.flat)[len(panels):]:
        ax.axis("off")
    h, lab = axs.flat[0].get_legend_handles_labels()
    if h:
        axs.flat[len(panels) - 1].legend(h, lab, loc="upper right", fontsize=7)
    fig.suptitle("work-precision: speed-curve error in the predictable window (solid) and over the whole "
                 "run (faint dashed) against cost; dashed black: 2 %, dotted grey: the reference's "
                 "whole-run spread; labels: dt (s)", fontsize=8.5)
    fig.tight_layout(rect=(0, 0, 1, 0.96))
    fig.savefig(path)
    plt.close(fig)


# ------------------------------------------------------------------ table
def _pct(x):
    return "-" if x is None else f"{100 * x:.2f} %"


def table(results: list, ref_info: dict) -> str:
    """Markdown tables, one per scene; runs of consecutive diverged time steps share a row."""
    lines = []
    for name in dict.fromkeys(r["scene"] for r in results):
        ri = ref_info.get(name, {})
        figs = ri.get("figures", {})
        ftxt = ", ".join(f"{k} {v['mean']:.4g} (sd {v['sd']:.2g} over the starts)" for k, v in figs.items())
        crit = ("" if ri.get("criterion") != "figures" else
                "; no predictable window (its speed is ~0): the figure decides, within max(2 %, 2 sd)")
        lines.append(f"\n**{name}** (reference: {ftxt}{crit}; predictable window 0-{ri.get('predictable_window_s', 0):.2f} s "
                     f"of {ri.get('duration_s', 0):.2f} s; reference spread {_pct(ri.get('spread'))} whole run, "
                     f"{_pct(ri.get('spread_window'))} in the window, {_pct(ri.get('position_spread'))} in position)\n")
        fname = next(iter(figs), None)
        lines.append(f"| integrator | fp | dt (s) | speed error, window | whole run | position error | "
                     f"{fname or 'figure'} (error) | finite | wall s / vehicle-s |")
        lines.append("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
        rows = [r for r in results if r["scene"] == name]
        i = 0
        while i < len(rows):
            r = rows[i]
            head = f"| {r['integrator']} | f{r['fp']} | {r['dt']:g} |"
            if not r.get("available"):
                lines.append(head + " not available | | | | | |")
            elif not r["finite"]:
                j = i
                while (j + 1 < len(rows) and rows[j + 1].get("available") and not rows[j + 1]["finite"]
                       and (rows[j + 1]["integrator"], rows[j + 1]["fp"]) == (r["integrator"], r["fp"])):
                    j += 1
                ats = [x.get("diverged_at_s") for x in rows[i:j + 1] if x.get("diverged_at_s") is not None]
                span = f"{r['dt']:g}" if j == i else f"{r['dt']:g} - {rows[j]['dt']:g}"
                every = all(x["diverged_vehicles"] == x["n_vehicles"] for x in rows[i:j + 1])
                lines.append(f"| {r['integrator']} | f{r['fp']} | {span} | - | - | - | - | no ("
                             + ("every start" if every else "some starts")
                             + (f", by {max(ats):.3g} s" if ats else "") + ") | - |")
                i = j
            else:
                fig = r["figures"].get(fname) if fname else None
                fe = r["figure_errors"].get(fname) if fname else None
                ftext = "-" if fig is None else f"{fig:.4g} ({'-' if fe is None else f'{100 * fe:+.1f} %'})"
                lines.append(head + f" {_pct(r['speed_error_window'])} | {_pct(r['speed_error'])} | "
                             f"{_pct(r['position_error'])} | {ftext} | yes | {r['wall_per_vehicle_second']:.3g} |")
            i += 1
    return "\n".join(lines)


# ------------------------------------------------------------------ main
def _floats(items):
    out = []
    for it in items or []:
        out += [float(x) for x in str(it).split(",") if x.strip()]
    return out


def _names(items):
    out = []
    for it in items or []:
        out += [x.strip() for x in str(it).split(",") if x.strip()]
    return out


def _without_raw(args):
    out, skip = [], False
    for x in args:
        if skip:
            skip = False
        elif x == "--raw":
            skip = True
        elif not x.startswith("--raw="):
            out.append(x)
    return out


def parse(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true",
                    help=f"dt {QUICK_DTS}, scenes cut to {QUICK_DURATION} s, 2 starts, no timing repeat")
    ap.add_argument("--manoeuvres", action="store_true", help="also " + ", ".join(MANOEUVRES))
    ap.add_argument("--scenes", nargs="+", help="these scenes instead (names, or comma-separated)")
    ap.add_argument("--integrators", nargs="+", default=[DEFAULT_INTEGRATOR],
                    help=f"integrators to test (default {DEFAULT_INTEGRATOR}); others are passed "
                         "as run.integrator=NAME")
    ap.add_argument("--fps", nargs="+", default=None, help="precisions, 64 and/or 32 (default both)")
    ap.add_argument("--dts", nargs="+", default=None, help="time steps (s); each must divide the frame interval")
    ap.add_argument("--starts", type=int, default=None, help="perturbed starts per run (default 4, quick 2)")
    ap.add_argument("--perturb", type=float, default=1e-6, help="size of the start perturbation (m)")
    ap.add_argument("--duration", type=float, default=None, help="cut every scene to this many seconds")
    ap.add_argument("--frame-interval", type=float, default=FRAME_INTERVAL)
    ap.add_argument("--repeats", type=int, default=None,
                    help="runs per candidate for the timing (shortest kept; default 3, quick 1)")
    ap.add_argument("--json", help="write the results here")
    ap.add_argument("--plot", help="write the work-precision diagram here")
    ap.add_argument("--raw", help="keep the worker's raw arrays in this folder")
    ap.add_argument("--table", metavar="JSON", help="only print the Markdown tables of an earlier --json file")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    return ap.parse_args(argv)


def main(argv=None) -> int:
    a = parse(argv)
    if a.worker:
        return worker(json.loads(Path(a.worker).read_text()))
    if a.table:
        d = json.loads(Path(a.table).read_text())
        print(table(d["results"], d["reference"]["scenes"]))
        return 0
    t_start = time.perf_counter()
    scenes = _names(a.scenes) or (PAPER + (MANOEUVRES if a.manoeuvres else []))
    integrators = _names(a.integrators)
    fps = [int(str(f).lstrip("f")) for f in _names(a.fps)] if a.fps else [64, 32]
    if any(f not in (32, 64) for f in fps):
        raise SystemExit("accuracy: --fps takes 32 and/or 64")
    dts = _floats(a.dts) or (QUICK_DTS if a.quick else DTS)
    for dt in dts:
        n = a.frame_interval / dt
        if abs(n - round(n)) > 1e-9 * n:
            raise SystemExit(f"accuracy: dt = {dt:g} does not divide the frame interval {a.frame_interval:g}")
    K = a.starts or (2 if a.quick else 4)
    repeats = a.repeats or (1 if a.quick else 3)
    durations = {}
    for name in scenes:
        if a.duration is not None:
            durations[name] = a.duration
        elif a.quick:
            durations[name] = QUICK_MANOEUVRE_DURATION.get(name, QUICK_DURATION)
    from taichi_vehicle.sim.runtime import cpu_model
    machine = {"cpu_model": cpu_model(), "cores": os.cpu_count(),
               "load_average_at_start": [round(x, 2) for x in os.getloadavg()]}
    print(f"accuracy: CPU {machine['cpu_model']}, {machine['cores']} cores; scenes {', '.join(scenes)}; "
          f"{K} starts; dt {', '.join(f'{d:g}' for d in dts)}; f{' f'.join(map(str, fps))}", file=sys.stderr)

    tmp = tempfile.TemporaryDirectory(prefix="tv_accuracy_")
    raw = Path(a.raw) if a.raw else Path(tmp.name)
    raw.mkdir(parents=True, exist_ok=True)
    index = []
    for fp in sorted(set(fps) | {REF_FP}, reverse=True):      # float64 first: it runs the reference
        cfg = {"fp": fp, "out": str(raw), "scenes": scenes, "durations": durations, "starts": K,
               "perturb": a.perturb, "frame_interval": a.frame_interval, "repeats": repeats,
               "integrators": integrators if fp in fps else [], "dts": dts}
        cfg_path = raw / f"config_f{fp}.json"
        cfg_path.write_text(json.dumps(cfg))
        r = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--worker", str(cfg_path)], cwd=ROOT)
        if r.returncode != 0:
            raise SystemExit(f"accuracy: the f{fp} worker failed (exit {r.returncode})")
        index += json.loads((raw / f"index_f{fp}.json").read_text())
    results, ref_info = evaluate(index, raw, K, scenes, durations)
    available = [r for r in results if r.get("available")]
    # undamped: no dashpot in the spokes nor in the contact (plain_ground, cosine_wave)
    undamped = [s for s in scenes if ref_info[s]["spring_damping"] == 0 and ref_info[s]["ground_damping"] == 0]
    damped = [s for s in scenes if s not in undamped]
    paper = [s for s in scenes if s in PAPER]
    machine["load_average_at_end"] = [round(x, 2) for x in os.getloadavg()]
    per_scene = {}
    for s in scenes:
        per_scene[s] = {}
        for f in fps:
            d = {k: (recommend(available, [s], key=k, fps=[f]) or {}).get("dt")
                 for k in ("within_tolerance", "within_2pct_whole_run", "finite")}
            bad = sorted(r["dt"] for r in available if r["scene"] == s and r["fp"] == f and not r["finite"])
            d["first_diverged_dt"] = bad[0] if bad else None
            per_scene[s][f"f{f}"] = d
    out = {
        "machine": machine,
        "reference": {"integrator": DEFAULT_INTEGRATOR, "dt": REF_DT, "fp": REF_FP, "starts": 2 * K,
                      "perturbation_m": a.perturb, "scenes": ref_info},
        "settings": {"scenes": scenes, "integrators": integrators, "fps": fps, "dts": dts, "starts": K,
                     "durations": {s: durations.get(s) for s in scenes}, "frame_interval": a.frame_interval,
                     "timing_repeats": repeats, "quick": bool(a.quick), "tolerance": TOLERANCE,
                     "window_limit": WINDOW_LIMIT,
                     "min_window": MIN_WINDOW,
                     "rule": "largest dt (and its integrator) such that at it and at every smaller dt tested, "
                             "in float64, every scene stayed finite with speed_error_window <= 0.02 (a "
                             "scene whose predictable window is under 5 % of its run: every figure "
                             "within max(2 %, twice the reference's relative sd over its starts) of the "
                             "reference's); recommended_by_fp: the same per precision"},
        "results": results,
        "recommended": recommend(available, scenes, fps=[REF_FP] if REF_FP in fps else None),
        "recommended_paper_scenes": recommend(available, paper, fps=[REF_FP] if REF_FP in fps else None)
        if paper else None,
        "recommended_by_fp": {f"f{f}": recommend(available, scenes, fps=[f]) for f in fps},
        "recommended_undamped": recommend(available, undamped, fps=[REF_FP] if REF_FP in fps else None)
        if undamped else None,
        "recommended_damped": recommend(available, damped, fps=[REF_FP] if REF_FP in fps else None)
        if damped else None,
        "recommended_by_class": None,
        "recommended_whole_run": recommend(available, scenes, key="within_2pct_whole_run",
                                           fps=[REF_FP] if REF_FP in fps else None),
        "largest_dt_per_scene": per_scene,
        "damped_scenes": damped,
        "undamped_scenes": undamped,
        "command": "python tools/accuracy.py " + " ".join(_without_raw(argv if argv is not None else sys.argv[1:])),
        "wall_s": None,
    }
    # what --fast uses (taichi_vehicle.config.integrators.RECOMMENDED): the class of the scene's spokes
    out["recommended_by_class"] = {"undamped": out["recommended_undamped"], "damped": out["recommended_damped"]}
    out["wall_s"] = time.perf_counter() - t_start
    print(table(results, ref_info))
    print(f"\nrecommended: {out['recommended']} (by precision {out['recommended_by_fp']}; undamped scenes "
          f"only {out['recommended_undamped']}; whole-run error {out['recommended_whole_run']})")
    for s, per in out["largest_dt_per_scene"].items():
        print(f"largest dt on {s}: " + "; ".join(
            f"{f}: " + ", ".join(f"{k} {v:g}" if v else f"{k} none" for k, v in d.items()) for f, d in per.items()))
    print(f"wall time {out['wall_s']:.1f} s")
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(_clean(out), indent=1, allow_nan=False) + "\n")
    if a.plot:
        Path(a.plot).parent.mkdir(parents=True, exist_ok=True)
        plot(available, scenes, Path(a.plot))
    tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
