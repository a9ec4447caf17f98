"""Analytic physics: free fall, conservation laws, energy, rolling, sliding, driving."""

import numpy as np
import pytest

import taichi_vehicle as tv
from conftest import scene
from helpers import energy_history, totals

pytestmark = pytest.mark.usefixtures("f64")


def test_free_fall_is_semi_implicit_euler():
    sc = scene("plain_ground", initial__position=[0.0, 0.0, 50.0], initial__wheel_spin=0.0)
    sim = tv.Simulator(sc)
    n, dt, g = 2000, sc["run.dt"], sc["vehicle.gravity"]
    sim.step(n)
    st = sim.body_state()
    # U_n = -n g dt, X_n = X_0 - g dt^2 n (n + 1) / 2, for every group's centre of mass
    assert np.allclose(st["v"][0, :, 2], -n * g * dt, rtol=1e-12, atol=0)
    z0 = sim.batch.x[0, :, 2]
    assert np.allclose(st["x"][0, :, 2], z0 - g * dt * dt * n * (n + 1) / 2, rtol=1e-12, atol=1e-12)
    assert np.allclose(st["x"][0, :, :2], sim.batch.x[0, :, :2], rtol=0, atol=1e-12)


def _free_flight(**extra):
    over = dict(initial__position=[0.0, 0.0, 100.0], vehicle__gravity=0.0,
                initial__wheel_spin=[0.3, 7.0, -1.0], initial__body_spin=[0.4, -0.2, 0.9],
                initial__velocity=[1.0, -0.5, 0.25])
    over.update(extra)
    return tv.Simulator(scene("plain_ground", **over))


def test_momentum_and_angular_momentum_conserved_in_free_flight():
    sim = _free_flight(vehicle__spring_damping=0.5)
    P0, L0 = totals(sim)
    for _ in range(10):
        sim.step(1000)
    P1, L1 = totals(sim)
    scale = np.abs(L0).max()
    assert np.allclose(P1, P0, rtol=0, atol=1e-12)
    assert np.allclose(L1, L0, rtol=0, atol=1e-10 * scale)
    # the wheels really did tumble relative to the body (the test is not vacuous)
    st = sim.body_state()
    assert not np.allclose(st["R"][0, 0], st["R"][0, 4], atol=0.1)


def _energy_history(damping, chunks=20, steps=1000):
    return energy_history(_free_flight(vehicle__spring_damping=damping), steps, chunks)


def test_energy_bounded_without_damping_and_decreasing_with_it():
    e = _energy_history(0.0)
    assert np.abs(e - e[0]).max() < 2e-3 * e[0]
    d = _energy_history(2.0)
    assert d[-1] < 0.97 * d[0]
    assert np.all(np.diff(d) < 1e-6 * d[0])          # never gains energy beyond round-off


def _fit_acceleration(t, v, t0, t1):
    sel = (t >= t0) & (t <= t1)
    return np.polyfit(t[sel], v[sel], 1)[0]


def _along(rec, direction):
    a = rec.as_arrays()
    return a["t"], a["body_vel"][:, 0] @ np.asarray(direction)


def test_spin_up_on_plain_ground_reaches_angular_momentum_speed():
    # Angular momentum about the contact line is conserved: v = 4 m r w0 / (M + 4 m) = 1.111 m/s.
    # Polygon wheels hop and lose a little to the elastic contact: 40 rim points give ~1.07.
    sc = scene("plain_ground", run__duration=3.0, vehicle__rim_points=40)
    rec = tv.Simulator(sc).run()
    t, vx = _along(rec, [1, 0, 0])
    m, M, r, w0 = 0.1, 1.4, 1.0, 5.0
    v_pred = 4 * m * r * w0 / (M + 4 * m)
    assert vx[t > 1.0].mean() == pytest.approx(v_pred, rel=0.05)
    assert vx[t < 0.05].max() < 0.5 * v_pred          # it did start from rest


