"""The fused Taichi kernel against the vectorised NumPy reference (taichi_vehicle/reference/).

Both implement docs/PHYSICS.md in the same order of operations, in float64. They agree
to round-off while every contact slides; once a contact sticks (|U_t| passes through
zero), pure Coulomb friction (F_t = -mu N U_t/|U_t|) flips direction on a round-off
difference and the trajectories separate chaotically, so after that only statistics
of the speed curve are compared.

Tolerance before sticking: the kernel is compiled by LLVM with Taichi's fast-math
(re-association and FMA contraction allowed) and sums forces and torques point by
point, NumPy with pairwise reductions, so one step differs by a few ulps (~1e-16
relative). Stiff contacts (S_g = 2000 N/m on 0.005 kg rim points) amplify this; over
the 4,000-16,000 steps compared here the observed difference stays below ~1e-12 of
each quantity's magnitude. We assert 1e-9: three orders of margin for a re-ordered
kernel, and still orders of magnitude below what a modelling difference gives (using
the un-rotated R for the point offsets changes the velocities by ~6e-6 within 100
steps, the paper's eq. (13) dashpot D |U_b - U_a| by ~2e-3).
"""

from __future__ import annotations

import math

import numpy as np
import pytest


import taichi_vehicle as tv  # noqa: E402
from taichi_vehicle.reference import NumpyReference, run_chunked  # noqa: E402

B = 6
RTOL = 1e-9            # before the first sticking contact (see the module docstring)
STICK_SPEED = 0.1      # m/s: a contact slower than this counts as sticking (conservative)
MEAN_SPEED_RTOL = 0.02  # mean body speed over 0.8 s, after sticking
MAX_SPEED_RTOL = 0.05

# Mixed vehicles on the cosine wave: amplitude, spin, dashpots, drive torque all differ.
# 0: the scene as is; 5 has no wheel spin, so its contacts stick as soon as it lands.
CONTACT_PV = {
    "ground.params.A": np.array([0.5, 0.45, 0.55, 0.5, 0.4, 0.5]),
    "initial.wheel_spin": np.array([10.0, 8.0, 12.0, 10.0, 5.0, 0.0]),
    "vehicle.spring_damping": np.array([0.0, 0.5, 0.0, 1.0, 0.0, 0.2]),
    "control.wheel_torque": np.array([0.0, 0.5, 0.0, 0.3, 1.0, 0.5]),
}


@pytest.fixture(scope="module")
def scene():
    tv.init(fp=64)
    return tv.load_scene("cosine_wave")


@pytest.fixture(scope="module")
def sim(scene):
    s = tv.Simulator(scene, n_vehicles=B, per_vehicle=CONTACT_PV)
    s.compile()
    return s


def _scaled_errors(st: dict, ref: NumpyReference) -> dict:
    """Per vehicle, max |kernel - reference| / max(|reference|, floor) of each quantity."""
    out = {}
    for key, floor in (("x", 1.0), ("v", 0.1), ("L", 0.01), ("omega", 0.1), ("R", 1.0)):
        a, b = st[key].reshape(B, -1), getattr(ref, key).reshape(B, -1)
        scale = np.maximum(np.abs(b).max(axis=1), floor)
        out[key] = np.abs(a - b).max(axis=1) / scale
    return out


