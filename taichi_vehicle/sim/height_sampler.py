"""The Taichi back end of the height sampler (:mod:`taichi_vehicle.sim.heights`): Newton's
method along z on the exact gradient for every (vehicle, sample) in one launch, from the
ground's generated Taichi functions, at the run's precision."""

import numpy as np
import taichi as ti

from ..ground import ground_module

ITERATIONS = 4          # exact after one for H = z - f(x, y); rows not converged fall back


@ti.kernel
def _sample(g: ti.template(), n_params: ti.template(), iters: ti.template(), tol: ti.template(),
            pos: ti.types.ndarray(), heading: ti.types.ndarray(), params: ti.types.ndarray(),
            off: ti.types.ndarray(), out: ti.types.ndarray()):
    """out[b, j]: h at offset j of vehicle b (NaN where Newton's method did not converge).
    # Model: g (the ground's generated module), params (B, n_params)
    # Data in: pos (B, 3), heading (B, 2) cos and sin of the yaw, off (n, 2)
    # Data out: out (B, n)"""
    for b, j in ti.ndrange(out.shape[0], out.shape[1]):
        c, s = heading[b, 0], heading[b, 1]
        x = ti.Vector([pos[b, 0] + c * off[j, 0] - s * off[j, 1]])
        y = ti.Vector([pos[b, 1] + s * off[j, 0] + c * off[j, 1]])
        z = ti.Vector([pos[b, 2]])
        p = ti.Matrix([[params[b, i]] for i in ti.static(range(n_params))])
        q = g.ground_prep(p)
        for _ in range(iters):
            H, _gx, _gy, Hz = g.ground_H_grad(x, y, z, q, z * 0.0, z * 0.0, z * 0.0)
            z = z - H / Hz
        H, gx, gy, Hz = g.ground_H_grad(x, y, z, q, z * 0.0, z * 0.0, z * 0.0)
        gn = ti.sqrt(gx[0] * gx[0] + gy[0] * gy[0] + Hz[0] * Hz[0])
        ok = ti.abs(H[0]) <= tol * (1.0 + ti.abs(z[0])) * ti.max(gn, 1.0)
        out[b, j] = ti.select(ok, z[0], ti.math.nan)


class HeightSampler:
    """Ground heights around every vehicle in one Taichi launch (see the module docstring),
    for a scene's ground (not heightmaps) at precision ``fp`` (32 or 64)."""

    def __init__(self, scene, fp: int):
        # float32: the simulator's own polynomial sin/cos (~1e-7)
        self.module = ground_module(scene.ground_expr, fast_trig=fp == 32)
        self.n_params = max(1, len(scene.ground_expr.param_names))
        self.np_dtype = np.float32 if fp == 32 else np.float64
        self.tol = 1e-4 if fp == 32 else 1e-9

    def __call__(self, position: np.ndarray, R: np.ndarray, ground_params: np.ndarray,
                 offsets: np.ndarray) -> np.ndarray:
        """(B, n) ground heights at ``offsets`` (n, 2) (x forward, y left of each vehicle's
        heading, from body frame ``R`` (B, 3, 3)) around ``position`` (B, 3)."""
        dt = self.np_dtype
        yaw = np.arctan2(R[:, 1, 0], R[:, 0, 0])
        heading = np.ascontiguousarray(np.stack([np.cos(yaw), np.sin(yaw)], axis=1), dtype=dt)
        pos = np.ascontiguousarray(np.nan_to_num(position), dtype=dt)
        params = np.ascontiguousarray(ground_params, dtype=dt)
        off = np.ascontiguousarray(offsets, dtype=dt)
        out = np.empty((len(pos), len(off)), dtype=dt)
        _sample(self.module, self.n_params, ITERATIONS, self.tol, pos, np.nan_to_num(heading), params, off, out)
        return out
