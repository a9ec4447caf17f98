"""Heightmap terrain (NumPy half): interpolation, files, packing, generators, cache."""

import subprocess
import sys

import numpy as np
import pytest

from taichi_vehicle.terrain import (GENERATORS, Heightmap, TerrainError, cached_terrain,
                                    evaluate, evaluate_packed, generate, load_heightmap,
                                    node_data, pack_terrains, sample_function, validate_params)
from taichi_vehicle.terrain import cache as cache_mod
from taichi_vehicle.terrain import procedural
from taichi_vehicle.terrain.heightmap import fd_weights

from helpers import bicubic_polynomial

SIZE, ORIGIN, SHAPE = (3.0, 1.7), (-1.2, 0.5), (13, 9)   # dx = 0.25, dy = 0.2125


def _inside(rng, n=400):
    x = ORIGIN[0] + SIZE[0] * rng.uniform(size=n)
    y = ORIGIN[1] + SIZE[1] * rng.uniform(size=n)
    return x, y


def _wavy(shape=(41, 33)):
    return sample_function(lambda x, y: np.sin(1.3 * x) * np.cos(0.9 * y) + 0.2 * x * y,
                           SIZE, ORIGIN, shape, "wavy")


def test_fd_weights():
    assert np.allclose(fd_weights([-2, -1, 0, 1, 2]), [1 / 12, -2 / 3, 0, 2 / 3, -1 / 12])
    assert np.allclose(fd_weights([0, 1, 2]), [-1.5, 2.0, -0.5])
    assert np.allclose(fd_weights([-1, 0, 1], order=2), [1, -2, 1])
    with pytest.raises(ValueError):
        fd_weights([0, 0, 1])


def test_bicubic_reproduced_exactly():
    rng = np.random.default_rng(0)
    f, grad = bicubic_polynomial(rng)
    hm = sample_function(f, SIZE, ORIGIN, SHAPE, "bicubic")
    assert hm.dx != hm.dy and hm.shape == SHAPE
    x, y = _inside(rng)
    h, hx, hy = evaluate(hm, x, y)
    gx, gy = grad(x, y)
    scale = np.abs(hm.heights).max()
    assert np.abs(h - f(x, y)).max() < 1e-10 * scale
    assert np.abs(hx - gx).max() < 1e-10 * scale and np.abs(hy - gy).max() < 1e-10 * scale
    nd = node_data(hm)
    X, Y = np.meshgrid(ORIGIN[0] + np.arange(13) * hm.dx, ORIGIN[1] + np.arange(9) * hm.dy,
                       indexing="ij")
    assert np.allclose(nd[..., 1], grad(X, Y)[0], rtol=0, atol=1e-10 * scale)


def test_quartic_not_reproduced():
    rng = np.random.default_rng(1)
    hm = sample_function(lambda x, y: x**4 + y**4, SIZE, ORIGIN, SHAPE, "quartic")
    x, y = _inside(rng)
    h, _, _ = evaluate(hm, x, y)
    assert np.abs(h - (x**4 + y**4)).max() > 1e-5


def test_gradient_matches_finite_differences():
    hm = _wavy()
    nodes = node_data(hm)
    x, y = _inside(np.random.default_rng(2))
    e = 1e-6
    h, hx, hy = evaluate(hm, x, y, nodes=nodes)
    fx = (evaluate(hm, x + e, y, nodes=nodes)[0] - evaluate(hm, x - e, y, nodes=nodes)[0]) / (2 * e)
    fy = (evaluate(hm, x, y + e, nodes=nodes)[0] - evaluate(hm, x, y - e, nodes=nodes)[0]) / (2 * e)
    assert np.abs(hx - fx).max() < 1e-7 and np.abs(hy - fy).max() < 1e-7


def test_c1_across_cell_edges():
    hm = _wavy((17, 11))
    ys = ORIGIN[1] + SIZE[1] * np.random.default_rng(3).uniform(size=50)
    for i in range(1, 16):
        xe = ORIGIN[0] + i * hm.dx
        a = evaluate(hm, np.full_like(ys, xe - 1e-9), ys)
        b = evaluate(hm, np.full_like(ys, xe + 1e-9), ys)
        for qa, qb in zip(a, b):
            assert np.abs(qa - qb).max() < 1e-7
    xs = ORIGIN[0] + SIZE[0] * np.random.default_rng(4).uniform(size=50)
    for j in range(1, 10):
        ye = ORIGIN[1] + j * hm.dy
        a = evaluate(hm, xs, np.full_like(xs, ye - 1e-9))
        b = evaluate(hm, xs, np.full_like(xs, ye + 1e-9))
        for qa, qb in zip(a, b):
            assert np.abs(qa - qb).max() < 1e-7