@pytest.mark.parametrize("rim_points, rel", [(40, 0.02), (20, 0.07)])
def test_rolling_down_a_slope_at_hoop_acceleration(rim_points, rel):
    sc = scene("downward_slope", run__duration=2.5, vehicle__rim_points=rim_points)
    rec = tv.Simulator(sc).run()
    th = np.radians(30)
    t, v = _along(rec, [np.cos(th), 0, -np.sin(th)])
    a = _fit_acceleration(t, v, 0.5, 2.5)
    M, m, g = 1.4, 0.1, 9.8
    assert a == pytest.approx(M * g * np.sin(th) / (M + 4 * m), rel=rel)


def test_sliding_down_a_frictionless_slope_at_g_sin_theta():
    # No friction: no torque on the wheels, the whole car slides at g sin(theta).
    sc = scene("downward_slope", run__duration=1.5, ground__friction=0.0)
    rec = tv.Simulator(sc).run()
    th = np.radians(30)
    t, v = _along(rec, [np.cos(th), 0, -np.sin(th)])
    assert _fit_acceleration(t, v, 0.3, 1.5) == pytest.approx(9.8 * np.sin(th), rel=0.01)
    spin = rec.as_arrays()["wheel_spin"][-1, 0]
    assert np.abs(spin).max() < 1e-6


def test_uphill_acceleration_with_drive_torque():
    # a = (4 tau / r - M g sin(30)) / (M + 4 m) = 0.633 m/s^2; estimated from the displacement
    # over the run (the speed curve of polygon wheels is bumpy): 40 rim points give ~0.60.
    sc = scene("upward_slope", vehicle__rim_points=40)
    a = tv.Simulator(sc).run().as_arrays()
    th = np.radians(30)
    d = np.array([np.cos(th), 0, np.sin(th)])
    T = a["t"][-1] - a["t"][0]
    x = a["body_com"][:, 0] @ d
    v0 = a["body_vel"][0, 0] @ d
    a_meas = 2 * (x[-1] - x[0] - v0 * T) / T**2
    tau, r, M, m, g = 2.0, 1.0, 1.4, 0.1, 9.8
    assert a_meas == pytest.approx((4 * tau / r - M * g * np.sin(th)) / (M + 4 * m), rel=0.08)


def test_axle_drive_is_internal_and_world_y_drive_is_external():
    # In free flight a drive about the axles with reaction on the body keeps the total angular
    # momentum; the original's external torque about world y adds 4 tau t to it.
    for drive, gain in (("axle", 0.0), ("external_world_y", 1.0)):
        sim = _free_flight(control__drive=drive, control__wheel_torque=0.5)
        _, L0 = totals(sim)
        sim.step(4000)
        _, L1 = totals(sim)
        expect = L0[0] + gain * np.array([0.0, 4 * 0.5 * 4000 * sim.dt, 0.0])
        assert np.allclose(L1[0], expect, rtol=0, atol=1e-9)
    st = sim.body_state()
    assert st["omega"][0, :4, 1].mean() > 7.0 + 0.5 * 4000 * sim.dt / 0.1 * 0.5  # wheels sped up


def test_car_on_its_side_rests_on_its_body_points():
    # Rolled 90 deg, the lowest points are the body's axle ends, a half axle (0.25 m) below the
    # wheels, which lie flat. The ground must hold the car on them: were it to act on rim points
    # only, the car would drop until its wheels touched, 0.25 m lower.
    sc = scene("plain_ground", initial__roll=90.0, initial__position=[0.0, 0.0, 1.4],
               initial__wheel_spin=0.0, ground__damping=20.0, run__duration=2.0)
    sim = tv.Simulator(sc)
    sim.run()
    X = sim.points()[0]
    n_rim = sim.n_rim
    body_z = X[4 * n_rim:, 2]
    assert body_z.min() == pytest.approx(0.0, abs=0.02)     # resting on its lowest axle ends
    assert X[:4 * n_rim, 2].min() > 0.15                      # wheels clear of the ground
    assert sim.body_state()["x"][0, 4, 2] == pytest.approx(1.25, abs=0.03)
