"""Throttle, brake and steering against textbook figures, with the manoeuvre scenes."""

import numpy as np
import pytest
import taichi as ti

import taichi_vehicle as tv
from conftest import scene
from helpers import circle_fit


def test_braking_distance_is_v2_over_2_mu_g(f64):
    sc = scene("braking")
    sim = tv.Simulator(sc, n_vehicles=1)
    a = sim.run().as_arrays()
    t, x, vx = a["t"], a["body_com"][:, 0, 0], a["body_vel"][:, 0, 0]
    i = int(np.searchsorted(t, 2.0))               # the brake comes on at 2 s
    assert vx[i] > 1.5                              # up to speed first
    j = i + int(np.argmax(vx[i:] <= 0.0))          # first stop
    theory = vx[i] ** 2 / (2 * sc["ground.friction"] * sc["vehicle.gravity"])
    assert x[j] - x[i] == pytest.approx(theory, rel=0.10)
    assert abs(x[-1] - x[j]) < 0.05                 # and it stays stopped
    assert np.abs(a["wheel_spin"][j:, 0]).max() < 1.0   # wheels locked (only the body's pitch)


def test_low_speed_circle_radius_is_wheelbase_over_tan_delta(f64):
    sc = scene("circle")
    sim = tv.Simulator(sc, n_vehicles=1)
    a = sim.run().as_arrays()
    hl = sc["vehicle.half_length"]
    rear = a["body_com"][:, 0] + np.einsum("fij,j->fi", a["body_R"][:, 0], [-hl, 0.0, 0.0])
    _, r = circle_fit(rear[a["t"] > 2.0, :2])
    theory = 2 * hl / np.tan(np.radians(sc["vehicle.max_steer_angle"]))
    assert r == pytest.approx(theory, rel=0.05)
    assert a["body_omega"][-1, 0, 2] > 0                # steer > 0 turns left (counter-clockwise)


def test_parked_car_does_not_creep_on_a_slope_friction_can_hold(f64):
    sc = scene("park_on_slope")
    sim = tv.Simulator(sc, n_vehicles=1)
    a = sim.run().as_arrays()
    t, com = a["t"], a["body_com"][:, 0]
    i = int(np.searchsorted(t, 1.0))               # after it has settled on its springs
    assert np.linalg.norm(com[-1] - com[i]) < 0.01  # 5 s
    # the same car with the brakes off rolls away
    free = tv.Simulator(scene("park_on_slope", control__brake=0.0, run__duration=2.0), n_vehicles=1)
    b = free.run().as_arrays()
    assert np.linalg.norm(b["body_com"][-1, 0] - b["body_com"][0, 0]) > 1.0


def test_steer_rate_limit_and_command(f64):
    sc = scene("plain_ground", control__steer=1.0, vehicle__steer_rate=90.0, vehicle__max_steer_angle=30.0,
               run__duration=0.5)
    sim = tv.Simulator(sc, n_vehicles=2)
    sim.control.set(steer=np.array([1.0, -0.5]))
    sim.step(2000)                                  # 0.1 s at 90 deg/s: 9 degrees
    ang = np.degrees(sim.body_state()["steer_angle"])
    assert ang == pytest.approx([9.0, -9.0], abs=1e-6)
    sim.step(10000)                                 # 0.6 s: reached the command
    assert np.degrees(sim.body_state()["steer_angle"]) == pytest.approx([30.0, -15.0], abs=1e-6)


def test_motor_limit_holds_wheel_speed(f64):
    sc = scene("plain_ground", initial__wheel_spin=0.0, control__throttle=1.0, vehicle__max_wheel_speed=2.0,
               vehicle__spring_stiffness=200.0, vehicle__spring_damping=20.0, ground__damping=20.0, run__duration=3.0)
    sim = tv.Simulator(sc, n_vehicles=1)
    a = sim.run().as_arrays()
    rear = a["wheel_spin"][a["t"] > 2.0, 0, 2:]
    assert rear.max() < 2.2 and rear.mean() > 1.6


