"""The set-up time of a ``gymnasium.vector.SyncVectorEnv`` of N single ``VehicleEnv`` s (every
sub-env a Simulator; they share one compiled kernel, taichi_vehicle/sim/pool.py), and of its
reset and first steps.

    python tools/sync_env_setup.py [--envs 8] [--task HoldSpeed] [--steps 20]
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--envs", type=int, default=8)
    ap.add_argument("--task", default="HoldSpeed")
    ap.add_argument("--steps", type=int, default=20)
    a = ap.parse_args(argv)
    import gymnasium as gym

    import taichi_vehicle as tv
    from taichi_vehicle.envs import VehicleEnv
    from taichi_vehicle.sim.runtime import cpu_model
    tv.init(arch="cpu", fp=32)
    t = time.perf_counter()
    env = gym.vector.SyncVectorEnv([lambda: VehicleEnv(task=a.task) for _ in range(a.envs)])
    t1 = time.perf_counter()
    env.reset(seed=0)
    act = np.tile([[0.5, 0.0, 0.0]], (a.envs, 1)).astype(np.float32)
    for _ in range(a.steps):
        env.step(act)
    print(f"CPU: {cpu_model()}; SyncVectorEnv of {a.envs} VehicleEnv({a.task!r}): built in {t1 - t:.1f} s, "
          f"reset + {a.steps} steps {time.perf_counter() - t1:.1f} s")
    env.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
