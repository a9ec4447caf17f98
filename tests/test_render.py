"""Rendering: the ground mesh, images of known poses (both backends), frames, videos, CLI.

GGUI tests are skipped only where a GGUI window cannot be opened (no Vulkan driver); set
TV_REQUIRE_GGUI=1 (as .ci/run does after installing mesa-vulkan-drivers) to make that a
failure instead.
"""

import json
import os

import numpy as np
import pytest

import taichi_vehicle as tv
from taichi_vehicle.model.build import build_batch
from taichi_vehicle.ground import numpy_function, parse_ground
from taichi_vehicle.render import (FrameRenderer, Options, Topology, clear_render, count_frames, make_view,
                                   read_manifest, render_dir, surface_z)
from taichi_vehicle.render.common import vehicle_colors
from taichi_vehicle.render.ground_mesh import GroundMesh, ground_for

SIZE = (320, 240)


# ------------------------------------------------------------------ helpers
def pose_points(batch):
    """(B, n_points, 3) world points of the batch's initial pose (NumPy only)."""
    grp = batch.point_group()
    return batch.x[:, grp] + np.einsum("bnij,bnj->bni", batch.R[:, grp], batch.point_offsets())


def make_run(d, scene_name="plain_ground", B=1, F=4, dx=0.2, lanes=0.0, per_vehicle=None):
    """A run folder as ``run --points`` writes it, of B vehicles at rest poses sliding along x."""
    scene = tv.load_scene(scene_name)
    b = build_batch(scene, B, per_vehicle)
    p0 = pose_points(b)
    p0[..., 1] += lanes * np.arange(B)[:, None]
    pts = np.stack([p0 + np.array([dx * f, 0.0, 0.0]) for f in range(F)])
    com = pts[:, :, -8:].mean(2)
    d.mkdir(parents=True, exist_ok=True)
    np.savez(d / "trajectory.npz", t=scene["run.frame_interval"] * np.arange(F), body_com=com,
             body_vel=np.zeros_like(com), wheel_spin=np.zeros((F, B, 4)), status=np.zeros(B, int),
             ground_params=b.ground_params, points=pts, springs=b.springs(),
             point_group=b.point_group(), n_rim=np.int64(b.n_rim))
    (d / "summary.json").write_text(json.dumps({"scene": scene.to_dict()}, default=list))
    return scene, b, pts


def reddish(img):
    img = img.astype(int)
    return img[..., 0] - np.maximum(img[..., 1], img[..., 2]) > 50


def groundish(img):
    img = img.astype(int)
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return (g >= r - 5) & (g > b + 15)


def near(mask, uv, r=2):
    """For each pixel position (column, row), whether ``mask`` is set within r pixels."""
    H, W = mask.shape
    out = []
    for u, v in np.round(uv).astype(int):
        out.append(0 <= u < W and 0 <= v < H and mask[max(0, v - r):v + r + 1, max(0, u - r):u + r + 1].any())
    return np.array(out)


# ------------------------------------------------------------------ fixtures
@pytest.fixture(scope="module")
def f32():
    tv.init(arch="cpu", fp=32)
    yield


@pytest.fixture(scope="module")
def ggui_problem(f32):
    """None where GGUI opens a window, else why not."""
    from taichi_vehicle.render.ggui import GGUIUnavailable, destroy_window, open_window

    try:
        destroy_window(open_window((32, 32)))
    except GGUIUnavailable as exc:
        return str(exc)
    return None


@pytest.fixture(params=["mpl", "ggui"])
def backend(request, f32, ggui_problem):
    if request.param == "ggui" and ggui_problem is not None:
        msg = (f"GGUI cannot open a window here: no usable Vulkan driver ({ggui_problem}); "
               "apt-get install mesa-vulkan-drivers libvulkan1")
        if os.environ.get("TV_REQUIRE_GGUI") == "1":
            pytest.fail(msg)
        pytest.skip(msg)
    return request.param


def renderer(backend, scene, gp, pts, colors=None):
    from taichi_vehicle.render.session import MAX_VERTICES, make_backend

    topo = Topology.build(scene["vehicle.rim_points"])
    flat = pts.reshape(-1, 3)
    colors = vehicle_colors(len(pts)) if colors is None else colors
    return make_backend(backend, SIZE, topo,
                        lambda be: ground_for(scene.to_dict(), gp, flat.min(0), flat.max(0), MAX_VERTICES[be]),
                        colors)


