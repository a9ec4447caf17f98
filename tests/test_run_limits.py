"""Step counts and run lengths: counted in 64 bits, long steps split over launches, and what
cannot be run refused up front (issue 17: ``sim.step(2**32 + 300)`` used to run 300 steps,
``sim.step(2**31 + 5)`` none, ``run.dt = 1e-12`` reported 2e11 steps of a motionless car,
``run.duration = 1e300`` ran forever)."""

import numpy as np
import pytest
import taichi as ti

import taichi_vehicle as tv
import taichi_vehicle.sim.limits as limits
import taichi_vehicle.sim.simulator as simulator
from taichi_vehicle.memory import MemoryLimitError


@pytest.fixture(scope="module", autouse=True)
def _init():
    tv.init(arch="cpu", fp=64)


def _scene(**kw):
    return tv.load_scene("plain_ground", {"run.dt": 1e-3, "run.duration": 0.1, **kw})


def test_a_long_step_is_split_over_launches_with_the_same_bits(monkeypatch):
    sc = _scene()
    whole, split = tv.Simulator(sc), tv.Simulator(sc)
    whole.step(300)
    launches = []
    real = split._launch
    monkeypatch.setattr(simulator, "MAX_LAUNCH_STEPS", 7)
    monkeypatch.setattr(split, "_launch", lambda *a, **kw: (launches.append(a[1]), real(*a, **kw)))
    split.step(300)
    assert max(launches) <= 7 and sum(launches) == 300 and split.step_count == 300
    for k in ("x", "v", "L", "R"):
        np.testing.assert_array_equal(whole.body_state()[k], split.body_state()[k], err_msg=k)


def test_the_kernel_counts_steps_past_two_to_the_31():
    """The throttle schedule reaches full throttle at t = 1 s: 200 steps after 2^31 + 10
    (2.1e6 s) are those of full throttle, bit for bit (a 32-bit count wraps negative, to the
    schedule's start: no throttle)."""
    ramp = _scene(**{"control.throttle": {"t": [0.0, 1.0], "value": [0.0, 1.0]}, "vehicle.driven": "all"})
    late, early = tv.Simulator(ramp), tv.Simulator(ramp)
    full = tv.Simulator(_scene(**{"control.throttle": 1.0, "vehicle.driven": "all"}))
    late.step_count = 2**31 + 10
    for sim in (late, early, full):
        sim.step(200)
    assert late.step_count == 2**31 + 210
    assert late.time == pytest.approx((2**31 + 210) * 1e-3)
    np.testing.assert_array_equal(late.body_state()["L"], full.body_state()["L"])
    assert not np.array_equal(early.body_state()["L"], full.body_state()["L"])


def test_counts_that_cannot_be_run_are_refused():
    sim = tv.Simulator(_scene())
    for bad in (1.5, True, "3"):
        with pytest.raises(TypeError, match="whole number"):
            sim.step(bad)
    with pytest.raises(ValueError, match=">= 0"):
        sim.step(-1)
    sim.step(np.int64(3))
    assert sim.step_count == 3
    sim.step_count = 2**53 - 5
    with pytest.raises(ValueError, match="2\\^53"):
        sim.step(10)
    with pytest.raises(tv.SceneError, match="2\\^53"):
        tv.load_scene("plain_ground", {"run.duration": 1e300})


def test_a_step_too_short_for_the_precision_is_refused():
    limits.check_dt_resolves(5e-5, ti.f32)
    limits.check_dt_resolves(1e-12, ti.f64)
    with pytest.raises(tv.SceneError, match="run.dt = 1e-12 is too short for float32"):
        limits.check_dt_resolves(1e-12, ti.f32)
    with pytest.raises(tv.SceneError, match="run.dt = 1e-17 is too short for float64"):
        tv.Simulator(tv.load_scene("plain_ground", {"run.dt": 1e-17, "run.frame_interval": 1e-17,
                                                    "run.duration": 1e-17}))


def test_records_that_would_not_fit_are_refused_with_both_figures(monkeypatch):
    sim = tv.Simulator(_scene(**{"run.duration": 1e6}))     # 5e7 frames
    monkeypatch.setattr(limits, "available_bytes", lambda: 2**30)
    with pytest.raises(MemoryLimitError, match=r"50,000,001 frames .* need about .* GiB .* but 1.0 GiB"):
        sim.run()
    sim.run(10)                                              # a part of it fits
