"""The implicit friction of ``run.integrator = "implicit_friction"`` and
``"implicit_spokes_friction"`` (taichi_vehicle/sim/passes/solve_friction.py): the kernel against
an independent NumPy implementation, and the physics it must get right at a large step.

The generic checks of every scheme (free fall, conservation in free flight, no divergence on
the paper scenes, vehicle i of a batch equal to it alone, a too-large step flagged) are in
tests/test_integrators.py; the accuracy against the paper's scheme at dt = 5e-5 is
tools/accuracy.py's (docs/ACCURACY.md).
"""


import numpy as np
import pytest

import taichi_vehicle as tv
from helpers import SimCache, uphill_acceleration

from taichi_vehicle.reference import ImplicitFrictionReference

FRICTION = {"run.integrator": "implicit_friction"}
COUPLED = {"run.integrator": "implicit_spokes_friction"}
DT = 2e-3              # both schemes' step on the paper scenes (40 times the paper's)


@pytest.fixture(scope="module", autouse=True)
def _init():
    tv.init(arch="cpu", fp=64)
    yield
    _SIMS.clear()


# Simulators of one compiled kind are reused (tests/helpers.py, SimCache).
_SIMS = SimCache()
_sim = _SIMS.get


def _along(rec, direction):
    a = rec.as_arrays()
    return a["t"], a["body_vel"][:, 0] @ np.asarray(direction)


@pytest.mark.parametrize("name, dt", [("plain_ground", 1e-3), ("cosine_wave", 1e-3), ("upward_slope", 2.5e-4)])
def test_kernel_equals_numpy_reference(name, dt):
    """Three vehicles (wheels spun at 3, 5, 6 rad/s), 1000 steps in 10 launches: the fused
    kernel and taichi_vehicle/reference/numpy_schemes.py agree to round-off (measured: positions 1e-13, velocities
    1e-11). Unlike the explicit friction's sign, the solved friction does not amplify
    round-off once the wheels roll without slipping, so they stay together."""
    sc = tv.load_scene(name, {**FRICTION, "run.dt": dt})
    sim = _sim(sc, n_vehicles=3, per_vehicle={"initial.wheel_spin": [3.0, 5.0, 6.0]}, lanes=2)
    ref = ImplicitFrictionReference(sc, sim.batch, dtype=np.float64)
    moved = 0.0
    for _ in range(10):
        sim.step(100)
        ref.step(100)
        st = sim.body_state()
        np.testing.assert_allclose(st["x"], ref.x, rtol=0, atol=1e-10)
        np.testing.assert_allclose(st["v"], ref.v, rtol=0, atol=1e-9)
        np.testing.assert_allclose(st["L"], ref.L, rtol=0, atol=1e-9)
        moved = max(moved, np.abs(ref.v[:, 4]).max())
    assert moved > 0.2                       # the cars drove


def test_spin_up_on_plain_ground_at_a_large_step():
    """test_physics.py's spin-up (3 s) at dt 2e-3 with implicit_friction: v = 4 m r w0 /
    (M + 4 m) = 1.111 m/s within 5 % (measured -2.7 % with the paper's 20 rim points, -3.8 %
    with 40; split_euler is tested to the same 5 % at 5e-4)."""
    sc = tv.load_scene("plain_ground", {**FRICTION, "run.dt": DT, "run.duration": 3.0})
    sim = _sim(sc, lanes=1)
    t, vx = _along(sim.run(), [1, 0, 0])
    assert np.all(sim.body_state()["status"] == 0)
    v_pred = 4 * 0.1 * 1.0 * 5.0 / (1.4 + 4 * 0.1)
    assert vx[t > 1.0].mean() == pytest.approx(v_pred, rel=0.05)
    assert vx[t < 0.05].max() < 0.5 * v_pred


@pytest.mark.parametrize("rim_points, rel", [(40, 0.02), (20, 0.07)])
def test_damped_slope_rolls_at_hoop_acceleration(rim_points, rel):
    """Damped spokes (S = 200, D = 20) at dt 2e-3 with implicit_spokes_friction, past the
    explicit dashpot bound: test_physics.py's tolerances, 2 % with 40 rim points (measured
    -0.03 %), 7 % with 20 (measured -1.7 %)."""
    sc = tv.load_scene("downward_slope", {**COUPLED, "run.dt": DT, "run.duration": 2.5, "vehicle.rim_points": rim_points})
    sim = _sim(sc, lanes=1)
    th = np.radians(30)
    t, v = _along(sim.run(), [np.cos(th), 0, -np.sin(th)])
    assert np.all(sim.body_state()["status"] == 0)
    sel = (t >= 0.5) & (t <= 2.5)
    a = np.polyfit(t[sel], v[sel], 1)[0]
    assert a == pytest.approx(1.4 * 9.8 * np.sin(th) / (1.4 + 4 * 0.1), rel=rel)


