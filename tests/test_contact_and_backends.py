"""Contact friction with normal damping, and the Vulkan backend against the CPU."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import taichi as ti

from taichi_vehicle.sim.lanes import vec3
from taichi_vehicle.sim.passes.eval_ground_contacts import contact_force


def _contact(f64, u, depth, c):
    @ti.kernel
    def k(out: ti.types.ndarray(), ux: float, uy: float, uz: float, d: float, damping: float):
        one = ti.Vector([1.0])
        u_ = vec3(one * ux, one * uy, one * uz)
        f, fn, dep = contact_force(u_, -d * one, 0.0 * one, 0.0 * one, one, 2000.0 * one, 0.5 * one,
                                   damping * one, 0.0 * one)
        for i in ti.static(range(3)):
            out[i] = f[i, 0]
        out[3] = fn[0]
        out[4] = dep[0]
    out = np.zeros(5)
    k(out, *u, depth, c)
    return out


def test_friction_is_mu_times_the_clamped_normal_force(f64):
    # sliding along x while moving up out of the ground fast: S depth - c u_n < 0, so the
    # normal force is clamped to 0, and with it the friction
    f = _contact(f64, (0.3, 0.0, 5.0), 0.01, 100.0)
    assert f[3] == 0.0 and np.all(f[:3] == 0.0)
    # damped but still pressing: friction mu F_n opposite to the sliding
    f = _contact(f64, (0.3, 0.0, 0.05), 0.01, 100.0)
    fn = 2000 * 0.01 - 100 * 0.05
    assert f[3] == pytest.approx(fn) and f[2] == pytest.approx(fn) and f[0] == pytest.approx(-0.5 * fn)
    # no damping: the paper's mu S depth
    f = _contact(f64, (0.3, 0.0, 5.0), 0.01, 0.0)
    assert f[0] == pytest.approx(-0.5 * 2000 * 0.01) and f[4] == pytest.approx(0.01)


LAVAPIPE = any(Path("/usr/share/vulkan/icd.d").glob("lvp_icd*.json")) if Path("/usr/share/vulkan/icd.d").exists() else False

_RUN = """
import sys, numpy as np, taichi_vehicle as tv
arch, name, out = sys.argv[1:4]
tv.init(arch=arch, fp=32)
sc = tv.load_scene(name, {"run.precision": "f32", "run.duration": 1.0})
sim = tv.Simulator(sc, n_vehicles=1)
a = sim.run().as_arrays()
np.savez(out, status=sim.body_state()["status"], **a)
"""


@pytest.mark.skipif(not LAVAPIPE and not os.environ.get("TV_REQUIRE_GGUI"),
                    reason="no software Vulkan (mesa-vulkan-drivers) here")
@pytest.mark.parametrize("name", ["plain_ground", "cosine_wave"])
def test_vulkan_float32_matches_the_cpu(name, tmp_path):
    """50 frames (20,000 steps, far past lavapipe's 65,535 loop-iteration limit per launch,
    which once made every frame after the second read zeros)."""
    res = {}
    for arch in ("cpu", "vulkan"):
        out = tmp_path / f"{arch}.npz"
        r = subprocess.run([sys.executable, "-c", _RUN, arch, name, str(out)], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr[-2000:]
        res[arch] = np.load(out)
    c, v = res["cpu"], res["vulkan"]
    assert v["status"].tolist() == [0]
    assert np.abs(v["body_com"][-1, 0]).max() > 0.5          # not the zeros of the old bug
    # equal at first, then round-off amplified by the dynamics (as CPU fast-math vs CPU)
    assert np.abs(c["body_com"][:5] - v["body_com"][:5]).max() < 1e-6
    assert np.abs(c["body_com"] - v["body_com"]).max() < 1e-3
    assert np.abs(c["wheel_spin"] - v["wheel_spin"]).max() < 2e-2


def test_vulkan_summary_records_the_backend(tmp_path):
    if not LAVAPIPE and not os.environ.get("TV_REQUIRE_GGUI"):
        pytest.skip("no software Vulkan here")
    r = subprocess.run([sys.executable, "-m", "taichi_vehicle", "run", "plain_ground", "--arch", "vulkan",
                        "--fp", "32", "--set", "run.duration=0.1", "--quiet", "--out", str(tmp_path)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    rt = json.loads((tmp_path / "summary.json").read_text())["runtime"]
    assert rt["arch"] == "vulkan" and rt["fallback"] is False
