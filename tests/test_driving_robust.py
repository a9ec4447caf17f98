"""Driving inputs as a new user gives them (issue 17): schedules replaced at run time with
another knot count, repeated schedule times as step changes (scene and set_schedule alike),
bad control names and per-vehicle keys with suggestions, controls swept like every other
per-vehicle key, and a folder named like a bundled scene."""

import os

import numpy as np
import pytest

import taichi_vehicle as tv
from taichi_vehicle.cli import app as cli
from taichi_vehicle.sweep import resolve_spec


@pytest.fixture(scope="module", autouse=True)
def _init():
    tv.init(arch="cpu", fp=64)


def _scene(**kw):
    return tv.load_scene("plain_ground", {"run.dt": 1e-3, "run.duration": 0.2, **kw})


def test_set_schedule_takes_fewer_knots_and_knots_makes_room_for_more():
    two = {"t": [0.0, 0.1], "value": [0.0, 1.0]}
    sc = _scene(**{"control.throttle": two, "vehicle.driven": "all"})
    ref = tv.Simulator(sc)                      # compiled for 2 knots
    ref.step(150)
    sim = tv.Simulator(_scene(**{"vehicle.driven": "all"}), knots=4)
    assert sim.control.n_knots == 4
    sim.control.set_schedule("throttle", two["t"], two["value"])
    sim.step(150)
    np.testing.assert_array_equal(sim.body_state()["L"], ref.body_state()["L"])
    # four knots where there is room for four; more are refused naming the room
    sim.control.set_schedule("steer", [0.0, 0.05, 0.05, 0.1], [0.0, 0.0, 0.5, 0.5])
    with pytest.raises(ValueError, match=r"5 knots, but this simulator holds 1 to 4 .*knots=N"):
        sim.control.set_schedule("steer", [0, 1, 2, 3, 4], [0, 0, 0, 0, 0])
    with pytest.raises(ValueError, match=r"1 to 4"):
        sim.control.set_schedule("steer", [], [])
    with pytest.raises(ValueError, match="shape"):
        sim.control.set_schedule("steer", [0.0, 1.0], [0.0])
    with pytest.raises(ValueError, match="did you mean 'throttle'"):
        sim.control.set_schedule("throtle", [0.0], [1.0])
    with pytest.raises(ValueError, match="must be numbers"):
        sim.control.set_schedule("brake", ["a"], ["b"])
    with pytest.raises(ValueError, match="knots = 0"):
        tv.Simulator(sc, knots=0)


def test_a_repeated_time_is_a_step_change_in_a_scene_and_in_set_schedule():
    jump = {"t": [0.0, 0.1, 0.1, 1.0], "value": [0.0, 0.0, 1.0, 1.0]}
    a = tv.Simulator(_scene(**{"control.throttle": jump, "vehicle.driven": "all"}))
    b = tv.Simulator(_scene(**{"vehicle.driven": "all"}), knots=4)
    b.control.set_schedule("throttle", jump["t"], jump["value"])
    for s in (a, b):
        s.step(200)
    np.testing.assert_array_equal(a.body_state()["L"], b.body_state()["L"])
    with pytest.raises(tv.SceneError, match="must not decrease"):
        _scene(**{"control.throttle": {"t": [0.0, 0.2, 0.1], "value": [0.0, 1.0, 1.0]}})


def test_reset_vehicles_names_a_bad_key_with_a_suggestion():
    sim = tv.Simulator(_scene(), n_vehicles=2)
    x0 = sim.body_state()["x"].copy()
    with pytest.raises(tv.SceneError, match=r"'ground.frction' .*did you mean 'ground.friction'"):
        sim.reset_vehicles(np.array([True, False]), per_vehicle={"ground.frction": [0.3, 0.3]})
    with pytest.raises(tv.SceneError, match=r"ground.friction = 'x': expected numbers"):
        sim.reset_vehicles(np.array([True, False]), per_vehicle={"ground.friction": "x"})
    sim.reset_vehicles(np.array([True, False]), per_vehicle={"ground.friction": [0.3, 0.3]})
    np.testing.assert_array_equal(sim.body_state()["x"], x0)


def test_controls_are_swept_like_any_per_vehicle_key():
    sc = tv.load_scene("braking")
    spec = resolve_spec(sc, ["control.throttle=0:1:3", "control.brake=0,0.5,1"])
    pts = spec.expand()
    assert pts.n == 9
    np.testing.assert_allclose(np.unique(pts.columns["control.throttle"]), [0.0, 0.5, 1.0])
    sim = tv.Simulator(sc, n_vehicles=9, per_vehicle={k: pts.columns[k] for k in pts.keys})
    v = sim.batch.schedule_v
    np.testing.assert_allclose(v[:, 0, 0], pts.columns["control.throttle"])
    np.testing.assert_allclose(v[:, 1, -1], pts.columns["control.brake"])
    with pytest.raises(Exception, match=r"out of range|must be"):
        tv.Simulator(sc, n_vehicles=1, per_vehicle={"control.brake": np.array([2.0])})


def test_a_folder_named_like_a_bundled_scene_does_not_hide_it(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    os.mkdir("circle")
    out = tmp_path / "o"
    assert cli.main(["run", "circle", "--out", str(out), "--set", "run.duration=0.04", "--quiet"]) == 0
    assert (out / "summary.json").is_file()
    os.mkdir("mine")
    assert cli.main(["run", "mine", "--out", str(tmp_path / "o2"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "is a folder, not a scene file" in err and "Traceback" not in err
    assert not (tmp_path / "o2").exists()
