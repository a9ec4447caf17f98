"""run.integrator = "implicit_spokes": the spoke dashpots implicit for the wheels.

At dt = 2e-3 (40 times the paper's step, 6 times the explicit dashpot bound) it falls freely
exactly, conserves momentum and angular momentum, and runs the damped downward slope stably
with the default scheme's acceleration at dt = 5e-5; a dt too large is still flagged."""

import numpy as np
import pytest

import taichi_vehicle as tv

IMPL = {"run.integrator": "implicit_spokes"}
DT = 2e-3


@pytest.fixture(scope="module", autouse=True)
def _init():
    tv.init(arch="cpu", fp=64)


def _slope_accel(rec):
    a = rec.as_arrays()
    t, v = a["t"], np.linalg.norm(a["body_vel"], axis=2)
    m = (t >= 0.2) & (t <= 1.2)
    return np.array([np.polyfit(t[m], v[m, b], 1)[0] for b in range(v.shape[1])])


def test_schema_default_and_choices():
    assert tv.load_scene("downward_slope")["run.integrator"] == "semi_implicit_euler"
    with pytest.raises(tv.SceneError):
        tv.load_scene("downward_slope", {"run.integrator": "rk4"})


def test_free_fall_exact():
    """High above the ground the springs are at rest and nothing moves relative to the body:
    every group falls as semi-implicit Euler says, v_n = -g n dt, z_n = z_0 - g dt^2 n(n+1)/2."""
    sc = tv.load_scene("downward_slope", {**IMPL, "run.dt": DT, "run.duration": 0.2,
                                          "initial.position": [0.0, 0.0, 50.0], "initial.pitch": 0.0})
    sim = tv.Simulator(sc, n_vehicles=1)
    z0 = sim.body_state()["x"][0, :, 2].copy()
    n = 100
    sim.step(n)
    st = sim.body_state()
    g = sc["vehicle.gravity"]
    np.testing.assert_allclose(st["v"][0, :, 2], -g * DT * n, rtol=1e-9)
    np.testing.assert_allclose(st["x"][0, :, 2], z0 - g * DT * DT * n * (n + 1) / 2, rtol=1e-9)
    np.testing.assert_allclose(st["v"][0, :, :2], 0.0, atol=1e-9)


def test_conservation_without_ground_and_gravity():
    """No gravity, far from the ground, a spinning and tumbling start with the wheels spun:
    total momentum and angular momentum (about the origin) are conserved to round-off."""
    sc = tv.load_scene("downward_slope", {**IMPL, "run.dt": DT, "run.duration": 1.0,
                                          "vehicle.gravity": 0.0, "initial.position": [0.0, 0.0, 100.0],
                                          "initial.velocity": [1.0, -0.5, 0.3], "initial.body_spin": [0.7, -1.1, 0.4],
                                          "initial.wheel_spin": 5.0})
    sim = tv.Simulator(sc, n_vehicles=1)
    st = sim.body_state()
    mass = np.asarray(sim.batch.group_mass)[0]          # (5,): wheels 0..3, body 4

    def totals(st):
        x, v, L = st["x"][0], st["v"][0], st["L"][0]
        P = (mass[:, None] * v).sum(0)
        J = (np.cross(x, mass[:, None] * v) + L).sum(0)
        return P, J

    P0, J0 = totals(st)
    sim.step(500)
    st = sim.body_state()
    assert np.all(st["status"] == 0)
    P1, J1 = totals(st)
    # the spokes did work: the wheels' motion relative to the body changed
    assert np.linalg.norm(P0) > 0.5 and np.linalg.norm(J0) > 1.0
    np.testing.assert_allclose(P1, P0, atol=1e-11 * 500)
    np.testing.assert_allclose(J1, J0, atol=1e-11 * 500 * 100)


def test_damped_slope_at_large_dt_matches_reference():
    ref = tv.Simulator(tv.load_scene("downward_slope", {"run.duration": 1.2}), n_vehicles=1)
    a_ref = _slope_accel(ref.run())[0]
    sc = tv.load_scene("downward_slope", {**IMPL, "run.dt": DT, "run.duration": 2.0})
    sim = tv.Simulator(sc, n_vehicles=1)
    rec = sim.run()
    st = sim.body_state()
    assert np.all(st["status"] == 0)
    assert np.all(np.isfinite(rec.as_arrays()["body_com"]))
    a = _slope_accel(rec)[0]
    assert a == pytest.approx(a_ref, rel=0.05), (a, a_ref)
    # and the default scheme diverges at that step (the problem solved)
    sim0 = tv.Simulator(tv.load_scene("downward_slope", {"run.dt": DT, "run.duration": 2.0}), n_vehicles=1)
    sim0.run()
    assert np.all(sim0.body_state()["status"] != 0)


def test_too_large_dt_flagged_and_other_vehicles_untouched():
    """dt = 1e-2 on the damped slope: the run is flagged (penetration beyond
    run.max_penetration). A vehicle with stiff springs diverges and is frozen; its neighbour
    in the same pack runs on exactly as alone."""
    sc = tv.load_scene("downward_slope", {**IMPL, "run.dt": 1e-2, "run.duration": 2.0})
    sim = tv.Simulator(sc, n_vehicles=2, per_vehicle={"vehicle.spring_stiffness": [200.0, 5e4]}, lanes=2)
    sim.run()
    st = sim.body_state()
    assert st["status"][1] != 0 and st["status"][0] == 0
    pen = st["max_penetration"][0] / sc["vehicle.wheel_radius"]
    assert pen > sc["run.max_penetration"]
    alone = tv.Simulator(sc, n_vehicles=1)
    alone.run()
    np.testing.assert_array_equal(alone.body_state()["x"][0], st["x"][0])
