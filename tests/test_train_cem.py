"""examples/train_cem.py, smoke test: two CEM iterations of a tiny population over a short
horizon give a finite learning curve, the final checks and the plot."""

import importlib.util
import json
import math
from pathlib import Path

import pytest

import taichi_vehicle as tv

TOOL = Path(__file__).resolve().parent.parent / "examples" / "train_cem.py"


@pytest.fixture(scope="module")
def train_cem():
    tv.init(arch="cpu", fp=32)
    spec = importlib.util.spec_from_file_location("train_cem", TOOL)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    yield mod


def test_two_iterations_give_a_finite_curve_and_a_plot(train_cem, tmp_path):
    out, js = tmp_path / "curve.png", tmp_path / "curve.json"
    lines = []
    r = train_cem.train(population=16, iterations=2, horizon=0.4, seed=1, out=str(out),
                        json_path=str(js), log=lines.append, wheel_spin=0.0, torque=0.22,
                        start_noise=0.05, starts_per_member=2, eval_starts=8)
    curve = r["curve"]
    assert [row["iteration"] for row in curve] == [0, 1]
    for row in curve:
        for key in ("best", "mean", "elite_mean", "cross_share", "mean_policy_fitness", "wall_s"):
            assert math.isfinite(row[key]), (key, row)
        assert row["best"] >= row["mean"]
        assert 0.0 <= row["cross_share"] <= 1.0
    # 0.4 s is far too short to reach the crest from the valley
    assert not r["final_mean_policy"]["crossed"] and math.isfinite(r["final_mean_policy"]["max_x"])
    assert r["constant_throttle"]["+1"]["max_x"] < 2 * math.pi
    ho = r["held_out"]
    assert ho["starts"] == 8 and ho["constant_cross_share"] == 0.0 and ho["rocking_cross_share"] == 0.0
    assert 0.0 <= ho["policy_cross_share"] <= 1.0
    assert len(r["mean_theta"]) == train_cem.n_params(0)
    assert out.stat().st_size > 10_000 and out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    st = json.loads(js.read_text())["settings"]
    assert st["population"] == 16 and st["members"] == 8 and st["starts_per_member"] == 2
    assert any(line.startswith("iter   1") for line in lines)


def test_policy_shapes_and_range(train_cem):
    import numpy as np
    rng = np.random.default_rng(0)
    feats = rng.normal(size=(5, train_cem.N_FEATURES))
    for hidden in (0, 3):
        theta = 10 * rng.normal(size=(5, train_cem.n_params(hidden)))
        u = train_cem.policy(theta, feats, hidden)
        assert u.shape == (5,) and np.all(np.abs(u) <= 1.0)
