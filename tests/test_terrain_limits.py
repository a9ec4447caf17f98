"""Limits of heightmap terrains (issue 17), all in NumPy (no kernel is compiled): values
beyond the run's precision, files too large for the memory (refused from their header),
the loading's peak memory, the env's height_grid, procedural work limits, the sweep's and
the batch's terrain memory, the bounded terrain cache."""

import os
import struct
import time
import tracemalloc
import warnings
import zlib

import numpy as np
import pytest

import taichi_vehicle as tv
from taichi_vehicle import memory
from taichi_vehicle.model.build import build_batch
from taichi_vehicle.memory import MemoryLimitError
from taichi_vehicle.terrain import TerrainError, TerrainSet, cached_terrain, generate, load_heightmap
from taichi_vehicle.terrain import cache as cache_mod
from taichi_vehicle.terrain import heightmap as hm_mod

GIB = 2**30


def _hm_scene(files, **over):
    ov = {"ground.kind": "heightmap", "ground.file": files, "initial.place_on_ground": True}
    return tv.load_scene("plain_ground", {**ov, **{k.replace("__", "."): v for k, v in over.items()}})


@pytest.fixture
def bumpy(tmp_path):
    path = tmp_path / "bumpy.npy"
    np.save(path, np.random.default_rng(0).uniform(0.0, 1.0, (11, 11)))
    return str(path)


@pytest.fixture
def have(monkeypatch):
    """Set the memory available (bytes) as the checks see it."""
    return lambda n: monkeypatch.setattr(memory, "available_bytes", lambda: n)


# ------------------------------------------------------------ 1. the run's precision
@pytest.mark.parametrize("over, key, quantity", [
    ({"ground.height_scale": 1e300}, "ground.height_scale = 1e+300", "heights reach 9.97e+299"),
    ({"ground.size": [1e-30, 1e-30]}, "ground.size = [1e-30, 1e-30]", "slopes"),
    ({"ground.origin": [1e300, 0.0]}, "ground.origin = [1e+300, 0.0]", "grid coordinates")])
def test_f32_refuses_what_float32_cannot_hold_naming_file_and_key(bumpy, over, key, quantity):
    sc = _hm_scene(bumpy, run__precision="f32", **{k.replace(".", "__"): v for k, v in over.items()})
    with pytest.raises(tv.SceneError) as e:
        build_batch(sc, 2)
    msg = str(e.value)
    assert bumpy in msg and key in msg and quantity in msg, msg
    assert "run.precision = 'f32'" in msg and "float32" in msg and "run.precision = 'f64'" in msg


def test_f64_holds_what_float32_cannot_but_not_overflowing_slopes(bumpy):
    b = build_batch(_hm_scene(bumpy, ground__size=[1e-30, 1e-30], run__precision="f64"), 2)
    assert np.isfinite(b.x).all() and np.isfinite(b.terrain.data).all()
    for over in ({"ground__size": [1e-300, 1e-300]}, {"ground__height_scale": 1e300}):
        with pytest.raises(tv.SceneError) as e:        # slopes of 4e301 and 2e300: inf squared
            build_batch(_hm_scene(bumpy, run__precision="f64", **over), 2)
        assert bumpy in str(e.value) and "slopes" in str(e.value) and "float64" in str(e.value)
        assert "ground.size" in str(e.value) and "'f64'" in str(e.value), str(e.value)
    # a plain map runs in float32, its start finite
    b = build_batch(_hm_scene(bumpy, run__precision="f32"), 2)
    assert np.isfinite(b.x).all()


# ------------------------------------------------------------ 2. file size and memory
def _sparse_npy(path, shape):
    """A .npy whose header says ``shape`` (float64) on a sparse file: no data written."""
    np.lib.format.open_memmap(path, mode="w+", dtype=np.float64, shape=shape).flush()
    return str(path)


def _png(path, width, height, rows=None):
    """An 8-bit greyscale PNG written by hand: the IHDR of width x height, then ``rows``
    zero rows (all of them when None: a valid image; fewer: a truncated one), compressed."""
    def chunk(tag, data):
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data))

    z = zlib.compressobj(9)
    row = bytes(width + 1)
    idat = b"".join(z.compress(row) for _ in range(height if rows is None else rows)) + z.flush()
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat)
                     + chunk(b"IEND", b""))
    return str(path)