def test_schedules_are_piecewise_linear(f64):
    from taichi_vehicle.sim.lanes import load_rows
    from taichi_vehicle.sim.passes.eval_controls import schedule_value
    T = np.array([0.0, 1.0, 1.0, 3.0])
    V = np.array([0.0, 1.0, -0.5, 0.5])
    tq = np.array([-1.0, 0.0, 0.25, 0.999, 1.0, 1.001, 2.0, 3.0, 4.0])
    f = ti.Vector.field(1, ti.f64, shape=(4,))
    g = ti.Vector.field(1, ti.f64, shape=(4,))
    f.from_numpy(T[:, None])
    g.from_numpy(V[:, None])

    @ti.kernel
    def k(tt: ti.types.ndarray(), out: ti.types.ndarray()):
        for i in range(tt.shape[0]):
            out[i] = schedule_value(load_rows(f, (), 4), load_rows(g, (), 4), ti.Vector([tt[i]]))[0]

    out = np.zeros_like(tq)
    k(tq, out)
    # linear between knots, held outside, a jump at the repeated time 1.0 (value at 1.0 is 1)
    want = [0.0, 0.0, 0.25, 0.999, 1.0, -0.4995, 0.0, 0.5, 0.5]
    assert out == pytest.approx(want, abs=1e-12)


def test_bad_control_inputs_give_clear_errors_or_documented_clips(f64):
    sim = tv.Simulator(scene("plain_ground", run__duration=0.1), n_vehicles=3)
    with pytest.raises(ValueError, match="non-finite"):
        sim.control.set(throttle=[0.0, np.nan, 0.0])
    with pytest.raises(ValueError, match="expected a number or 3 values"):
        sim.control.set(steer=np.zeros(4))
    sim.control.set(throttle=[2.0, -3.0, 0.5], brake=-1.0)      # clipped to the ranges
    v = sim.control.schedule_v
    got = sim.control.lanes.get(v)[:, :, 0]
    assert got[:, 0].tolist() == [1.0, -1.0, 0.5] and got[:, 1].tolist() == [0.0, 0.0, 0.0]
    sim.step(100)
    assert np.isfinite(sim.body_state()["x"]).all()


def test_schedule_keys_are_checked(tmp_path):
    from taichi_vehicle.config.scene import SceneError
    with pytest.raises(SceneError, match="times must not decrease"):
        scene("plain_ground", control__steer={"t": [0.0, 1.0, 0.5], "value": [0.0, 0.5, 0.5]})
    with pytest.raises(SceneError, match=r"control.brake.value\[1\].*out of range"):
        scene("plain_ground", control__brake={"t": [0.0, 1.0], "value": [0.0, 2.0]})
    with pytest.raises(SceneError, match="did you mean 'value'"):
        scene("plain_ground", control__throttle={"t": [0.0], "values": [1.0]})


def test_per_vehicle_schedules_and_delays(f64):
    sc = scene("plain_ground", control__brake={"t": [0.0, 1.0], "value": [0.0, 1.0]}, run__duration=0.1)
    sim = tv.Simulator(sc, n_vehicles=3, per_vehicle={"control.brake_delay": np.array([0.0, 0.5, 2.0]),
                                                     "control.brake": np.array([[0.0, 1.0], [0.0, 0.5], [0.0, 1.0]])})
    b = sim.batch
    assert b.schedule_t[:, 1].tolist() == [[0.0, 1.0], [0.5, 1.5], [2.0, 3.0]]
    assert b.schedule_v[:, 1].tolist() == [[0.0, 1.0], [0.0, 0.5], [0.0, 1.0]]


