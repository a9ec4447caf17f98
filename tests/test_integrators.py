"""The non-default integrators (``run.integrator``), each at its own recommended time step.

``RECOMMENDED_DT`` is the step each scheme is tested at: split_euler at 5e-4 (10 times the
paper's 5e-5), implicit_spokes, implicit_friction and implicit_spokes_friction at 2e-3 (40
times; the implicit friction's own tests: tests/test_implicit_friction.py). split_euler and
implicit_friction keep the spoke dashpots
explicit, so on damped scenes (``vehicle.spring_damping`` > 0: the slopes, S = 200, D = 20,
20 rim points) the explicit dashpot bound (about 3.5e-4, docs/ACCURACY.md) still holds: its
damped-scene tests run at ``DAMPED_DT`` = 2.5e-4. The bound shrinks with more rim points
(more spokes per wheel): the slopes with 40 rim points diverge at 2e-4 and 2.5e-4 with
split_euler and the default alike (measured), so those run at ``DAMPED_DT_40_RIM`` = 1.25e-4.
implicit_spokes is stable beyond the bound and runs damped scenes at its recommended 2e-3.

Checked, for each non-default scheme: free fall exactly as semi-implicit Euler gives it;
momentum and angular momentum conserved in free flight; (split_euler) energy bounded without
damping and decreasing with it; (split_euler) the spin-up speed and the slope accelerations
within the tolerances tests/test_physics.py uses for the default; no divergence on the four
paper scenes; a step too large flagged and the vehicle frozen, its neighbour running on; and
the default scheme, given explicitly, is the paper's bit for bit.
"""

import numpy as np
import pytest

import taichi_vehicle as tv
from helpers import SimCache, energy_history, totals, uphill_acceleration

RECOMMENDED_DT = {"split_euler": 5e-4, "implicit_spokes": 2e-3, "implicit_friction": 2e-3,
                  "implicit_spokes_friction": 2e-3}
DAMPED_DT = {"split_euler": 2.5e-4, "implicit_spokes": 2e-3,        # scenes with spring_damping > 0
             "implicit_friction": 2.5e-4, "implicit_spokes_friction": 2e-3}
DAMPED_DT_40_RIM = 1.25e-4                                           # split_euler, 40 rim points
SCHEMES = tuple(RECOMMENDED_DT)
PAPER_SCENES = {"plain_ground": False, "downward_slope": True, "upward_slope": True, "cosine_wave": False}

IMPL = {"run.integrator": "implicit_spokes"}
DT = RECOMMENDED_DT["implicit_spokes"]
SPLIT = {"run.integrator": "split_euler"}


@pytest.fixture(scope="module", autouse=True)
def _init():
    tv.init(arch="cpu", fp=64)
    yield
    _SIMS.clear()


# Simulators of one compiled kind are reused, reloaded with the next scene (tests/helpers.py,
# SimCache); the bit-for-bit test of the default scheme builds fresh ones.
_SIMS = SimCache()
_sim = _SIMS.get


def _dt(scheme, damped):
    return DAMPED_DT[scheme] if damped else RECOMMENDED_DT[scheme]


def _slope_accel(rec):
    a = rec.as_arrays()
    t, v = a["t"], np.linalg.norm(a["body_vel"], axis=2)
    m = (t >= 0.2) & (t <= 1.2)
    return np.array([np.polyfit(t[m], v[m, b], 1)[0] for b in range(v.shape[1])])


def _along(rec, direction):
    a = rec.as_arrays()
    return a["t"], a["body_vel"][:, 0] @ np.asarray(direction)


def _fit_acceleration(t, v, t0, t1):
    sel = (t >= t0) & (t <= t1)
    return np.polyfit(t[sel], v[sel], 1)[0]


def test_schema_default_and_choices():
    assert tv.load_scene("downward_slope")["run.integrator"] == "semi_implicit_euler"
    with pytest.raises(tv.SceneError):
        tv.load_scene("downward_slope", {"run.integrator": "rk4"})


@pytest.mark.parametrize("scheme", SCHEMES)
def test_free_fall_exact(scheme):
    """High above the ground the springs are at rest and nothing moves relative to the body:
    every group falls as semi-implicit Euler says, v_n = -g n dt, z_n = z_0 - g dt^2 n(n+1)/2."""
    dt = _dt(scheme, damped=True)
    sc = tv.load_scene("downward_slope", {"run.integrator": scheme, "run.dt": dt, "run.duration": 0.2,
                                          "initial.position": [0.0, 0.0, 50.0], "initial.pitch": 0.0})
    sim = _sim(sc)
    z0 = sim.body_state()["x"][0, :, 2].copy()
    n = int(round(0.2 / dt))
    sim.step(n)
    st = sim.body_state()
    g = sc["vehicle.gravity"]
    np.testing.assert_allclose(st["v"][0, :, 2], -g * dt * n, rtol=1e-9)
    np.testing.assert_allclose(st["x"][0, :, 2], z0 - g * dt * dt * n * (n + 1) / 2, rtol=1e-9)
    np.testing.assert_allclose(st["v"][0, :, :2], 0.0, atol=1e-9)


