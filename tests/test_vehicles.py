"""Vehicles from vehicle files (config/vehicle.py): the file format's checks, the topology
(wheel count) carried through builder, kernel, records and the NumPy reference, and
manoeuvres with known answers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import taichi_vehicle as tv
from taichi_vehicle.errors import SceneError
from taichi_vehicle.model.build import build_batch
from taichi_vehicle.reference import NumpyReference

from conftest import scene
from helpers import circle_fit

BUS = """
name = "bus"
description = "two axles, small front wheels, big driven rear wheels"
[body]
mass = 2.0
[[wheel]]
position = [2.0, -1.1, 0.0]
radius = 0.5
steer = 1.0
[[wheel]]
position = [2.0, 1.1, 0.0]
radius = 0.5
steer = 1.0
[[wheel]]
position = [-2.0, -1.1, 0.2]
radius = 0.7
half_axle = 0.3
mass = 0.2
driven = 1.0
[[wheel]]
position = [-2.0, 1.1, 0.2]
radius = 0.7
half_axle = 0.3
mass = 0.2
driven = 1.0
"""


def _write(tmp_path, text, name="v.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


# ---------------------------------------------------------------- the file format
@pytest.mark.parametrize("text, msg", [
    ("[[wheel]]\nposition = [0, 0, 0]\nradious = 1.0\n", "unknown key 'radious' (did you mean 'radius'?)"),
    ("[[wheel]]\nradius = 1.0\n", "wheel 0: position = [x, y, z]"),
    ("[[wheel]]\nposition = [0, 0, 0]\nsteer = 2.0\n", "wheel 0: steer"),
    ("[[wheel]]\nposition = [0, 0, 0]\nmass = -1\n", "wheel 0: mass"),
    ("name = 'x'\n", "at least one [[wheel]]"),
    ("wheels = 3\n[[wheel]]\nposition = [0, 0, 0]\n", "unknown key 'wheels' (did you mean 'wheel'?)"),
    ("[body]\nmas = 1.0\n[[wheel]]\nposition = [0, 0, 0]\n", "[body]: unknown key 'mas'"),
    ("[body]\nbox = [1, 1, 1]\ninertia = [1, 1, 1]\n[[wheel]]\nposition = [0, 0, 0]\n", "box or inertia, not both"),
    ("[body]\ninertia = [1, 1, 3]\n[[wheel]]\nposition = [0, 0, 0]\n", "not the moments of a body"),
    ("[body]\nbox = [1, 2, 0]\n[[wheel]]\nposition = [0, 0, 0]\n", "every value must be > 0"),
])
def test_bad_vehicle_files_are_refused_naming_the_file_wheel_and_key(tmp_path, text, msg):
    p = _write(tmp_path, text)
    with pytest.raises(SceneError) as err:
        tv.load_scene("plain_ground", {"vehicle.file": str(p)})
    assert msg in str(err.value) and "v.toml" in str(err.value)


def test_a_misspelt_bundled_vehicle_gets_a_suggestion():
    with pytest.raises(SceneError, match="did you mean 'truck6'"):
        tv.load_scene("plain_ground", {"vehicle.file": "truk6"})


def test_the_car_only_layout_keys_are_refused_beside_a_file():
    with pytest.raises(SceneError, match="vehicle.half_length describes the paper's car"):
        tv.load_scene("plain_ground", {"vehicle.file": "trike", "vehicle.half_length": 2.0})
    with pytest.raises(SceneError, match="3 torques for a vehicle of 6 wheels"):
        tv.load_scene("plain_ground", {"vehicle.file": "truck6", "control.wheel_torque": [1.0, 2.0, 3.0]})


def test_a_vehicle_file_relative_to_its_scene(tmp_path):
    _write(tmp_path, BUS, "bus.toml")
    sc = _write(tmp_path, '[vehicle]\nfile = "bus.toml"\n', "s.toml")
    s = tv.load_scene(str(sc))
    assert s.n_wheels == 4 and s.vehicle.name == "bus" and s["vehicle.body_mass"] == 2.0
    assert s["vehicle.wheel.2.radius"] == 0.7 and s["vehicle.wheel.0.half_axle"] == s["vehicle.half_axle"]


# ---------------------------------------------------------------- builder: masses, inertia, topology
def test_the_builder_places_a_bus_from_its_file(tmp_path):
    sc = tv.load_scene("plain_ground", {"vehicle.file": str(_write(tmp_path, BUS, "bus.toml"))})
    b = build_batch(sc, 2, {"vehicle.wheel.3.radius": np.array([0.7, 0.8])})
    assert b.n_wheels == 4 and b.body == 4 and b.n_points == 4 * (sc["vehicle.rim_points"] + 2)
    np.testing.assert_allclose(b.group_mass[0], [0.1, 0.1, 0.2, 0.2, 2.0])
    # rim points on a circle of the wheel's radius about its centre; the rim's inertia m r^2 about its axle
    r = np.linalg.norm(b.rim_offset, axis=-1)
    np.testing.assert_allclose(r[0], np.array([0.5, 0.5, 0.7, 0.7])[:, None] * np.ones(r.shape[2]))
    np.testing.assert_allclose(r[1, 3], 0.8)
    np.testing.assert_allclose(b.group_inertia[0, 2, 1, 1], 0.2 * 0.7**2)
    # the body: 2.0 kg in the 8 axle points, its centre of mass their mean
    ends = b.axle_offset[0]
    assert np.allclose(ends.mean(axis=0), 0.0) and np.allclose(b.axle_mass[0], 0.25)
    I = 0.25 * sum(np.dot(e, e) * np.eye(3) - np.outer(e, e) for e in ends)
    np.testing.assert_allclose(b.group_inertia[0, 4], I)
    assert np.allclose(b.wheel_steered[0], [1, 1, 0, 0]) and np.allclose(b.wheel_driven[0], [0, 0, 1, 1])
    assert b.wheelbase[0] == pytest.approx(4.0)             # steered axle to the fixed one


def test_a_body_of_given_centre_and_box_and_per_vehicle_wheel_positions(tmp_path):
    text = BUS.replace("mass = 2.0", "mass = 2.0\ncom = [0.1, 0.0, 0.3]\nbox = [4.0, 2.0, 1.0]")
    sc = tv.load_scene("plain_ground", {"vehicle.file": str(_write(tmp_path, text, "bus.toml"))})
    pos = np.array([[-2.0, -1.1, 0.2], [-2.5, -1.1, 0.1]])
    b = build_batch(sc, 2, {"vehicle.wheel.2.position": pos, "vehicle.body_mass": np.array([2.0, 4.0])})
    for i, m in enumerate((2.0, 4.0)):              # a uniform box of 4 x 2 x 1 m about its centre
        np.testing.assert_allclose(b.group_inertia[i, 4], m / 12 * np.diag([2**2 + 1, 4**2 + 1, 4**2 + 2**2]))
    np.testing.assert_allclose(b.kingpin[:, 2], pos - [0.1, 0.0, 0.3])     # wheel centres from the COM
    np.testing.assert_allclose(b.kingpin[:, 0], [[1.9, -1.1, -0.3]] * 2)
    from taichi_vehicle.sweep.spec import resolve_key
    info = resolve_key(sc, "vehicle.wheel.2.position[0]")
    assert info.per_vehicle and info.component == 0


ROOF = (Path(__file__).resolve().parent.parent / "scenes" / "vehicles" / "car4.toml").read_text() + """
[body]
contacts = [[1.5, 1.0, 1.3], [1.5, -1.0, 1.3], [-1.5, 1.0, 1.3], [-1.5, -1.0, 1.3]]
"""


def test_a_flipped_vehicle_lands_on_its_body_contact_points(f64, tmp_path):
    """The car with four roof points 1.3 m above its axles (its rims reach 1.0 m), upside
    down on the plane: it rests on the roof points, its centre 1.3 m up; without them on its
    rims, 1.0 m up. The kernel matches the NumPy reference with them."""
    roof = _write(tmp_path, ROOF, "roof.toml")
    z = {}
    for name, file in (("roof", str(roof)), ("car", "car4")):
        sc = scene("plain_ground", vehicle__file=file, initial__roll=180.0, initial__place_on_ground=True,
                   ground__damping=20.0, vehicle__spring_damping=2.0, run__duration=1.5)
        a = tv.Simulator(sc, n_vehicles=1).run().as_arrays()
        z[name] = a["body_com"][-1, 0, 2]
    assert z["roof"] == pytest.approx(1.3, abs=0.02) and z["car"] == pytest.approx(1.0, abs=0.05)
    sc = scene("cosine_wave", vehicle__file=str(roof), initial__roll=170.0, initial__place_on_ground=True,
               ground__friction=0.0, run__duration=0.2)
    sim, ref = tv.Simulator(sc, n_vehicles=2), NumpyReference(sc, build_batch(sc, 2), stick_speed=0.1)
    sim.step(1500)
    ref.step(1500)
    assert ref.body_contacts > 0                            # the roof points touched
    for k in ("x", "v", "L"):
        scale = np.abs(ref.body_state()[k]).max()
        assert np.abs(sim.body_state()[k] - ref.body_state()[k]).max() <= 1e-9 * scale, k


def test_car4_as_a_file_is_the_car_bit_for_bit(f64):
    keys = scene("cosine_wave", run__duration=0.1)
    file = scene("cosine_wave", run__duration=0.1, vehicle__file="car4")
    a, b = tv.Simulator(keys, n_vehicles=3), tv.Simulator(file, n_vehicles=3)
    ra, rb = a.advance(3), b.advance(3)
    for k in ra:
        np.testing.assert_array_equal(ra[k], rb[k], err_msg=k)


# ---------------------------------------------------------------- kernel against the NumPy reference
@pytest.mark.parametrize("vehicle, spin, mu", [("trike", 10.0, 0.0), ("truck6", 6.0, 0.5)])
def test_the_kernel_matches_the_numpy_reference_on_other_vehicles(f64, vehicle, spin, mu):
    """To round-off while no contact sticks (test_reference.py says why; the trike's contacts
    stick within 20 steps in this valley with friction, so it runs frictionless)."""
    sc = scene("cosine_wave", vehicle__file=vehicle, initial__wheel_spin=spin, ground__friction=mu,
               run__duration=0.2)
    _matches_the_reference(sc, 3)


@pytest.mark.parametrize("name, mu", [("trailer_circle", 0.5), ("step_climb", 0.0)])
def test_the_kernel_matches_the_numpy_reference_with_joints(f64, name, mu):
    """The car with a trailer on its ball hitch (on its circle's plane), the rover on its four
    pins (over its step, frictionless: its contacts stick with friction); the commands off (the
    reference has no motor or steering). The joints hold within a centimetre."""
    sc = scene(name, initial__wheel_spin=6.0, ground__friction=mu, control__throttle=0.0, control__steer=0.0,
               initial__velocity=[1.0, 0.0, 0.0], run__duration=0.2)
    sim = _matches_the_reference(sc, 2)
    X, n = sim.points(), sim.batch.n_points
    assert sim.batch.n_joints and np.abs(X[:, n::2] - X[:, n + 1::2]).max() < 0.01


def _matches_the_reference(sc, B: int):
    """B vehicles of ``sc`` (extra wheel torques 0, 0.4, 0.8, ...), 2,000 steps in 4 launches:
    the kernel within 1e-9 of the NumPy reference while no contact sticks."""
    pv = {"control.wheel_torque": 0.4 * np.arange(B)}
    sim = tv.Simulator(sc, n_vehicles=B, per_vehicle=pv)
    ref = NumpyReference(sc, build_batch(sc, B, pv), stick_speed=0.1)
    for _ in range(4):
        sim.step(500)
        ref.step(500)
    assert (ref.first_stick_step < 0).all()
    st = sim.body_state()
    for k in ("x", "v", "L"):
        scale = np.abs(ref.body_state()[k]).max()
        assert np.abs(st[k] - ref.body_state()[k]).max() <= 1e-9 * scale, k
    assert st["x"].shape == (B, sc.n_wheels + sc.n_bodies, 3)
    return sim


def test_vehicle_i_of_a_truck_batch_is_the_truck_alone(f64):
    sc = scene("truck_braking", run__duration=0.2)
    pv = {"vehicle.wheel.2.radius": np.array([0.5, 0.55, 0.45]), "vehicle.body_mass": np.array([3.0, 2.0, 4.0])}
    batch = tv.Simulator(sc, n_vehicles=3, per_vehicle=pv).run().as_arrays()
    alone = tv.Simulator(sc, n_vehicles=1, per_vehicle={k: v[1:2] for k, v in pv.items()}).run().as_arrays()
    for k in ("body_com", "wheel_spin", "wheel_normal_force"):
        np.testing.assert_array_equal(batch[k][:, 1:2], alone[k], err_msg=k)
    assert batch["wheel_spin"].shape[-1] == 6


# ---------------------------------------------------------------- manoeuvres
def test_truck_braking_distance_is_v2_over_2_mu_g(f64):
    sc = scene("truck_braking")
    a = tv.Simulator(sc, n_vehicles=1).run().as_arrays()
    t, x, vx = a["t"], a["body_com"][:, 0, 0], a["body_vel"][:, 0, 0]
    i = int(np.searchsorted(t, 2.0))
    assert vx[i] > 1.0
    j = i + int(np.argmax(vx[i:] <= 0.0))
    theory = vx[i] ** 2 / (2 * sc["ground.friction"] * sc["vehicle.gravity"])
    assert x[j] - x[i] == pytest.approx(theory, rel=0.10)
    assert np.abs(a["wheel_spin"][j:, 0]).max() < 1.0        # all six wheels locked


def test_trike_circle_radius_is_wheelbase_over_tan_delta(f64):
    sc = scene("trike_circle")
    a = tv.Simulator(sc, n_vehicles=1).run().as_arrays()
    kp = build_batch(sc, 1).kingpin[0]                      # wheel centres from the body's COM
    rear = a["body_com"][:, 0] + np.einsum("fij,j->fi", a["body_R"][:, 0], kp[1:].mean(axis=0))
    _, r = circle_fit(rear[a["t"] > 2.0, :2])
    theory = 3.0 / np.tan(np.radians(sc["vehicle.max_steer_angle"]))
    assert r == pytest.approx(theory, rel=0.05)
    assert a["body_omega"][-1, 0, 2] > 0


def test_a_sweep_over_vehicle_files_runs_each_wheel_count_as_its_own_batch(tmp_path):
    import csv

    from taichi_vehicle.cli import app as cli
    out = tmp_path / "sw"
    rc = cli.main(["sweep", "plain_ground", "--vary", "vehicle.file=car4,trike", "--vary",
                   "vehicle.max_drive_torque=0,1", "--set", "run.duration=0.1", "--out", str(out), "--quiet"])
    assert rc == 0
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert sorted({r["vehicle.file"] for r in rows}) == ["car4", "trike"] and len(rows) == 4
    assert all(r["diverged"] == "0" for r in rows)



# ---------------------------------------------------------------- per-wheel spokes, steering axes
CAR4 = (Path(__file__).resolve().parent.parent / "scenes" / "vehicles" / "car4.toml").read_text()


def _car4_with(front: str = "", rear: str = "") -> str:
    """car4.toml with lines added to its front wheels' and its rear wheels' tables."""
    out = []
    for block in CAR4.split("[[wheel]]"):
        if "steer = 1.0" in block:
            block = block.rstrip("\n") + "\n" + front + "\n"
        elif "driven = 1.0" in block:
            block = block.rstrip("\n") + "\n" + rear + "\n"
        out.append(block)
    return "[[wheel]]".join(out)


def test_each_wheel_has_its_own_spokes_in_the_kernel_and_the_reference(f64, tmp_path):
    p = _write(tmp_path, _car4_with(rear="spring_stiffness = 60.0\nspring_damping = 0.5"), "stiff.toml")
    sc = scene("cosine_wave", vehicle__file=str(p), initial__wheel_spin=6.0, run__duration=0.2)
    pv = {"vehicle.wheel.0.spring_stiffness": np.array([20.0, 35.0])}
    b = build_batch(sc, 2, pv)
    assert b.spring_stiffness.tolist() == [[20.0, 20.0, 60.0, 60.0], [35.0, 20.0, 60.0, 60.0]]
    assert b.spring_damping[:, 2:].tolist() == [[0.5, 0.5]] * 2 and (b.spring_damping[:, :2] == 0.0).all()
    sim, ref = tv.Simulator(sc, n_vehicles=2, per_vehicle=pv), NumpyReference(sc, b, stick_speed=0.1)
    for _ in range(4):
        sim.step(500)
        ref.step(500)
    assert (ref.first_stick_step < 0).all()
    for k in ("x", "v", "L"):
        scale = np.abs(ref.body_state()[k]).max()
        assert np.abs(sim.body_state()[k] - ref.body_state()[k]).max() <= 1e-9 * scale, k


def test_a_wheel_turns_about_its_kingpin_and_caster_axis(f64, tmp_path):
    """Front wheels with caster 10 deg and kingpin inclination 8 deg, steered: their axle ends
    turn about the tilted axis through the wheel centre (Rodrigues), so a steered wheel
    cambers; with the axes vertical (the same file without the angles) it does not."""
    from taichi_vehicle.sim.observe import wheel_angles
    p = _write(tmp_path, _car4_with(front="caster_angle = 10.0\nkingpin_angle = 8.0"), "caster.toml")
    sc = scene("plain_ground", vehicle__file=str(p), control__steer=0.8, run__duration=0.2)
    b = build_batch(sc, 1)
    k = b.steer_axis[0, 1]                                   # the front left wheel's axis
    assert k == pytest.approx(np.array([-np.tan(np.radians(10)), -np.tan(np.radians(8)), 1.0])
                              / np.linalg.norm([np.tan(np.radians(10)), np.tan(np.radians(8)), 1.0]))
    assert (b.steer_axis[0, 2:] == [0.0, 0.0, 1.0]).all()
    sim = tv.Simulator(sc, n_vehicles=1)
    sim.step(2000)
    st = sim.body_state()
    W = 4
    R, xb = st["R"][0, W], st["x"][0, W]
    delta = wheel_angles(b, st["steer_angle"])[0, 1]
    assert abs(delta) > 0.3
    X = sim.points()[0]
    a = W * b.n_rim + 2
    got = (X[a:a + 2] - xb) @ R                              # the two axle ends, body frame
    kp = b.kingpin[0, 1]
    e = b.axle_offset[0, 2:4] - kp
    c, s = np.cos(delta), np.sin(delta)
    want = kp + e * c + np.cross(k, e) * s + np.outer(e @ k, k) * (1 - c)
    assert np.abs(got - want).max() < 1e-12
    axle = (got[1] - got[0]) / np.linalg.norm(got[1] - got[0])
    assert abs(axle[2]) > 0.05                               # cambered
    with pytest.raises(SceneError, match="kingpin or caster"):
        tv.load_scene("plain_ground", {"vehicle.file": str(p), "run.integrator": "implicit_spokes"})


def test_a_vehicle_inline_in_its_scene(tmp_path):
    """[vehicle.inline]: a vehicle file's tables in the scene itself, checked as strictly."""
    trike = (Path(__file__).resolve().parent.parent / "scenes" / "vehicles" / "trike.toml").read_text()
    inline = trike.replace("[[wheel]]", "[[vehicle.inline.wheel]]").replace('name = "trike"', "")
    inline = inline.replace('description = "one steered front wheel, two driven rear wheels"', "")
    text = "[run]\nduration = 0.1\n[vehicle]\nwheel_radius = 0.8\n[vehicle.inline]\nname = \"trike3\"\n" + inline
    sc = tv.load_scene(str(_write(tmp_path, text, "scene.toml")))
    assert sc.n_wheels == 3 and sc.vehicle.name == "trike3"
    b = build_batch(sc, 2, {"vehicle.wheel.0.radius": np.array([0.8, 0.9])})
    assert np.linalg.norm(b.rim_offset[:, 0, 0], axis=-1) == pytest.approx([0.8, 0.9])
    bad = text.replace("steer = 1.0", "steer = 1.0\nsteeer = 2.0", 1)
    with pytest.raises(SceneError, match=r"\[vehicle.inline\]: wheel 0 \(front\): unknown key 'steeer'"):
        tv.load_scene(str(_write(tmp_path, bad, "bad.toml")))
    both = text.replace("[vehicle]\n", "[vehicle]\nfile = \"trike\"\n")
    with pytest.raises(SceneError, match="vehicle.file or \\[vehicle.inline\\], not both"):
        tv.load_scene(str(_write(tmp_path, both, "both.toml")))