def test_wheel_roles_are_data_in_the_model(f64):
    sim = tv.Simulator(scene("plain_ground", vehicle__driven="front", run__duration=0.1), n_vehicles=1)
    m = sim.model
    assert m.get("wheel_driven").tolist() == [[1.0, 1.0, 0.0, 0.0]]
    assert m.get("wheel_steered").tolist() == [[1.0, 1.0, 0.0, 0.0]]
    assert m.get("wheel_braked").tolist() == [[1.0, 1.0, 1.0, 1.0]]
    # a car whose rear wheels steer: change the model, not the kernel
    m.set("wheel_steered", np.array([[0.0, 0.0, 1.0, 1.0]]))
    sim.control.set(steer=1.0)
    sim.step(4000)
    pts = sim.points()[0]
    n = sim.n_rim
    axle = pts[4 * n:].reshape(4, 2, 3)
    d = axle[:, 1] - axle[:, 0]
    yaw_front = np.arctan2(-d[0, 0], d[0, 1])
    yaw_rear = np.arctan2(-d[2, 0], d[2, 1])
    assert abs(yaw_front) < 0.02 and yaw_rear > 0.3


def test_observations(f64):
    sim = tv.Simulator(scene("cosine_wave", run__duration=0.1), n_vehicles=2,
                       per_vehicle={"initial.yaw": np.array([0.0, 90.0])})
    o = sim.observe()
    assert o["quat"][0] == pytest.approx([1, 0, 0, 0]) and o["quat"][1] == pytest.approx([np.sqrt(0.5), 0, 0, np.sqrt(0.5)])
    assert o["wheel_spin"][0] == pytest.approx([4.0] * 4)       # the scene's 4 rad/s
    h = sim.ground_heights([[0.0, 0.0], [1.0, 0.0]])
    x0 = o["position"][:, 0]
    assert h[0] == pytest.approx(0.5 * np.cos([x0[0], x0[0] + 1.0]))
    assert h[1] == pytest.approx(0.5 * np.cos([x0[1], x0[1]]))  # heading +y: x unchanged
    assert o["velocity_body"][1] == pytest.approx(o["R"][1].T @ o["velocity"][1])


def test_reset_vehicles_resets_only_those(f64):
    sim = tv.Simulator(scene("cosine_wave", run__duration=0.1), n_vehicles=3)
    x0 = sim.body_state()["x"].copy()
    sim.step(1000)
    moved = sim.body_state()["x"].copy()
    sim.reset_vehicles(np.array([False, True, False]), per_vehicle={"ground.params.A": np.array([9.0, 0.2, 9.0])})
    now = sim.body_state()["x"]
    assert np.array_equal(now[1], x0[1]) and np.array_equal(now[[0, 2]], moved[[0, 2]])
    assert sim.batch.ground_params[:, 0].tolist() == [0.5, 0.2, 0.5]


def test_a_reset_vehicle_is_the_same_vehicle_run_alone(f64):
    sc = scene("cosine_wave", run__duration=0.1)
    A = np.array([0.5, 0.5, 0.5])
    sim = tv.Simulator(sc, n_vehicles=3, per_vehicle={"ground.params.A": A})
    sim.step(1500)
    before = sim.body_state()
    sim.reset_vehicles(np.array([False, True, False]), per_vehicle={"ground.params.A": np.array([0.3])})
    assert A.tolist() == [0.5, 0.5, 0.5]                          # the caller's array untouched
    sim.step(800)
    alone = tv.Simulator(sc, n_vehicles=1, per_vehicle={"ground.params.A": np.array([0.3])})
    alone.step(800)
    got, want = sim.body_state(), alone.body_state()
    for k in ("x", "v", "L", "R", "omega"):
        assert np.array_equal(got[k][1], want[k][0]), k
    other = tv.Simulator(sc, n_vehicles=3, per_vehicle={"ground.params.A": A})
    other.step(1500)
    other.step(800)                                 # (each launch ends re-orthonormalising)
    assert np.array_equal(got["x"][[0, 2]], other.body_state()["x"][[0, 2]])
    assert not np.array_equal(before["x"][1], got["x"][1])