# ------------------------------------------------------------------ ground mesh (NumPy only)
def test_surface_cosine_exact_and_normals():
    fn = numpy_function(parse_ground("z - A*cos(k*x)", ("A", "k")))
    x, y = np.meshgrid(np.linspace(-7, 7, 41), np.linspace(-3, 3, 5))
    z = surface_z(fn, np.array([0.5, 1.0]), x, y, -5.0, 5.0).reshape(x.shape)
    assert np.abs(z - 0.5 * np.cos(x)).max() < 1e-6
    m = GroundMesh("z - A*cos(k*x)", ("A", "k"), [0.5, 1.0], (10, 4), max_vertices=5000)
    m.cover([-1, -1, 0], [1, 1, 1])
    n = m.normal
    want = np.stack([0.5 * np.sin(m.xyz[..., 0]), np.zeros_like(n[..., 0]), np.ones_like(n[..., 0])], -1)
    want /= np.linalg.norm(want, axis=-1, keepdims=True)
    assert m.valid.all() and np.abs(n - want).max() < 1e-9
    assert len(m.triangles()) == m.max_triangles


def test_surface_not_a_height_function():
    """A sphere: only its top cap over the disc is drawn; cells outside are holes; an
    interval with no ground gives nothing; a second sheet below the first is not drawn."""
    fn = numpy_function(parse_ground("x**2 + y**2 + z**2 - 9", ()))
    x = np.array([0.0, 2.0, 2.9, 3.5])
    z = surface_z(fn, np.zeros(1), x, 0 * x, -10.0, 10.0)
    assert np.allclose(z[:3], np.sqrt(9 - x[:3] ** 2), atol=1e-6) and np.isnan(z[3])
    z = surface_z(fn, np.zeros(1), x, 0 * x, 20.0, 30.0)                # no ground in [20, 30]
    assert np.isnan(z).all()
    two = numpy_function(parse_ground("(z - 1)*(z + 1)*(z - 3)", ()))  # sheets at 3 (top), 1, -1
    assert np.allclose(surface_z(two, np.zeros(1), x, 0 * x, -5.0, 5.0), 3.0)
    m = GroundMesh("x**2 + y**2 + z**2 - 9", (), [], (10, 10), max_vertices=3000)
    m.cover([-0.5, -0.5, 0], [0.5, 0.5, 1])
    assert 0 < m.valid.mean() < 0.5
    tri = m.triangles()
    r = np.hypot(*m.xyz.reshape(-1, 3)[tri.ravel(), :2].T)
    assert len(tri) and r.max() <= 3.0


def test_ground_grid_follows_the_vehicles():
    m = GroundMesh("z", (), [], (30, 20), max_vertices=2000, margin=10)
    assert m.cover([0, 0, 0], [5, 2, 2]) and m.version == 1
    assert not m.cover([3, 0, 0], [8, 2, 2])                    # still inside: no new solve
    assert m.cover([40, 0, 0], [45, 2, 2]) and m.version == 2   # left it: re-centred
    x0, y0 = m.origin
    assert x0 <= 35 and x0 + (m.nx - 1) * m.h >= 50 and m.valid.all()


def test_topology():
    topo = Topology.build(20)
    assert topo.rims.shape == (80, 2) and topo.spokes.shape == (160, 2) and topo.body.shape == (8, 2)
    assert topo.n_points == 88 and topo.rims[19].tolist() == [19, 0]
    assert set(topo.body.ravel()) == set(range(80, 88))


