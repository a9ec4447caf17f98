"""Vehicles of several bodies joined by joints (config/vehicle.py [[body]], [[joint]];
sim/linked.py): the file's checks, the builder's masses and joint points, the kernel against
the NumPy reference (the paper's scheme: tests/test_vehicles.py; implicit friction here), a
vehicle of a batch against the same vehicle alone, the schemes that
take joints, the drawn rings, and the manoeuvres with known answers (the trailer's circle, the
rover's step)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import taichi_vehicle as tv
from taichi_vehicle.config.integrators import joint_dt_limit, recommended
from taichi_vehicle.errors import SceneError
from taichi_vehicle.model.build import build_batch
from taichi_vehicle.reference.numpy_schemes import ImplicitFrictionReference
from taichi_vehicle.render.common import Topology

from conftest import scene
from helpers import circle_fit

VEHICLES = Path(__file__).resolve().parent.parent / "scenes" / "vehicles"
TRAILER = (VEHICLES / "car_trailer.toml").read_text()

WHEEL = "[[wheel]]\nposition = [0, 0, 0]\n"
TWO = '[[body]]\nname = "a"\n[[body]]\nname = "b"\nmass = 1.0\ncom = [0, 0, 0]\nbox = [1, 1, 1]\n' + WHEEL


def _write(tmp_path, text, name="v.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


# ---------------------------------------------------------------- the file format
@pytest.mark.parametrize("text, msg", [
    (TWO + '[[joint]]\nbodies = ["a", "b"]\nposition = [0, 0, 0]\nstifness = 1.0\n',
     "joint 0: unknown key 'stifness' (did you mean 'stiffness'?)"),
    (TWO + '[[joint]]\nbodies = ["a", "c"]\nposition = [0, 0, 0]\n', "body = 'c': no such body"),
    (TWO + '[[joint]]\nbodies = ["a", "a"]\nposition = [0, 0, 0]\n', "joins two different bodies"),
    (TWO + '[[joint]]\ntype = "pin"\nbodies = ["a", "b"]\nposition = [0, 0, 0]\n', "a pin needs axis"),
    (TWO + '[[joint]]\nbodies = ["a", "b"]\nposition = [0, 0, 0]\naxis = [0, 1, 0]\n', "a ball joint turns freely"),
    (TWO + '[[joint]]\ntype = "hinge"\nbodies = ["a", "b"]\nposition = [0, 0, 0]\n', "type = 'hinge'"),
    (TWO + '[[joint]]\nbodies = ["a", "b"]\n', "joint 0: position"),
    (TWO, "bodies b are joined to nothing"),
    ('[[body]]\nname = "a"\n[[body]]\nname = "b"\n' + WHEEL, "body 1 (b): mass is required"),
    ('[[body]]\nname = "a"\n[[body]]\nname = "a"\nmass = 1.0\n' + WHEEL, "a second body named 'a'"),
    ('[[body]]\nname = "a"\n[[body]]\nname = "b"\nmass = 1.0\n' + WHEEL
     + '[[joint]]\nbodies = ["a", "b"]\nposition = [0, 0, 0]\n', "body 1 (b): a body without wheels needs com"),
    ('[[body]]\nname = "a"\n' + WHEEL + 'body = "trailr"\n', "body = 'trailr': no such body"),
    ('[[body]]\nmass = 1.0\n[[body]]\nname = "b"\n' + WHEEL, "name is required where there are several bodies"),
])
def test_bad_bodies_and_joints_are_refused_naming_the_file_and_part(tmp_path, text, msg):
    p = _write(tmp_path, text)
    with pytest.raises(SceneError) as e:
        tv.load_scene("plain_ground", {"vehicle.file": str(p)})
    assert msg in str(e.value) and "v.toml" in str(e.value)


def test_the_recommended_step_holds_the_joints(tmp_path):
    """Damped spokes with a hitch: the coupled spoke scheme (one solve a body, the joints
    explicit) at its usual step, which the hitch allows; a hitch of 1e8 N/m shortens it."""
    sc = tv.load_scene("trailer_circle")
    rec = recommended(sc)
    assert rec == {"integrator": "implicit_spokes_friction", "dt": 1e-3, "class": "damped"}
    assert rec["dt"] <= joint_dt_limit(sc)
    stiff = tv.load_scene("trailer_circle", {"vehicle.file": str(_write(tmp_path, TRAILER.replace(
        "stiffness = 1e4", "stiffness = 1e8")))})
    assert recommended(stiff)["dt"] <= joint_dt_limit(stiff) < 1e-4
    assert joint_dt_limit(tv.load_scene("cosine_wave")) == np.inf


def test_tilted_steering_axes_refuse_the_coupled_schemes_and_the_recommendation_avoids_them(tmp_path):
    car = (VEHICLES / "car4.toml").read_text().replace("steer = 1.0", "steer = 1.0\ncaster_angle = 5.0")
    p = _write(tmp_path, car, "caster.toml")
    for scheme in ("implicit_spokes", "implicit_spokes_friction"):
        with pytest.raises(SceneError, match="kingpin or caster angles; use one of.*implicit_friction"):
            tv.load_scene("truck_braking", {"vehicle.file": str(p), "run.integrator": scheme})
    rec = recommended(tv.load_scene("truck_braking", {"vehicle.file": str(p)}))   # damped spokes
    assert rec["integrator"] == "implicit_friction" and rec["class"] == "tilted" and rec["dt"] < 1e-4


# ---------------------------------------------------------------- the builder
def test_the_builder_places_the_bodies_and_the_joint_points():
    sc = tv.load_scene("trailer_circle", {"initial.yaw": 30.0})
    b = build_batch(sc, 2, {"vehicle.body.1.mass": np.array([0.5, 0.8]),
                            "vehicle.joint.0.position": np.array([[-2.5, 0, 0], [-2.6, 0, 0.1]])})
    W = 6
    assert b.n_wheels == W and b.n_bodies == 2 and b.n_joints == 1 and b.x.shape == (2, W + 2, 3)
    assert b.group_mass[:, W].tolist() == pytest.approx([1.0, 1.0])
    assert b.group_mass[:, W + 1].tolist() == pytest.approx([0.5, 0.8])
    assert b.hosts().tolist() == [0, 0, 0, 0, 1, 1]
    # the trailer's centre of mass where the file puts it: 2.4 m behind the car's (x = 0 in the file)
    local = (b.x[:, W + 1] - b.x[:, W]) @ b.R[0, W]
    assert local[0] == pytest.approx([-4.9, 0.0, 0.2])
    # its box inertia scales with its per-vehicle mass
    assert b.group_inertia[1, W + 1, 2, 2] / b.group_inertia[0, W + 1, 2, 2] == pytest.approx(0.8 / 0.5)
    # the joint's two copies start at one point, each vehicle's own
    jp = b.joint_positions()
    assert np.abs(jp[:, 0] - jp[:, 1]).max() < 1e-12
    assert ((jp[:, 0] - b.x[:, W]) @ b.R[0, W])[1] == pytest.approx([-2.6, 0.0, 0.1])
    # a ball joint: no angular spring, a pin: the file's
    assert b.joint_gain[0, 0].tolist() == [1e4, 50.0, 0.0, 0.0]


def test_a_rover_chassis_without_wheels_weighs_its_mass():
    sc = tv.load_scene("step_climb")
    b = build_batch(sc, 1)
    W = 6
    assert b.n_bodies == 5 and b.topology()[3][0] == ("pin", 0, 1)
    assert b.group_mass[0, W:].tolist() == pytest.approx([1.0, 0.2, 0.2, 0.2, 0.2])
    assert b.group_mass[0].sum() == pytest.approx(1.8 + 6 * 0.1)
    assert b.joint_gain[0, :, 2].tolist() == [1e3] * 4


# ---------------------------------------------------------------- the kernel
def test_implicit_friction_with_a_hitch_matches_its_reference(f64):
    """implicit_friction (the undamped class's scheme) with the hitch, against its reference
    (test_implicit_friction.py's tolerances)."""
    sc = scene("cosine_wave", vehicle__file="car_trailer", run__integrator="implicit_friction", run__dt=1e-3)
    pv = {"initial.wheel_spin": np.array([3.0, 6.0])}
    sim = tv.Simulator(sc, n_vehicles=2, per_vehicle=pv)
    ref = ImplicitFrictionReference(sc, build_batch(sc, 2, pv))
    for _ in range(10):
        sim.step(100)
        ref.step(100)
        st = sim.body_state()
        np.testing.assert_allclose(st["x"], ref.x, rtol=0, atol=1e-10)
        np.testing.assert_allclose(st["v"], ref.v, rtol=0, atol=1e-9)
    assert np.abs(ref.v[:, 7]).max() > 0.2               # the trailer moved


def test_vehicle_i_of_a_trailer_batch_is_the_vehicle_alone(f64):
    """(Two vehicles: the kind of the scene smoke test, compiled once.)"""
    sc = scene("trailer_circle", run__duration=0.3)
    pv = {"vehicle.body.1.mass": np.array([0.5, 0.9]), "vehicle.joint.0.stiffness": np.array([1e4, 5e3]),
          "vehicle.wheel.4.radius": np.array([1.0, 0.8])}
    batch = tv.Simulator(sc, n_vehicles=2, per_vehicle=pv).run().as_arrays()
    alone = tv.Simulator(sc, n_vehicles=1, per_vehicle={k: v[1:2] for k, v in pv.items()}).run().as_arrays()
    for k in ("body_com", "wheel_spin", "link_com", "link_R"):
        np.testing.assert_array_equal(batch[k][:, 1:2], alone[k], err_msg=k)
    assert batch["link_com"].shape == (16, 2, 1, 3) and batch["link_R"].shape == (16, 2, 1, 3, 3)
    # a reset of vehicle 1 with another trailer (by name): the same as that vehicle alone
    sim = tv.Simulator(sc, n_vehicles=2, per_vehicle=pv)
    sim.step(500)
    sim.reset_vehicles(np.array([False, True]), {"vehicle.body.trailer.mass": [0.7]})
    one = tv.Simulator(sc, n_vehicles=1, per_vehicle={**{k: v[1:2] for k, v in pv.items()},
                                                       "vehicle.body.1.mass": np.array([0.7])})
    sim.step(500)
    one.step(500)
    for k in ("x", "v", "L"):
        np.testing.assert_array_equal(sim.body_state()[k][1:2], one.body_state()[k], err_msg=k)


def test_the_rings_of_the_bodies_meet_at_the_hitch():
    sc = tv.load_scene("trailer_circle")
    b = build_batch(sc, 1)
    topo = Topology.of_batch(b)
    n = b.n_points
    assert topo.n_points == b.n_drawn == n + 2
    hitch = {n, n + 1}
    ends = {int(i) for line in topo.body for i in line}
    assert hitch <= ends                                     # each body's ring goes through its copy
    assert Topology.of_batch(build_batch(tv.load_scene("cosine_wave"), 1)).n_points == 88


def test_the_trailer_circle_at_the_recommended_scheme_and_step(f64):
    """implicit_spokes_friction at dt = 1e-3 (20x the scene's): the same circles within 1 %
    (measured: hitch 6.905 against 6.915 m, trailer axle 6.289 against 6.291 m)."""
    base = tv.load_scene("trailer_circle")
    rec = recommended(base)
    sc = scene("trailer_circle", run__integrator=rec["integrator"], run__dt=rec["dt"])
    a = tv.Simulator(sc, n_vehicles=1).run().as_arrays()
    r_h, r_t = _circles(sc, a)
    assert r_h == pytest.approx(6.915, rel=0.01) and r_t == pytest.approx(6.291, rel=0.01)


def _circles(sc, a) -> tuple:
    """The steady radii (after 15 s) of the hitch and of the trailer's axle centre."""
    b = build_batch(sc, 1)
    hitch = a["body_com"][:, 0] + np.einsum("fij,j->fi", a["body_R"][:, 0], b.joint_anchor[0, 0, 0])
    axle_local = b.kingpin[0, 4:].mean(axis=0)               # the trailer's wheel centres from its COM
    axle = a["link_com"][:, 0, 0] + np.einsum("fij,j->fi", a["link_R"][:, 0, 0], axle_local)
    steady = a["t"] > 15.0
    return circle_fit(hitch[steady, :2])[1], circle_fit(axle[steady, :2])[1]


# ---------------------------------------------------------------- manoeuvres
def test_trailer_axle_circle_is_sqrt_hitch_radius2_minus_lt2(f64):
    """Steady low-speed circle: the trailer's axle centre on sqrt(R_h^2 - L_t^2), R_h the
    hitch's radius, L_t = 3 m (within 5 %; measured 1.000)."""
    sc = scene("trailer_circle")
    a = tv.Simulator(sc, n_vehicles=1).run().as_arrays()
    r_h, r_t = _circles(sc, a)
    b = build_batch(sc, 1)
    axle_local = b.kingpin[0, 4:].mean(axis=0)
    L_t = np.linalg.norm(b.joint_anchor[0, 0, 1] - axle_local)
    assert L_t == pytest.approx(3.0)
    assert r_t == pytest.approx(np.sqrt(r_h ** 2 - L_t ** 2), rel=0.05)
    assert r_t < r_h - 0.3                                   # the trailer cuts inside


def test_the_rover_climbs_a_step_the_car_of_its_wheels_cannot(f64):
    """Both with wheels of radius 0.5 m and the same drive (scenes/step_climb.toml): a step of
    0.3 m both climb, one of 0.5 m only the rover (its rockers lift a wheel at a time)."""
    h = {"ground.params.h": np.array([0.3, 0.5])}
    x = {}
    for vehicle in ("rover6", "car4"):
        sc = scene("step_climb", vehicle__file=vehicle)
        a = tv.Simulator(sc, n_vehicles=2, per_vehicle=h).run().as_arrays()
        x[vehicle] = a["body_com"][-1, :, 0]
    assert (x["rover6"] > 4.0).all()
    assert x["car4"][0] > 4.0 and x["car4"][1] < 2.0


def test_parts_by_name_vary_per_vehicle_in_one_batch():
    from taichi_vehicle.sweep.spec import resolve_key
    sc = tv.load_scene("trailer_circle")
    for named, index in (("vehicle.body.trailer.mass", "vehicle.body.1.mass"),
                         ("vehicle.joint.hitch.stiffness", "vehicle.joint.0.stiffness"),
                         ("vehicle.wheel.trailer_left.radius", "vehicle.wheel.5.radius")):
        info = resolve_key(sc, named)
        assert info.name == index and info.per_vehicle, named
    assert resolve_key(sc, "vehicle.joint.hitch.position[2]").component == 2
    b = build_batch(sc, 2, {"vehicle.body.trailer.mass": np.array([0.3, 0.6])})
    assert b.group_mass[:, -1].tolist() == pytest.approx([0.3, 0.6])
    with pytest.raises(Exception, match="cannot be varied"):
        resolve_key(sc, "vehicle.inline")
