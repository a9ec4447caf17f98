"""Heightmap grounds in the simulator (the Taichi half; the NumPy half is tests/test_terrain.py):
the kernel's interpolation against the NumPy reference, a sampled cosine against the analytic
cosine experiment, scene errors, relative files, off-grid clamping, mixed-terrain batches
(bit for bit), resets and the render mesh."""

import numpy as np
import pytest
import taichi as ti

import taichi_vehicle as tv
from taichi_vehicle.model.build import build_batch
from taichi_vehicle.sim.fields import Lanes
from taichi_vehicle.sim.lanes import load_rows
from taichi_vehicle.sim.passes.sample_heightmap import sample_heightmap
from taichi_vehicle.terrain import Heightmap, TerrainSet, sample_function
from taichi_vehicle.sim.terrain_field import TerrainField

from helpers import bicubic_polynomial

pytestmark = pytest.mark.usefixtures("f64")


def _hm_overrides(files, size, origin):
    return {"ground.kind": "heightmap", "ground.file": files, "ground.size": list(size),
            "ground.origin": list(origin)}


# ---------------------------------------------------------------- 1. kernel vs NumPy
def _kernel_samples(ts, index, X, Y, lanes_width):
    """(h, hx, hy) of sample_heightmap in a Taichi kernel: vehicle b (its terrain index[b])
    at the points X[b], Y[b] (B, N)."""
    B, N = X.shape
    lanes = Lanes(B, lanes_width)
    tf = TerrainField(ts, index, ti.f64, lanes)
    xs, ys = lanes.field(ti.f64, (N,)), lanes.field(ti.f64, (N,))
    out = [lanes.field(ti.f64, (N,)) for _ in range(3)]
    lanes.put(xs, X)
    lanes.put(ys, Y)
    oh, ohx, ohy = out
    L = lanes.L

    @ti.kernel
    def k():
        for pk, n in ti.ndrange(lanes.n_packs, N):
            gi = load_rows(tf.grid_i, (pk,), 3)
            gf = load_rows(tf.grid_f, (pk,), 7)
            x = xs[pk, n]
            h, hx, hy = sample_heightmap(tf.nodes, ti.static(L), gi, gf, x, ys[pk, n], x == x)
            oh[pk, n] = h
            ohx[pk, n] = hx
            ohy[pk, n] = hy

    k()
    # lane layout (n_packs, N, L) -> (B, N)
    return [np.moveaxis(f.to_numpy(), -1, 1).reshape(-1, N)[:B] for f in out]


def test_kernel_matches_numpy_reference_on_several_terrains():
    rng = np.random.default_rng(3)
    hms = [Heightmap(rng.normal(size=(9, 6)), (2.0, 1.3), (-0.7, 0.4), "a"),
           Heightmap(0.3 * rng.normal(size=(5, 11)), (1.1, 3.0), (0.3, -1.5), "b"),
           Heightmap(rng.normal(size=(4, 4)), (0.5, 0.9), (2.0, 3.0), "c")]
    assert all(hm.dx != hm.dy for hm in hms)
    ts = TerrainSet(hms)
    index = np.array([0, 1, 2, 1, 0])        # lanes of one pack on different terrains
    B, N = index.size, 400
    X, Y = np.empty((B, N)), np.empty((B, N))
    for b in range(B):
        hm = hms[index[b]]
        nx, ny = hm.shape
        X[b] = hm.origin[0] + hm.size[0] * rng.uniform(-0.3, 1.3, N)   # in and off the grid
        Y[b] = hm.origin[1] + hm.size[1] * rng.uniform(-0.3, 1.3, N)
        m = N // 4                                                    # nodes and edges exactly
        X[b, :m] = hm.origin[0] + rng.integers(-1, nx + 1, m) * hm.dx
        Y[b, :m] = hm.origin[1] + rng.integers(-1, ny + 1, m) * hm.dy
        X[b, :4], Y[b, 4:8] = hm.origin[0] + hm.size[0], hm.origin[1] + hm.size[1]
        X[b, 8:12] = hm.origin[0] + 50.0                              # far off
    off = np.zeros((B, N), dtype=bool)
    for b in range(B):
        hm = hms[index[b]]
        off[b] = (X[b] < hm.origin[0]) | (X[b] > hm.origin[0] + hm.size[0]) | \
                 (Y[b] < hm.origin[1]) | (Y[b] > hm.origin[1] + hm.size[1])
    assert 0.2 < off.mean() < 0.6
    want = ts.evaluate(index[:, None], X, Y)
    for L in (1, 2, 4):
        got = _kernel_samples(ts, index, X, Y, L)
        for name, g, w in zip(("h", "hx", "hy"), got, want):
            scale = np.abs(w).max()
            assert np.allclose(g, w, rtol=0, atol=1e-12 * scale), (L, name, np.abs(g - w).max())
    # the terrains really differ: the lanes read their own terrain
    wrong = ts.evaluate(np.zeros((B, 1), dtype=np.int64), X, Y)[0]
    assert np.abs(wrong[1] - want[0][1]).max() > 0.1