def _run_both(sim, ref, n_steps, chunk, on_chunk=None):
    """Step kernel and reference in launches of ``chunk`` steps (R re-orthonormalised
    at the end of each on both sides)."""
    for _ in range(n_steps // chunk):
        sim.step(chunk)
        ref.step(chunk)
        if on_chunk is not None:
            on_chunk(sim.body_state())


@pytest.fixture(scope="module")
def contact_run(scene, sim):
    """16,000 steps (0.8 s) of the mixed vehicles: errors while clean, speeds throughout."""
    sim.reload(CONTACT_PV)
    ref = NumpyReference(scene, sim.batch, dtype=np.float64, stick_speed=STICK_SPEED)
    rec = {"step": [], "clean": [], "err": [], "speed_k": [], "speed_r": [], "rim_contacts": []}

    def on_chunk(st):
        rec["step"].append(sim.step_count)
        rec["clean"].append(ref.first_stick_step < 0)
        rec["err"].append(_scaled_errors(st, ref))
        rec["speed_k"].append(np.linalg.norm(st["v"][:, 4], axis=-1))
        rec["speed_r"].append(ref.body_speed())
        rec["rim_contacts"].append(ref.rim_contacts)

    _run_both(sim, ref, 16_000, 200, on_chunk)
    rec["first_stick"] = ref.first_stick_step.copy()
    rec["status_k"] = sim.body_state()["status"]
    rec["status_r"] = ref.status.copy()
    return rec


def test_round_off_agreement_before_sticking(contact_run):
    rec = contact_run
    assert not rec["status_k"].any() and not rec["status_r"].any()
    # the window compared must contain real, sliding contacts, not just the fall:
    # vehicles 0-4 spin their wheels, slide for thousands of steps before any contact sticks
    assert (rec["first_stick"][:5] > 3000).all(), rec["first_stick"]
    i3000 = rec["step"].index(3000)
    assert rec["rim_contacts"][i3000] > 5000, "too few contacts before step 3000"
    assert rec["first_stick"][5] < 3000, "vehicle 5 (no spin) should stick on landing"
    worst = 0.0
    for step, clean, err in zip(rec["step"], rec["clean"], rec["err"]):
        for key, e in err.items():
            e_clean = e[clean]
            if e_clean.size:
                worst = max(worst, float(e_clean.max()))
                assert e_clean.max() < RTOL, (
                    f"step {step}: {key} differs by {e_clean.max():.2e} (relative) for vehicle(s) "
                    f"{np.flatnonzero(clean)[e_clean >= RTOL].tolist()} before any contact stuck")
    print(f"worst scaled difference before sticking: {worst:.2e}; first sticks {rec['first_stick']}")


def test_speed_statistics_after_sticking(contact_run):
    rec = contact_run
    assert (rec["first_stick"] > 0).sum() >= 2, "the long run should include sticking contacts"
    sk, sr = np.array(rec["speed_k"]), np.array(rec["speed_r"])
    np.testing.assert_allclose(sk.mean(axis=0), sr.mean(axis=0), rtol=MEAN_SPEED_RTOL)
    np.testing.assert_allclose(sk.max(axis=0), sr.max(axis=0), rtol=MAX_SPEED_RTOL)
    np.testing.assert_allclose(sk.std(axis=0), sr.std(axis=0), rtol=0.1)


def _total_momenta(st, batch):
    """Total linear momentum (B, 3) and angular momentum about the origin (B, 3)."""
    M = batch.group_mass[..., None]
    p = (M * st["v"]).sum(axis=1)
    Lt = (st["L"] + M * np.cross(st["x"], st["v"])).sum(axis=1)
    return p, Lt


def _airborne_pv(torque=0.0):
    rng = np.random.default_rng(3)
    pos = np.tile([math.pi, 0.0, 50.0], (B, 1))
    pos[:, 0] += rng.uniform(-1, 1, B)
    return {
        "initial.position": pos,
        "initial.velocity": rng.uniform(-1, 1, (B, 3)),
        "initial.body_spin": rng.uniform(-2, 2, (B, 3)),
        "initial.pitch": rng.uniform(-30, 30, B),
        "initial.wheel_spin": np.linspace(-10, 10, B),
        "vehicle.spring_damping": np.linspace(0, 0.5, B),
        "control.wheel_torque": np.full(B, torque),
    }


@pytest.mark.parametrize("drive,torque", [("axle", 0.0), ("axle", 0.8), ("external_world_y", 0.8)])
def test_airborne(scene, sim, drive, torque):
    """Ground far below, gravity on, spinning and tumbling: the two agree to round-off,
    and both follow free fall of the total momentum and the angular-momentum balance
    (the axle drive's reaction cancels, the external drive adds 4 tau about +y)."""
    sc = tv.load_scene("cosine_wave", {"control.drive": drive})
    sim.reload(_airborne_pv(torque), scene=sc)
    batch = sim.batch
    ref = NumpyReference(sc, batch, dtype=np.float64)
    st0 = sim.body_state()
    p0, L0 = _total_momenta(st0, batch)
    n, chunk, dt, g = 1000, 100, sc["run.dt"], sc["vehicle.gravity"]

    def on_chunk(st):
        for key, e in _scaled_errors(st, ref).items():
            assert e.max() < RTOL, f"step {sim.step_count}: {key} differs by {e.max():.2e}"

    _run_both(sim, ref, n, chunk, on_chunk)
    # free fall of the centre of mass: U_c(i) = U_c0 - i g dt z, X_c(i) = X_c0 + dt sum_j<=i U_c(j)
    Mtot = batch.group_mass.sum(axis=1)
    xc0 = (batch.group_mass[..., None] * st0["x"]).sum(axis=1) / Mtot[:, None]
    uc0 = p0 / Mtot[:, None]
    gvec = np.array([0.0, 0.0, -g])
    j = np.arange(1, n)
    uc = uc0[:, None, :] + (j * dt)[None, :, None] * gvec                    # (B, n-1, 3)
    sum_xc = n * xc0 + dt * ((n - j)[None, :, None] * uc).sum(axis=1)       # sum_{i<n} X_c(i)
    dL = dt * np.cross(Mtot[:, None] * sum_xc, gvec)
    if drive == "external_world_y":
        dL = dL + n * dt * 4 * torque * np.array([0.0, 1.0, 0.0])
    for st in (sim.body_state(), ref.body_state()):
        assert not st["status"].any()
        p, Lt = _total_momenta(st, batch)
        np.testing.assert_allclose(p, p0 + Mtot[:, None] * n * dt * gvec, rtol=0, atol=1e-12)
        np.testing.assert_allclose(Lt - L0, dL, rtol=0, atol=1e-9)


def test_drive_external_world_y_on_ground(scene, sim):
    """The original scripts' drive (about world +y, no reaction), on the ground."""
    sc = tv.load_scene("cosine_wave", {"control.drive": "external_world_y"})
    pv = dict(CONTACT_PV)
    pv["control.wheel_torque"] = np.array([0.5, 1.0, -0.5, 0.3, 2.0, 0.0])
    sim.reload(pv, scene=sc)
    ref = NumpyReference(sc, sim.batch, dtype=np.float64, stick_speed=STICK_SPEED)
    worst = [0.0]

    def on_chunk(st):
        clean = ref.first_stick_step < 0
        for key, e in _scaled_errors(st, ref).items():
            if clean.any():
                worst[0] = max(worst[0], e[clean].max())
                assert e[clean].max() < RTOL, f"step {sim.step_count} {key}: {e[clean].max():.2e}"

    _run_both(sim, ref, 4000, 250, on_chunk)
    assert ref.rim_contacts > 1000
    assert (ref.first_stick_step < 0).sum() >= 3


def test_float32_reference_tracks_float64(scene):
    """The float32 reference (used by the benchmark) stays close to float64 while sliding."""
    batch = tv.build_batch(scene, B, CONTACT_PV)
    r64 = NumpyReference(scene, batch, dtype=np.float64)
    r32 = NumpyReference(scene, batch, dtype=np.float32)
    for _ in range(5):
        r64.step(500)
        r32.step(500)
    assert r32.x.dtype == np.float32
    clean = np.arange(B) < 5   # vehicle 5 sticks at landing
    np.testing.assert_allclose(r32.x[clean], r64.x[clean], atol=1e-3)
    np.testing.assert_allclose(r32.v[clean], r64.v[clean], atol=2e-2)


def test_chunked_reference_is_bitwise_identical(scene):
    """Two processes, each with half the batch, compute exactly what one process does."""
    batch = tv.build_batch(scene, B, CONTACT_PV)
    one = NumpyReference(scene, batch)
    one.step(1700)
    two = run_chunked(scene, batch, 1700, processes=2)
    for key in ("x", "v", "L", "R", "omega"):
        np.testing.assert_array_equal(two[key], getattr(one, key))
    assert two["wall_s"] > 0


def test_orthonormalize_every_matches_launches(scene):
    """``orthonormalize_every=k`` in one call is k-step launches, bit for bit."""
    batch = tv.build_batch(scene, B, CONTACT_PV)
    a = NumpyReference(scene, batch, orthonormalize_every=100)
    b = NumpyReference(scene, batch)
    a.step(600)
    for _ in range(6):
        b.step(100)
    for key in ("x", "v", "L", "R", "omega"):
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key))
    RtR = np.einsum("bgki,bgkj->bgij", a.R, a.R)
    np.testing.assert_allclose(RtR, np.broadcast_to(np.eye(3), RtR.shape), atol=1e-15)
