"""The sweep command: spec parsing and expansion, metrics, resume, refusal, Dask,
CSV and Parquet, progress."""

import io
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import taichi_vehicle as tv
from taichi_vehicle.cli import app as cli
from taichi_vehicle.config.scene import validate
from taichi_vehicle.sweep import SweepError, make_plan, read_csv, resolve_spec, scene_with
from taichi_vehicle.sweep.metrics import Reducer, metric_names
from taichi_vehicle.sweep.plan import SLICE_FRAMES
from taichi_vehicle.sweep.progress import Progress, SweepProgress
from taichi_vehicle.sweep.spec import scene_raw
from taichi_vehicle.sweep.table import read_parquet, write_csv, write_parquet

ROOT = Path(__file__).resolve().parent.parent

# The small sweep the run tests share: 8 vehicles in chunks of 3 (the last one padded),
# 2 s each (so a chunk takes long enough to kill the process between chunks).
SWEEP = ["cosine_wave", "--vary", "ground.params.A=0.2:0.5:4", "--vary", "initial.wheel_spin=8,12",
         "--set", "run.duration=2.0", "--chunk", "3", "--cross-x", "4.0", "--quiet"]


@pytest.fixture(scope="module", autouse=True)
def taichi_f64():
    tv.init(arch="cpu", fp=64)
    yield


