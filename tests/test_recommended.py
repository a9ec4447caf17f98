"""The recommended scheme and time step (taichi_vehicle.config.integrators.recommended, --fast), the
docs' accuracy results behind it, and the terrain sweep scene as a smoke run."""

import csv
import json
from pathlib import Path

import numpy as np
import pytest

import taichi_vehicle as tv
from taichi_vehicle.cli import app as cli
from taichi_vehicle.config.integrators import INTEGRATORS, RECOMMENDED, recommended

ROOT = Path(__file__).resolve().parent.parent


def test_recommended_follows_the_spokes_damping_and_divides_the_frame_interval():
    r = recommended(tv.load_scene("cosine_wave"))
    assert r["class"] == "undamped" and r["integrator"] == RECOMMENDED["undamped"]["integrator"]
    d = recommended(tv.load_scene("downward_slope"))
    assert d["class"] == "damped" and d["integrator"] == RECOMMENDED["damped"]["integrator"]
    for name in ("cosine_wave", "downward_slope", "step_steer"):
        sc = tv.load_scene(name)
        rec = recommended(sc)
        ratio = sc["run.frame_interval"] / rec["dt"]
        assert abs(ratio - round(ratio)) < 1e-9 and rec["dt"] <= RECOMMENDED[rec["class"]]["dt"] * (1 + 1e-12)
        assert rec["integrator"] in INTEGRATORS


def test_recommendation_is_the_one_the_committed_accuracy_results_give():
    """docs/accuracy.json is tools/accuracy.py's output; the constants must be what it says."""
    d = json.loads((ROOT / "docs" / "accuracy.json").read_text())
    by_class = d["recommended_by_class"]
    for cls in ("undamped", "damped"):
        assert by_class[cls] is not None, cls
        assert by_class[cls]["integrator"] == RECOMMENDED[cls]["integrator"], cls
        assert by_class[cls]["dt"] == pytest.approx(RECOMMENDED[cls]["dt"]), cls


def test_fast_flag_sets_scheme_and_step_and_set_still_wins(tmp_path, capsys):
    rec = RECOMMENDED["undamped"]
    rc = cli.main(["run", "plain_ground", "--fast", "--quiet", "--out", str(tmp_path / "a"),
                   "--set", "run.duration=0.1"])
    assert rc == 0
    err = capsys.readouterr().err
    assert f"--fast: run.integrator = {rec['integrator']}" in err and "undamped spokes" in err
    s = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert s["scene"]["run"]["integrator"] == rec["integrator"]
    assert s["scene"]["run"]["dt"] == pytest.approx(rec["dt"])
    rc = cli.main(["run", "plain_ground", "--fast", "--quiet", "--out", str(tmp_path / "b"),
                   "--set", "run.duration=0.1", "--set", "run.dt=1e-4"])
    assert rc == 0
    s = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert s["scene"]["run"]["dt"] == pytest.approx(1e-4)
    assert s["scene"]["run"]["integrator"] == rec["integrator"]
    # damped spokes: the class's own recommendation
    rc = cli.main(["run", "downward_slope", "--fast", "--quiet", "--out", str(tmp_path / "c"),
                   "--set", "run.duration=0.05"])
    assert rc == 0 and "damped spokes" in capsys.readouterr().err
    s = json.loads((tmp_path / "c" / "summary.json").read_text())
    assert s["scene"]["run"]["integrator"] == RECOMMENDED["damped"]["integrator"]


def test_terrain_sweep_scene_runs_as_one_batch_of_terrains(tmp_path, monkeypatch):
    """scenes/terrain_sweep.toml, cut down: 3 roughness values x 2 torques, 0.2 s."""
    monkeypatch.setenv("TAICHI_VEHICLE_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "sw"
    rc = cli.main(["sweep", "terrain_sweep", "--quiet", "--out", str(out), "--set", "run.duration=0.2",
                   "--vary", "ground.terrain_params.roughness=0.2,0.5,0.9",
                   "--vary", "vehicle.max_drive_torque=0.5,1.5"])
    assert rc == 0
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert len(rows) == 6
    rough = sorted({float(r["ground.terrain_params.roughness"]) for r in rows})
    assert rough == [0.2, 0.5, 0.9]
    assert all(r["diverged"] in ("0", "False", "false") for r in rows)
    assert (out / "phase.png").stat().st_size > 1000
    # three terrains generated (and cached), one per roughness
    assert len(list((tmp_path / "cache" / "terrains").glob("*.npy"))) == 3
    assert np.isfinite([float(r["distance_x"]) for r in rows]).all()
