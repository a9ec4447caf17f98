"""Golden runs: short runs of every bundled scene, every integration scheme, float32 and
float64, lane widths 1 and the widest, saved to a folder and compared bit for bit
(``np.array_equal``) after a change that must not change the physics (a refactor, a new
layout, a compile-sharing scheme).

    python tools/golden.py save DIR [--quick] [--steps N]      # before the change
    python tools/golden.py compare DIR [--quick] [--steps N]   # after: exit 1 on any difference
    python tools/golden.py save DIR --quick --fps 32 --lanes widest   # a part: f32, 8 lanes

Each run is a batch of 3 vehicles (start spins 0, +2 and -1 rad/s relative to the scene's,
so the lanes differ) stepped ``--steps`` steps at the scheme's time step (the scene's own for
the paper's scheme; for the others the recommended one for the scene's spokes, docs/ACCURACY.md)
and recorded: the groups' x, v, L, R and the status. Simulators of one compiled kind (ground
expression, rim points, scheme, lanes) are reused through ``Simulator.reload``, which gives
the same bits as a fresh one. Every scene runs the paper's scheme at both precisions and lane
widths; every scheme runs on ``SCHEME_SCENES``. ``--quick``: float64, lanes 1, the scheme
scenes only. Goldens are machine-specific (LLVM may generate other code on another CPU):
save and compare on the same machine. Each precision runs in its own subprocess (Taichi's
default float is fixed by ``ti.init``).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

SCHEME_SCENES = ("cosine_wave", "braking", "step_steer", "rough_terrain")
SCHEMES = ("semi_implicit_euler", "split_euler", "implicit_spokes", "implicit_friction",
           "implicit_spokes_friction")
KEYS = ("x", "v", "L", "R", "status")


def _package():
    """(the bundled scenes' folder, ``recommended``) from this checkout's package, also from a
    checkout of before the layered layout (issue 18), so goldens taken there compare here."""
    try:
        from taichi_vehicle.config.integrators import recommended
        from taichi_vehicle.config.scene import SCENES_DIR
    except ImportError:
        from taichi_vehicle.integrators import recommended
        from taichi_vehicle.scene import SCENES_DIR
    return SCENES_DIR, recommended


def cases(quick: bool, fp: int, lanes_choice: str = "") -> list[tuple[str, str, int]]:
    """(scene, scheme, lanes) to run at precision ``fp``; ``lanes_choice``: "1", "widest" or
    "" (both; 1 only with ``quick``)."""
    scenes = sorted(p.stem for p in _package()[0].glob("*.toml"))
    widest = 8 if fp == 32 else 2
    lanes = {"1": (1,), "widest": (widest,)}.get(lanes_choice, (1,) if quick else (1, widest))
    out = []
    for L in lanes:
        if not quick:
            out += [(s, "semi_implicit_euler", L) for s in scenes]
        out += [(s, k, L) for s in SCHEME_SCENES for k in SCHEMES
                if quick or k != "semi_implicit_euler"]
    return out


def run_precision(fp: int, quick: bool, steps: int, lanes_choice: str = "") -> dict:
    """Every case at precision ``fp``: {case name: {key: array}} (in this process)."""
    import taichi_vehicle as tv
    recommended = _package()[1]

    tv.init(arch="cpu", fp=fp)
    sims, out = {}, {}
    for scene, scheme, L in cases(quick, fp, lanes_choice):
        sc = tv.load_scene(scene, {"run.precision": f"f{fp}"})
        over = {"run.integrator": scheme}
        if scheme != "semi_implicit_euler":
            over["run.dt"] = recommended(sc)["dt"]
        sc = sc.with_overrides(over)
        spin0 = sc["initial.wheel_spin"]
        if isinstance(spin0, tuple):
            per = {}
        else:
            per = {"initial.wheel_spin": float(spin0) + np.array([0.0, 2.0, -1.0])}
        key = (sc["ground.H"], sc["vehicle.rim_points"], scheme, L)
        sim = sims.get(key)
        try:
            if sim is None:
                raise tv.SceneError("new kind")
            sim.reload(per_vehicle=per, scene=sc)
        except tv.SceneError:
            sim = sims[key] = tv.Simulator(sc, n_vehicles=3, per_vehicle=per, lanes=L)
        sim.step(steps)
        st = sim.body_state()
        out[f"{scene}|{scheme}|f{fp}|L{L}"] = {k: np.asarray(st[k]) for k in KEYS}
    return out


def _child(args) -> int:
    res = run_precision(args.fp, args.quick, args.steps, args.lanes)
    flat = {f"{case}|{k}": v for case, d in res.items() for k, v in d.items()}
    np.savez(args.to, **flat)
    return 0


def collect(quick: bool, steps: int, fps=None, lanes: str = "") -> dict:
    """Every case at both precisions (float64 only with ``quick``; ``fps`` to choose), one
    subprocess each (its results pass through a temporary folder, never the goldens')."""
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for fp in (fps or ((64,) if quick else (64, 32))):
            out.update(_collect_one(fp, quick, steps, lanes, Path(tmp) / f"golden_f{fp}.npz"))
    return out


def _collect_one(fp: int, quick: bool, steps: int, lanes: str, f: Path) -> dict:
    cmd = [sys.executable, __file__, "_child", "--fp", str(fp), "--steps", str(steps), "--to", str(f),
           "--lanes", lanes]
    if quick:
        cmd.append("--quick")
    subprocess.run(cmd, check=True)
    with np.load(f) as z:
        return {k: z[k] for k in z.files}


def compare(saved: dict, now: dict) -> list[str]:
    """The differences between two collections: missing or extra runs, and arrays not
    bit-identical (with the largest difference)."""
    bad = [f"missing now: {k}" for k in sorted(set(saved) - set(now))]
    bad += [f"new (not in the goldens): {k}" for k in sorted(set(now) - set(saved))]
    for k in sorted(set(saved) & set(now)):
        a, b = saved[k], now[k]
        if a.shape != b.shape or a.dtype != b.dtype:
            bad.append(f"{k}: shape/dtype {a.shape} {a.dtype} -> {b.shape} {b.dtype}")
        elif not np.array_equal(a, b, equal_nan=True):
            d = np.nanmax(np.abs(a.astype(np.float64) - b.astype(np.float64)))
            bad.append(f"{k}: differs (max |diff| {d:.3g})")
    return bad


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("action", choices=("save", "compare", "_child"))
    ap.add_argument("dir", nargs="?", type=Path)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--fp", type=int, choices=(32, 64), default=64)
    ap.add_argument("--fps", default="", help="precisions to run, e.g. 32 (default: 64,32; 64 with --quick)")
    ap.add_argument("--lanes", default="", choices=("", "1", "widest"), help="lane widths (default: both)")
    ap.add_argument("--to", type=Path)
    args = ap.parse_args(argv)
    if args.action == "_child":
        return _child(args)
    if args.dir is None:
        ap.error("DIR is needed")
    args.dir.mkdir(parents=True, exist_ok=True)
    fps = tuple(int(f) for f in args.fps.split(",") if f) or None
    now = collect(args.quick, args.steps, fps, args.lanes)
    tag = "".join(["_quick" if args.quick else "", f"_f{args.fps.replace(',', '-')}" if fps else "",
                   f"_L{args.lanes}" if args.lanes else ""])
    name = args.dir / f"golden{tag}_{args.steps}.npz"
    if args.action == "save":
        np.savez(name, **now)
        (args.dir / "golden.json").write_text(json.dumps({"runs": len(now), "steps": args.steps,
                                                         "quick": args.quick}, indent=1))
        print(f"saved {len(now)} arrays to {name}")
        return 0
    if not name.exists():
        print(f"no goldens at {name}: run 'save' first (same --quick and --steps)", file=sys.stderr)
        return 2
    with np.load(name) as z:
        saved = {k: z[k] for k in z.files}
    bad = compare(saved, now)
    for line in bad:
        print(line)
    print(f"{len(saved)} arrays compared: {'all bit-identical' if not bad else f'{len(bad)} differ'}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
