"""Run every bundled scene once (float64, as in the paper) and draw the speed plots of the four
paper experiments into docs/img/; print each scene's wall time.

    python tools/experiments.py [--out docs/img]
"""

import argparse
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
PAPER = ["plain_ground", "downward_slope", "upward_slope", "cosine_wave"]
EXTRA = ["cone", "parabola"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default=str(ROOT / "docs" / "img"))
    ap.add_argument("--runs", default="/tmp/tv_experiments")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    from taichi_vehicle.analysis.plots import speed_plot
    for name in PAPER + EXTRA:
        run_dir = Path(args.runs) / name
        t = time.perf_counter()
        r = subprocess.run([sys.executable, "-m", "taichi_vehicle", "run", name, "--out", str(run_dir),
                            "--quiet"], capture_output=True, text=True, cwd=ROOT)
        wall = time.perf_counter() - t
        if r.returncode != 0:
            print(r.stderr, file=sys.stderr)
            return 1
        print(f"{name}: {wall:.1f} s wall for the whole command; {r.stdout.strip()}")
        if name in PAPER:
            d = np.load(run_dir / "trajectory.npz")
            speed = np.linalg.norm(d["body_vel"], axis=-1)
            speed_plot(out / f"speed_{name}.png", speed, d["t"], title=f"{name} (this project)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