@pytest.fixture(scope="module")
def cosine():
    return tv.load_scene("cosine_wave")


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted local run of SWEEP (in this process)."""
    out = tmp_path_factory.mktemp("reference")
    assert cli.main(["sweep", *SWEEP, "--out", str(out)]) == 0
    return out


def _sweep_cmd(out, *extra, quiet=True):
    return [sys.executable, "-m", "taichi_vehicle", "sweep", *(SWEEP if quiet else SWEEP[:-1]),
            "--out", str(out), *extra]


# a plain progress line of the sweep: "cosine_wave: 38% 3/8 veh, ..."
PROGRESS_LINE = re.compile(r"^cosine_wave: \d+% \d+/8 veh, .*elapsed \d\d:\d\d.*$", re.M)


def _pyarrow_parquet():
    """pyarrow.parquet; a skip where pyarrow is not installed, unless it is required:
    where the installed test extras list it, or TV_REQUIRE_PARQUET=1 (then a failure)."""
    try:
        import pyarrow.parquet as pq
        return pq
    except ImportError:
        pass
    from importlib import metadata
    try:
        reqs = metadata.requires("taichi-vehicle") or []
    except metadata.PackageNotFoundError:
        reqs = []
    if os.environ.get("TV_REQUIRE_PARQUET") == "1" or any(
            re.match(r"pyarrow\b", r) and re.search(r"extra\s*==\s*['\"]test['\"]", r) for r in reqs):
        pytest.fail("pyarrow is required (test extras or TV_REQUIRE_PARQUET=1) but not installed")
    pytest.skip("pyarrow is not installed (pip install 'taichi-vehicle[parquet]')")


# --------------------------------------------------------------------------- expansion
def test_grid_expansion_lin_log_list(cosine):
    spec = resolve_spec(cosine, ["ground.params.A=0.1:0.4:4", "initial.wheel_spin=log:1:100:3",
                                 "ground.friction=0.3,0.9"])
    assert spec.mode == "grid" and spec.shape == (4, 3, 2)
    pts = spec.expand()
    assert pts.n == 24 and pts.keys == ["ground.params.A", "initial.wheel_spin", "ground.friction"]
    A, w, mu = (pts.columns[k] for k in pts.keys)
    # the first key varies slowest, the last fastest
    np.testing.assert_allclose(A[::6], np.linspace(0.1, 0.4, 4))
    np.testing.assert_allclose(w[:6:2], [1.0, 10.0, 100.0])
    assert mu[:4].tolist() == [0.3, 0.9, 0.3, 0.9]
    assert len({(a, b, c) for a, b, c in zip(A, w, mu)}) == 24
    # the same spec expands to the same points (hash), another does not
    assert spec.expand().sha256() == pts.sha256()
    assert resolve_spec(cosine, ["ground.params.A=0.1:0.4:5"]).expand().sha256() != pts.sha256()


def test_sample_expansion_random_and_lhs(cosine):
    vary = ["ground.params.A=0.1:0.5", "initial.wheel_spin=log:1:100:7",
            "control.drive=axle,external_world_y"]
    for sampler in ("random", "lhs"):
        spec = resolve_spec(cosine, vary, samples=50, seed=3, sampler=sampler)
        assert spec.mode == sampler and spec.shape is None
        pts = spec.expand()
        A, w, d = (pts.columns[k] for k in pts.keys)
        assert pts.n == 50 and (A >= 0.1).all() and (A <= 0.5).all()
        assert (w >= 1).all() and (w <= 100).all()
        assert set(d.tolist()) == {"axle", "external_world_y"}
        # seeded: reproducible; another seed differs
        assert np.array_equal(resolve_spec(cosine, vary, samples=50, seed=3, sampler=sampler)
                              .expand().columns["ground.params.A"], A)
        assert not np.array_equal(resolve_spec(cosine, vary, samples=50, seed=4, sampler=sampler)
                                  .expand().columns["ground.params.A"], A)
    # Latin hypercube: exactly one sample in each of the 50 strata of every range
    pts = resolve_spec(cosine, vary, samples=50, seed=3, sampler="lhs").expand()
    strata_A = np.floor((pts.columns["ground.params.A"] - 0.1) / 0.4 * 50).astype(int)
    strata_w = np.floor(np.log(pts.columns["initial.wheel_spin"]) / np.log(100) * 50).astype(int)
    assert sorted(strata_A) == list(range(50)) and sorted(strata_w) == list(range(50))
    counts = np.unique(pts.columns["control.drive"], return_counts=True)[1]
    assert counts.tolist() == [25, 25]


def test_sweep_table_in_scene_file(tmp_path):
    text = (ROOT / "scenes" / "cosine_wave.toml").read_text()
    p = tmp_path / "s.toml"
    p.write_text(text + '\n[sweep]\nvary = { "ground.params.A" = "0.1:0.3:3", '
                        '"ground.friction" = [0.4, 0.8] }\n'
                        'chunk = 5\ncross_x = "none"\nmetric = "max_speed"\n')
    sc = tv.load_scene(p)
    spec = resolve_spec(sc)
    assert spec.keys == ["ground.params.A", "ground.friction"] and spec.shape == (3, 2)
    assert spec.chunk == 5 and spec.chunk_given and spec.cross_x == "none" and spec.metric == "max_speed"
    # command-line --vary replaces the table's vary; options override
    spec = resolve_spec(sc, ["initial.wheel_spin=1,2"], chunk=7)
    assert spec.keys == ["initial.wheel_spin"] and spec.chunk == 7
    p.write_text(text + '\n[sweep]\nvary = { "ground.params.A" = "0.1:0.3:3" }\nsamles = 10\n')
    with pytest.raises(SweepError, match=r"unknown key sweep.samles \(did you mean 'samples'\?\)"):
        resolve_spec(tv.load_scene(p))
    p.write_text(text + '\n[sweep]\nvary = { "ground.params.A" = "0.1:0.3" }\n')
    with pytest.raises(SweepError, match=r"\[sweep\] vary ground.params.A=0.1:0.3: a range is lo:hi:n"):
        resolve_spec(tv.load_scene(p))
    assert tv.load_scene("cosine_sweep")["run.precision"] == "f32"
    assert resolve_spec(tv.load_scene("cosine_sweep")).shape == (64, 64)


@pytest.mark.parametrize("vary, message", [
    ("ground.params.A=1:2", r"a range is lo:hi:n \(n points from lo to hi\).*got 2 parts"),
    ("ground.params.A=a:b:c", r"lo 'a' is not a number"),
    ("ground.params.A=0:1:x", r"n 'x' must be a whole number"),
    ("ground.params.A=0:1:1", r"n = 1: a range needs n >= 2"),
    ("ground.frction=0.1,0.2", r"unknown key \(did you mean 'ground.friction'\?\)"),
    ("ground.params.B=1,2", r"unknown key"),
    ("initial.wheel_spin=log:0:10:3", r"a log range needs lo > 0"),
    ("ground.friction=-1:1:3", r"ground.friction = -1.0: out of range, must be >= 0"),
    ("vehicle.rim_points=10:21:3", r"takes whole numbers"),
    ("control.drive=axle,sideways", r"must be one of 'axle', 'external_world_y'"),
    ("control.drive=0:1:2", r"give a list a,b,c, not a range"),
    ("initial.position=0:1:3", r"is a vector in this scene; vary one component"),
    ("run.vehicles=1,2", r"cannot be varied"),
    ("ground.friction", r"expected KEY=SPEC"),
    ("ground.friction=0.1,,0.2", r"empty item"),
])
def test_bad_specs_rejected(cosine, vary, message):
    with pytest.raises(SweepError, match=message):
        resolve_spec(cosine, [vary])


def test_bad_spec_on_the_command_line(tmp_path, capsys):
    rc = cli.main(["sweep", "cosine_wave", "--vary", "ground.params.A=1:2", "--out", str(tmp_path / "x")])
    assert rc == 2
    assert "error: --vary ground.params.A=1:2: a range is lo:hi:n" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
    rc = cli.main(["sweep", "cosine_wave", "--vary", "ground.params.A=0.1,0.2", "--metric", "distanse_x",
                   "--out", str(tmp_path / "x")])
    assert rc == 2 and "did you mean 'distance_x'" in capsys.readouterr().err


def test_components_and_groups(cosine):
    spec = resolve_spec(cosine, ["vehicle.rim_points=12,20", "initial.position.x=3.0,3.5",
                                 "ground.friction=0.4,0.6,0.8"], chunk=4)
    plan = make_plan(cosine, spec)
    # rim_points cannot vary within a batch: two groups, each cut into chunks of <= 4
    assert [g.fixed for g in plan.groups] == [{"vehicle.rim_points": 12}, {"vehicle.rim_points": 20}]
    assert [len(c.rows) for c in plan.chunks] == [4, 2, 4, 2]
    assert {c.batch for c in plan.chunks} == {4}
    assert plan.groups[0].scene["vehicle.rim_points"] == 12
    pv = plan.per_vehicle(plan.chunks[0])
    assert pv["initial.position"][:, 0].tolist() == [3.0, 3.0, 3.0, 3.5]
    assert pv["initial.position"][0, 1:].tolist() == [0.0, 1.1]
    # default crossing threshold: the next crest of cos(x) ahead of the start
    assert np.allclose(plan.cross_x, 2 * np.pi)
    plan = make_plan(cosine, resolve_spec(cosine, ["initial.position[0]=1.0,7.0", "ground.params.k=1.0,2.0"]))
    assert np.allclose(plan.cross_x, [2 * np.pi, np.pi, 4 * np.pi, 3 * np.pi])
    plain = tv.load_scene("plain_ground")
    assert make_plan(plain, resolve_spec(plain, ["ground.friction=0.1,0.2"])).cross_x is None
    # the ground kind itself can be swept (each kind with its own parameters)
    plan = make_plan(cosine, resolve_spec(cosine, ["ground.kind=cosine,plane", "ground.friction=0.1,0.2"]))
    assert [g.scene["ground.kind"] for g in plan.groups] == ["cosine", "plane"]
    assert np.isnan(plan.cross_x[2:]).all() and np.allclose(plan.cross_x[:2], 2 * np.pi)


def test_scene_roundtrip_and_overrides(cosine):
    assert validate(scene_raw(cosine), cosine.source).values == {**cosine.values, "sweep": {}}
    s = scene_with(cosine, {"vehicle.rim_points": 12, "ground.params.A": 0.3})
    assert s["vehicle.rim_points"] == 12 and s["ground.params.A"] == 0.3 and s["ground.kind"] == "cosine"
    with pytest.raises(tv.SceneError, match="rim_points"):
        scene_with(cosine, {"vehicle.rim_points": 2})


def test_reducer_running_metrics():
    x0 = np.array([[0.0, 0, 1], [0.0, 0, 1], [5.0, 0, 1]])
    red = Reducer(x0, np.zeros((3, 3)), np.array([1.0, 1.0, 4.0]), frame_dt=0.5)
    com = np.zeros((2, 3, 3))
    com[:, :, 2] = 1
    com[:, 0, 0] = [0.5, 1.5]            # crosses x = 1 halfway through frame 2
    com[:, 1, 0] = [0.8, np.nan]         # diverged in the second frame
    com[:, 2, 0] = [5.0, 5.0]            # started beyond its threshold
    vel = np.ones((2, 3, 3))
    vel[1, 1] = np.nan
    red.update(com, vel)
    com2 = com[:1].copy()
    com2[0, 0, 0] = 0.9                  # goes back: the crossing stays
    com2[0, 1] = np.nan
    red.update(com2, vel[:1] * 2)
    r = red.result(np.array([0, 1, 0]), np.array([-1, 17, -1]))
    assert r["final_x"].tolist() == [0.9, 0.8, 5.0]
    assert r["max_x"].tolist() == [1.5, 0.8, 5.0] and r["distance_x"].tolist() == [0.9, 0.8, 0.0]
    assert r["crossed"].tolist() == [1, 0, 1]
    np.testing.assert_allclose(r["cross_time"], [0.75, np.nan, 0.0])
    np.testing.assert_allclose(r["max_speed"], [2 * 3 ** 0.5, 3 ** 0.5, 2 * 3 ** 0.5])
    np.testing.assert_allclose(r["final_speed"], [2 * 3 ** 0.5, 3 ** 0.5, 2 * 3 ** 0.5])
    assert r["diverged"].tolist() == [0, 1, 0] and r["diverged_step"].tolist() == [-1, 17, -1]


def test_old_runner_names_still_import():
    from taichi_vehicle.sweep import runner

    with pytest.warns(DeprecationWarning, match="moved to taichi_vehicle.sweep.metrics"):
        assert runner.Reducer is Reducer
    with pytest.warns(DeprecationWarning, match="moved to taichi_vehicle.sweep.executors"):
        from taichi_vehicle.sweep.runner import dask_task  # noqa: F401
    with pytest.raises(AttributeError):
        runner.no_such_name  # noqa: B018


# --------------------------------------------------------------------------- runs
def test_outputs(reference):
    rows = read_csv(reference / "results.csv")
    assert rows["index"].tolist() == list(range(8))
    assert rows["ground.params.A"].tolist() == [0.2, 0.2, 0.3, 0.3, 0.4, 0.4, 0.5, 0.5]
    assert rows["initial.wheel_spin"].tolist() == [8.0, 12.0] * 4
    assert rows["diverged"].tolist() == [0] * 8 and rows["crossed"].sum() > 0
    assert (rows["cross_x"] == 4.0).all()
    assert len(list((reference / "chunks").glob("chunk_*.npz"))) == 3
    s = json.loads((reference / "summary.json").read_text())
    assert s["scene"]["run"]["duration"] == 2.0 and s["spec"]["chunk"] == 3
    assert [v["spec"] for v in s["spec"]["vary"]] == ["0.2:0.5:4", "8,12"]
    assert s["totals"]["vehicle_steps"] == 8 * 40000 and s["n_vehicles"] == 8
    assert (reference / "phase.png").stat().st_size > 5000


def test_parquet_equals_csv(reference):
    """results.parquet holds the CSV's table: the same columns in the same order, the
    same values bit for bit, crossed and diverged as booleans."""
    pq = _pyarrow_parquet()
    s = json.loads((reference / "summary.json").read_text())
    assert "results.parquet" in s["outputs"]
    rows = read_csv(reference / "results.csv")
    t = read_parquet(reference / "results.parquet")
    assert list(t) == list(rows)
    assert pq.read_table(reference / "results.parquet").num_rows == 8
    for k, c in rows.items():
        if k in ("crossed", "diverged"):
            assert t[k].dtype == bool and t[k].tolist() == [bool(v) for v in c], k
        elif c.dtype.kind == "f":
            assert t[k].dtype == np.float64 and np.array_equal(t[k].view(np.int64), c.view(np.int64)), k
        else:
            assert t[k].dtype == c.dtype and t[k].tolist() == c.tolist(), k


def test_csv_roundtrip_exact(tmp_path, monkeypatch):
    """The csv-module writer: repr floats (exact round trip, nan, inf, -0.0, the extremes),
    whole-number ints, quoted strings; read back to the same columns. (No subnormals: once
    Taichi is initialised this process flushes them to zero, float("5e-324") included.)"""
    f = np.array([0.1 + 0.2, 1 / 3, -0.0, 2.2250738585072014e-308, 1.7976931348623157e308, np.nan,
                  -np.inf, 2.0])
    cols = {"index": np.arange(8), "ground.params.A": f, "control.drive": np.array(
                ["axle", "a,b", 'say "x"', "external_world_y", "", "1e5x", "nan?", "z"], dtype=object),
            "vehicle.rim_points": np.array([12, 16] * 4),
            "cross_x": np.float32(0.1) + np.zeros(8, np.float32),
            "crossed": np.array([1, 0] * 4), "diverged_step": np.array([-1, 2**40, -1, 0, -1, 7, -1, 3])}
    path = tmp_path / "r.csv"
    write_csv(path, cols, block=3)              # several blocks of rows
    raw = path.read_bytes()
    assert raw.startswith(b"index,ground.params.A,control.drive,vehicle.rim_points,cross_x,crossed,"
                          b"diverged_step\r\n0,0.30000000000000004,axle,12,0.10000000149011612,1,-1\r\n")
    assert b',"a,b",' in raw and b',"say ""x""",' in raw and b",nan," in raw and b",-inf," in raw
    assert raw.count(b"\r\n") == 9 and b",2.2250738585072014e-308," in raw and b"-0.0" in raw
    back = read_csv(path)
    assert list(back) == list(cols)
    for k, c in cols.items():
        if c.dtype.kind == "f":
            assert back[k].dtype == np.float64
            assert np.array_equal(back[k].view(np.int64), c.astype(np.float64).view(np.int64)), k
        elif c.dtype == object:
            assert back[k].tolist() == c.tolist(), k
        else:
            assert back[k].dtype == np.int64 and back[k].tolist() == c.tolist(), k
    # written again from what was read: the same bytes
    write_csv(tmp_path / "again.csv", back)
    assert (tmp_path / "again.csv").read_bytes() == raw
    # without pyarrow no Parquet file, and no error
    monkeypatch.setitem(sys.modules, "pyarrow", None)
    assert write_parquet(tmp_path / "r.parquet", cols) is False and not (tmp_path / "r.parquet").exists()


