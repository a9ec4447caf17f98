"""A partial brake under every integration scheme: a rolling car's deceleration per brake
torque against rolling theory, below the torque that locks the wheels, and the sliding
deceleration above it.

Rolling theory: with a brake torque Tb on each of the n braked wheels (radius r), the car
decelerates by n Tb / (r M_eff) beyond its unbraked deceleration, M_eff = M + n I_a / r^2
(M the whole car's mass, I_a a wheel's inertia about its axle). Once n Tb / r exceeds what
the friction can give the wheels lock and the car slides: the deceleration no longer grows
with Tb. Before the fix, implicit_spokes_friction treated any brake as a locked one
(1.73 m/s^2 at Tb = 0.1 N m instead of 0.22).
"""

import numpy as np
import pytest

import taichi_vehicle as tv

TB = np.array([0.0, 0.1, 0.2, 0.5, 3.0, 6.0])     # N m per wheel; 3 and 6 lock the wheels
SCHEMES = [("semi_implicit_euler", 1e-4), ("split_euler", 1e-4), ("implicit_spokes", 1e-3),
           ("implicit_friction", 2.5e-4), ("implicit_spokes_friction", 1e-3)]


@pytest.fixture(scope="module", autouse=True)
def _init():
    tv.init(arch="cpu", fp=64)


def _decelerations(integrator, dt):
    """Each vehicle's mean deceleration over 0.3 s of braking, after 0.6 s of rolling."""
    sc = tv.load_scene("braking", {"run.integrator": integrator, "run.dt": dt, "run.duration": 0.6,
                                   "initial.velocity": [2.0, 0.0, 0.0], "control.throttle": 0.0,
                                   "control.brake": 0.0})
    sim = tv.Simulator(sc, n_vehicles=len(TB), per_vehicle={"vehicle.max_brake_torque": TB})
    sim.run()
    sim.control.set(throttle=0.0, brake=1.0, steer=0.0)
    v0 = sim.body_state()["v"][:, -1, 0].copy()
    T = 0.3
    sim.step(int(round(T / dt)))
    st = sim.body_state()
    assert np.all(st["status"] == 0)
    assert np.all(v0 > 1.0) and np.all(st["v"][:, -1, 0] > 0.0)    # still rolling forward
    return (v0 - st["v"][:, -1, 0]) / T, sim.batch, sc


@pytest.mark.parametrize("integrator, dt", SCHEMES)
def test_partial_brake_decelerates_by_rolling_theory(integrator, dt):
    dec, b, sc = _decelerations(integrator, dt)
    r, M, n = sc["vehicle.wheel_radius"], b.group_mass[0].sum(), 4
    axle = b.axle_axis[0, 0]
    I_a = axle @ b.group_inertia[0, 0] @ axle
    theory = n * TB / (r * (M + n * I_a / r**2))
    extra = dec - dec[0]
    rolling = slice(1, 4)
    np.testing.assert_allclose(extra[rolling], theory[rolling], rtol=0.07)   # measured 3-5 % low in all schemes
    # locked: sliding at the friction's limit, the same for any larger torque, and far
    # below what rolling theory would give for such a torque
    assert extra[5] == pytest.approx(extra[4], rel=0.02)
    assert extra[4] < 0.8 * theory[4]
    mu_g = sc["ground.friction"] * sc["vehicle.gravity"]
    assert dec[4] == pytest.approx(mu_g, rel=0.15)


def _slope_accelerations(integrator, dt, tb):
    sc = tv.load_scene("park_on_slope", {"run.integrator": integrator, "run.dt": dt, "run.duration": 3.0})
    sim = tv.Simulator(sc, n_vehicles=len(tb), per_vehicle={"vehicle.max_brake_torque": tb})
    a = sim.run().as_arrays()
    assert np.all(sim.body_state()["status"] == 0)
    th = np.radians(30.0)
    down = np.array([np.cos(th), 0.0, -np.sin(th)])
    t = a["t"]
    sel = (t > 1.0) & (t < 3.0)
    acc = np.array([np.polyfit(t[sel], a["body_vel"][sel, i] @ down, 1)[0] for i in range(len(tb))])
    i1 = np.searchsorted(t, 1.0)
    return acc, np.linalg.norm(a["body_com"][-1] - a["body_com"][i1], axis=-1)


def test_a_brake_too_weak_to_hold_on_a_slope_lets_the_car_roll():
    """park_on_slope (30 degrees) with brakes of 0, 0.8, 1.2, 2.5 and 5 N m a wheel: holding
    needs about M g sin(30) r / 4 = 1.7 N m, so the first three roll down, the weaker the
    brake the faster, and the others hold (under 1 mm from 1 s to 3 s; the paper scheme creeps a few mm). implicit_spokes_friction
    at dt 1e-3 gives the paper's scheme's accelerations (at dt 1e-4) within 3 % (measured
    0.7 %; before the fix every braked car held)."""
    tb = np.array([0.0, 0.8, 1.2, 2.5, 5.0])
    acc, moved = _slope_accelerations("implicit_spokes_friction", 1e-3, tb)
    ref, ref_moved = _slope_accelerations("semi_implicit_euler", 1e-4, tb)
    assert np.all(np.diff(ref[:3]) < -0.5) and np.all(ref_moved[3:] < 2e-2)   # its chatter creeps mm
    np.testing.assert_allclose(acc[:3], ref[:3], rtol=0.03)
    assert np.all(moved[3:] < 1e-3)
