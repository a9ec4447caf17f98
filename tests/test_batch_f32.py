"""In float32 too (the precision of the throughput runs, 8 lanes by default), vehicle i of a
batch equals the same vehicle run alone (one lane), bit for bit."""

import numpy as np
import pytest

import taichi_vehicle as tv
from conftest import scene


@pytest.fixture(scope="module")
def f32():
    tv.init(arch="cpu", fp=32)
    yield


def test_vehicle_i_of_an_f32_batch_equals_it_alone(f32):
    rng = np.random.default_rng(11)
    B = 16
    vals = {"ground.params.A": rng.uniform(0.3, 0.6, B), "initial.wheel_spin": rng.uniform(0, 12, B),
            "control.wheel_torque": rng.uniform(-0.4, 0.4, B), "vehicle.body_mass": rng.uniform(0.5, 2, B)}
    sc = scene("cosine_wave", run__duration=0.25, run__precision="f32")
    batch = tv.Simulator(sc, n_vehicles=B, per_vehicle=vals)
    assert batch.lanes.L > 1                         # vehicles share SIMD lanes
    rb = batch.run().as_arrays()
    alone = tv.Simulator(sc, n_vehicles=1, per_vehicle={k: v[:1] for k, v in vals.items()})
    assert alone.lanes.L == 1
    for i in (0, 5, 15):
        alone.reload(per_vehicle={k: v[i:i + 1] for k, v in vals.items()})
        ra = alone.run().as_arrays()
        for key in ("body_com", "body_vel", "wheel_spin"):
            assert np.array_equal(ra[key][:, 0], rb[key][:, i]), (i, key)
    assert np.ptp(rb["body_com"][-1, :, 0]) > 0.05