# --------------------------------------------------------------------------- progress
def test_progress_plain_lines_when_not_a_tty():
    out = io.StringIO()                         # not a TTY: plain lines
    p = Progress(10, unit="frame", desc="demo", file=out, interval=3600)
    assert p.plain and p.bar is None
    for _ in range(10):
        p.update(1)
    p.close()
    lines = out.getvalue().splitlines()
    # at most one line per interval: only the start and the end
    assert len(lines) == 2, lines
    assert lines[0] == "demo: 0% 0/10 frame, elapsed 00:00"
    assert re.fullmatch(r"demo: 100% 10/10 frame, [\d.e+]+ frame/s, elapsed \d\d:\d\d, ETA 00:00", lines[1])
    # interval 0: a line for every update; the postfix after the counts; close adds nothing new
    out = io.StringIO()
    with Progress(4, unit="veh", file=out, interval=0, initial=1, postfix="0/2 chunks") as p:
        p.update(1.5)
        p.set_postfix("1/2 chunks")
        p.update(1.5)
    lines = out.getvalue().splitlines()
    assert [ln.split(",")[0] for ln in lines] == ["25% 1/4 veh", "62% 2/4 veh", "100% 4/4 veh"]
    assert lines[0].endswith("; 0/2 chunks") and lines[2].endswith("; 1/2 chunks") and "ETA" in lines[1]
    # a close before the end prints where it stopped
    out = io.StringIO()
    p = Progress(100, file=out, interval=3600)
    p.update(30)
    p.close()
    p.update(5)                                 # after close: ignored
    assert [ln.split(",")[0] for ln in out.getvalue().splitlines()] == ["0% 0/100 it", "30% 30/100 it"]
    # quiet: nothing at all; a TTY: the tqdm bar
    out = io.StringIO()
    p = Progress(10, file=out, quiet=True)
    p.update(10)
    p.close()
    assert out.getvalue() == ""
    out = io.StringIO()
    with Progress(10, unit="frame", desc="demo", file=out, tty=True) as p:
        p.update(10)
    assert p.bar is not None and "\r" in out.getvalue() and "10/10" in out.getvalue()