def test_passes_through_nodes():
    hm = _wavy((9, 7))
    X, Y = np.meshgrid(ORIGIN[0] + np.arange(9) * hm.dx, ORIGIN[1] + np.arange(7) * hm.dy,
                       indexing="ij")
    h, _, _ = evaluate(hm, X, Y)
    assert np.allclose(h, hm.heights, rtol=0, atol=1e-13)
    h, _, _ = evaluate(hm, ORIGIN[0] + SIZE[0], ORIGIN[1] + SIZE[1])
    assert abs(h - hm.heights[-1, -1]) < 1e-13


def test_off_grid_clamps_to_edge():
    hm = _wavy()
    x1, y1 = ORIGIN[0] + SIZE[0], ORIGIN[1] + SIZE[1]
    ys = np.linspace(ORIGIN[1], y1, 7)
    for xo, xe in ((ORIGIN[0] - 0.7, ORIGIN[0]), (x1 + 2.0, x1)):
        h, hx, hy = evaluate(hm, np.full_like(ys, xo), ys)
        he, hxe, hye = evaluate(hm, np.full_like(ys, xe), ys)
        assert np.array_equal(h, he) and np.array_equal(hy, hye)
        assert np.all(hx == 0) and np.any(hxe != 0)
    h, hx, hy = evaluate(hm, [x1 + 1, ORIGIN[0] - 1], [ORIGIN[1] - 3, y1 + 1])
    assert np.allclose(h, [hm.heights[-1, 0], hm.heights[0, -1]], atol=1e-13)
    assert np.all(hx == 0) and np.all(hy == 0)
    h, hx, hy = evaluate(hm, [np.nan, np.inf], [0.7, 0.7])
    assert np.isnan(h[0]) and np.isfinite(h[1]) and hx[1] == 0


def test_npy_round_trip(tmp_path):
    arr = np.arange(12, dtype=np.int32).reshape(4, 3)
    np.save(tmp_path / "m.npy", arr)
    hm = load_heightmap("m.npy", (3.0, 2.0), origin=(1.0, -1.0), height_scale=0.5,
                        height_offset=2.0, base_dir=tmp_path)
    assert np.array_equal(hm.heights, 2.0 + 0.5 * arr)
    assert hm.shape == (4, 3) and hm.dx == 1.0 and hm.dy == 1.0 and hm.origin == (1.0, -1.0)
    assert hm.source == str(tmp_path / "m.npy") and hm.hmax == 7.5 and hm.hmin == 2.0


def test_png_16bit_depth_and_orientation(tmp_path):
    from PIL import Image
    img = np.array([[30000, 30001, 7, 9], [1, 2, 3, 4], [65535, 0, 5, 6]], dtype=np.uint16)
    Image.fromarray(img).save(tmp_path / "h.png")
    assert Image.open(tmp_path / "h.png").mode == "I;16"
    hm = load_heightmap(tmp_path / "h.png", (3.0, 2.0), height_scale=65535.0)
    assert hm.shape == (4, 3)                       # columns along x, rows along y
    assert np.array_equal(hm.heights, img[::-1, :].T.astype(float))
    assert hm.heights[0, 2] == 30000 and hm.heights[1, 2] == 30001   # top row = largest y
    assert hm.heights[0, 0] == 65535                # bottom-left pixel at the origin
    h, _, _ = evaluate(hm, [0.0, 1.0], [2.0, 2.0])
    assert np.allclose(h, [30000, 30001])
    hm1 = load_heightmap(tmp_path / "h.png", (3.0, 2.0))
    assert hm1.heights[1, 2] - hm1.heights[0, 2] == pytest.approx(1 / 65535, rel=1e-12)


def test_png_8bit(tmp_path):
    from PIL import Image
    img = np.array([[0, 255], [51, 102]], dtype=np.uint8)
    Image.fromarray(img).save(tmp_path / "g.png")
    hm = load_heightmap(tmp_path / "g.png", (1.0, 1.0), height_scale=2.0, height_offset=-1.0)
    assert np.allclose(hm.heights, -1.0 + 2.0 * img[::-1, :].T / 255.0)