@pytest.mark.parametrize("scheme", SCHEMES)
def test_conservation_without_ground_and_gravity(scheme):
    """No gravity, far from the ground, a spinning and tumbling start with the wheels spun
    (the damped slope's vehicle, at the scheme's damped dt, 1 s): total momentum and angular
    momentum (about the origin) are conserved to round-off."""
    dt = _dt(scheme, damped=True)
    sc = tv.load_scene("downward_slope", {"run.integrator": scheme, "run.dt": dt, "run.duration": 1.0,
                                          "vehicle.gravity": 0.0, "initial.position": [0.0, 0.0, 100.0],
                                          "initial.velocity": [1.0, -0.5, 0.3], "initial.body_spin": [0.7, -1.1, 0.4],
                                          "initial.wheel_spin": 5.0})
    sim = _sim(sc)
    st = sim.body_state()
    mass = np.asarray(sim.batch.group_mass)[0]          # (5,): wheels 0..3, body 4

    def sums(st):
        x, v, L = st["x"][0], st["v"][0], st["L"][0]
        P = (mass[:, None] * v).sum(0)
        J = (np.cross(x, mass[:, None] * v) + L).sum(0)
        return P, J

    P0, J0 = sums(st)
    n = int(round(1.0 / dt))
    sim.step(n)
    st = sim.body_state()
    assert np.all(st["status"] == 0)
    P1, J1 = sums(st)
    # the spokes did work: the wheels' motion relative to the body changed
    assert np.linalg.norm(P0) > 0.5 and np.linalg.norm(J0) > 1.0
    np.testing.assert_allclose(P1, P0, atol=1e-11 * n)
    np.testing.assert_allclose(J1, J0, atol=1e-11 * n * 100)


def _free_flight_split(damping, dt):
    """test_physics.py's free flight (plain-ground vehicle, no gravity, 100 m up, tumbling and
    spinning, wheels spun) with split_euler."""
    return _sim(tv.load_scene("plain_ground", {
        **SPLIT, "run.dt": dt, "vehicle.spring_damping": damping,
        "initial.position": [0.0, 0.0, 100.0], "vehicle.gravity": 0.0,
        "initial.wheel_spin": [0.3, 7.0, -1.0], "initial.body_spin": [0.4, -0.2, 0.9],
        "initial.velocity": [1.0, -0.5, 0.25]}))


def _energy_history(sim, seconds=1.0, chunks=20):
    return energy_history(sim, int(round(seconds / sim.dt / chunks)), chunks)