def test_sweep_progress_chunks():
    """Fractions of a chunk never complete the sweep: the 100 % line comes with the last
    chunk and names every chunk done."""
    out = io.StringIO()
    sp = SweepProgress(8, initial=3, desc="cosine_wave", chunks=3, chunks_done=1, file=out, interval=3600)
    for _ in range(40):
        sp.vehicles(5 / 40 * 1.0000001)        # round-off may overshoot a chunk's vehicles
    assert sp.p.n < 8
    sp.chunk_done({"diverged": np.zeros(5), "vehicle_steps": 100000})
    sp.close()
    lines = out.getvalue().splitlines()
    assert len(lines) == 2 and lines[0] == "cosine_wave: 38% 3/8 veh, elapsed 00:00; 1/3 chunks"
    assert PROGRESS_LINE.match(lines[1]) and lines[1].startswith("cosine_wave: 100% 8/8 veh, ")
    assert re.search(r"ETA 00:00; 2/3 chunks, [\d.]+ M vehicle-steps/s$", lines[1])


def test_quiet_prints_the_plan_but_no_progress(reference, tmp_path, capsys):
    done = tmp_path / "done"
    shutil.copytree(reference, done)            # finished: nothing to simulate
    assert cli.main(["sweep", *SWEEP, "--out", str(done)]) == 0      # SWEEP has --quiet
    err = capsys.readouterr().err
    assert "cosine_wave: sweep of ground.params.A = 0.2:0.5:4, initial.wheel_spin = 8,12 (grid)" in err
    assert "8 vehicles in 3 chunk(s) of at most 3; memory: ~" in err and "crossing threshold: 4 m" in err
    assert "(0 of 3 chunks run now, the rest were done)" in err
    assert not PROGRESS_LINE.search(err), err
    # without --quiet (stderr is not a TTY here): plain progress lines
    assert cli.main(["sweep", *SWEEP[:-1], "--out", str(done)]) == 0
    err = capsys.readouterr().err
    assert "8 vehicles in 3 chunk(s)" in err
    assert PROGRESS_LINE.findall(err) == ["cosine_wave: 100% 8/8 veh, elapsed 00:00; 3/3 chunks"], err
    assert (done / "results.csv").read_bytes() == (reference / "results.csv").read_bytes()


