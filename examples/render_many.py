"""Render a sweep: many vehicles of one batch, each in its own lane, coloured by a parameter.

    python examples/render_many.py [--scene cosine_wave] [--vehicles 16] [--spin 4 24]
        [--steer LO HI] [--throttle T] [--out runs/sweep_render] [--size 1280x720] [--camera follow] [--every 1] [--backend auto]
        [--video mp4|gif|none] [--frames png|none] [--duration S]

Builds ``tv.Simulator(scene, n_vehicles=N, per_vehicle={"initial.wheel_spin": linspace,
"initial.position": lanes})`` (the lanes are 3 m apart in y; the bundled grounds other than
the cone do not depend on y, so the lanes do not change the physics), runs it recording every
point, then renders every vehicle with the spin as colour into OUT/frames and OUT/movie.mp4.
With ``--steer LO HI`` the vehicles drive instead (``--throttle``, default 1), each with its
own constant steering command from LO to HI, coloured by it: many cars driving.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import taichi_vehicle as tv  # noqa: E402
from taichi_vehicle.render import FrameRenderer, Options, Topology, parse_size  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scene", default="cosine_wave")
    p.add_argument("--vehicles", type=int, default=16)
    p.add_argument("--spin", type=float, nargs=2, default=(4.0, 24.0), metavar=("LO", "HI"),
                   help="initial wheel spin of the first and last vehicle, rad/s")
    p.add_argument("--steer", type=float, nargs=2, default=None, metavar=("LO", "HI"),
                   help="drive with constant steering commands from LO to HI (in [-1, 1]) instead")
    p.add_argument("--throttle", type=float, default=1.0, help="throttle with --steer")
    p.add_argument("--lane", type=float, default=3.0, help="distance between lanes in y, m")
    p.add_argument("--out", default=str(ROOT / "runs" / "sweep_render"))
    p.add_argument("--size", default="1280x720")
    p.add_argument("--camera", default="follow", choices=("follow", "fixed", "top"))
    p.add_argument("--every", type=int, default=1)
    p.add_argument("--video", default="mp4", choices=("mp4", "gif", "none"))
    p.add_argument("--frames", default="png", choices=("png", "none"), help="PNG frames, or only the video")
    p.add_argument("--backend", default="auto", choices=("auto", "ggui", "mpl"))
    p.add_argument("--duration", type=float, default=None, help="override run.duration, s")
    a = p.parse_args(argv)

    tv.init(arch="cpu", fp=32)
    over = {"run.precision": "f32"}
    if a.duration is not None:
        over["run.duration"] = a.duration
    scene = tv.load_scene(a.scene, over)
    n = a.vehicles
    spin = np.linspace(a.spin[0], a.spin[1], n)
    pos = np.tile(np.asarray(scene["initial.position"], dtype=float), (n, 1))
    pos[:, 1] += a.lane * (np.arange(n) - (n - 1) / 2)
    per = {"initial.wheel_spin": spin, "initial.position": pos}
    color, label = spin, "wheel spin (rad/s)"
    if a.steer is not None:
        color = np.linspace(a.steer[0], a.steer[1], n)
        per = {"initial.position": pos, "control.steer": color,
               "control.throttle": np.full(n, a.throttle)}
        label = "steer command"
    sim = tv.Simulator(scene, n_vehicles=n, per_vehicle=per)
    t0 = time.perf_counter()
    rec = sim.run(points=True)
    arr = rec.as_arrays()
    print(f"physics: {n} vehicles, {rec.n_frames} frames in {time.perf_counter() - t0:.2f} s")
    pts = arr["points"].astype(float)
    pts[~np.isfinite(arr["body_com"]).all(-1)] = np.nan
    flat = pts.reshape(-1, 3)
    flat = flat[np.isfinite(flat).all(1)]
    opts = Options(size=parse_size(a.size), camera=a.camera, every=a.every,
                   video=None if a.video == "none" else a.video, backend=a.backend, frames=a.frames == "png")
    fr = FrameRenderer(a.out, scene.to_dict(), Topology.of_batch(sim.batch),
                       sim.batch.ground_params, np.arange(n), pts[0], rec.dt_frame, opts,
                       region=(flat.min(0), flat.max(0)), color_values=color,
                       color_label=label, label=a.scene)
    try:
        for f in range(0, rec.n_frames, opts.every):
            fr.frame(pts[f], float(arr["t"][f]))
    except BaseException:
        fr.close()
        raise
    fr.finish()
    return 0


if __name__ == "__main__":
    sys.exit(main())