def _bad_files(d):
    from PIL import Image
    np.save(d / "cube.npy", np.zeros((3, 3, 3)))
    np.save(d / "row.npy", np.zeros((1, 5)))
    nan = np.zeros((4, 4))
    nan[2, 3] = np.nan
    np.save(d / "nan.npy", nan)
    np.save(d / "cplx.npy", np.zeros((3, 3), complex))
    (d / "map.txt").write_text("1 2\n3 4\n")
    Image.fromarray(np.zeros((4, 4, 3), np.uint8)).save(d / "rgb.png")
    Image.fromarray(np.zeros((4, 4), np.uint8)).convert("P").save(d / "pal.png")
    (d / "corrupt.png").write_bytes(np.random.default_rng(0).bytes(300))
    (d / "corrupt.npy").write_bytes(b"\x93NUMPY garbage")
    Image.fromarray(np.zeros((4, 4), np.uint8)).save(d / "jpeg.png", format="JPEG")


@pytest.mark.parametrize("name, words", [
    ("missing.npy", "no such file"), ("map.txt", "extension"), ("cube.npy", "3-D"),
    ("row.npy", "at least 2"), ("nan.npy", "1 non-finite heights"), ("cplx.npy", "real"),
    ("rgb.png", "an RGB image; a heightmap PNG must be greyscale"), ("pal.png", "palette"),
    ("corrupt.png", "corrupt"), ("corrupt.npy", "unreadable"), ("jpeg.png", "JPEG")])
def test_bad_files(tmp_path, name, words):
    _bad_files(tmp_path)
    with pytest.raises(TerrainError) as err:
        load_heightmap(name, (1.0, 1.0), base_dir=tmp_path)
    assert name in str(err.value) and words in str(err.value)


def test_heightmap_validation():
    h = np.zeros((5, 4))
    h[1, 2] = h[3, 0] = np.inf
    with pytest.raises(TerrainError, match=r"terrain 'mine'.*2 non-finite.*\(1, 2\)"):
        Heightmap(h, (1.0, 1.0), source="mine")
    with pytest.raises(TerrainError, match="size"):
        Heightmap(np.zeros((3, 3)), (1.0, 0.0), source="mine")
    with pytest.raises(TerrainError, match="2-D"):
        Heightmap(np.zeros(3), (1.0, 1.0))
    with pytest.raises(TerrainError, match="nodes have shape"):
        evaluate(Heightmap(np.zeros((3, 3)), (1, 1)), 0.0, 0.0, nodes=np.zeros((3, 4, 4)))


def test_packed_matches_evaluate():
    hms = [_wavy((41, 33)),
           sample_function(lambda x, y: np.cos(x) + y**2, (5.0, 2.0), (3.0, -4.0), (6, 2), "b"),
           generate("fractal", {"amplitude": 0.5}, 7, size=(8.0, 6.0), shape=(30, 50),
                    origin=(-2.0, 1.0))]
    data, meta = pack_terrains(hms)
    assert data.shape == (41 * 33 + 12 + 1500, 4) and meta.shape == (3, 8)
    assert list(meta[1, :3]) == [41 * 33, 6, 2] and meta[2, 7] == hms[2].hmax
    rng = np.random.default_rng(5)
    k = rng.integers(0, 3, size=600)
    x, y = rng.uniform(-6, 10, size=600), rng.uniform(-6, 8, size=600)
    got = evaluate_packed(data, meta, k, x, y)
    for t, hm in enumerate(hms):
        want = evaluate(hm, x[k == t], y[k == t])
        for g, w in zip(got, want):
            assert np.array_equal(g[k == t], w)
    with pytest.raises(TerrainError, match="terrain_index"):
        evaluate_packed(data, meta, 3, 0.0, 0.0)


RANDOM_KINDS = {"fractal": {}, "bumps": {"sign": "both"}, "steps": {"jitter": 0.3}}
OTHER = {"stairs": {"count": 3}, "ramp": {"slope": 0.2}, "slalom": {"shape": "cone"}}


@pytest.mark.parametrize("kind", sorted(GENERATORS))
def test_generators_deterministic_and_finite(kind):
    params = {**RANDOM_KINDS, **OTHER}[kind]
    a = generate(kind, params, 3, size=(16.0, 8.0), resolution=0.1, origin=(-1.0, -4.0))
    b = generate(kind, params, 3, size=(16.0, 8.0), resolution=0.1, origin=(-1.0, -4.0))
    assert a.shape == (161, 81) and np.isfinite(a.heights).all()
    assert np.array_equal(a.heights, b.heights) and a.source == b.source
    assert a.source.startswith(f"{kind}(seed=3, ") and np.ptp(a.heights) > 0
    c = generate(kind, params, 4, size=(16.0, 8.0), resolution=0.1, origin=(-1.0, -4.0))
    assert np.array_equal(a.heights, c.heights) == (kind not in RANDOM_KINDS)
    assert np.isfinite(generate(kind, {}, 0, size=(12.0, 6.0)).heights).all()


