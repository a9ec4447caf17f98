"""Vehicle i of a batch with mixed parameters equals the same vehicle run alone, bit for bit;
a diverging vehicle is frozen and marked while the others go on."""

import numpy as np
import pytest

import taichi_vehicle as tv
from conftest import scene

pytestmark = pytest.mark.usefixtures("f64")


def mixed(n, rng):
    return {
        "ground.params.A": rng.uniform(0.1, 0.7, n),
        "ground.params.k": rng.uniform(0.8, 1.2, n),
        "ground.friction": rng.uniform(0.2, 1.0, n),
        "ground.damping": rng.uniform(0.0, 5.0, n),
        "vehicle.body_mass": rng.uniform(0.5, 2.0, n),
        "vehicle.wheel_radius": rng.uniform(0.8, 1.2, n),
        "vehicle.spring_damping": rng.uniform(0.0, 1.0, n),
        "initial.wheel_spin": rng.uniform(0.0, 15.0, n),
        "initial.yaw": rng.uniform(-30, 30, n),
        "control.wheel_torque": rng.uniform(-0.5, 0.5, (n, 4)),
    }


def test_vehicle_i_of_a_batch_equals_it_alone():
    rng = np.random.default_rng(7)
    B = 64
    vals = mixed(B, rng)
    sc = scene("cosine_wave", run__duration=0.4)
    batch = tv.Simulator(sc, n_vehicles=B, per_vehicle=vals)
    rb = batch.run().as_arrays()
    sb = batch.body_state()
    alone = tv.Simulator(sc, n_vehicles=1, per_vehicle={k: v[:1] for k, v in vals.items()})
    for i in (0, 17, 63):
        alone.reload(per_vehicle={k: v[i:i + 1] for k, v in vals.items()})
        ra = alone.run().as_arrays()
        sa = alone.body_state()
        for key in ("body_com", "body_vel", "wheel_spin"):
            assert np.array_equal(ra[key][:, 0], rb[key][:, i]), (i, key)
        for key in ("x", "v", "L", "R"):
            assert np.array_equal(sa[key][0], sb[key][i]), (i, key)
    # and the vehicles really differ from each other
    assert np.ptp(rb["body_com"][-1, :, 0]) > 0.1


def test_a_diverging_vehicle_is_frozen_and_the_others_go_on():
    sc = scene("plain_ground", run__duration=0.2)
    stiff = np.array([20.0, 1e9, 20.0])              # vehicle 1: spokes far too stiff for dt
    sim = tv.Simulator(sc, n_vehicles=3, per_vehicle={"vehicle.spring_stiffness": stiff})
    a = sim.run().as_arrays()
    st = sim.body_state()
    assert list(st["status"]) == [0, 1, 0]
    assert 0 < st["diverged_step"][1] < sim.step_count
    assert np.isnan(a["body_com"][-1, 1]).all()
    assert np.isfinite(a["body_com"][:, [0, 2]]).all()
    assert np.array_equal(a["body_com"][:, 0], a["body_com"][:, 2])


@pytest.mark.parametrize("name", ["cosine_wave", "plain_ground"])
def test_lane_widths_give_the_same_bits(name):
    # One vehicle per thread, and 2 or 4 in SIMD lanes (the plane's contact is then computed
    # branch-free): without fast-math the compiler may not reorder, so the bits are the same.
    sc = scene(name, run__duration=0.3)
    spins = np.array([3.0, 7.0, 11.0])
    a = [tv.Simulator(sc, n_vehicles=3, per_vehicle={"initial.wheel_spin": spins}, lanes=L).run()
         .as_arrays()["body_com"] for L in (1, 2, 4)]
    assert np.array_equal(a[0], a[1]) and np.array_equal(a[0], a[2])
    assert np.ptp(a[0][-1, :, 0]) > 0.05


def test_default_lanes_follow_the_batch():
    import taichi as ti

    from taichi_vehicle.sim.simulator import default_lanes
    assert default_lanes(1, ti.f32, threads=2) == 1
    assert default_lanes(3, ti.f32, threads=2) == 1
    assert default_lanes(4, ti.f32, threads=2) == 2
    assert default_lanes(16, ti.f32, threads=2) == 8
    assert default_lanes(4096, ti.f32, threads=2) == 8
    assert default_lanes(4096, ti.f64, threads=2) == 2
    assert default_lanes(3, ti.f64, threads=2) == 1
    assert default_lanes(16, ti.f32, threads=16) == 1         # a pack for each of 16 threads