def test_npy_too_large_is_refused_from_its_header_before_reading(tmp_path, have):
    path = _sparse_npy(tmp_path / "big.npy", (3000, 3000))
    have(16 * 2**20)
    tracemalloc.start()
    try:
        with pytest.raises(MemoryLimitError) as e:
            load_heightmap(path, (100.0, 100.0))
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    msg = str(e.value)
    need = memory.format_bytes(9e6 * memory.TERRAIN_BYTES_PER_NODE)
    assert path in msg and "3,000 x 3,000" in msg and need in msg and "16.0 MiB" in msg, msg
    assert isinstance(e.value, TerrainError) and peak < 2**20        # nothing read


def test_huge_png_header_is_refused_as_too_large_not_as_corrupt(tmp_path, have):
    path = _png(tmp_path / "huge.png", 20000, 20000, rows=4)   # Pillow's bomb guard: "corrupt"
    have(8 * GIB)
    with pytest.raises(MemoryLimitError) as e:
        load_heightmap(path, (100.0, 100.0))
    msg = str(e.value)
    assert path in msg and "20,000 x 20,000" in msg and "8.0 GiB" in msg and "corrupt" not in msg
    assert memory.format_bytes(4e8 * memory.TERRAIN_BYTES_PER_NODE) in msg, msg


def test_small_file_of_a_large_png_is_refused_before_decoding(tmp_path, have):
    from PIL import Image
    path = _png(tmp_path / "zeros.png", 9500, 9500)          # a valid, all-zero image
    assert os.path.getsize(path) < 200_000
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", Image.DecompressionBombWarning)
        with Image.open(path) as img:
            assert img.size == (9500, 9500) and img.mode == "L"
    have(4 * GIB)
    t = time.perf_counter()
    with pytest.raises(MemoryLimitError, match="9,500 x 9,500.*but 4.0 GiB"):
        load_heightmap(path, (100.0, 100.0))
    assert time.perf_counter() - t < 1.0


def test_png_within_memory_loads_past_pillows_pixel_guard(tmp_path, monkeypatch):
    from PIL import Image
    path = _png(tmp_path / "small.png", 64, 48)
    monkeypatch.setattr(Image, "MAX_IMAGE_PIXELS", 1000)     # 3072 pixels > 2 x 1000
    hm = load_heightmap(path, (6.4, 4.8))
    assert hm.shape == (64, 48) and hm.hmax == 0.0 and Image.MAX_IMAGE_PIXELS == 1000


def test_loading_peak_memory_per_node(tmp_path):
    """The NumPy side of loading a map: heights (8 B/node) and the node table (32 B/node)
    held, small temporaries (was 25 B/node to load and 128 B/node to pack)."""
    n = 600 * 500
    np.save(tmp_path / "m.npy", np.random.default_rng(1).standard_normal((600, 500)))
    tracemalloc.start()
    try:
        hm = load_heightmap(tmp_path / "m.npy", (60.0, 50.0), height_scale=2.0, height_offset=1.0)
        load_peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.reset_peak()
        ts = TerrainSet([hm])
        pack_peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert load_peak < 10 * n and pack_peak < 44 * n, (load_peak / n, pack_peak / n)
    assert np.array_equal(hm.heights, 1.0 + 2.0 * np.load(tmp_path / "m.npy")) and ts.data.shape == (n, 4)


def _old_derivative(f, spacing, axis):
    """The node-by-node 5-point derivative, as written before the blocked loops."""
    from taichi_vehicle.terrain.heightmap import fd_weights
    f = np.moveaxis(f, axis, 0)
    n = f.shape[0]
    m = min(5, n)
    k = np.arange(n)
    rel = k - np.clip(k - 2, 0, n - m)
    out = np.empty_like(f)
    for r in np.unique(rel):
        ks = k[rel == r]
        w = fd_weights(np.arange(m) - r, 1) / spacing
        acc = np.zeros((ks.size,) + f.shape[1:])
        for q in range(m):
            acc += w[q] * f[ks - r + q]
        out[ks] = acc
    return np.moveaxis(out, 0, axis)


@pytest.mark.parametrize("shape", [(2, 2), (3, 7), (5, 4), (6, 300), (400, 3)])
def test_blocked_node_data_equals_the_node_by_node_one(shape, monkeypatch):
    monkeypatch.setattr(hm_mod, "BLOCK", 64, raising=False)  # many blocks
    h = np.random.default_rng(2).standard_normal(shape)
    hm = hm_mod.Heightmap(h, (3.0, 2.0))
    nd = hm_mod.node_data(hm)
    fy = _old_derivative(h, hm.dy, 1)
    for got, want in zip(np.moveaxis(nd, -1, 0), [h, _old_derivative(h, hm.dx, 0), fy,
                                                  _old_derivative(fy, hm.dx, 0)]):
        assert got.tobytes() == want.tobytes()


