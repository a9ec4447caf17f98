"""Run the manoeuvre scenes and print their checks against textbook figures.

    python tools/manoeuvres.py [--out docs/img] [--runs runs] [--only braking,truck_braking,...]

braking: stopping distance against v^2 / (2 mu g); truck_braking: the same for the three-axle
truck (docs/VEHICLES.md); circle: the rear axle's path radius against L / tan(delta), also at
higher speeds (motor limit 2 and 4 rad/s); trike_circle: the same for the trike;
step_steer: yaw rate against time; park_on_slope: creep in 5 s; trailer_circle: the car with
a trailer on a circle, the trailer axle's radius against sqrt(R_h^2 - L_t^2);
trailer_lane_change: the trailer's yaw against the car's (peak ratio, overshoot past the final
heading); step_climb: the sweep of step height x vehicle (car4, rover6), climbed or not, as a
phase diagram. Writes each scene's run folder (speed.png, path.png) and docs/img/circle_path.png,
docs/img/step_steer_yaw.png, docs/img/trailer_lane_change_yaw.png, docs/img/step_climb_phase.png.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def run(name: str, runs: Path, *sets: str, tag: str = "") -> dict:
    out = runs / (name + tag)
    t = time.perf_counter()
    args = [sys.executable, "-m", "taichi_vehicle", "run", name, "--out", str(out), "--quiet"]
    for s in sets:
        args += ["--set", s]
    r = subprocess.run(args, capture_output=True, text=True, cwd=ROOT)
    if r.returncode != 0:
        raise SystemExit(r.stderr)
    d = dict(np.load(out / "trajectory.npz"))
    d["_wall"] = time.perf_counter() - t
    d["_out"] = out
    d["_summary"] = json.loads((out / "summary.json").read_text())
    return d


def circle_radius(P: np.ndarray) -> float:
    A = np.c_[2 * P, np.ones(len(P))]
    cx, cy, c = np.linalg.lstsq(A, (P ** 2).sum(1), rcond=None)[0]
    return float(np.sqrt(c + cx * cx + cy * cy))


def braking(name: str, runs: Path) -> dict:
    """The stopping distance of a scene that brakes at t = 2 s, against v^2 / (2 mu g)."""
    d = run(name, runs)
    t, x, vx = d["t"], d["body_com"][:, 0, 0], d["body_vel"][:, 0, 0]
    i = int(np.searchsorted(t, 2.0))
    j = i + int(np.argmax(vx[i:] <= 0.0))
    sc = d["_summary"]["scene"]
    theory = vx[i] ** 2 / (2 * sc["ground"]["friction"] * sc["vehicle"]["gravity"])
    print(f"{name}: from {vx[i]:.3f} m/s stops in {x[j] - x[i]:.4f} m; v^2/(2 mu g) = {theory:.4f} m "
          f"(ratio {(x[j] - x[i]) / theory:.4f}); {d['_wall']:.1f} s")
    return {"v0": float(vx[i]), "distance": float(x[j] - x[i]), "theory": float(theory),
            "ratio": float((x[j] - x[i]) / theory)}


def trike_circle(runs: Path) -> dict:
    """The trike's rear axle centre on its circle, against L / tan(delta)."""
    import taichi_vehicle as tv
    from taichi_vehicle.model.build import build_batch
    d = run("trike_circle", runs)
    sc = tv.load_scene("trike_circle")
    kp = build_batch(sc, 1).kingpin[0]              # wheel centres from the body's COM
    rear = d["body_com"][:, 0] + np.einsum("fij,j->fi", d["body_R"][:, 0], kp[1:].mean(axis=0))
    r = circle_radius(rear[d["t"] > 2.0, :2])
    L = float(kp[0, 0] - kp[1:, 0].mean())
    theory = L / np.tan(np.radians(sc["vehicle.max_steer_angle"]))
    print(f"trike_circle: rear-axle radius {r:.4f} m, L/tan(delta) = {theory:.4f} m (ratio {r / theory:.4f}); "
          f"{d['_wall']:.1f} s")
    return {"radius": r, "theory": float(theory), "ratio": r / theory}


def trailer_circle(runs: Path) -> dict:
    """The trailer axle's steady circle against sqrt(R_h^2 - L_t^2) (after 15 s)."""
    import taichi_vehicle as tv
    from taichi_vehicle.model.build import build_batch
    d = run("trailer_circle", runs)
    b = build_batch(tv.load_scene("trailer_circle"), 1)
    hitch = d["body_com"][:, 0] + np.einsum("fij,j->fi", d["body_R"][:, 0], b.joint_anchor[0, 0, 0])
    axle_local = b.kingpin[0, 4:].mean(axis=0)            # the trailer's wheel centres from its COM
    axle = d["link_com"][:, 0, 0] + np.einsum("fij,j->fi", d["link_R"][:, 0, 0], axle_local)
    steady = d["t"] > 15.0
    r_h, r_t = circle_radius(hitch[steady, :2]), circle_radius(axle[steady, :2])
    L_t = float(np.linalg.norm(b.joint_anchor[0, 0, 1] - axle_local))
    theory = float(np.sqrt(r_h ** 2 - L_t ** 2))
    print(f"trailer_circle: hitch radius {r_h:.4f} m, trailer axle {r_t:.4f} m, sqrt(R_h^2 - L_t^2) = "
          f"{theory:.4f} m (L_t = {L_t:.2f} m; ratio {r_t / theory:.4f}); {d['_wall']:.1f} s")
    return {"hitch_radius": r_h, "trailer_radius": r_t, "theory": theory, "ratio": r_t / theory}


