"""The builder's masses, centres of mass, inertia, topology and replication."""

import numpy as np
import pytest

import taichi_vehicle as tv
from conftest import scene


def test_masses_com_and_inertia_of_the_paper_vehicle():
    b = tv.build_batch(scene("plain_ground"))
    n = b.n_rim
    assert b.group_mass[0] == pytest.approx([0.1, 0.1, 0.1, 0.1, 1.0])
    assert b.point_mass().sum() == pytest.approx(1.4)
    # body COM at its centre: offsets of the 8 axle points sum to zero; wheel COM at the corner
    assert np.allclose(b.axle_offset[0].sum(0), 0)
    assert np.allclose(b.rim_offset[0].sum(1), 0, atol=1e-12)
    assert np.allclose(b.x[0, :4, :2], [[1.5, -1], [1.5, 1], [-1.5, -1], [-1.5, 1]])
    # a ring of radius r in the x-z plane: I_yy = m r^2, I_xx = I_zz = m r^2 / 2
    assert np.allclose(np.diag(b.group_inertia[0, 0]), [0.05, 0.1, 0.05])
    # body: 8 points of 1/8 kg at x = +-1.5, y = +-0.75 or +-1.25, z = 0
    m = 1 / 8
    ys = np.array([0.75, 1.25] * 4)
    Ixx, Iyy = (m * ys**2).sum(), 8 * m * 1.5**2
    assert np.allclose(b.group_inertia[0, 4], np.diag([Ixx, Iyy, Ixx + Iyy]))
    # springs: each rim point to both ends of its axle, at rest length sqrt(r^2 + half_axle^2)
    sp = b.springs()
    assert sp.shape == (8 * n, 2)
    assert np.allclose(b.spring_rest, np.hypot(1.0, 0.25))
    assert set(np.unique(sp[sp[:, 0] < n][:, 1])) == {4 * n, 4 * n + 1}


def test_initial_spin_and_pose():
    b = tv.build_batch(scene("downward_slope", initial__wheel_spin=3.0))
    th = np.radians(30)
    assert np.allclose(b.R[0, 4] @ [1, 0, 0], [np.cos(th), 0, -np.sin(th)])
    # angular momentum of each wheel: I_yy w about the (still horizontal) axle
    assert np.allclose(b.L[0, :4], [[0, 0.3, 0]] * 4)
    assert np.allclose(b.L[0, 4], 0)


def test_replication_and_per_vehicle_values():
    sc = scene("cosine_wave")
    A = np.linspace(0.1, 0.8, 16)
    b = tv.build_batch(sc, 16, {"ground.params.A": A, "vehicle.wheel_radius": np.full(16, 0.5)})
    assert b.ground_params.shape == (16, 2)
    assert np.array_equal(b.ground_params[:, 0], A) and np.all(b.ground_params[:, 1] == 1.0)
    assert np.allclose(np.linalg.norm(b.rim_offset, axis=-1), 0.5)
    with pytest.raises(tv.SceneError, match="vehicle 3 has"):
        tv.build_batch(sc, 4, {"vehicle.body_mass": np.array([1.0, 1.0, 1.0, -2.0])})
    with pytest.raises(tv.SceneError, match="cannot vary per vehicle"):
        tv.build_batch(sc, 4, {"vehicle.rim_points": np.full(4, 10)})
    with pytest.raises(tv.SceneError, match="expected shape"):
        tv.build_batch(sc, 4, {"ground.friction": np.ones(5)})


def test_point_positions_are_x_plus_R_offset():
    b = tv.build_batch(scene("downward_slope"))
    X = b.point_positions()
    assert X.shape == (1, b.n_points, 3)
    g = b.point_group()
    for i in (0, 7, b.n_rim + 3, 4 * b.n_rim, b.n_points - 1):
        assert np.allclose(X[0, i], b.x[0, g[i]] + b.R[0, g[i]] @ b.point_offsets()[0, i])
    # plain ground: the lowest rim point of every wheel at z = 0, the axle points at z = 1
    X = tv.build_batch(scene("plain_ground")).point_positions()[0]
    n = 20
    assert np.allclose(X[:4 * n, 2].reshape(4, n).min(1), 0, atol=1e-12)
    assert np.allclose(X[4 * n:, 2], 1.0)


def test_placement_shift_is_zero_without_place_on_ground():
    b = tv.build_batch(scene("cosine_wave"), 3)
    assert np.array_equal(b.placement_shift, np.zeros(3))