def test_scene_files_are_summed_and_refused_before_any_is_read(tmp_path, have, monkeypatch):
    files = [_sparse_npy(tmp_path / f"m{i}.npy", (1500, 1000)) for i in range(2)]
    monkeypatch.setattr("taichi_vehicle.terrain.terrain_set.load_heightmap",
                        lambda *a, **k: pytest.fail("a file was read"))
    have(150 * 2**20)
    with pytest.raises(MemoryLimitError) as e:
        build_batch(_hm_scene(files), 4)
    msg = str(e.value)
    assert "ground.file" in msg and "2 terrain(s) of 3,000,000 grid nodes" in msg and "150.0 MiB" in msg
    assert memory.format_bytes(3e6 * memory.TERRAIN_BYTES_PER_NODE) in msg, msg


# ------------------------------------------------------------ 3. the env's height_grid
@pytest.mark.parametrize("grid, words", [([[1, 2, 3]], "shape (1, 3)"), ([[1, 2, 3, 4]], "shape (1, 4)"),
                                         ([[0.0, float("nan")]], "non-finite"),
                                         ([[1, 2], [3]], "not a table of numbers")])
def test_env_height_grid_of_the_wrong_shape_names_the_key(grid, words):
    from taichi_vehicle.envs import VehicleVectorEnv
    with pytest.raises(ValueError) as e:
        VehicleVectorEnv(num_envs=1, height_grid=grid)
    msg = str(e.value)
    assert "height_grid" in msg and "(n, 2)" in msg and words in msg, msg


# ------------------------------------------------------------ 4. procedural work limits
def test_bumps_beyond_the_work_limit_are_refused_at_once():
    t = time.perf_counter()
    with pytest.raises(TerrainError) as e:
        generate("bumps", {"count": 10000, "radius": 100.0}, 0, size=(20.0, 20.0))
    msg = str(e.value)
    assert "count = 10,000" in msg and "40,401 nodes" in msg and "404,010,000 node evaluations" in msg
    assert f"{2**27:,}" in msg and time.perf_counter() - t < 0.5, msg


def test_the_scene_names_terrain_params_for_a_refused_generator(tmp_path, monkeypatch):
    monkeypatch.setenv("TAICHI_VEHICLE_CACHE", str(tmp_path))
    sc = tv.load_scene("plain_ground", {"ground.kind": "heightmap", "ground.terrain": "bumps",
                                        "ground.terrain_params.count": 100000,
                                        "ground.terrain_params.radius": 100.0})
    with pytest.raises(tv.SceneError, match=r"ground.terrain_params: bumps: count = 100,000"):
        build_batch(sc, 1)


@pytest.mark.parametrize("kind, params, kw, words", [
    ("stairs", {"start_x": -1e6, "tread": 0.2, "edge_width": 0.2}, {}, "5,000,101 edges"),
    ("steps", {"start_x": -1e6, "spacing": 0.2, "edge_width": 0.2}, {}, "5,000,101 edges"),
    ("slalom", {"start_x": -1e6, "spacing": 1e-9}, {}, "obstacles on the terrain"),
    ("slalom", {"spacing": 0.002, "radius": 10.0}, {}, "node evaluations"),
    ("fractal", {"octaves": 12, "wavelength": 2000.0}, {"shape": (5000, 5000)}, "12 octaves")])
def test_other_kinds_beyond_their_limits_are_refused_at_once(kind, params, kw, words):
    t = time.perf_counter()
    with pytest.raises(TerrainError) as e:
        generate(kind, params, 0, size=(20.0, 20.0), **kw)
    assert words in str(e.value) and "limit" in str(e.value), str(e.value)
    assert time.perf_counter() - t < 0.5


def _naive_profile(xs, xe, d, w):
    from taichi_vehicle.terrain.procedural import _smoothstep
    h = np.zeros(xs.shape)
    for xk, dk in zip(xe, d):
        h += dk * _smoothstep((xs - xk) / w + 0.5)
    return h


@pytest.mark.parametrize("kind, params", [
    ("stairs", {"start_x": -2000.0, "tread": 0.2, "edge_width": 0.2, "step_height": 0.01}),
    ("stairs", {"start_x": -3.05, "tread": 0.3, "edge_width": 0.25, "count": 40, "step_height": 0.15}),
    ("steps", {"start_x": -900.0, "spacing": 0.3, "edge_width": 0.3, "jitter": 0.5})])