def test_rows_equal_single_runs(reference):
    """Row k of the sweep = one vehicle run alone with row k's values, exactly."""
    rows = read_csv(reference / "results.csv")
    sim = None
    for k in (1, 7):                            # 7: in the last chunk, padded to 3 vehicles
        sc = tv.load_scene("cosine_wave", {"run.duration": 2.0, "ground.params.A": rows["ground.params.A"][k],
                                           "initial.wheel_spin": rows["initial.wheel_spin"][k]})
        if sim is None:
            sim = tv.Simulator(sc, n_vehicles=1)
        else:
            sim.reload(scene=sc)                # the same compiled kernel, new values
        a = sim.run(chunk_frames=SLICE_FRAMES).as_arrays()
        com, vel = a["body_com"][:, 0], a["body_vel"][:, 0]
        speed = np.linalg.norm(vel, axis=-1)
        assert rows["final_x"][k] == com[-1, 0] and rows["final_z"][k] == com[-1, 2]
        assert rows["distance_x"][k] == com[-1, 0] - com[0, 0]
        assert rows["max_x"][k] == com[:, 0].max() and rows["max_speed"][k] == speed.max()
        assert rows["final_speed"][k] == speed[-1]
        f = int(np.argmax(com[:, 0] >= 4.0))
        assert f > 0 and rows["crossed"][k] == 1
        t = (f - 1 + (4.0 - com[f - 1, 0]) / (com[f, 0] - com[f - 1, 0])) * a["t"][1]
        np.testing.assert_allclose(rows["cross_time"][k], t, rtol=1e-12)
        assert rows["diverged"][k] == 0 and sim.body_state()["status"][0] == 0