def test_kernel_reproduces_a_bicubic_polynomial():
    rng = np.random.default_rng(5)
    f, grad = bicubic_polynomial(rng)

    hm = sample_function(f, (3.0, 1.7), (-1.2, 0.5), (13, 9), "bicubic")
    ts = TerrainSet([hm])
    X = (-1.2 + 3.0 * rng.uniform(size=(3, 300)))
    Y = (0.5 + 1.7 * rng.uniform(size=(3, 300)))
    h, hx, hy = _kernel_samples(ts, np.zeros(3, dtype=np.int64), X, Y, 2)
    gx, gy = grad(X, Y)
    scale = np.abs(hm.heights).max()
    assert np.allclose(h, f(X, Y), rtol=0, atol=1e-12 * scale)
    assert np.allclose(hx, gx, rtol=0, atol=1e-11 * scale)
    assert np.allclose(hy, gy, rtol=0, atol=1e-11 * scale)


# ---------------------------------------------------------------- 2. sampled cosine
COS_SIZE, COS_ORIGIN, COS_SHAPE = (40.0, 10.0), (-10.0, -5.0), (801, 201)


def _speed(overrides):
    sc = tv.load_scene("cosine_wave", {"run.duration": 1.0, **overrides})
    r = tv.Simulator(sc, n_vehicles=1).run().as_arrays()
    assert np.isfinite(r["body_com"]).all()
    return np.linalg.norm(r["body_vel"][:, 0], axis=-1)


def _rel_rms(a, b):
    return np.sqrt(np.mean((a - b) ** 2)) / np.mean(a)


def _save_sampled(path, fn):
    hm = sample_function(fn, size=COS_SIZE, origin=COS_ORIGIN, shape=COS_SHAPE)
    np.save(path, hm.heights)
    return str(path)


@pytest.fixture(scope="module")
def cosine_speed(f64):
    """The bundled analytic cosine experiment's speed curve over its first second."""
    return _speed({})


def test_sampled_cosine_reproduces_the_cosine_experiment(tmp_path, cosine_speed):
    """The cosine ground z = 0.5 cos(x) sampled every 0.05 m gives the speed curve of the
    analytic cosine scene (same dt) within 1 % RMS over the mean speed (0.12 % measured).
    Only the first second is compared: the cosine run is chaotic after about 1 s (a 1e-6 m
    change of the start changes its speed curve), so later differences mean nothing."""
    f = _save_sampled(tmp_path / "cos.npy", lambda X, Y: 0.5 * np.cos(X))
    ref = cosine_speed
    hm = _speed(_hm_overrides(f, COS_SIZE, COS_ORIGIN))
    assert ref.mean() > 0.5 and np.ptp(ref) > 0.5     # the car really moves over the waves
    assert _rel_rms(ref, hm) < 0.01