def test_many_edges_are_fast_and_bit_for_bit_the_edge_by_edge_sum(kind, params):
    t = time.perf_counter()
    hm = generate(kind, params, 4, size=(20.0, 2.0), origin=(-7.3, 0.0))
    elapsed = time.perf_counter() - t
    p = {**dict(count=0), **params}
    xs = -7.3 + np.arange(201) * 0.1
    step = p.get("tread", p.get("spacing"))
    n = int(np.floor((-7.3 + 20.0 + 0.5 * p["edge_width"] - p["start_x"]) / step)) + 1
    n = min(n, p["count"]) if p["count"] else n
    xe = p["start_x"] + step * np.arange(n)
    if kind == "stairs":
        d = np.full(n, p["step_height"])
    else:
        rng = np.random.default_rng(4)
        levels = 0.1 * ((np.arange(n) % 2 == 0) + p["jitter"] * rng.uniform(-1.0, 1.0, n))
        d = np.diff(np.concatenate([[0.0], levels]))
    want = _naive_profile(xs, xe, d, p["edge_width"])
    assert hm.heights.tobytes() == np.repeat(want[:, None], 21, axis=1).tobytes()
    assert elapsed < 0.5


# ------------------------------------------------------------ 5. sweep and batch memory
def _plan(n, chunk=None):
    from taichi_vehicle.sweep import make_plan, resolve_spec
    from taichi_vehicle.sweep.spec import split_vary
    sc = tv.load_scene("rough_terrain")
    return make_plan(sc, resolve_spec(sc, [split_vary(f"ground.seed=0:{n - 1}:{n}")], chunk=chunk))


def test_sweep_estimate_counts_each_chunks_terrains(have):
    from taichi_vehicle.sweep.plan import estimate, estimate_text
    have(2**40)
    plan = _plan(2048)
    e = estimate(plan)                          # (it was 145.5 MiB, the vehicles alone)
    assert e["chunk_bytes"] > 1024 * 601 * 201 * 72 > 8 * GIB, e
    terrain = 1024 * 601 * 201 * memory.SWEEP_TERRAIN_BYTES_PER_NODE
    assert e["chunk_terrains"] == 1024 and e["chunk_terrain_bytes"] == terrain
    assert e["chunk_bytes"] > terrain
    assert memory.format_bytes(e["chunk_bytes"]) in estimate_text(plan)
    assert "1,024 terrain(s)" in estimate_text(plan)


def test_sweep_chunk_is_cut_to_fit_or_refused_with_both_figures(have):
    from taichi_vehicle.sweep.plan import estimate, estimate_text
    have(2 * GIB)
    plan = _plan(2048)
    e = estimate(plan)
    assert plan.spec.chunk == e["batch"] < 1024 and e["chunk_bytes"] <= 2 * GIB, e
    from taichi_vehicle.sweep.plan import _chunk_bytes, _cut
    assert _chunk_bytes(plan, _cut(plan.groups, plan.spec.chunk + 1), plan.layouts)[0] > 2 * GIB
    assert f"chunk size 1,024 -> {plan.spec.chunk:,}" in estimate_text(plan)
    with pytest.raises(MemoryLimitError) as err:          # a chunk size given is kept, or refused
        _plan(2048, chunk=1024)
    msg = str(err.value)
    assert "1,024 vehicles" in msg and "2.0 GiB of memory is available" in msg
    assert f"--chunk {plan.spec.chunk}" in msg and "GiB" in msg.split("is needed")[0], msg


def test_a_batch_counts_its_terrains_before_generating_them(have, monkeypatch, tmp_path):
    monkeypatch.setenv("TAICHI_VEHICLE_CACHE", str(tmp_path))
    monkeypatch.setattr("taichi_vehicle.terrain.terrain_set.cached_terrain",
                        lambda *a, **k: pytest.fail("a terrain was generated"))
    have(500 * 2**20)
    sc = tv.load_scene("rough_terrain")
    with pytest.raises(MemoryLimitError) as e:
        build_batch(sc, 64, {"ground.seed": np.arange(64.0)})
    msg = str(e.value)
    assert "64 distinct seeds" in msg and "601 x 201" in msg and "500.0 MiB" in msg, msg
    need = memory.estimate_bytes(64, 20) + 64 * 601 * 201 * memory.TERRAIN_BYTES_PER_NODE
    assert memory.format_bytes(need) in msg


