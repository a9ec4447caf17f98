"""The run command: every bundled scene, outputs and their keys, Ctrl-C, errors."""

import json
import subprocess
import sys

import numpy as np
import pytest

from taichi_vehicle.cli import app as cli
from taichi_vehicle.config.scene import SCENES_DIR

# the sweep scenes (a [sweep] table) run with `taichi-vehicle sweep`: tests/test_sweep.py
BUNDLED = sorted(p.stem for p in SCENES_DIR.glob("*.toml") if "[sweep]" not in p.read_text())


@pytest.mark.parametrize("name", BUNDLED)
def test_every_bundled_scene_runs_a_few_frames(name, tmp_path):
    from taichi_vehicle import load_scene
    sc = load_scene(name)
    dur = 3 * sc["run.frame_interval"]
    rc = cli.main(["run", name, "--out", str(tmp_path), "--quiet", "--set", f"run.duration={dur}",
                   "--vehicles", "2", "--points"])
    assert rc == 0
    d = np.load(tmp_path / "trajectory.npz")
    F = 4
    assert d["t"].shape == (F,) and d["body_com"].shape == (F, 2, 3)
    W = sc.n_wheels                                 # 4 for the paper's car
    assert d["body_vel"].shape == (F, 2, 3) and d["wheel_spin"].shape == (F, 2, W)
    J = len(sc.vehicle.joints) if sc.vehicle else 0  # each joint's point is drawn twice (its two bodies)
    assert d["points"].shape == (F, 2, W * (sc["vehicle.rim_points"] + 2) + 2 * J, 3)
    assert int(d["n_wheels"]) == W and d["wheel_centres"].shape == (W, 3)
    assert d["status"].tolist() == [0, 0]
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["scene"]["run"]["duration"] == pytest.approx(dur)
    assert [v["status"] for v in s["vehicles"]] == ["ok", "ok"]
    assert (tmp_path / "speed.png").stat().st_size > 1000


def test_console_script_default_scene_f32(tmp_path):
    r = subprocess.run([sys.executable, "-m", "taichi_vehicle", "--out", str(tmp_path), "--quiet",
                        "--fp", "32", "--set", "run.duration=0.1"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "plain_ground" in r.stdout and "physics" in r.stdout
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["scene"]["run"]["precision"] == "f32" and s["frames"] == 6


def test_ctrl_c_writes_what_was_computed(tmp_path, monkeypatch):
    from taichi_vehicle.sim.simulator import Simulator
    real = Simulator.advance
    calls = {"n": 0}

    def flaky(self, *a, **k):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(self, *a, **k)

    monkeypatch.setattr(Simulator, "advance", flaky)
    rc = cli.main(["run", "plain_ground", "--out", str(tmp_path), "--quiet", "--points"])
    assert rc == 130
    d = np.load(tmp_path / "trajectory.npz")
    assert d["t"].shape == (3,)                        # initial frame + the 2 finished ones
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["frames"] == 3
    assert s["interrupted"] is True and s["frames_done"] == 2 and s["frames_planned"] == 250
    assert not list(tmp_path.glob(".tv-tmp*"))         # no temporary files left behind


def test_bad_input_gives_a_clear_error(tmp_path, capsys):
    assert cli.main(["run", "plain_ground", "--set", "vehicle.body_mass=-1", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "vehicle.body_mass" in err and "> 0" in err
    assert not (tmp_path / "summary.json").exists()


def test_fast_math_is_off_by_default_and_can_be_asked_for(tmp_path):
    for extra, want in (([], False), (["--fast-math"], True)):
        out = tmp_path / f"fm{want}"
        r = subprocess.run([sys.executable, "-m", "taichi_vehicle", "run", "plain_ground", "--set",
                            "run.duration=0.02", "--quiet", "--out", str(out), *extra],
                           capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        s = json.loads((out / "summary.json").read_text())
        assert s["kernel"] == {"lanes": 1, "fast_math": want}
        assert s["timings_s"]["first_frames_done_unix"] > 0
