"""Smoke test of tools/accuracy.py: one short scene, two time steps, float64; the documented
JSON structure with finite numbers, and an integrator the scene schema does not know reported
as not available instead of crashing."""

import importlib.util
import json
import math
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def accuracy():
    spec = importlib.util.spec_from_file_location("accuracy_tool", ROOT / "tools" / "accuracy.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def report(accuracy, tmp_path_factory):
    out = tmp_path_factory.mktemp("accuracy")
    path = out / "acc.json"
    rc = accuracy.main(["--quick", "--scenes", "plain_ground", "--duration", "0.4", "--dts", "1e-4", "1e-3",
                        "--fps", "64", "--integrators", "semi_implicit_euler", "no_such_scheme",
                        "--json", str(path), "--plot", str(out / "wp.png")])
    assert rc == 0
    return json.loads(path.read_text()), out


def _finite(x):
    return isinstance(x, (int, float)) and math.isfinite(x)


def test_documented_structure(report):
    d, out = report
    assert set(d) >= {"machine", "reference", "results", "recommended"}
    assert d["machine"]["cpu_model"] and d["machine"]["cores"] >= 1
    ref = d["reference"]
    assert (ref["integrator"], ref["dt"], ref["fp"]) == ("semi_implicit_euler", 5e-5, 64)
    rows = [r for r in d["results"] if r["integrator"] == "semi_implicit_euler"]
    assert sorted(r["dt"] for r in rows) == [1e-4, 1e-3]
    for r in rows:
        assert set(r) >= {"scene", "integrator", "dt", "fp", "speed_error", "position_error", "figures",
                          "reference_spread", "finite", "wall_per_vehicle_second"}
        assert r["scene"] == "plain_ground" and r["fp"] == 64 and r["finite"] is True
        for k in ("speed_error", "speed_error_window", "position_error", "reference_spread",
                  "wall_per_vehicle_second"):
            assert _finite(r[k]) and r[k] >= 0, (k, r[k])
        assert r["wall_per_vehicle_second"] > 0
        assert _finite(r["figures"]["spin_up_speed"])
    # a smaller step is closer to the reference than a 20x larger one
    e = {r["dt"]: r["speed_error"] for r in rows}
    assert e[1e-4] < e[1e-3]
    rec = d["recommended"]
    assert rec is None or (rec["integrator"] == "semi_implicit_euler" and rec["dt"] in (1e-4, 1e-3))
    assert (out / "wp.png").stat().st_size > 1000


def test_unknown_integrator_is_not_available(report):
    d, _ = report
    rows = [r for r in d["results"] if r["integrator"] == "no_such_scheme"]
    assert len(rows) == 2
    for r in rows:
        assert r["available"] is False and r["status"] == "not available"
        assert "integrator" in r["reason"]
        assert r["speed_error"] is None and r["finite"] is None


def test_recommend_needs_every_smaller_step(accuracy):
    row = lambda dt, ok: {"scene": "s", "integrator": "x", "dt": dt, "fp": 64, "available": True,
                          "within_tolerance": ok}
    rows = [row(1e-4, True), row(2e-4, False), row(5e-4, True)]
    assert accuracy.recommend(rows, ["s"]) == {"integrator": "x", "dt": 1e-4}
    assert accuracy.recommend([row(1e-4, False)], ["s"]) is None


def test_creep_only_has_to_be_no_larger_than_the_references(accuracy):
    """The parked car's creep is one-sided (its true value is 0; the reference's 5 mm is its
    chattering friction's): holding exactly (-100 %) passes, creeping 50 % more than the
    reference does not; a two-sided figure fails either way."""
    tol = {"creep": 0.36, "acceleration": 0.02}
    assert accuracy.figures_within({"creep": -1.0}, tol)
    assert accuracy.figures_within({"creep": 0.3}, tol)
    assert not accuracy.figures_within({"creep": 0.5}, tol)
    assert not accuracy.figures_within({"acceleration": -0.05}, tol)
    assert not accuracy.figures_within({"acceleration": 0.05}, tol)
    assert not accuracy.figures_within({}, tol)