# ------------------------------------------------------------------ images of a known pose
@pytest.mark.parametrize("camera", ["follow", "top"])
def test_known_pose_image(backend, camera):
    scene = tv.load_scene("plain_ground")
    b = build_batch(scene, 1)
    pts = pose_points(b)
    r = renderer(backend, scene, b.ground_params[0], pts)
    view = make_view(camera, pts, SIZE[0] / SIZE[1])
    img = r.render(pts, view)
    assert img.shape == (SIZE[1], SIZE[0], 3) and img.dtype == np.uint8
    H = SIZE[1]
    if camera == "follow":
        assert groundish(img[int(0.88 * H):]).mean() > 0.9          # the ground covers the bottom
        if backend == "ggui":                                       # the sky beyond the horizon
            sky = img[: int(0.08 * H), SIZE[0] // 2:].astype(int)
            assert (sky[..., 2] > sky[..., 1]).mean() > 0.9
    else:
        assert groundish(img).mean() > 0.5
    uv = r.project(pts[0, :b.n_rim])                                # wheel 0's rim, in front
    assert near(reddish(img), uv).mean() > 0.8
    cx = r.project(pts[0, -8:]).mean(0)                             # the body is drawn in black
    dark = img.astype(int).max(-1) < 60
    assert near(dark, r.project(pts[0, -8:])).mean() > 0.5 and 0 < cx[0] < SIZE[0]
    blue = (img[..., 2].astype(int) - img[..., :2].max(-1)) > 60
    assert blue.sum() > 50                                          # spokes
    again = r.render(pts, view)
    assert np.abs(again.astype(int) - img).max() <= 2               # same pose, same image
    moved = pts + np.array([1.0, 0.0, 0.0])
    other = r.render(moved, view)
    assert np.abs(other.astype(int) - img).mean() > 0.5             # and another pose differs
    r.close()


def test_many_vehicles_each_in_its_colour(backend):
    scene = tv.load_scene("plain_ground")
    b = build_batch(scene, 3)
    pts = pose_points(b)
    pts[..., 1] += 3.0 * np.arange(3)[:, None]                      # side by side
    colors = vehicle_colors(3)
    r = renderer(backend, scene, b.ground_params[0], pts, colors)
    img = r.render(pts, make_view("top", pts, SIZE[0] / SIZE[1]))
    for k in range(3):
        want = (colors[k] * 255).astype(int)
        close = np.abs(img.astype(int) - want).max(-1) < 40
        assert near(close, r.project(pts[k, :b.n_rim])).mean() > 0.5, k
    pts[1] = np.nan                                                 # a diverged vehicle is not drawn
    img2 = r.render(pts, make_view("top", pts, SIZE[0] / SIZE[1]))
    want = (colors[1] * 255).astype(int)
    count = lambda im: (np.abs(im.astype(int) - want).max(-1) < 40).sum()  # noqa: E731
    assert count(img2) < count(img) / 4
    r.close()


# ------------------------------------------------------------------ frames and videos
@pytest.mark.parametrize("video", ["mp4", "gif"])
def test_render_dir_frames_and_video(tmp_path, backend, video):
    make_run(tmp_path, "cosine_wave", F=5)
    st = render_dir(tmp_path, opts=Options(size=SIZE, every=2, video=video, backend=backend, quiet=True))
    assert st["backend"] == backend and st["frames"] == 3
    from PIL import Image
    frames = sorted((tmp_path / "frames").glob("frame_*.png"))
    assert [f.name for f in frames] == ["frame_00000.png", "frame_00001.png", "frame_00002.png"]
    assert all(Image.open(f).size == SIZE for f in frames)
    n, size = count_frames(tmp_path / f"movie.{video}")
    assert n == 3 and size == SIZE


def test_cli_render(tmp_path, f32, ggui_problem):
    from taichi_vehicle.cli.app import main

    make_run(tmp_path / "run", B=3, F=3, lanes=3.0)
    rc = main(["render", str(tmp_path / "run"), "--all", "--size", "160x120", "--video", "none",
               "--camera", "fixed", "--backend", "mpl" if ggui_problem else "auto", "--quiet"])
    assert rc == 0 and len(list((tmp_path / "run" / "frames").glob("*.png"))) == 3
    assert not (tmp_path / "run" / "movie.mp4").exists()
    assert main(["render", str(tmp_path / "run"), "--vehicles", "7", "--quiet"]) == 2
    np.savez(tmp_path / "run" / "trajectory.npz", t=np.zeros(1), body_com=np.zeros((1, 1, 3)))
    assert main(["render", str(tmp_path / "run"), "--quiet"]) == 2          # no points recorded


def test_rerender_removes_only_what_it_wrote(tmp_path, f32):
    """A second render into a folder removes the first's frames and video (listed in
    render.json), never a user's file beside them; a render can skip the PNG frames."""
    make_run(tmp_path, "cosine_wave", F=5)
    opts = dict(size=(160, 120), backend="mpl", quiet=True)
    st = render_dir(tmp_path, opts=Options(every=1, video="mp4", **opts))
    assert st["frames"] == 5 and (tmp_path / "movie.mp4").exists()
    m = read_manifest(tmp_path)
    assert m["complete"] and m["frames"] == 5 and m["video"] == "movie.mp4"
    assert m["settings"] == st["settings"] and st["settings"]["size"] == [160, 120]
    mine = [tmp_path / "frames" / n for n in ("notes.txt", "frame_12.png", "frame_00001.png.bak")]
    mine.append(tmp_path / "my_movie.mp4")
    for f in mine:
        f.write_text("a user's file")
    st = render_dir(tmp_path, opts=Options(every=2, video="gif", **opts))
    names = sorted(p.name for p in (tmp_path / "frames").glob("frame_*.png"))
    assert names == ["frame_00000.png", "frame_00001.png", "frame_00002.png", "frame_12.png"]
    assert not (tmp_path / "movie.mp4").exists() and count_frames(tmp_path / "movie.gif")[0] == 3
    assert st["settings"]["every"] == 2 and st["settings"]["video"] == "gif"
    assert all(f.read_text() == "a user's file" for f in mine)
    # only the video: the frames go, frames/ stays for the user's files
    st = render_dir(tmp_path, opts=Options(every=2, video="mp4", frames=False, **opts))
    assert st["frames_dir"] is None and count_frames(tmp_path / "movie.mp4")[0] == 3
    assert not list((tmp_path / "frames").glob("frame_000*.png")) and not (tmp_path / "movie.gif").exists()
    assert read_manifest(tmp_path)["frames"] == 0
    removed = clear_render(tmp_path)                       # what run (without --render) can call
    assert {p.name for p in removed} == {"movie.mp4", "render.json"}
    assert all(f.read_text() == "a user's file" for f in mine)
    assert clear_render(tmp_path) == []
    # a folder of ours alone: frames/ goes with them
    make_run(tmp_path / "x", F=2)
    render_dir(tmp_path / "x", opts=Options(video=None, **opts))
    clear_render(tmp_path / "x")
    assert not (tmp_path / "x" / "frames").exists() and not (tmp_path / "x" / "render.json").exists()


def test_interrupted_and_old_renders_are_cleared(tmp_path, f32):
    """A render that never finished (its manifest lists every frame before writing it) and a
    folder rendered before manifests (frame_00000.png, 00001, ... without gaps)."""
    scene, b, pts = make_run(tmp_path, F=3)
    fr = FrameRenderer(tmp_path, scene.to_dict(), Topology.build(b.n_rim, b.springs()), b.ground_params, [0],
                       pts[0], 0.04, Options(size=(96, 64), backend="mpl", quiet=True))
    fr.frame(pts[0], 0.0)
    fr.frame(pts[1], 0.04)
    fr.close()                                             # given up: no finish()
    m = read_manifest(tmp_path)
    assert not m["complete"] and m["frames"] == 2 and m["video"] == "movie.mp4"
    stray = tmp_path / "frames" / ".frame_00001.png.4242.tmp"
    stray.write_bytes(b"half a frame")
    (tmp_path / ".movie.partial.mp4").write_bytes(b"half a video")
    keep = tmp_path / "frames" / ".frame_00001.png.user"
    keep.write_text("mine")
    clear_render(tmp_path)
    left = sorted(p.name for p in tmp_path.rglob("*") if p.is_file())
    assert left == [".frame_00001.png.user", "summary.json", "trajectory.npz"]
    old = tmp_path / "old"
    (old / "frames").mkdir(parents=True)
    for n in ("frame_00000.png", "frame_00001.png", "frame_00003.png", "other.png"):
        (old / "frames" / n).write_bytes(b"png")
    (old / "movie.mp4").write_bytes(b"mp4")
    clear_render(old)
    assert sorted(p.name for p in old.rglob("*") if p.is_file()) == ["frame_00003.png", "movie.mp4", "other.png"]


def test_write_error_is_raised(tmp_path, f32, monkeypatch):
    """A frame the writer thread could not write fails the render (not silently)."""
    import taichi_vehicle.render.session as session

    make_run(tmp_path, F=4)

    def broken(path, img):
        raise OSError("disk full")

    monkeypatch.setattr(session, "save_png", broken)
    with pytest.raises(RuntimeError, match="disk full"):
        render_dir(tmp_path, opts=Options(size=(96, 64), backend="mpl", video=None, quiet=True))


def test_output_permissions_follow_the_umask(tmp_path, f32):
    """Frames, video and manifest get 0o666 & ~umask like any new file (not mkstemp's 0600)."""
    make_run(tmp_path, F=2)
    old = os.umask(0o027)
    try:
        render_dir(tmp_path, opts=Options(size=(96, 64), backend="mpl", video="mp4", quiet=True))
    finally:
        os.umask(old)
    files = [*(tmp_path / "frames").glob("frame_*.png"), tmp_path / "movie.mp4", tmp_path / "render.json"]
    assert len(files) == 4
    assert {oct(f.stat().st_mode & 0o777) for f in files} == {oct(0o640)}
    assert not [p for p in tmp_path.rglob(".*") if p.is_file()]     # no temporary file left


def test_render_defaults():
    """render DIR: every frame at 1280x720; run --render: every 2nd frame at 960x540."""
    from taichi_vehicle.cli.app import build_parser
    from taichi_vehicle.render.command import options_from_args

    p = build_parser()
    o = options_from_args(p.parse_args(["render", "somewhere"]))
    assert (o.size, o.every, o.video, o.frames) == ((1280, 720), 1, "mp4", True)
    o = options_from_args(p.parse_args(["run", "cosine_wave", "--render"]))
    assert (o.size, o.every, o.video, o.frames) == ((960, 540), 2, "mp4", True)
    o = options_from_args(p.parse_args(["run", "--render", "--render-every", "1", "--render-size", "1280x720",
                                        "--render-frames", "none"]))
    assert (o.size, o.every, o.frames) == ((1280, 720), 1, False)
    with pytest.raises(ValueError):
        options_from_args(p.parse_args(["render", "x", "--frames", "none", "--video", "none"]))
    with pytest.raises(ValueError):
        options_from_args(p.parse_args(["render", "x", "--every", "0"]))


def test_run_render_live(tmp_path, ggui_problem):
    """``run --render``: by default every 2nd frame at 960x540 and a video in real time;
    separate timings; a rerun into the same folder (every frame, smaller) leaves none of the
    first's frames and keeps a user's file. Last in this file: the command re-initialises
    Taichi."""
    from taichi_vehicle.cli.app import main

    out = tmp_path / "live"
    be = ["--render-backend", "mpl" if ggui_problem else "auto"]
    base = ["run", "plain_ground", "--out", str(out), "--quiet", "--fp", "32", "--render", *be]
    assert main([*base, "--set", "run.duration=0.1"]) == 0             # 6 frames: 0, 2, 4 drawn
    frames = sorted((out / "frames").glob("frame_*.png"))
    assert [f.name for f in frames] == ["frame_00000.png", "frame_00001.png", "frame_00002.png"]
    from PIL import Image
    assert Image.open(frames[0]).size == (960, 540)
    assert count_frames(out / "movie.mp4") == (3, (960, 540))
    m = read_manifest(out)
    assert m["complete"] and m["settings"]["every"] == 2 and m["settings"]["size"] == [960, 540]
    assert m["settings"]["video_fps"] == pytest.approx(1 / (2 * 0.02))   # real time
    assert m["settings"]["backend"] == ("mpl" if ggui_problem else "ggui")
    timings = json.loads((out / "summary.json").read_text())["timings_s"]
    assert timings["render"] > 0 and timings["physics"] > 0
    with np.load(out / "trajectory.npz") as z:
        assert z["points"].shape[0] == 6
    (out / "frames" / "keep.txt").write_text("mine")
    rc = main([*base, "--set", "run.duration=0.06", "--render-every", "1", "--render-size", "160x120",
               "--render-video", "none"])
    assert rc == 0
    assert len(list((out / "frames").glob("frame_*.png"))) == 4          # frame 0 and 3 more
    assert Image.open(out / "frames" / "frame_00002.png").size == (160, 120)
    assert not (out / "movie.mp4").exists() and (out / "frames" / "keep.txt").read_text() == "mine"
