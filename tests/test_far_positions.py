"""float32 far from the origin (issue 17): a heightmap at GIS coordinates (origin = [500000,
4000000]) or with height_offset = 1e10 used to run in float32 with the car never moving (x the
same in all 151 frames, max speed 2.22 m/s reported, status ok). Such a batch is refused with
the figures; the same map near the origin, or in float64, runs and the car moves."""

import numpy as np
import pytest

import taichi_vehicle as tv


@pytest.fixture(scope="module", autouse=True)
def _init():
    tv.init(arch="cpu", fp=32)


@pytest.fixture(scope="module")
def flat_map(tmp_path_factory):
    p = tmp_path_factory.mktemp("maps") / "flat.npy"
    np.save(p, np.zeros((17, 17)))
    return p


def _scene(path, **kw):
    return tv.load_scene("plain_ground", {"ground.kind": "heightmap", "ground.file": str(path),
                                          "run.precision": "f32", "run.dt": 1e-4, "run.duration": 0.2,
                                          "initial.wheel_spin": 2.0, **kw})


@pytest.mark.parametrize("where", [
    {"ground.origin": [500000.0, 4000000.0], "initial.position": [500010.0, 4000010.0, 1.0]},
    {"ground.height_offset": 1e10, "initial.place_on_ground": True},
])
def test_float32_far_from_the_origin_is_refused_with_the_figures(flat_map, where):
    with pytest.raises(tv.SceneError, match=r"m from the origin .* float32 spaces positions .* m apart.*"
                                            r"moves only 0.0001 m a step .* within 419.4 m .*f64"):
        tv.Simulator(_scene(flat_map, **where))


def test_the_same_map_near_the_origin_runs_and_the_car_moves(flat_map):
    sim = tv.Simulator(_scene(flat_map, **{"ground.origin": [-10.0, -10.0], "initial.position": [0.0, 0.0, 1.0]}))
    x = sim.run().as_arrays()["body_com"][:, 0]
    assert np.all(sim.body_state()["status"] == 0)
    assert np.ptp(x[:, 0]) > 0.05