def _yaw(R: np.ndarray) -> np.ndarray:
    return np.degrees(np.unwrap(np.arctan2(R[..., 1, 0], R[..., 0, 0])))


def trailer_lane_change(runs: Path, img: Path) -> dict:
    """The car's and the trailer's yaw through a lane change: their peaks, the trailer's peak
    over the car's (yaw amplification) and its delay; the hitch angle (trailer yaw - car yaw):
    its peak, its overshoot (its largest swing the other way after the peak, as a fraction of
    the peak) and the largest sway left in the last 10 s."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    d = run("trailer_lane_change", runs)
    t, car, trailer = d["t"], _yaw(d["body_R"][:, 0]), _yaw(d["link_R"][:, 0, 0])
    hitch = trailer - car
    ic, it, ih = int(np.argmax(np.abs(car))), int(np.argmax(np.abs(trailer))), int(np.argmax(np.abs(hitch)))
    over = float(max(0.0, (-np.sign(hitch[ih]) * hitch[ih:]).max()))
    res = {"car_peak_deg": float(car[ic]), "trailer_peak_deg": float(trailer[it]),
           "amplification": float(abs(trailer[it] / car[ic])), "delay_s": float(t[it] - t[ic]),
           "hitch_peak_deg": float(hitch[ih]), "hitch_overshoot_deg": over,
           "overshoot_fraction": over / float(abs(hitch[ih])),
           "sway_last_10s_deg": float(np.abs(hitch[t > t[-1] - 10.0]).max()),
           "speed": float(np.linalg.norm(d["body_vel"][t > 5.0, 0], axis=-1).mean())}
    print(f"trailer lane change at {res['speed']:.2f} m/s: car yaw peak {car[ic]:.2f} deg, trailer {trailer[it]:.2f} "
          f"deg ({res['amplification']:.2f} of the car's, {res['delay_s']:.2f} s later); hitch angle peak "
          f"{hitch[ih]:.2f} deg, overshoot {over:.2f} deg the other way ({res['overshoot_fraction']:.0%} of the "
          f"peak), sway in the last 10 s up to {res['sway_last_10s_deg']:.2f} deg; {d['_wall']:.1f} s")
    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    ax.plot(t, car, lw=1, label="car yaw")
    ax.plot(t, trailer, lw=1, label="trailer yaw")
    ax.plot(t, hitch, lw=1, ls="--", label="hitch angle (trailer - car)")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("degrees")
    ax.set_title(f"trailer_lane_change at {res['speed']:.1f} m/s")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(img / "trailer_lane_change_yaw.png")
    plt.close(fig)
    return res


def step_climb(runs: Path, img: Path) -> dict:
    """The sweep of step height x vehicle: the highest step each vehicle climbed."""
    import csv
    import shutil
    out = runs / "step_climb"
    t = time.perf_counter()
    args = [sys.executable, "-m", "taichi_vehicle", "sweep", "step_climb", "--vary", "ground.params.h=0.05:0.6:12",
            "--vary", "vehicle.file=car4,rover6", "--cross-x", "4.0", "--metric", "crossed", "--out", str(out),
            "--quiet"]
    r = subprocess.run(args, capture_output=True, text=True, cwd=ROOT)
    if r.returncode != 0:
        raise SystemExit(r.stderr)
    rows = list(csv.DictReader((out / "results.csv").open()))
    best = {}
    for row in rows:
        v, h, ok = Path(row["vehicle.file"]).stem, float(row["ground.params.h"]), row["crossed"] in ("1", "True")
        best.setdefault(v, 0.0)
        if ok:
            best[v] = max(best[v], h)
    shutil.copy(out / "phase.png", img / "step_climb_phase.png")
    print("step_climb: highest step climbed (of 0.05 to 0.6 m in 0.05 m, wheels of radius 0.5 m): "
          + ", ".join(f"{v} {h:.2f} m" for v, h in sorted(best.items())) + f"; {time.perf_counter() - t:.1f} s")
    return best


ALL = ("braking", "truck_braking", "circle", "trike_circle", "step_steer", "park_on_slope", "trailer_circle",
       "trailer_lane_change", "step_climb")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(ROOT / "docs" / "img"))
    ap.add_argument("--runs", default=str(ROOT / "runs"))
    ap.add_argument("--only", default=",".join(ALL), help="comma-separated: " + ", ".join(ALL))
    a = ap.parse_args(argv)
    only = a.only.split(",")
    bad = [k for k in only if k not in ALL]
    if bad:
        ap.error(f"--only {bad[0]!r}: one of {', '.join(ALL)}")
    runs, img = Path(a.runs), Path(a.out)
    img.mkdir(parents=True, exist_ok=True)
    from taichi_vehicle.sim.runtime import cpu_model
    print(f"CPU: {cpu_model()}")
    res = {}
    for name in ("braking", "truck_braking"):
        if name in only:
            res[name] = braking(name, runs)
    if "trike_circle" in only:
        res["trike_circle"] = trike_circle(runs)
    if "circle" in only:
        res["circle"] = circles(runs, img)
    if "step_steer" in only:
        res["step_steer"] = step_steer(runs, img)
    if "park_on_slope" in only:
        res["park_on_slope"] = park_on_slope(runs)
    if "trailer_circle" in only:
        res["trailer_circle"] = trailer_circle(runs)
    if "trailer_lane_change" in only:
        res["trailer_lane_change"] = trailer_lane_change(runs, img)
    if "step_climb" in only:
        res["step_climb"] = step_climb(runs, img)
    print(json.dumps(res))
    return 0


def circles(runs: Path, img: Path) -> list:
    out = []
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 6), dpi=110)
    for ws in (1.0, 2.0, 4.0):
        d = run("circle", runs, f"vehicle.max_wheel_speed={ws}", "run.duration=12",
                f"vehicle.max_drive_torque={0.5 if ws <= 1 else 2.0}", tag=f"_{ws:g}")
        sc = d["_summary"]["scene"]
        hl = sc["vehicle"]["half_length"]
        rear = d["body_com"][:, 0] + np.einsum("fij,j->fi", d["body_R"][:, 0], [-hl, 0.0, 0.0])
        sel = d["t"] > 2.0
        r = circle_radius(rear[sel, :2])
        theory = 2 * hl / np.tan(np.radians(sc["vehicle"]["max_steer_angle"]))
        speed = float(np.linalg.norm(d["body_vel"][sel, 0], axis=-1).mean())
        out.append({"max_wheel_speed": ws, "speed": speed, "radius": r, "theory": float(theory),
                              "ratio": r / theory})
        print(f"circle at {speed:.2f} m/s: rear-axle radius {r:.3f} m, L/tan(delta) = {theory:.3f} m "
              f"(ratio {r / theory:.3f}); {d['_wall']:.1f} s")
        ax.plot(rear[:, 0], rear[:, 1], lw=1, label=f"{speed:.2f} m/s: R = {r:.2f} m")
    th = np.linspace(0, 2 * np.pi, 200)
    x0, y0 = rear[0, 0], rear[0, 1]                  # the same start for every run
    ax.plot(x0 + theory * np.sin(th), y0 + theory * (1 - np.cos(th)), "k:", lw=1,
            label=f"L/tan(delta) = {theory:.2f} m")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title("circle: rear axle path, 30 deg Ackermann steer")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(img / "circle_path.png")
    plt.close(fig)
    return out


def step_steer(runs: Path, img: Path) -> dict:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    d = run("step_steer", runs)
    t, yaw_rate = d["t"], d["body_omega"][:, 0, 2]
    speed = np.linalg.norm(d["body_vel"][:, 0], axis=-1)
    late = t > 4.0
    res = {"steady_yaw_rate": float(yaw_rate[late].mean()), "speed": float(speed[late].mean())}
    k = int(np.argmax(yaw_rate > 0.9 * yaw_rate[late].mean()))
    print(f"step steer: steady yaw rate {yaw_rate[late].mean():.3f} rad/s at {speed[late].mean():.2f} m/s, "
          f"90 % reached {t[k] - 2.0:.2f} s after the step; {d['_wall']:.1f} s")
    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    ax.plot(t, yaw_rate, lw=1)
    ax.axvline(2.0, color="k", lw=0.8, ls=":")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("yaw rate (rad/s)")
    ax.set_title("step steer: 15 deg at t = 2 s (300 deg/s)")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(img / "step_steer_yaw.png")
    plt.close(fig)
    return res


def park_on_slope(runs: Path) -> dict:
    d = run("park_on_slope", runs)
    t, com = d["t"], d["body_com"][:, 0]
    i = int(np.searchsorted(t, 1.0))
    creep = float(np.linalg.norm(com[-1] - com[i]))
    print(f"park on slope: creep {creep * 1000:.2f} mm in 5 s; {d['_wall']:.1f} s")
    return {"creep_5s_m": creep}


if __name__ == "__main__":
    sys.exit(main())
