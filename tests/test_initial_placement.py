"""Initial placement: the penetration check, initial.place_on_ground, the bundled scenes' starts."""

import numpy as np
import pytest

import taichi_vehicle as tv
from conftest import scene
from taichi_vehicle.model.placement import (PENETRATION_TOLERANCE, check_initial_placement, ground_numpy,
                                    initial_penetration, penetration_tolerance, point_depths)
from taichi_vehicle.ground import numpy_function, parse_ground
from taichi_vehicle.config.scene import SCENES_DIR

# scenes kept on purpose with the original scripts' start inside the ground
ORIGINAL_STARTS = {"parabola_original_launch"}


def signed_distance(b, sc):
    """(B, n_points) H/|grad H| of every initial point, from the SymPy-printed NumPy gradient."""
    X = b.point_positions()
    H, Hx, Hy, Hz = numpy_function(sc.ground_expr)(X[..., 0], X[..., 1], X[..., 2],
                                                   b.ground_params[:, None, :])
    return H / np.sqrt(Hx**2 + Hy**2 + Hz**2)


@pytest.mark.parametrize("source, names", [
    ("z", ()),
    ("z - tan(angle*pi/180)*x", ("angle",)),
    ("z - A*cos(k*x)", ("A", "k")),
    ("z - c*sqrt(x**2 + y**2)", ("c",)),
    ("z - a*x**2", ("a",)),
    ("z**3 + z - 0.3*sin(x)*exp(-y**2)", ()),
    ("z*exp(0.1*x) - atan2(y, 2 + x)*sinh(0.3*y) + abs(x)/(1 + y**2) - log(2 + cos(x))**1.5"
     " + tanh(x*y) - asin(0.1*x) + acos(0.1*y) + atan(x) + tan(0.1*x) + cosh(0.2*y) + x**(y/3)/10"
     " - q/e + pi", ("q",)),
])
def test_ground_numpy_matches_the_sympy_printed_function(source, names):
    g = parse_ground(source, names)
    rng = np.random.default_rng(1)
    x, y, z = rng.uniform(0.05, 3, (3, 7, 11))
    y = y - 1.5
    p = rng.uniform(0.1, 1.0, (7, 1, max(1, len(names))))
    ours = ground_numpy(g)(x, y, z, p)
    ref = numpy_function(g)(x, y, z, p)
    for a, r in zip(ours, ref):
        assert a.shape == (7, 11)
        np.testing.assert_allclose(a, r, rtol=1e-12, atol=1e-12)


def test_initial_penetration_of_known_starts():
    # plain ground: the rims touch, nothing below
    b = tv.build_batch(scene("plain_ground"))
    assert initial_penetration(b, scene("plain_ground"))[0] == 0.0
    # 0.3 m lower: the lowest rim points 0.3 m deep; on a 30-degree slope the same along the normal
    sc = scene("plain_ground", initial__position=[0, 0, 0.7])
    assert initial_penetration(tv.build_batch(sc), sc) == pytest.approx([0.3])
    sc = scene("downward_slope", initial__position=[0, 0, 1.1547005383792515 - 0.2])
    assert initial_penetration(tv.build_batch(sc), sc) == pytest.approx([0.2 * np.cos(np.radians(30))])
    # per vehicle, each with its own ground parameters: H = z - A cos(x) at the valley x = pi
    sc = scene("cosine_wave")
    A = np.array([0.1, 0.5, 0.7, 0.8])
    b = tv.build_batch(sc, 4, {"ground.params.A": A})
    d = initial_penetration(b, sc)
    assert d.shape == (4,) and d[0] == 0 and d[1] == 0 and 0.02 < d[2] < d[3] < 0.1
    np.testing.assert_allclose(d, np.maximum(0, -signed_distance(b, sc).min(1)), atol=1e-12)


def test_the_parabola_and_cone_of_the_original_start_inside_the_ground():
    for name, depth in (("parabola", 0.11285), ("cone", 0.07221)):
        sc = scene(name, initial__place_on_ground=False)
        b = tv.build_batch(sc)
        d, warning = check_initial_placement(b, sc)
        assert d[0] == pytest.approx(depth, abs=1e-5)
        assert "below the ground" in warning and f"{depth:.3g} m deep" in warning
        assert "initial.place_on_ground = true" in warning
        e = 0.5 * sc["ground.stiffness"] * (np.maximum(point_depths(b, sc), 0) ** 2).sum()
        assert e == pytest.approx({"parabola": 52.57, "cone": 7.14}[name], abs=0.01)


def test_tolerance():
    b = tv.build_batch(scene("plain_ground"))
    assert PENETRATION_TOLERANCE == 1e-3
    assert penetration_tolerance(b) == pytest.approx([1e-3])
    b = tv.build_batch(scene("plain_ground"), 2, {"vehicle.wheel_radius": np.array([0.05, 2.0])})
    assert penetration_tolerance(b) == pytest.approx([5e-4, 1e-3])
    # just inside the tolerance: no warning; just beyond it: a warning naming the vehicle
    sc = scene("plain_ground")
    pos = np.array([[0, 0, 1 - 0.0009], [0, 0, 1 - 0.0011], [0, 0, 1.0]])
    d, w = check_initial_placement(tv.build_batch(sc, 3, {"initial.position": pos}), sc)
    assert d == pytest.approx([0.0009, 0.0011, 0.0]) and "1 of 3 vehicles" in w and "vehicle 1" in w
    d, w = check_initial_placement(tv.build_batch(sc, 1, {"initial.position": pos[:1]}), sc)
    assert w is None