def test_uphill_acceleration_with_drive_torque():
    """The driven upward slope, 40 rim points, at dt 2e-3 with implicit_spokes_friction:
    a = (4 tau / r - M g sin(30)) / (M + 4 m) = 0.633 m/s^2 within test_physics.py's 8 %
    (measured -4.6 %; the default at 5e-5 -4.3 %)."""
    sc = tv.load_scene("upward_slope", {**COUPLED, "run.dt": DT, "vehicle.rim_points": 40})
    sim = _sim(sc, lanes=1)
    a = sim.run().as_arrays()
    assert np.all(sim.body_state()["status"] == 0)
    expected = (4 * 2.0 / 1.0 - 1.4 * 9.8 * np.sin(np.radians(30))) / (1.4 + 4 * 0.1)
    assert uphill_acceleration(a) == pytest.approx(expected, rel=0.08)


def test_parked_car_holds_on_the_slope():
    """park_on_slope (30 degrees, brakes on) with implicit_spokes_friction at dt 1e-3: from 1 s
    to the end (6 s) the car moves less than 0.1 mm (measured 2 um), where the paper's scheme
    at its own dt = 5e-5 creeps 5 mm (its chattering friction; the creep shrinks in proportion
    to its dt, docs/ACCURACY.md). With the brakes off the same car rolls away."""
    sc = tv.load_scene("park_on_slope", {**COUPLED, "run.dt": 1e-3})
    sim = _sim(sc, lanes=1)
    a = sim.run().as_arrays()
    assert np.all(sim.body_state()["status"] == 0)
    i = np.searchsorted(a["t"], 1.0)
    assert np.linalg.norm(a["body_com"][-1, 0] - a["body_com"][i, 0]) < 1e-4
    free = _sim(tv.load_scene("park_on_slope", {**COUPLED, "run.dt": 1e-3, "run.duration": 2.0,
                                                "control.brake": 0.0}), lanes=1)
    b = free.run().as_arrays()
    assert np.linalg.norm(b["body_com"][-1, 0] - b["body_com"][0, 0]) > 1.0


def test_locked_wheels_slide_at_mu_g_and_stop():
    """The braking car's vehicle on flat ground at 3 m/s, brakes locked from the start, at dt
    1e-3 with implicit_spokes_friction: it slides at the Coulomb deceleration mu g = 4.9 m/s^2
    (within 1 %; measured 4.902), stops after v^2 / (2 mu g) = 0.918 m (within 2 %) and then
    stays (body speed under 1e-3 m/s over the last half second; measured 7e-5)."""
    sc = tv.load_scene("braking", {**COUPLED, "run.dt": 1e-3, "run.duration": 1.5, "initial.velocity": [3.0, 0.0, 0.0],
                                   "control.throttle": 0.0, "control.brake": 1.0})
    sim = _sim(sc, lanes=1)
    a = sim.run().as_arrays()
    assert np.all(sim.body_state()["status"] == 0)
    t, v = a["t"], a["body_vel"][:, 0, 0]
    sel = (t > 0.1) & (t < 0.45)
    mu_g = sc["ground.friction"] * sc["vehicle.gravity"]
    assert -np.polyfit(t[sel], v[sel], 1)[0] == pytest.approx(mu_g, rel=0.01)
    assert a["body_com"][-1, 0, 0] - a["body_com"][0, 0, 0] == pytest.approx(9.0 / (2 * mu_g), rel=0.02)
    assert np.abs(a["body_vel"][t > 1.0, 0]).max() < 1e-3


def test_braked_batch_vehicle_equals_it_alone():
    """A braking vehicle (the friction's locked-wheel branch), vehicle 1 of 3 packed two to a
    SIMD pack with a different one, equals the same vehicle alone, bit for bit, with each
    scheme."""
    for extra in (FRICTION, COUPLED):
        dt = 2.5e-4 if extra is FRICTION else DT
        sc = tv.load_scene("braking", {**extra, "run.dt": dt, "run.duration": 0.3, "initial.velocity": [2.0, 0.0, 0.0],
                                       "control.throttle": 0.0, "control.brake": 1.0})
        v0 = np.array([[2.0, 0.0, 0.0], [1.0, 0.5, 0.0], [0.0, 0.0, 0.0]])
        rb = _sim(sc, n_vehicles=3, per_vehicle={"initial.velocity": v0}, lanes=2).run().as_arrays()
        ra = _sim(sc, per_vehicle={"initial.velocity": v0[1:2]}, lanes=1).run().as_arrays()
        for k in ("body_com", "body_vel", "wheel_spin"):
            np.testing.assert_array_equal(rb[k][:, 1], ra[k][:, 0], err_msg=k)
        assert not np.array_equal(rb["body_com"][:, 0], rb["body_com"][:, 1])
