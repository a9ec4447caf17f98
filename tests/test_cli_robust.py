"""What a new user hits: bad output folders, huge batches, arch fallbacks, interrupted runs,
file modes, reruns, progress without a terminal, help, penetration flags."""

import json
import os
import stat
import subprocess
import sys

import numpy as np
import pytest

from taichi_vehicle.cli import app as cli

SHORT = ["--set", "run.duration=0.06", "--quiet"]


def run_cli(*args, env=None):
    return subprocess.run([sys.executable, "-m", "taichi_vehicle", *args], capture_output=True, text=True,
                          env={**os.environ, **(env or {})})


def test_out_naming_a_file_fails_before_stepping(tmp_path, capsys, monkeypatch):
    f = tmp_path / "results.txt"
    f.write_text("keep me")
    from taichi_vehicle.sim.simulator import Simulator
    monkeypatch.setattr(Simulator, "__init__", lambda *a, **k: pytest.fail("simulator built"))
    assert cli.main(["run", "plain_ground", "--out", str(f), *SHORT]) == 2
    err = capsys.readouterr().err
    assert "exists and is not a folder" in err and str(f) in err and "Traceback" not in err
    assert f.read_text() == "keep me"


def test_out_that_cannot_be_created_fails_before_stepping(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("")
    assert cli.main(["run", "plain_ground", "--out", str(f / "sub"), *SHORT]) == 2
    assert "cannot write there" in capsys.readouterr().err


def test_write_failure_after_the_run_rescues_the_results(tmp_path, capsys, monkeypatch):
    import errno

    from taichi_vehicle import io
    real, calls = io.save_npz, {"n": 0}

    def full_disk(path, **arrays):
        calls["n"] += 1
        if calls["n"] == 1:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(path, **arrays)

    monkeypatch.setattr(io, "save_npz", full_disk)
    assert cli.main(["run", "plain_ground", "--out", str(tmp_path / "o"), *SHORT]) == 0
    err = capsys.readouterr().err
    assert "No space left on device" in err and "saving them to" in err
    rescue = err.split("saving them to ")[1].split(" instead")[0]
    d = np.load(os.path.join(rescue, "trajectory.npz"))
    assert d["body_com"].shape[0] == 4


def test_a_batch_too_large_for_memory_is_refused_with_figures(tmp_path, capsys):
    assert cli.main(["run", "plain_ground", "--vehicles", "10000000", "--out", str(tmp_path), *SHORT]) == 2
    err = capsys.readouterr().err
    assert "10,000,000 vehicles" in err and "GiB" in err and "available" in err
    assert not (tmp_path / "summary.json").exists()


@pytest.mark.parametrize("bad", [["--lanes", "0"], ["--vehicles", "0"], ["--threads", "0"]])
def test_non_positive_counts_are_refused(bad, tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["run", "plain_ground", "--out", str(tmp_path), *bad])
    assert e.value.code == 2 and "must be 1 or more" in capsys.readouterr().err


def test_float64_on_vulkan_is_refused_up_front(tmp_path, capsys):
    assert cli.main(["run", "plain_ground", "--arch", "vulkan", "--fp", "64", "--out", str(tmp_path)]) == 2
    assert "float64" in capsys.readouterr().err


def test_cuda_without_a_gpu_is_announced_and_recorded(tmp_path):
    import shutil
    if shutil.which("nvidia-smi"):
        pytest.skip("a GPU is present")
    r = run_cli("run", "plain_ground", "--arch", "cuda", "--out", str(tmp_path), *SHORT)
    assert r.returncode == 0, r.stderr
    assert "--arch cuda is not available" in r.stderr
    rt = json.loads((tmp_path / "summary.json").read_text())["runtime"]
    assert rt["arch_requested"] == "cuda" and rt["arch"] == "x64" and rt["fallback"] is True
    assert rt["cpu_model"] and rt["threads"] >= 1


def test_threads_option_reaches_taichi(tmp_path):
    assert cli.main(["run", "plain_ground", "--threads", "1", "--out", str(tmp_path), *SHORT]) == 0
    assert json.loads((tmp_path / "summary.json").read_text())["runtime"]["threads"] == 1


def test_launches_are_short_enough_for_ctrl_c_and_splitting_keeps_the_bits(f64):
    from conftest import scene

    import taichi_vehicle as tv
    sc = scene("cosine_wave", run__duration=0.2)
    a, b = tv.Simulator(sc, n_vehicles=2), tv.Simulator(sc, n_vehicles=2)
    b._rate, b.launch_seconds = 2 * 150 / 0.25, 0.25     # as if 150 steps took 0.25 s
    assert b.frames_per_launch() == 1 and b._piece_steps() == 150
    b.launch_seconds = 1e-5                            # from now on: pieces of a few steps
    launches = []
    real = b._launch                                   # b's own launches (a shares b's kernel)
    b._launch = lambda *args, **kw: (launches.append(args[1]), real(*args, **kw))[1]
    ra, rb = a.advance(3), b.advance(3)
    assert len(launches) > 6 and max(launches) < 400   # the 400-step frames went in pieces
    for k in ra:
        assert np.array_equal(ra[k], rb[k]), k
    assert np.array_equal(a.body_state()["x"], b.body_state()["x"])


def test_files_get_the_umask_mode_and_reruns_clear_only_our_files(tmp_path):
    out = tmp_path / "o"
    old = os.umask(0o022)
    try:
        assert cli.main(["run", "plain_ground", "--out", str(out), *SHORT]) == 0
    finally:
        os.umask(old)
    for name in ("trajectory.npz", "summary.json", "speed.png", "path.png"):
        assert stat.S_IMODE((out / name).stat().st_mode) == 0o644, name
    (out / "frames").mkdir()
    (out / "frames" / "frame_00000.png").write_bytes(b"old")     # a previous run's frame ...
    (out / "my_notes.txt").write_text("mine")                    # ... and a user's file
    (out / ".tv-tmp.summary.json.abc.json").write_text("killed write")
    manifest = json.loads((out / ".taichi-vehicle-manifest.json").read_text())
    manifest["files"].append("frames/frame_00000.png")
    (out / ".taichi-vehicle-manifest.json").write_text(json.dumps(manifest))
    assert cli.main(["run", "plain_ground", "--out", str(out), *SHORT]) == 0
    assert not (out / "frames").exists()
    assert not (out / ".tv-tmp.summary.json.abc.json").exists()
    assert (out / "my_notes.txt").read_text() == "mine"
    assert (out / "trajectory.npz").exists()


def test_progress_lines_without_a_terminal(tmp_path):
    r = run_cli("run", "plain_ground", "--set", "run.duration=0.06", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    assert "plain_ground: 100%" in r.stderr and "frame" in r.stderr


def test_help_is_fast_plain_and_lists_the_scenes():
    r = run_cli("--help")
    assert r.returncode == 0 and "``" not in r.stdout and "[Taichi]" not in r.stdout + r.stderr
    r = run_cli("run", "--help")
    assert "bundled scenes:" in r.stdout and "cosine_wave" in r.stdout and "braking" in r.stdout
    code = "import sys, taichi_vehicle.cli.app as c\ntry:\n    c.main(['--help'])\nexcept SystemExit:\n    pass\nprint('taichi' in sys.modules)"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.stdout.strip().endswith("False"), r.stdout


def test_scene_hints_sweep_table_and_empty_file(tmp_path, capsys):
    assert cli.main(["run", "cosine_sweep", "--out", str(tmp_path / "a"), *SHORT]) == 0
    assert "taichi-vehicle sweep cosine_sweep" in capsys.readouterr().err
    empty = tmp_path / "empty.toml"
    empty.write_text("# nothing\n")
    assert cli.main(["run", str(empty), "--out", str(tmp_path / "b"), *SHORT]) == 0
    err = capsys.readouterr().err
    assert "is empty: running the defaults" in err
    assert "is empty" in json.loads((tmp_path / "b" / "summary.json").read_text())["warnings"][0]


def test_starting_below_the_ground_is_warned_and_recorded(tmp_path, capsys):
    assert cli.main(["run", "parabola_original_launch", "--out", str(tmp_path), *SHORT]) == 0
    assert "below the ground" in capsys.readouterr().err
    s = json.loads((tmp_path / "summary.json").read_text())
    assert any("below the ground" in w for w in s["warnings"])
    assert s["vehicles"][0]["initial_penetration_m"] > 0.1


def test_too_large_a_step_is_flagged_by_penetration(tmp_path, capsys):
    assert cli.main(["run", "cosine_wave", "--set", "run.dt=0.01", "--set", "run.duration=5",
                     "--quiet", "--out", str(tmp_path)]) == 0
    line = capsys.readouterr().out
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["penetration_exceeded"] == [0] and s["vehicles"][0]["max_penetration_rel"] > 0.05
    assert "WARNING 1 vehicle(s)" in line and "run.dt = 0.01" in line
    assert cli.main(["run", "cosine_wave", "--set", "run.duration=2", "--quiet", "--out", str(tmp_path / "ok")]) == 0
    assert json.loads((tmp_path / "ok" / "summary.json").read_text())["penetration_exceeded"] == []


def test_trajectory_has_pose_angular_velocity_and_contacts(tmp_path):
    assert cli.main(["run", "plain_ground", "--set", "run.duration=3", "--set", "run.frame_interval=0.005",
                     "--quiet", "--out", str(tmp_path)]) == 0
    d = np.load(tmp_path / "trajectory.npz")
    F = d["t"].shape[0]
    assert d["body_R"].shape == (F, 1, 3, 3) and d["body_omega"].shape == (F, 1, 3)
    assert d["wheel_normal_force"].shape == (F, 1, 4) and d["wheel_contact"].dtype == bool
    R = d["body_R"][-1, 0]
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-9)
    # on average over time the ground carries the car's weight (1.4 kg), through the wheels
    fn = d["wheel_normal_force"][:, 0].sum(axis=1)
    assert d["wheel_contact"][:, 0].any(axis=0).all()
    assert fn[d["t"] > 0.5].mean() == pytest.approx(1.4 * 9.8, rel=0.15)


def test_speed_plot_is_against_seconds_and_marks_divergence(tmp_path):
    from taichi_vehicle.analysis.plots import speed_plot
    t = np.linspace(0.0, 2.0, 101)
    speed = np.vstack([np.sin(t), np.where(t < 1.2, t, np.nan)]).T
    fig = speed_plot(tmp_path / "s.png", speed, t, diverged_t=np.array([np.nan, 1.2]))
    ax = fig.axes[0]
    assert ax.get_xlabel() == "time (s)" and ax.get_xlim()[1] == pytest.approx(2.1, abs=0.2)
    labels = ax.get_legend_handles_labels()[1]
    assert labels == ["vehicle 0", "vehicle 1 (diverged at 1.2 s)"]
    assert any(list(line.get_xdata()) == [1.2] and line.get_marker() == "x" for line in ax.lines)
    assert (tmp_path / "s.png").stat().st_size > 1000