def test_every_bundled_scene_starts_on_or_above_the_ground():
    names = sorted(p.stem for p in SCENES_DIR.glob("*.toml"))
    assert ORIGINAL_STARTS <= set(names)
    for n in names:
        sc = tv.load_scene(n)
        b = tv.build_batch(sc)
        d, warning = check_initial_placement(b, sc)
        if n in ORIGINAL_STARTS:
            assert d[0] > 0.1 and "below the ground" in warning, n
        else:
            assert d[0] <= PENETRATION_TOLERANCE and warning is None, (n, d)
    for n in ("parabola", "cone"):                    # placed: touching, to round-off
        sc = tv.load_scene(n)
        b = tv.build_batch(sc)
        assert abs(signed_distance(b, sc).min()) < 1e-9 and b.placement_shift[0] > 0.05


def placed(name, n=1, per_vehicle=None, **overrides):
    sc = scene(name, initial__place_on_ground=True, **overrides)
    return sc, tv.build_batch(sc, n, per_vehicle)


@pytest.mark.parametrize("name, overrides", [
    ("parabola", {}),
    ("cone", {}),
    ("downward_slope", {"initial__position": [0.0, 0.0, 3.0]}),     # 1.85 m too high: lowered
    ("upward_slope", {"initial__position": [2.0, 0.0, 0.2]}),       # deep inside: raised
    ("cosine_wave", {}),                                            # 2.8 cm above: lowered
    ("cosine_wave", {"initial__position": [1.0, 0.0, 0.3], "initial__roll": 10.0,
                     "initial__yaw": 35.0}),
    ("plain_ground", {"initial__pitch": 20.0, "initial__position": [0.0, 0.0, -1.0]}),
])
def test_place_on_ground_touches_the_ground(name, overrides):
    sc, b = placed(name, **overrides)
    dist = signed_distance(b, sc)
    assert abs(dist.min()) < 1e-6                     # the brief's bound; in fact round-off
    assert abs(dist.min()) < 1e-11
    assert initial_penetration(b, sc)[0] < 1e-11
    assert check_initial_placement(b, sc)[1] is None


def test_placement_moves_the_whole_vehicle_along_z_only():
    b = tv.build_batch(scene("cone"))                 # the scene places it
    ref = tv.build_batch(scene("cone", initial__place_on_ground=False))
    s = b.placement_shift[0]
    assert s == pytest.approx(0.0807, abs=1e-4) and np.array_equal(ref.placement_shift, [0.0])
    assert np.allclose(b.x[..., 2] - ref.x[..., 2], s, atol=1e-12)       # all five groups
    assert np.array_equal(b.x[..., :2], ref.x[..., :2])
    for k in ("v", "L", "R"):
        assert np.array_equal(getattr(b, k), getattr(ref, k))


def test_placement_per_vehicle_with_its_own_ground_and_pose():
    rng = np.random.default_rng(3)
    B = 64
    A = np.linspace(0.05, 0.8, B)
    pos = np.stack([rng.uniform(0, 2 * np.pi, B), rng.uniform(-1, 1, B), rng.uniform(-2, 3, B)], 1)
    pv = {"ground.params.A": A, "initial.position": pos, "initial.pitch": rng.uniform(-20, 20, B),
          "vehicle.wheel_radius": rng.uniform(0.3, 1.2, B)}
    sc, b = placed("cosine_sweep", B, pv)
    dist = signed_distance(b, sc)
    assert np.abs(dist.min(1)).max() < 1e-9
    # the result of one vehicle does not depend on the others
    sc1, b1 = placed("cosine_sweep", 1, {k: v[17:18] for k, v in pv.items()})
    assert b1.placement_shift[0] == pytest.approx(b.placement_shift[17], abs=1e-12)


@pytest.mark.parametrize("H, params", [
    ("z**3 + z - 0.3*sin(x)", {}),                     # not linear in z
    ("exp(z) - 1 - 0.2*x*y", {}),
    ("z - a*x**2 - b*y**2", {"a": 0.1, "b": 0.3}),
])
def test_placement_on_custom_grounds(tmp_path, H, params):
    p = tmp_path / "g.toml"
    par = ", ".join(f"{k} = {v}" for k, v in params.items())
    p.write_text(f'[ground]\nH = "{H}"\n' + (f"params = {{ {par} }}\n" if par else "") +
                 "[initial]\nposition = [0.7, 0.4, 1.5]\nplace_on_ground = true\nroll = 5.0\n")
    sc = tv.load_scene(p)
    b = tv.build_batch(sc, 2, {"initial.position": np.array([[0.7, 0.4, 1.5], [0.2, -0.3, -0.8]])})
    assert np.abs(signed_distance(b, sc).min(1)).max() < 1e-9


def test_placement_refuses_a_ground_that_never_ends(tmp_path):
    p = tmp_path / "g.toml"
    p.write_text('[ground]\nH = "-z"\n[initial]\nplace_on_ground = true\n')   # solid above
    with pytest.raises(tv.SceneError, match="found no vertical shift"):
        tv.build_batch(tv.load_scene(p))