def test_resume_after_kill(reference, tmp_path):
    out = tmp_path / "killed"
    p = subprocess.Popen(_sweep_cmd(out), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=ROOT)
    first = out / "chunks" / "chunk_00000.npz"
    t0 = time.time()
    while not first.exists() and p.poll() is None and time.time() - t0 < 60:
        time.sleep(0.005)
    p.send_signal(signal.SIGKILL)
    p.wait()
    assert first.exists(), p.stderr.read().decode()
    p.stderr.close()
    done = sorted(f.name for f in (out / "chunks").glob("chunk_*.npz"))
    assert 1 <= len(done) < 3, f"killed too late ({done}): the chunks are too fast on this machine"
    assert not (out / "results.csv").exists()
    # resumed without --quiet, stderr a pipe: plain progress lines from where it was
    r = subprocess.run(_sweep_cmd(out, quiet=False), capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert f"({3 - len(done)} of 3 chunks run now" in r.stderr
    lines = [m.group(0) for m in PROGRESS_LINE.finditer(r.stderr)]
    assert len(lines) >= 2 and "\r" not in r.stderr, r.stderr
    first = rf"cosine_wave: \d+% {3 * len(done)}/8 veh, elapsed 00:00; {len(done)}/3 chunks$"
    assert re.match(first, lines[0]), lines
    assert re.match(r"cosine_wave: 100% 8/8 veh, .*, ETA 00:00; 3/3 chunks, [\d.]+ M vehicle-steps/s$",
                    lines[-1]), lines
    assert (out / "results.csv").read_text() == (reference / "results.csv").read_text()


def test_foreign_folder_refused(reference, tmp_path, capsys):
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "results.csv").write_text("precious\n")
    assert cli.main(["sweep", *SWEEP, "--out", str(foreign)]) == 2
    err = capsys.readouterr().err
    assert "holds results.csv but no sweep.json" in err and "refusing to overwrite" in err
    assert (foreign / "results.csv").read_text() == "precious\n"
    assert sorted(p.name for p in foreign.iterdir()) == ["results.csv"]
    # a folder holding a different sweep: refused, the difference named, nothing touched
    before = {p: p.read_bytes() for p in reference.rglob("*") if p.is_file()}
    assert cli.main(["sweep", *SWEEP, "--set", "ground.friction=0.9", "--out", str(reference)]) == 2
    err = capsys.readouterr().err
    assert "holds a different sweep" in err and "scene.ground.friction: 0.5 there, 0.9 now" in err
    assert cli.main(["sweep", *SWEEP[:-3], "--quiet", "--out", str(reference)]) == 2
    assert "cross_x: 4.0 there, 'auto' now" in capsys.readouterr().err
    assert {p: p.read_bytes() for p in reference.rglob("*") if p.is_file()} == before
    # an empty or unrelated folder is fine: only the plan is printed with --dry-run
    (tmp_path / "empty").mkdir()
    assert cli.main(["sweep", *SWEEP, "--out", str(tmp_path / "empty"), "--dry-run"]) == 0
    assert "8 vehicles in 3 chunk(s) of at most 3" in capsys.readouterr().err


