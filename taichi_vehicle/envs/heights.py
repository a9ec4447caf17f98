"""Ground-height samples around every vehicle in one Taichi launch.

The same heights as :func:`taichi_vehicle.sim.observe.ground_heights` (h with H(x, y, h) = 0
at offsets in each vehicle's heading frame, by Newton's method along z on the exact
gradient), but in a kernel over (vehicle, sample) built from the ground's generated
Taichi functions (:func:`taichi_vehicle.ground.ground_module`, one lane per sample),
at Taichi's default precision: at B = 4,096 and 15 samples the NumPy version costs
~10-17 ms a call on the 2-core development machine, as much as a third of a control step.
NaN where Newton's method does not converge (the env turns it into 0).
"""


import numpy as np

ITERATIONS = 4          # exact after one for H = z - f(x, y); rows not converged fall back


class HeightSampler:
    def __init__(self, scene, fp: int):
        import taichi as ti

        from taichi_vehicle.ground import ground_module

        # float32: the simulator's own polynomial sin/cos (~1e-7)
        g = ground_module(scene.ground_expr, fast_trig=fp == 32)
        prep, H_grad = g.ground_prep, g.ground_H_grad
        n_params = max(1, len(scene.ground_expr.param_names))
        self.np_dtype = np.float32 if fp == 32 else np.float64
        tol = 1e-4 if fp == 32 else 1e-9
        iters = ITERATIONS

        @ti.kernel
        def heights(pos: ti.types.ndarray(), heading: ti.types.ndarray(), params: ti.types.ndarray(),
                    off: ti.types.ndarray(), out: ti.types.ndarray()):
            for b, j in ti.ndrange(out.shape[0], out.shape[1]):
                c, s = heading[b, 0], heading[b, 1]
                x = ti.Vector([pos[b, 0] + c * off[j, 0] - s * off[j, 1]])
                y = ti.Vector([pos[b, 1] + s * off[j, 0] + c * off[j, 1]])
                z = ti.Vector([pos[b, 2]])
                p = ti.Matrix([[params[b, i]] for i in ti.static(range(n_params))])
                q = prep(p)
                for _ in range(iters):
                    H, _gx, _gy, Hz = H_grad(x, y, z, q, z * 0.0, z * 0.0, z * 0.0)
                    z = z - H / Hz
                H, gx, gy, Hz = H_grad(x, y, z, q, z * 0.0, z * 0.0, z * 0.0)
                gn = ti.sqrt(gx[0] * gx[0] + gy[0] * gy[0] + Hz[0] * Hz[0])
                ok = ti.abs(H[0]) <= tol * (1.0 + ti.abs(z[0])) * ti.max(gn, 1.0)
                out[b, j] = ti.select(ok, z[0], ti.math.nan)

        self._kernel = heights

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
        self._kernel(pos, np.nan_to_num(heading), params, off, out)
        return out