def test_split_euler_energy_bounded_without_damping_and_decreasing_with_it():
    """Kinetic + spring energy over 1 s of free flight: without damping (dt 5e-4) within
    test_physics.py's bound for the default at 5e-5 (2e-3 of the start; measured 9e-5); with
    spring_damping = 2 (damped dt 2.5e-4) it falls (measured to 0.952 of the start) and never
    rises between samples. Momentum and angular momentum stay to round-off (undamped run)."""
    sim = _free_flight_split(0.0, RECOMMENDED_DT["split_euler"])
    P0, L0 = totals(sim)
    e = _energy_history(sim)
    P1, L1 = totals(sim)
    assert np.all(sim.body_state()["status"] == 0)
    assert np.abs(e - e[0]).max() < 2e-3 * e[0], np.abs(e - e[0]).max() / e[0]
    np.testing.assert_allclose(P1, P0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(L1, L0, rtol=0, atol=1e-10 * np.abs(L0).max())
    st = sim.body_state()                # the wheels really tumbled relative to the body
    assert not np.allclose(st["R"][0, 0], st["R"][0, 4], atol=0.1)

    d = _energy_history(_free_flight_split(2.0, DAMPED_DT["split_euler"]))
    assert d[-1] < 0.97 * d[0], d[-1] / d[0]
    assert np.all(np.diff(d) < 1e-6 * d[0]), np.diff(d).max() / d[0]


def test_split_euler_spin_up_on_plain_ground():
    """test_physics.py's spin-up (40 rim points, 3 s) at dt 5e-4: v = 4 m r w0 / (M + 4 m)
    = 1.111 m/s within 5 % (measured -2.9 %; the default at 5e-4 gives -3.1 %)."""
    sc = tv.load_scene("plain_ground", {**SPLIT, "run.dt": RECOMMENDED_DT["split_euler"],
                                        "run.duration": 3.0, "vehicle.rim_points": 40})
    sim = _sim(sc)
    rec = sim.run()
    assert np.all(sim.body_state()["status"] == 0)
    t, vx = _along(rec, [1, 0, 0])
    m, M, r, w0 = 0.1, 1.4, 1.0, 5.0
    v_pred = 4 * m * r * w0 / (M + 4 * m)
    assert vx[t > 1.0].mean() == pytest.approx(v_pred, rel=0.05)
    assert vx[t < 0.05].max() < 0.5 * v_pred          # it did start from rest


@pytest.mark.parametrize("rim_points, dt, rel", [(40, DAMPED_DT_40_RIM, 0.02), (20, DAMPED_DT["split_euler"], 0.07)])
def test_split_euler_rolling_down_a_slope_at_hoop_acceleration(rim_points, dt, rel):
    """test_physics.py's tolerances: 40 rim points within 2 % (measured -0.15 % at 1.25e-4),
    20 within 7 % (measured -1.4 % at 2.5e-4)."""
    sc = tv.load_scene("downward_slope", {**SPLIT, "run.dt": dt, "run.duration": 2.5,
                                          "vehicle.rim_points": rim_points})
    sim = _sim(sc)
    rec = sim.run()
    assert np.all(sim.body_state()["status"] == 0)
    th = np.radians(30)
    t, v = _along(rec, [np.cos(th), 0, -np.sin(th)])
    a = _fit_acceleration(t, v, 0.5, 2.5)
    M, m, g = 1.4, 0.1, 9.8
    assert a == pytest.approx(M * g * np.sin(th) / (M + 4 * m), rel=rel)


@pytest.mark.parametrize("rim_points, dt, rel", [(40, DAMPED_DT_40_RIM, 0.08), (20, DAMPED_DT["split_euler"], 0.25)])
def test_split_euler_uphill_acceleration_with_drive_torque(rim_points, dt, rel):
    """a = (4 tau / r - M g sin(30)) / (M + 4 m) = 0.633 m/s^2 from the displacement.
    40 rim points: test_physics.py's 8 % (measured -3.9 % at 1.25e-4; the default -4.3 % at
    5e-5, -3.9 % at 1.25e-4). 20 rim points (test_physics.py has no tolerance for them): the
    20-gon wheels hop and lose more: the default is 20.9 % low at 5e-5 and 17.8 % at 2.5e-4,
    split_euler 17.7 % at 2.5e-4: 25 %, the default's own deviation at the paper's step with
    room for the chaos of the hops."""
    sc = tv.load_scene("upward_slope", {**SPLIT, "run.dt": dt, "vehicle.rim_points": rim_points})
    sim = _sim(sc)
    a = sim.run().as_arrays()
    assert np.all(sim.body_state()["status"] == 0)
    th = np.radians(30)
    a_meas = uphill_acceleration(a)
    tau, r, M, m, g = 2.0, 1.0, 1.4, 0.1, 9.8
    assert a_meas == pytest.approx((4 * tau / r - M * g * np.sin(th)) / (M + 4 * m), rel=rel)


@pytest.mark.parametrize("scheme", SCHEMES)
def test_no_divergence_on_paper_scenes(scheme):
    """Every bundled paper scene, 1 s at the scheme's recommended dt (damped scenes at its
    damped dt): no vehicle diverged, every record finite, the penetration within
    run.max_penetration."""
    for name, damped in PAPER_SCENES.items():
        sc = tv.load_scene(name, {"run.integrator": scheme, "run.dt": _dt(scheme, damped), "run.duration": 1.0})
        assert (sc["vehicle.spring_damping"] > 0) == damped, name
        sim = _sim(sc)
        rec = sim.run()
        st = sim.body_state()
        assert np.all(st["status"] == 0), name
        assert np.all(np.isfinite(rec.as_arrays()["body_com"])), name
        assert rec.as_arrays()["t"][-1] == pytest.approx(1.0), name
        assert st["max_penetration"][0] / sc["vehicle.wheel_radius"] < sc["run.max_penetration"], name


def test_damped_slope_at_large_dt_matches_reference():
    ref = _sim(tv.load_scene("downward_slope", {"run.duration": 1.2}))
    a_ref = _slope_accel(ref.run())[0]
    sc = tv.load_scene("downward_slope", {**IMPL, "run.dt": DT, "run.duration": 2.0})
    sim = _sim(sc)
    rec = sim.run()
    st = sim.body_state()
    assert np.all(st["status"] == 0)
    assert np.all(np.isfinite(rec.as_arrays()["body_com"]))
    a = _slope_accel(rec)[0]
    assert a == pytest.approx(a_ref, rel=0.05), (a, a_ref)
    # and the default scheme diverges at that step (the problem solved)
    sim0 = _sim(tv.load_scene("downward_slope", {"run.dt": DT, "run.duration": 2.0}))
    sim0.run()
    assert np.all(sim0.body_state()["status"] != 0)


def test_too_large_dt_flagged_and_other_vehicles_untouched():
    """dt = 1e-2 on the damped slope: a vehicle with stiff springs (5e4) diverges, is flagged
    (status, diverged_step, its penetration beyond run.max_penetration) and frozen; its
    neighbour (200) in the same pack runs on exactly as alone."""
    sc = tv.load_scene("downward_slope", {**IMPL, "run.dt": 1e-2, "run.duration": 2.0})
    sim = _sim(sc, n_vehicles=2, per_vehicle={"vehicle.spring_stiffness": [200.0, 5e4]}, lanes=2)
    sim.run()
    st = sim.body_state()
    assert st["status"][1] != 0 and st["status"][0] == 0
    assert st["diverged_step"][1] > 0 and st["diverged_step"][0] < 0
    assert st["max_penetration"][1] / sc["vehicle.wheel_radius"] > sc["run.max_penetration"]
    sim.step(10)
    np.testing.assert_array_equal(sim.body_state()["x"][1], st["x"][1])
    alone = _sim(sc)
    alone.run()
    np.testing.assert_array_equal(alone.body_state()["x"][0], st["x"][0])


@pytest.mark.parametrize("scheme", ["split_euler", "implicit_friction"])
def test_explicit_spokes_too_large_dt_flagged_and_frozen(scheme):
    """split_euler (and implicit_friction) at dt = 4e-3 on the damped slope, past the explicit dashpot bound: the
    damped vehicle (D = 20) diverges within a few steps, is flagged and frozen (its records
    NaN, its state no longer changing); its undamped neighbour (D = 0) in the same pack goes
    on, finite, exactly as alone."""
    damping = np.array([20.0, 0.0])
    sc = tv.load_scene("downward_slope", {"run.integrator": scheme, "run.dt": 4e-3, "run.duration": 1.0})
    sim = _sim(sc, n_vehicles=2, per_vehicle={"vehicle.spring_damping": damping}, lanes=2)
    rec = sim.run()
    st = sim.body_state()
    assert st["status"][0] != 0 and st["status"][1] == 0
    assert 0 < st["diverged_step"][0] < 50 and st["diverged_step"][1] < 0
    com = rec.as_arrays()["body_com"]
    assert np.all(np.isnan(com[-1, 0])) and np.all(np.isfinite(com[:, 1]))
    sim.step(25)                                   # frozen: more steps leave it where it is
    st2 = sim.body_state()
    for key in ("x", "v", "L", "R"):
        np.testing.assert_array_equal(st2[key][0], st[key][0])
    assert not np.array_equal(st2["x"][1], st["x"][1])
    alone = _sim(sc, per_vehicle={"vehicle.spring_damping": damping[1:]})
    alone.run()
    np.testing.assert_array_equal(alone.body_state()["x"][0], st["x"][1])


def test_default_scheme_given_explicitly_is_the_paper_bit_for_bit():
    """plain_ground at the paper's dt, 0.1 s: run.integrator = "semi_implicit_euler" given
    explicitly equals the scene without the key, every record and the final state."""
    base = {"run.dt": 5e-5, "run.duration": 0.1}
    runs = []
    for extra in ({}, {"run.integrator": "semi_implicit_euler"}):
        sim = tv.Simulator(tv.load_scene("plain_ground", {**base, **extra}), n_vehicles=1)
        assert sim.integrator == "semi_implicit_euler"
        runs.append((sim.run().as_arrays(), sim.body_state()))
    (r0, s0), (r1, s1) = runs
    assert r0.keys() == r1.keys() and s0.keys() == s1.keys()
    for k in r0:
        np.testing.assert_array_equal(r0[k], r1[k])
    for k in s0:
        np.testing.assert_array_equal(s0[k], s1[k])
    assert r0["body_vel"].shape[0] > 1 and np.abs(r0["body_vel"][-1]).max() > 0.01   # it moved


@pytest.mark.parametrize("scheme", SCHEMES)
def test_vehicle_of_a_batch_equals_it_alone_in_each_scheme(scheme):
    """The new schemes keep the batch property: vehicle 1 of 3 (packed 2 to a SIMD lane
    pack, its neighbours different) equals the same vehicle run alone, bit for bit."""
    base = {"run.integrator": scheme, "run.dt": DAMPED_DT[scheme], "run.duration": 0.2}
    sc = tv.load_scene("step_steer", base)          # damped, steering: every part of the step
    spin = np.array([0.0, 3.0, -2.0])
    batch = tv.Simulator(sc, n_vehicles=3, per_vehicle={"initial.wheel_spin": spin}, lanes=2)
    rb = batch.run().as_arrays()
    alone = tv.Simulator(sc, n_vehicles=1, per_vehicle={"initial.wheel_spin": spin[1:2]}, lanes=1)
    ra = alone.run().as_arrays()
    for k in ("body_com", "body_vel", "wheel_spin", "body_R"):
        np.testing.assert_array_equal(rb[k][:, 1], ra[k][:, 0], err_msg=k)
    assert not np.array_equal(rb["body_com"][:, 0], rb["body_com"][:, 1])


def test_coupled_solve_equals_the_dense_system():
    """implicit_spokes' Schur elimination (spoke_matrices + passes/implicit_spokes, evaluated on
    numbers) gives the solution of the whole 30 x 30 backward-Euler system of 4 wheels and
    the body, with two wheels steered; and its matrices do not change as a wheel spins."""
    from taichi_vehicle.model.build import build_batch
    from taichi_vehicle.sim.passes.implicit_spokes import wheel_part_py
    from taichi_vehicle.model.spoke_matrices import coupled_matrices, spoke_blocks

    b = build_batch(tv.load_scene("downward_slope"), 1)
    h = 2e-3
    m = coupled_matrices(b, h)
    C11, C12, C22 = spoke_blocks(b.rim_offset, b.axle_offset, b.kingpin, b.spring_damping)
    a = 0.37                                  # spin every rim by 0.37 rad about the axle (y)
    Ry = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    for M, Mr in zip((C11, C12, C22), spoke_blocks(b.rim_offset @ Ry.T, b.axle_offset, b.kingpin, b.spring_damping)):
        np.testing.assert_allclose(Mr, M, atol=1e-9 * np.abs(M).max())
    rng = np.random.default_rng(1)
    delta = [0.3, -0.2, 0.0, 0.0]
    fw = [rng.normal(size=6) for _ in range(4)]
    fb = rng.normal(size=6)
    S, rhs, ys, Ts = m["M_b"][0, 0].copy(), h * fb, [], []
    for w in range(4):
        y, r, K, T = wheel_part_py(list(m["A_inv"][0, w].ravel()), list(m["P"][0, w].ravel()),
                                   list(m["G"][0, w].ravel()), np.cos(delta[w]), np.sin(delta[w]),
                                   list(b.kingpin[0, w]), list(h * fw[w]))
        S = S + np.array(K, float).reshape(6, 6)
        rhs = rhs + np.array(r, float)
        ys.append(np.array(y, float))
        Ts.append(np.array([float(t) for t in T]).reshape(6, 6))
    dqb = np.linalg.solve(S, rhs)
    A, bb = np.zeros((30, 30)), np.zeros(30)
    Mw = np.zeros((6, 6))
    Mw[:3, :3] = b.group_mass[0, 0] * np.eye(3)
    Mw[3:, 3:] = b.group_inertia[0, 0]
    for w in range(4):
        i, T = 6 * w, Ts[w]
        A[i:i + 6, i:i + 6] = Mw + h * C11[0, w]
        A[i:i + 6, 24:] = h * C12[0, w] @ T
        A[24:, i:i + 6] = T.T @ (h * C12[0, w].T)
        A[24:, 24:] += T.T @ (h * C22[0, w]) @ T
        bb[i:i + 6] = h * fw[w]
    A[24:, 24:] += m["M_b"][0, 0]
    bb[24:] = h * fb
    x = np.linalg.solve(A, bb)
    np.testing.assert_allclose(dqb, x[24:], atol=1e-12 * np.abs(x).max())
    for w in range(4):
        np.testing.assert_allclose(ys[w] - m["Q"][0, w] @ (Ts[w] @ dqb), x[6 * w:6 * w + 6], atol=1e-12 * np.abs(x).max())