def test_heightmap_combined_with_an_expression(tmp_path, cosine_speed):
    """H = z - heightmap(x, y) - 0.1 sin(3x) on the sampled cosine against the heightmap of
    0.5 cos(x) + 0.1 sin(3x) sampled (first second, see above; 0.004 % measured)."""
    cos = _save_sampled(tmp_path / "cos.npy", lambda X, Y: 0.5 * np.cos(X))
    both = _save_sampled(tmp_path / "both.npy", lambda X, Y: 0.5 * np.cos(X) + 0.1 * np.sin(3 * X))
    combined = _speed({"ground.H": "z - heightmap(x, y) - 0.1*sin(3*x)", "ground.file": cos,
                       "ground.size": list(COS_SIZE), "ground.origin": list(COS_ORIGIN)})
    sampled = _speed(_hm_overrides(both, COS_SIZE, COS_ORIGIN))
    assert _rel_rms(sampled, combined) < 0.01
    # and the extra term matters (so the comparison can fail): ~47 % from the plain cosine
    assert _rel_rms(sampled, cosine_speed) > 0.1


# ---------------------------------------------------------------- 3. bad input
@pytest.fixture
def files(tmp_path):
    from PIL import Image
    np.save(tmp_path / "nan.npy", np.array([[0.0, 1.0], [np.nan, 2.0]]))
    np.save(tmp_path / "three.npy", np.zeros((3, 3, 3)))
    np.save(tmp_path / "ok.npy", np.zeros((5, 4)))
    np.save(tmp_path / "ok2.npy", np.ones((5, 4)))
    Image.fromarray(np.zeros((4, 5, 3), np.uint8), "RGB").save(tmp_path / "rgb.png")
    return tmp_path


@pytest.mark.parametrize("name, words", [
    ("nope.npy", ["no such file"]),
    ("nan.npy", ["non-finite"]),
    ("three.npy", ["2-D", "3-D"]),
    ("rgb.png", ["RGB", "greyscale"]),
])
def test_bad_heightmap_files_name_the_file(files, name, words):
    path = str(files / name)
    with pytest.raises(tv.SceneError) as e:
        tv.Simulator(tv.load_scene("plain_ground", {"ground.kind": "heightmap", "ground.file": path}),
                     n_vehicles=1)
    msg = str(e.value)
    assert path in msg and all(w in msg for w in words), msg


@pytest.mark.parametrize("overrides, words", [
    ({"ground.H": "z - heightmap(x, 2*y)", "ground.file": "ok.npy"}, ["heightmap", "(x, y)"]),
    ({"ground.kind": "heightmap"}, ["ground.file", "ground.terrain", "either"]),
    ({"ground.kind": "heightmap", "ground.file": "ok.npy", "ground.terrain": "fractal"},
     ["only one of", "ground.file", "ground.terrain"]),
    ({"ground.kind": "plane", "ground.file": "ok.npy"}, ["ground.file", "heightmap"]),
    ({"ground.kind": "plane", "ground.terrain": "fractal"}, ["ground.terrain", "heightmap"]),
    ({"ground.kind": "heightmap", "ground.terrain": "fractal",
      "ground.terrain_params.roughnes": 0.5}, ["roughnes", "did you mean 'roughness'"]),
    ({"ground.kind": "heightmap", "ground.terrain": "fractal",
      "ground.terrain_params.roughness": 1.5}, ["roughness", "1.5"]),
])
def test_bad_ground_keys(files, overrides, words):
    ov = {k: (str(files / v) if k == "ground.file" else v) for k, v in overrides.items()}
    with pytest.raises(tv.SceneError) as e:
        tv.load_scene("plain_ground", ov)
    assert all(w in str(e.value) for w in words), str(e.value)