def test_dask_local_cluster_matches_local(reference, tmp_path):
    pytest.importorskip("dask.distributed", reason="dask[distributed] is not installed")
    out = tmp_path / "dask"
    assert cli.main(["sweep", *SWEEP, "--out", str(out), "--executor", "dask", "--workers", "2"]) == 0
    assert (out / "results.csv").read_text() == (reference / "results.csv").read_text()
    s = json.loads((out / "summary.json").read_text())
    assert s["this_run"]["executor"] == "dask" and s["this_run"]["workers"] == 2
    assert s["this_run"]["chunks"] == 3


def test_phase_plot_one_key_and_samples(tmp_path, cosine):
    from taichi_vehicle.sweep.plots import phase_plot

    for vary, kw in [(["initial.wheel_spin=log:1:30:6"], {}),
                     (["ground.params.A=0.1:0.5", "initial.wheel_spin=0:20"], {"samples": 20}),
                     (["control.drive=axle,external_world_y", "ground.friction=0.2,0.4",
                       "ground.params.A=0.1,0.2"], {})]:
        plan = make_plan(cosine, resolve_spec(cosine, vary, **kw))
        n = plan.points.n
        cols = {**plan.points.columns, **{m: np.linspace(0, 1, n) for m in metric_names(True)}}
        cols["crossed"] = (np.arange(n) % 2).astype(int)
        cols["diverged"] = (np.arange(n) == 1).astype(int)
        path = tmp_path / f"p{len(vary)}{kw}.png"
        phase_plot(path, plan, cols, "distance_x")
        assert path.stat().st_size > 5000
