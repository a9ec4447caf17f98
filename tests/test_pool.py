"""Simulators of one kind share one pool of fields and one compiled kernel (sim/pool.py):
the sharing must not change a single bit, nor let one batch see another's values."""

import gc

import numpy as np
import pytest
import taichi as ti

import taichi_vehicle as tv
from taichi_vehicle.sim.packing import Lanes
from taichi_vehicle.sim.pool import MIN_VEHICLES, capacity_class, registry

from conftest import scene


def _sc(**kw):
    return scene("cosine_wave", run__duration=0.1, **kw)


def _state(sim):
    return [v for _, v in sorted(sim.body_state().items())]


def test_capacity_classes_hold_min_vehicles_then_powers_of_two():
    m = MIN_VEHICLES // 8
    assert [capacity_class(n, 8) for n in (1, m, m + 1, 1000)] == [m, m, 2 * m, 1024]
    assert capacity_class(1, 1) == MIN_VEHICLES and capacity_class(3, 2) == MIN_VEHICLES // 2


def test_lanes_at_an_offset_touch_only_their_packs(f64):
    whole, part = Lanes(24, 4), Lanes(7, 4, p0=3, capacity=6)      # packs 3 and 4 of 6
    f = part.field(ti.f64, (2,))
    assert f.shape == (6, 2)
    whole.put(f, np.full((24, 2), -1.0))
    v = np.random.default_rng(0).normal(size=(7, 2))
    part.put(f, v)
    np.testing.assert_array_equal(part.get(f), v)
    got = whole.get(f)
    np.testing.assert_array_equal(got[12:19], v)
    assert (got[19] == v[6]).all()                                # the pad lane: the last vehicle
    assert (np.delete(got, range(12, 20), axis=0) == -1.0).all()  # the other packs untouched
    part.put_rows([(f, [[5.0, 6.0]])], [2])
    assert (whole.get(f)[14] == [5.0, 6.0]).all() and (whole.get(f)[13] == v[1]).all()


def test_a_second_simulator_of_the_kind_shares_the_kernel_and_keeps_the_bits(f64):
    a = tv.Simulator(_sc(), n_vehicles=5)
    b = tv.Simulator(_sc(initial__wheel_spin=6.0), n_vehicles=7)          # another batch size
    assert a.pool is b.pool and a.kernel is b.kernel and a.lanes.L == b.lanes.L == 2
    assert b.lanes.p0 == a.lanes.p0 + a.lanes.n_packs                       # its own packs
    ra, rb = [], []
    for _ in range(2):                                                      # interleaved
        ra.append(a.advance(2)["body_com"])
        rb.append(b.advance(2)["body_com"])
    solo = tv.Simulator(_sc(), n_vehicles=5)
    rs = [solo.advance(2)["body_com"] for _ in range(2)]
    for x, y in zip(ra, rs):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(rb[-1][:, :5], ra[-1])                        # b is b's own car
    assert a.pool.swaps == 0


def test_batches_that_share_packs_are_saved_and_restored_exactly(f64):
    """More vehicles than the pool holds: the second batch shares packs with the first and
    each is saved and restored at every switch, bit for bit."""
    B = MIN_VEHICLES - 8                            # all but 4 of the pool's packs (2 lanes)
    a = tv.Simulator(_sc(), n_vehicles=B)
    b = tv.Simulator(_sc(initial__wheel_spin=6.0), n_vehicles=B)
    assert a.pool is b.pool and a.lanes.p0 == b.lanes.p0 == 0
    swaps = a.pool.swaps
    got_a, got_b = [], []
    steps_a, steps_b = iter(_script_steps(a, 2.0)), iter(_script_steps(b, 7.0))
    for x, y in zip(steps_a, steps_b):                # one step of each script in turn
        got_a.append(x)
        got_b.append(y)
    assert a.pool.swaps > swaps
    fin_a, fin_b = _state(a), _state(b)
    del a, b
    gc.collect()
    alone = tv.Simulator(_sc(), n_vehicles=B)
    ref = list(_script_steps(alone, 2.0))
    for x, y in zip(got_a, ref):
        np.testing.assert_array_equal(x, y)
    for x, y in zip(fin_a, _state(alone)):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(fin_b[-1], fin_a[-1])


def _script_steps(sim, spin):
    """:func:`_script` one action at a time (a generator), so two batches can interleave."""
    yield sim.advance(2)["body_com"]
    sim.control.set(throttle=0.3, steer=np.linspace(-1, 1, sim.n_vehicles))
    yield sim.model.get("max_steer_angle")
    sim.step(150)
    yield sim.points()
    mask = np.arange(sim.n_vehicles) % 3 == 0
    sim.reset_vehicles(mask, {"initial.wheel_spin": np.full(mask.sum(), spin)})
    yield sim.advance(2)["wheel_spin"]
    yield sim.observe()["velocity"]


def test_a_released_batch_frees_its_packs(f64):
    a = tv.Simulator(_sc(), n_vehicles=5)
    pool, p0 = a.pool, a.lanes.p0
    n = len(pool.leases)
    del a
    gc.collect()
    assert len(pool.leases) == n - 1
    assert tv.Simulator(_sc(), n_vehicles=5).lanes.p0 == p0


def test_a_new_taichi_runtime_drops_the_pools():
    tv.init(arch="cpu", fp=64)
    tv.Simulator(_sc(), n_vehicles=3)
    assert registry()
    tv.init(arch="cpu", fp=64)
    assert not registry()
    sim = tv.Simulator(_sc(), n_vehicles=3)
    assert sim.advance(1)["body_com"].shape == (1, 3, 3)


@pytest.mark.parametrize("other", [{"run__integrator": "implicit_spokes"}, {"vehicle__rim_points": 12}])
def test_other_kinds_get_other_pools(f64, other):
    a = tv.Simulator(_sc(), n_vehicles=5)
    b = tv.Simulator(_sc(**other), n_vehicles=5)
    assert a.pool is not b.pool