def test_generator_shapes():
    assert generate("stairs", {"count": 3, "step_height": 0.2}, 0, size=(10, 2)).hmax \
        == pytest.approx(0.6)
    r = generate("ramp", {"angle": 45.0, "length": 3.0}, 0, size=(10, 2))
    assert r.hmax == pytest.approx(3.0) and r.heights[0, 0] == 0.0
    s = generate("slalom", {"shape": "cone", "height": 0.4}, 0, size=(10, 4), origin=(0, -2))
    assert s.hmax == pytest.approx(0.4, rel=1e-2)
    assert generate("bumps", {"sign": "down"}, 0, size=(10, 4)).hmax <= 1e-12


def test_fractal_roughness_adds_high_frequencies():
    rms, kw = [], dict(size=(20.0, 20.0), resolution=0.05)
    for r in (0.2, 0.4, 0.6, 0.8):
        hm = generate("fractal", {"amplitude": 0.5, "roughness": r, "octaves": 7}, 11, **kw)
        assert np.abs(hm.heights).max() == pytest.approx(0.5)
        h = hm.heights
        lap = h[2:, 1:-1] + h[:-2, 1:-1] + h[1:-1, 2:] + h[1:-1, :-2] - 4 * h[1:-1, 1:-1]
        rms.append(np.sqrt(np.mean(lap**2)))
    assert all(b > 1.2 * a for a, b in zip(rms, rms[1:]))


@pytest.mark.parametrize("kind, params, words", [
    ("fractl", {}, "did you mean 'fractal'"), ("fractal", {"roughnes": 0.3}, "'roughness'"),
    ("fractal", {"roughness": 1.5}, "roughness must be in (0, 1)"),
    ("fractal", {"octaves": 2.5}, "integer"), ("bumps", {"sign": "upp"}, "'up'"),
    ("ramp", {"angle": 5.0, "slope": 0.1}, "not both"), ("steps", {"height": "x"}, "number"),
    ("steps", {"edge_width": 0.05}, "2 grid spacings"), ("stairs", {"tread": 0.1}, "tread")])
def test_bad_params(kind, params, words):
    with pytest.raises(TerrainError) as err:
        generate(kind, params, 0, size=(4.0, 2.0))
    assert words in str(err.value)


def test_validate_and_grid():
    p = validate_params("fractal", {"octaves": 3, "amplitude": 1})
    assert p == {**GENERATORS["fractal"][1], "octaves": 3, "amplitude": 1.0}
    assert generate("ramp", {}, 0, size=(2.0, 1.0), resolution=0.1).shape == (21, 11)
    with pytest.raises(TerrainError, match="not both"):
        generate("ramp", {}, 0, size=(2.0, 1.0), resolution=0.1, shape=(5, 5))


def test_cache_reads_back_and_regenerates(tmp_path, monkeypatch):
    monkeypatch.setenv("TAICHI_VEHICLE_CACHE", str(tmp_path))
    calls, real = [], procedural.generate
    monkeypatch.setattr(procedural, "generate", lambda *a, **k: calls.append(1) or real(*a, **k))
    args = ("fractal", {"roughness": 0.6}, 5, (6.0, 4.0))
    first = cached_terrain(*args, resolution=0.2)
    files = list((tmp_path / "terrains").iterdir())
    assert len(calls) == 1 and len(files) == 1 and files[0].suffix == ".npy"
    second = cached_terrain(*args, resolution=0.2)
    assert len(calls) == 1 and np.array_equal(first.heights, second.heights)
    assert second.source == first.source and second.shape == (31, 21)
    assert np.array_equal(first.heights, real(*args, resolution=0.2).heights)
    files[0].write_bytes(b"not a numpy file")
    third = cached_terrain(*args, resolution=0.2)
    assert len(calls) == 2 and np.array_equal(third.heights, first.heights)
    assert np.array_equal(np.load(files[0]), first.heights)
    cached_terrain("fractal", {"roughness": 0.6}, 6, (6.0, 4.0), resolution=0.2)
    assert len(list((tmp_path / "terrains").iterdir())) == 2     # seed is in the key
    assert cache_mod.cache_dir() == tmp_path / "terrains"


def test_no_taichi_import():
    code = "import sys, taichi_vehicle.terrain; assert 'taichi' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)