def test_terrain_index_beyond_the_files_names_the_vehicle(files):
    ov = _hm_overrides([str(files / "ok.npy"), str(files / "ok2.npy")], (4, 3), (-2, -1.5))
    sc = tv.load_scene("plain_ground", ov)
    with pytest.raises(tv.SceneError) as e:
        build_batch(sc, 3, {"ground.terrain_index": np.array([0, 1, 2])})
    assert "vehicle 2" in str(e.value) and "terrain_index" in str(e.value), str(e.value)
    with pytest.raises(tv.SceneError) as e:
        tv.load_scene("plain_ground", {**ov, "ground.terrain_index": -1})
    assert "terrain_index" in str(e.value)
    # in range: fine, and each vehicle gets its terrain
    b = build_batch(sc, 3, {"ground.terrain_index": np.array([1, 0, 1])})
    assert list(b.terrain_index) == [1, 0, 1] and list(b.ground_params[:, -1]) == [1, 0, 1]
    # a fractional index is refused, not truncated
    with pytest.raises(tv.SceneError, match=r"vehicle 0 has 0.5, must be a whole number"):
        build_batch(sc, 2, {"ground.terrain_index": np.array([0.5, 1.0])})


# ---------------------------------------------------------------- 4. relative paths
def test_relative_file_is_relative_to_the_scene_file(tmp_path, monkeypatch):
    sub, other = tmp_path / "sub", tmp_path / "other"
    sub.mkdir()
    other.mkdir()
    heights = np.arange(20.0).reshape(5, 4) / 40.0
    np.save(sub / "terr.npy", heights)
    np.save(other / "terr.npy", np.zeros((5, 4)))     # a decoy in the working directory
    (sub / "scene.toml").write_text(
        '[ground]\nkind = "heightmap"\nfile = "terr.npy"\nsize = [8.0, 6.0]\norigin = [-4.0, -3.0]\n'
        '[initial]\nposition = [0.0, 0.0, 2.0]\n')
    monkeypatch.chdir(other)
    sc = tv.load_scene(str(sub / "scene.toml"))
    b = build_batch(sc, 1)
    assert np.array_equal(b.terrain.heightmaps[0].heights, heights)
    assert b.terrain.heightmaps[0].source == str((sub / "terr.npy").resolve())
    # a missing relative file is looked for (and named) next to the scene
    (sub / "bad.toml").write_text('[ground]\nkind = "heightmap"\nfile = "gone.npy"\n')
    with pytest.raises(tv.SceneError) as e:
        build_batch(tv.load_scene(str(sub / "bad.toml")), 1)
    assert str((sub / "gone.npy").resolve()) in str(e.value)


# ---------------------------------------------------------------- 5. off the grid
DAMPED = {"initial.velocity": [2.0, 0.0, 0.0], "initial.wheel_spin": 2.0, "control.throttle": 0.0,
          "control.brake": 0.0, "run.duration": 4.0, "run.frame_interval": 0.05}


def test_off_the_grid_the_edge_height_continues(tmp_path):
    """A flat heightmap at 0.3 m, 6 x 6 m around the start; the car rolls off its +x edge
    (docs: "clamp to the edge height") and rides on at z = 0.3 like on the plane z = 0.3."""
    np.save(tmp_path / "flat.npy", np.full((13, 13), 0.3))
    ov = {**DAMPED, "initial.position": [0.0, 0.0, 1.3]}
    sim = tv.Simulator(tv.load_scene("braking", {**ov, **_hm_overrides(
        str(tmp_path / "flat.npy"), (6.0, 6.0), (-3.0, -3.0))}), n_vehicles=1)
    wheels_z, wheels_x = [], []
    com = []
    for _ in range(8):                       # 8 x 0.5 s, the wheel centres after each
        com.append(sim.run(n_frames=10).as_arrays()["body_com"][1:, 0])
        st = sim.body_state()
        wheels_x.append(st["x"][0, :4, 0])
        wheels_z.append(st["x"][0, :4, 2])
    com = np.concatenate(com)
    wheels_x, wheels_z = np.array(wheels_x), np.array(wheels_z)
    assert sim.body_state()["status"][0] == 0
    assert wheels_x[-1].min() > 3.5                          # every wheel left the grid
    off = wheels_x > 3.0 + 1.0                               # wheel wholly off the grid
    assert off.sum() >= 8
    assert np.abs(wheels_z[off] - 1.3).max() < 0.03, wheels_z[off]
    assert np.abs(com[:, 2] - 1.3).max() < 0.05 and np.isfinite(com).all()
    # the same car on the analytic plane z = 0.3
    ref = tv.Simulator(tv.load_scene("braking", {**ov, "ground.H": "z - 0.3"}), n_vehicles=1)
    r = ref.run(n_frames=80).as_arrays()["body_com"][1:, 0]
    assert np.abs(r - com).max() < 1e-3


