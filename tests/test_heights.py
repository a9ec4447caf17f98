"""The height sampler's back ends agree: NumPy Newton (heights_at), the same in one Taichi
launch (HeightSampler) and the renderer's scan-and-bisect (surface_z), against the exact
height of the bundled cosine valley."""

import numpy as np
import pytest

import taichi_vehicle as tv
from taichi_vehicle.ground import numpy_function
from taichi_vehicle.sim.height_sampler import HeightSampler
from taichi_vehicle.sim.heights import heights_at, surface_z

pytestmark = pytest.mark.usefixtures("f64")


def test_three_back_ends_give_the_exact_height():
    sc = tv.load_scene("cosine_wave")
    expr = sc.ground_expr
    sim = tv.Simulator(sc, n_vehicles=3, per_vehicle={"ground.params.A": [0.2, 0.5, 0.8]})
    params = sim.batch.ground_params                          # (3, P)
    off = np.array([[0.0, 0.0], [0.7, 0.0], [-1.3, 0.4], [2.5, -1.0]])
    pos = np.array([[0.3, 0.0, 2.0], [1.1, 0.5, 2.0], [-2.0, 1.0, 2.0]])
    R = np.repeat(np.eye(3)[None], 3, axis=0)
    taichi = HeightSampler(sc, 64)(pos, R, params, off)
    X = pos[:, None, 0] + off[None, :, 0]
    Y = pos[:, None, 1] + off[None, :, 1]
    numpy = heights_at(expr, X, Y, np.full(X.shape, 2.0), params[:, None, :])
    f = numpy_function(expr)
    scan = np.stack([surface_z(f, params[b], X[b], Y[b], -5.0, 5.0) for b in range(3)])
    # the exact height: H = 0 on the surface
    for Z in (taichi, numpy, scan):
        assert np.isfinite(Z).all()
        H = f(X, Y, Z, params[:, None, :])[0]
        assert np.abs(H).max() < 1e-8
    np.testing.assert_allclose(taichi, numpy, atol=1e-9)
    np.testing.assert_allclose(scan, numpy, atol=1e-7)