def test_sweep_chunk_with_more_terrains_than_the_first_gets_a_larger_simulator(monkeypatch):
    """A later chunk with more terrains than the first ended the sweep ("reload: the terrains need")."""
    from types import SimpleNamespace as NS
    from taichi_vehicle.sweep.executors import SimCache

    def batch(pv):
        n = len(set(pv["ground.seed"]))
        return NS(terrain=NS(data=np.zeros((n, 4)), tiles=np.zeros(n)))

    class Sim:                      # the parts of a Simulator SimCache uses
        made = []

        def __init__(self, scene, n_vehicles, per_vehicle):
            self.batch = batch(per_vehicle)
            n = self.batch.terrain.tiles.size
            self.terrain = NS(capacity=n, tile_capacity=n)
            Sim.made.append(n)

        compile = lambda self: None  # noqa: E731

        def reload(self, per_vehicle, scene):
            self.batch = batch(per_vehicle)
            if self.batch.terrain.tiles.size > self.terrain.capacity or per_vehicle.get("bad"):
                raise tv.SceneError("reload: ...")

    monkeypatch.setattr("taichi_vehicle.sim.simulator.Simulator", Sim)
    cache, sc = SimCache(), tv.load_scene("rough_terrain")
    first, _ = cache.get(sc, 2, {"ground.seed": [0, 0]})
    second, _ = cache.get(sc, 2, {"ground.seed": [0, 1]})
    assert Sim.made == [1, 2] and second is not first
    assert cache.get(sc, 2, {"ground.seed": [3, 3]})[0] is second and Sim.made == [1, 2]
    with pytest.raises(tv.SceneError):                # any other refusal is not hidden
        cache.get(sc, 2, {"ground.seed": [3, 3], "bad": True})


# ------------------------------------------------------------ 6. the bounded terrain cache
def test_terrain_cache_is_bounded_least_recently_used_first(tmp_path, monkeypatch):
    monkeypatch.setenv("TAICHI_VEHICLE_CACHE", str(tmp_path))
    size = 31 * 21 * 8 + 128                                     # one 31 x 21 terrain's file
    monkeypatch.setenv("TAICHI_VEHICLE_TERRAIN_CACHE_MB", str(4.5 * size / 2**20))
    args = dict(size=(6.0, 4.0), resolution=0.2)
    p = cache_mod._procedural.validate_params("fractal", {})
    file = {s: tmp_path / "terrains" / (cache_mod.cache_key("fractal", p, s, (6.0, 4.0), (31, 21),
                                                            (0.0, 0.0)) + ".npy") for s in range(10)}
    for seed in range(4):
        cached_terrain("fractal", {}, seed, **args)
    for seed in range(4):                                        # distinct ages: seed 0 the oldest
        t = 10**18 + seed * 10**9
        os.utime(file[seed], ns=(t, t))
    calls = []
    real = cache_mod._procedural.generate
    monkeypatch.setattr(cache_mod._procedural, "generate", lambda *a, **k: calls.append(1) or real(*a, **k))
    cached_terrain("fractal", {}, 0, **args)                     # read back: now the newest
    assert not calls
    cached_terrain("fractal", {}, 9, **args)                     # a fifth: the least recent goes
    assert calls and [s for s in (0, 1, 2, 3, 9) if file[s].exists()] == [0, 2, 3, 9]
    assert sum(f.stat().st_size for f in (tmp_path / "terrains").iterdir()) <= 4.5 * size


def test_terrain_cache_limit_setting(tmp_path, monkeypatch):
    monkeypatch.setenv("TAICHI_VEHICLE_CACHE", str(tmp_path))
    monkeypatch.setenv("TAICHI_VEHICLE_TERRAIN_CACHE_MB", "0")           # off
    cached_terrain("ramp", {}, 0, size=(4.0, 2.0))
    assert not (tmp_path / "terrains").exists() or not list((tmp_path / "terrains").iterdir())
    monkeypatch.setenv("TAICHI_VEHICLE_TERRAIN_CACHE_MB", "lots")
    with pytest.raises(TerrainError, match="TAICHI_VEHICLE_TERRAIN_CACHE_MB = 'lots'.*MiB"):
        cached_terrain("ramp", {}, 0, size=(4.0, 2.0))
    monkeypatch.delenv("TAICHI_VEHICLE_TERRAIN_CACHE_MB")
    assert cache_mod.cache_limit_bytes() == 1024 * 2**20