# ---------------------------------------------------------------- 6, 7. mixed-terrain batches
DRIVE = {"control.throttle": 0.0, "control.brake": 0.0, "initial.place_on_ground": True,
         "initial.velocity": [2.0, 0.5, 0.0], "initial.wheel_spin": 2.0,
         "initial.position": [0.0, 0.0, 1.5], "run.duration": 0.5, "run.frame_interval": 0.05}


@pytest.fixture(scope="module")
def two_files(f64, tmp_path_factory):
    """(scene, 4-vehicle Simulator on terrains [0, 1, 1, 0]) of two .npy heightmaps a, b;
    the Simulator is shared (one compile): tests reset it first."""
    d = tmp_path_factory.mktemp("two_files")
    size, origin, shape = (16.0, 12.0), (-8.0, -6.0), (81, 49)
    a = sample_function(lambda X, Y: 0.2 * np.sin(0.8 * X) * np.cos(0.6 * Y), size, origin, shape)
    b = sample_function(lambda X, Y: 0.25 * np.cos(1.1 * X + 0.4 * Y) + 0.05 * X, size, origin, shape)
    np.save(d / "a.npy", a.heights)
    np.save(d / "b.npy", b.heights)
    sc = tv.load_scene("braking", {**DRIVE, **_hm_overrides([str(d / "a.npy"), str(d / "b.npy")],
                                                            size, origin)})
    sim = tv.Simulator(sc, n_vehicles=4, per_vehicle={"ground.terrain_index": np.array([0, 1, 1, 0])})
    return sc, sim


def _same(ra, i, rb, j):
    for key in ("body_com", "body_vel", "wheel_spin", "body_R", "wheel_normal_force"):
        assert np.array_equal(ra[key][:, i], rb[key][:, j]), key


def test_mixed_files_batch_vehicle_equals_alone(two_files):
    sc, batch = two_files
    batch.reset_vehicles(np.ones(4, dtype=bool), {"ground.terrain_index": np.array([0, 1, 1, 0])})
    batch.reset()
    assert batch.lanes.L == 2 and batch.batch.terrain.n_terrains == 2
    rb = batch.run().as_arrays()
    sb = batch.body_state()
    alone = tv.Simulator(sc, n_vehicles=1, per_vehicle={"ground.terrain_index": np.array([1])})
    ra = alone.run().as_arrays()
    _same(ra, 0, rb, 1)
    assert np.array_equal(alone.body_state()["x"][0], sb["x"][1])
    _same(rb, 0, rb, 3)
    # the terrains really give different trajectories
    assert np.abs(rb["body_com"][:, 0] - rb["body_com"][:, 1]).max() > 0.05
    assert np.isfinite(rb["body_com"]).all() and (sb["status"] == 0).all()


