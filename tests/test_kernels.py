"""Kernel building blocks against NumPy: Rodrigues rotation, ground expressions and gradients."""

import numpy as np
import pytest
import taichi as ti

from taichi_vehicle.ground import BUNDLED, ground_module, numpy_function, parse_ground
from taichi_vehicle.sim.passes.rotate_rigid_groups import rotate_group

pytestmark = pytest.mark.usefixtures("f64")


def axis_angle_matrix(w):
    """Rotation matrix of rotation vector w via the unit quaternion (independent of Rodrigues)."""
    th = np.linalg.norm(w)
    x, y, z = np.sin(th / 2) * w / th
    s = np.cos(th / 2)
    return np.array([[1 - 2 * (y*y + z*z), 2 * (x*y - s*z), 2 * (x*z + s*y)],
                     [2 * (x*y + s*z), 1 - 2 * (x*x + z*z), 2 * (y*z - s*x)],
                     [2 * (x*z - s*y), 2 * (y*z + s*x), 1 - 2 * (x*x + y*y)]])


def test_rodrigues_matches_rotation_matrix():
    rng = np.random.default_rng(1)
    n = 64
    R0 = np.stack([axis_angle_matrix(rng.normal(size=3)) for _ in range(n)])
    W = rng.normal(size=(n, 3)) * 3
    W[0] = 0.0                                          # no rotation at all
    Rin = ti.Matrix.field(3, 3, float, n)
    w = ti.Vector.field(3, float, n)
    out = ti.Matrix.field(3, 3, float, n)
    Rin.from_numpy(R0)
    w.from_numpy(W)

    @ti.kernel
    def k(dt: float):
        for i in range(n):   # lane form with one lane: (9, 1) matrices and (3, 1) vectors
            R = ti.Matrix([[Rin[i][a // 3, a % 3]] for a in ti.static(range(9))])
            Rn = rotate_group(R, ti.Matrix([[w[i][a]] for a in ti.static(range(3))]), dt, False)
            for a in ti.static(range(9)):
                out[i][a // 3, a % 3] = Rn[a, 0]

    dt = 0.1
    k(dt)
    got = out.to_numpy()
    want = np.stack([R0[0]] + [axis_angle_matrix(W[i] * dt) @ R0[i] for i in range(1, n)])
    assert np.allclose(got, want, atol=1e-13)


CASES = [(name, expr, params) for name, (expr, params) in BUNDLED.items() if name != "heightmap"] + [
    ("custom", "z - 0.3*sin(a*x)*cos(b*y) + abs(x)/10 - exp(-y**2)", {"a": 1.3, "b": 0.7}),
]


@pytest.mark.parametrize("name, expr, params", CASES, ids=[c[0] for c in CASES])
def test_ground_gradient_against_finite_differences(name, expr, params):
    g = parse_ground(expr, tuple(params))
    f = numpy_function(g)
    rng = np.random.default_rng(0)
    P = rng.uniform(-3, 3, size=(200, 3)) + [0.0, 0.0, 0.0]
    P = P[np.abs(P[:, 0]) > 0.05]                       # away from |x| and cone kinks
    p = np.array(list(params.values()) or [0.0])
    H, gx, gy, gz = f(P[:, 0], P[:, 1], P[:, 2], p)
    h = 1e-6
    for i, gi in enumerate((gx, gy, gz)):
        e = np.zeros(3)
        e[i] = h
        fd = (f(*(P + e).T, p)[0] - f(*(P - e).T, p)[0]) / (2 * h)
        assert np.allclose(gi, fd, rtol=1e-6, atol=1e-7), (name, i)
    # the Taichi version of the same expression gives the same numbers
    mod = ground_module(g)
    n = len(P)
    pts = ti.Vector.field(3, float, n)
    res = ti.Vector.field(4, float, n)
    pts.from_numpy(P)
    pv = ti.Matrix([[v] for v in p])                   # lane form, one lane: (P, 1)

    @ti.kernel
    def k():
        for i in range(n):
            q = mod.ground_prep(pv)
            x, y, z = ti.Vector([pts[i][0]]), ti.Vector([pts[i][1]]), ti.Vector([pts[i][2]])
            h_, a, b, c = mod.ground_H_grad(x, y, z, q, x * 0.0, x * 0.0, x * 0.0)
            h = mod.ground_H(x, y, z, q, x * 0.0)
            res[i] = ti.Vector([h[0], a[0], b[0], c[0]])
            assert ti.abs(h_[0] - h[0]) <= 1e-12

    k()
    assert np.allclose(res.to_numpy(), np.stack([H, gx, gy, gz], 1), rtol=1e-12, atol=1e-12)
