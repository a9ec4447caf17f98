"""Ground heights h(x, y) with H(x, y, h) = 0: the one place the project finds them, with a
NumPy and a Taichi back end.

- :func:`heights_at` (NumPy, float64): Newton's method along z on the exact gradient, from a
  start height; NaN where it does not converge. Observations (``Simulator.ground_heights``)
  and the environments' top-down view use it.
- :class:`HeightSampler` (Taichi): the same Newton iteration in one kernel launch over
  (vehicle, sample), from the ground's generated Taichi functions, at the run's precision:
  at B = 4,096 and 15 samples the NumPy version cost ~10-17 ms a call on the 2-core
  development machine, as much as a third of an environment step. One compiled kernel per
  ground kind and precision (the ground module and the constants are its template
  arguments), shared by every sampler of that kind.
- :func:`surface_z` (NumPy): the *highest upward-facing* crossing in a z interval, by a scan
  and bisection, for grounds that are not height functions (overhangs, several sheets, H
  NaN in places): what the renderer's ground mesh draws.
"""

import numpy as np
import taichi as ti

from ..ground import ground_module
from ..model.placement import ground_numpy

ITERATIONS = 4          # exact after one for H = z - f(x, y); rows not converged fall back


def heights_at(expr, X, Y, Z0, params, iterations: int = 8, terrain=None) -> np.ndarray:
    """Heights h(X, Y) of the ground H(x, y, h) = 0 of expression ``expr`` with parameters
    ``params`` (broadcast against X, with the parameters last), by Newton's method along z
    from Z0 on the exact gradient; NaN where it does not converge."""

    f = ground_numpy(expr, terrain)
    Z = np.array(np.broadcast_to(Z0, np.shape(X)), dtype=float)
    with np.errstate(all="ignore"):
        for _ in range(iterations):
            H, _gx, _gy, Hz = f(X, Y, Z, params)
            Z = Z - np.where(Hz != 0.0, H / Hz, np.nan)
        H = f(X, Y, Z, params)[0]
    return np.where(np.abs(H) < 1e-6 * (1.0 + np.abs(Z)), Z, np.nan)


def surface_z(fn, p, x, y, z_lo, z_hi, n_scan: int = 96, n_bisect: int = 30):
    """z (NaN where none) of the highest H > 0 -> H <= 0 crossing below z_hi, down to z_lo,
    at every (x, y) (equal-shape arrays); ``fn`` is a :func:`numpy_function`."""
    x, y = np.asarray(x, dtype=float).ravel(), np.asarray(y, dtype=float).ravel()
    N = x.size
    zs = np.linspace(z_hi, z_lo, n_scan + 1)
    H = lambda z: fn(x, y, z, p)[0]   # noqa: E731
    above = np.full(N, np.nan)
    below = np.full(N, np.nan)
    found = np.zeros(N, dtype=bool)
    with np.errstate(all="ignore"):
        h_prev = H(np.full(N, zs[0]))
        for k in range(1, len(zs)):
            h = H(np.full(N, zs[k]))
            hit = ~found & (h_prev > 0) & (h <= 0)
            above[hit], below[hit] = zs[k - 1], zs[k]
            found |= hit
            h_prev = h
            if found.all():
                break
        a, b = above[found], below[found]
        xf, yf = x[found], y[found]
        for _ in range(n_bisect):
            m = 0.5 * (a + b)
            pos = fn(xf, yf, m, p)[0] > 0
            a = np.where(pos, m, a)
            b = np.where(pos, b, m)
    z = np.full(N, np.nan)
    z[found] = 0.5 * (a + b)
    return z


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