def test_reset_vehicles_keeps_each_on_its_terrain(two_files):
    _, sim = two_files
    sim.reset_vehicles(np.ones(4, dtype=bool), {"ground.terrain_index": np.array([0, 1, 1, 0])})
    sim.reset()
    first = sim.run(n_frames=6).as_arrays()
    sim.reset_vehicles(np.array([True, True, False, False]))
    second = sim.run(n_frames=6).as_arrays()
    _same(first, 0, second, 0)
    _same(first, 1, second, 1)
    assert not np.array_equal(first["body_com"][:, 2], second["body_com"][:, 2])  # went on
    assert list(sim.batch.terrain_index) == [0, 1, 1, 0]
    # moving vehicle 0 to terrain 1: it now drives vehicle 1's trajectory
    sim.reset_vehicles(np.array([True, True, False, False]),
                       per_vehicle={"ground.terrain_index": np.array([1, 1])})
    third = sim.run(n_frames=6).as_arrays()
    _same(first, 1, third, 0)
    assert list(sim.batch.terrain_index) == [1, 1, 1, 0]
    assert sim.batch.ground_params[0, -1] == 1


def test_mixed_procedural_batch_vehicle_equals_alone(tmp_path, monkeypatch):
    monkeypatch.setenv("TAICHI_VEHICLE_CACHE", str(tmp_path / "cache"))
    sc = tv.load_scene("braking", {**DRIVE, "ground.kind": "heightmap", "ground.terrain": "fractal",
                                   "ground.size": [12.0, 12.0], "ground.origin": [-6.0, -6.0],
                                   "ground.resolution": 0.1, "ground.seed": 4,
                                   "ground.terrain_params.amplitude": 0.2})
    rough = np.array([0.3, 0.6, 0.9])
    batch = tv.Simulator(sc, n_vehicles=3, per_vehicle={"ground.terrain_params.roughness": rough})
    assert batch.batch.terrain.n_terrains == 3 and list(batch.batch.terrain_index) == [0, 1, 2]
    assert len(list((tmp_path / "cache" / "terrains").glob("*.npy"))) == 3   # cached where told
    rb = batch.run().as_arrays()
    alone = tv.Simulator(sc, n_vehicles=1, per_vehicle={"ground.terrain_params.roughness": rough[2:]})
    assert alone.batch.terrain.n_terrains == 1
    ra = alone.run().as_arrays()
    _same(ra, 0, rb, 2)
    assert np.abs(rb["body_com"][:, 0] - rb["body_com"][:, 2]).max() > 1e-3
    assert np.isfinite(rb["body_com"]).all()
    # a reset onto another of the batch's terrains is fine; a terrain it does not have is not
    batch.reset_vehicles(np.array([True, False, False]),
                         per_vehicle={"ground.terrain_params.roughness": np.array([0.9])})
    assert list(batch.batch.terrain_index) == [2, 1, 2]
    with pytest.raises(tv.SceneError, match="reload"):
        batch.reset_vehicles(np.array([True, False, False]),
                             per_vehicle={"ground.terrain_params.roughness": np.array([0.75])})


def test_a_refused_reset_leaves_the_vehicle_resettable(tmp_path, monkeypatch):
    monkeypatch.setenv("TAICHI_VEHICLE_CACHE", str(tmp_path / "cache"))
    sc = tv.load_scene("plain_ground", {"ground.kind": "heightmap", "ground.terrain": "bumps",
                                        "ground.size": [6.0, 6.0], "ground.origin": [-3.0, -3.0],
                                        "ground.resolution": 0.2, "initial.position": [0, 0, 2.0]})
    sim = tv.Simulator(sc, n_vehicles=2, per_vehicle={"ground.seed": np.array([0, 1])})
    with pytest.raises(tv.SceneError, match="reload"):
        sim.reset_vehicles(np.array([True, False]), per_vehicle={"ground.seed": np.array([7])})
    sim.reset_vehicles(np.array([True, False]))       # raises the same SceneError today
    assert list(sim.batch.terrain_index) == [0, 1]


