"""Ground heights h(x, y) with H(x, y, h) = 0: the one place the project finds them, with a
NumPy and a Taichi back end (the Taichi one in :mod:`taichi_vehicle.sim.height_sampler`, so
that this module imports no Taichi: the renderer and the CLI's help use it).

- :func:`heights_at` (NumPy, float64): Newton's method along z on the exact gradient, from a
  start height; NaN where it does not converge. Observations (``Simulator.ground_heights``)
  and the environments' top-down view use it.
- :class:`~taichi_vehicle.sim.height_sampler.HeightSampler` (Taichi): the same Newton iteration in one kernel launch over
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

from ..model.placement import ground_numpy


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