# ---------------------------------------------------------------- 8. render mesh
def test_ground_mesh_heights_are_the_terrains(two_files):
    from taichi_vehicle.render.ground_mesh import ground_for
    sc, _ = two_files
    b = build_batch(sc, 2, {"ground.terrain_index": np.array([0, 1])})
    meshes = []
    for i in range(2):
        m = ground_for(sc.values, b.ground_params[i], (-8.0, -5.0, 0.0), (8.0, 5.0, 1.0), 4000,
                       margin=2.0, terrain=b.terrain)
        X, Y, Z = m.xyz[..., 0], m.xyz[..., 1], m.xyz[..., 2]
        assert m.valid.all() and X.min() < -8.0 < X.max()       # covers off-grid parts too
        assert np.array_equal(Z, b.terrain.evaluate(i, X, Y)[0])
        n = m.normal
        h, hx, hy = b.terrain.evaluate(i, X, Y)
        assert np.allclose(n, np.stack([-hx, -hy, np.ones_like(hx)], -1)
                           / np.sqrt(1 + hx**2 + hy**2)[..., None], atol=1e-12)
        meshes.append(Z)
    assert np.abs(meshes[0] - meshes[1]).max() > 0.1
    # a combined expression: the surface solved by bisection lies at h + 0.1 sin(3x)
    sc2 = tv.load_scene("braking", {**DRIVE, "ground.H": "z - heightmap(x, y) - 0.1*sin(3*x)",
                                    "ground.file": sc["ground.file"][0],
                                    "ground.size": [16.0, 12.0], "ground.origin": [-8.0, -6.0]})
    b2 = build_batch(sc2, 1)
    m = ground_for(sc2.values, b2.ground_params[0], (-3.0, -2.0, 0.0), (3.0, 2.0, 1.0), 4000,
                   margin=2.0, terrain=b2.terrain)
    X, Y = m.xyz[..., 0], m.xyz[..., 1]
    assert m.valid.all()
    assert np.allclose(m.xyz[..., 2], b2.terrain.evaluate(0, X, Y)[0] + 0.1 * np.sin(3 * X), atol=1e-6)


def test_tile_bounds_bound_the_interpolated_height():
    """The kernel skips the interpolation for points above their tile's bound
    (TerrainSet.tile_bounds): the bound must hold everywhere, off the grid too (clamped)."""
    rng = np.random.default_rng(0)
    hms = [Heightmap(rng.normal(size=(37, 29)) * 0.3, (5.0, 4.0), (-1.0, 2.0)),
           Heightmap(np.cumsum(rng.normal(size=(50, 40)), 0) * 0.05, (10.0, 8.0), (0.0, 0.0)),
           sample_function(lambda X, Y: 0.5 * np.cos(X) * np.sin(0.7 * Y), (20.0, 10.0), (-3.0, -5.0), (321, 161))]
    ts = TerrainSet(hms)
    for t, hm in enumerate(hms):
        X, Y = np.meshgrid(np.linspace(hm.origin[0] - 1, hm.origin[0] + hm.size[0] + 1, 600),
                           np.linspace(hm.origin[1] - 1, hm.origin[1] + hm.size[1] + 1, 500), indexing="ij")
        h = ts.evaluate(np.full(X.shape, t), X, Y)[0]
        off, ntx, nty = ts.tile_meta[t]
        nx, ny = hm.shape
        u = np.clip((X - hm.origin[0]) / hm.dx, 0, nx - 1)
        v = np.clip((Y - hm.origin[1]) / hm.dy, 0, ny - 1)
        a = np.minimum(np.floor(u / ts.TILE).astype(int), ntx - 1)
        b = np.minimum(np.floor(v / ts.TILE).astype(int), nty - 1)
        bound = ts.tiles[off + a * nty + b]
        assert (h <= bound + 1e-12).all()
        if t == 2:                     # a smooth terrain: the bound is tight (not vacuous)
            assert (bound - h).mean() < 0.15 * (hm.hmax - hm.hmin)     # measured 0.087 of 1.0
