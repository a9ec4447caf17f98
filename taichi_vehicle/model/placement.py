"""Initial placement on the ground: how deep a batch starts below it, and the vertical
shift that makes each vehicle just touch it (``initial.place_on_ground``).

H and its exact gradient are evaluated in NumPy from the parsed expression by forward
differentiation (dual numbers, :func:`taichi_vehicle.ground.dual_function`), without SymPy
(whose import costs ~0.3-0.9 s at every start).
"""

from __future__ import annotations

import numpy as np

from typing import TYPE_CHECKING

from ..config.scene import Scene
from ..errors import SceneError
from ..ground import dual_function

if TYPE_CHECKING:                    # build.py places its batches with this module
    from .build import Batch

#: A vehicle "starts below the ground" when a point of it is deeper than this (metres) or
#: deeper than PENETRATION_TOLERANCE_REL times its wheel radius, whichever is smaller. 1 mm
#: against the bundled scenes' stiffness of 1000-2000 N/m stores at most ~1e-3 J per point.
PENETRATION_TOLERANCE = 1e-3
PENETRATION_TOLERANCE_REL = 0.01
#: initial.place_on_ground solves for the vertical shift to this distance (metres).
PLACEMENT_TOLERANCE = 1e-12

def ground_numpy(expr, terrain=None):
    """``f(x, y, z, p) -> (H, Hx, Hy, Hz)`` in NumPy, the gradient exact, without SymPy:
    :func:`taichi_vehicle.ground.dual_function` (forward differentiation of the parsed
    expression, bounded recursion whatever its length). ``terrain``: the batch's
    :class:`~taichi_vehicle.terrain.TerrainSet` where H calls ``heightmap(x, y)``."""
    return dual_function(expr, terrain)


def _ground_at(batch: Batch, scene: Scene, X: np.ndarray):
    """H, |grad H| and dH/dz at world points ``X`` (B, n, 3), each vehicle with its params."""
    H, Hx, Hy, Hz = ground_numpy(scene.ground_expr, batch.terrain)(X[..., 0], X[..., 1], X[..., 2],
                                                    batch.ground_params[:, None, :])
    return H, np.sqrt(Hx * Hx + Hy * Hy + Hz * Hz), Hz


def point_depths(batch: Batch, scene: Scene) -> np.ndarray:
    """(B, n_points + C) depth of every initial point (and of the body's extra contact points)
    below the ground, -H/|grad H| (negative above it; -H where the gradient vanishes or is
    undefined)."""
    H, gn, _ = _ground_at(batch, scene, np.concatenate([batch.point_positions(), batch.contact_positions()], axis=1))
    ok = np.isfinite(gn) & (gn > 0)
    return np.where(ok, -H / np.where(ok, gn, 1.0), -H)


def initial_penetration(batch: Batch, scene: Scene) -> np.ndarray:
    """(B,) the deepest initial penetration of any point (rim points and the body's 8 axle
    points) below the ground, ``max(0, max over points of -H/|grad H|)`` in metres, each
    vehicle with its own ground parameters (``batch.ground_params``). NaN where H is not
    defined at a point of the vehicle."""
    d = point_depths(batch, scene)
    out = np.maximum(0.0, d.max(axis=1)) + 0.0          # + 0.0: no -0.0
    out[~np.isfinite(d).all(axis=1)] = np.nan
    return out


def penetration_tolerance(batch: Batch) -> np.ndarray:
    """(B,) the depth beyond which a vehicle "starts below the ground": the smaller of
    :data:`PENETRATION_TOLERANCE` (1 mm) and :data:`PENETRATION_TOLERANCE_REL` (1 %) of its
    wheel radius."""
    radius = np.linalg.norm(batch.rim_offset[:, :, 0], axis=-1).max(axis=1)
    return np.minimum(PENETRATION_TOLERANCE, PENETRATION_TOLERANCE_REL * radius)


def check_initial_placement(batch: Batch, scene: Scene) -> tuple[np.ndarray, str | None]:
    """``(depth (B,), warning)``: :func:`initial_penetration` of every vehicle and, when any
    starts deeper than :func:`penetration_tolerance` (or where H is undefined), one sentence
    for the user (else None)."""
    depth = initial_penetration(batch, scene)
    tol = penetration_tolerance(batch)
    bad = ~(depth <= tol)
    if not bad.any():
        return depth, None
    B = batch.n_vehicles
    if np.isnan(depth).any():
        i = int(np.flatnonzero(np.isnan(depth))[0])
        return depth, (f"{scene.source}: the ground H = \"{scene['ground.H']}\" is not defined at "
                       f"every initial point of vehicle {i} (NaN)")
    i = int(np.argmax(depth))
    who = "the vehicle starts" if B == 1 else f"{int(bad.sum())} of {B} vehicles start"
    fix = ("" if scene["initial.place_on_ground"] else
           "; initial.place_on_ground = true (--set initial.place_on_ground=true) starts "
           f"{'it' if B == 1 else 'every vehicle'} just touching the ground")
    return depth, (f"{scene.source}: {who} below the ground, up to {depth[i]:.3g} m deep"
                   f"{'' if B == 1 else f' (vehicle {i})'}, more than the tolerance "
                   f"{tol[i]:.3g} m: the ground's penalty force pushes it out at the start"
                   f"{fix}")


def ground_contact_shift(batch: Batch, scene: Scene, max_iter: int = 100) -> np.ndarray:
    """(B,) the vertical shift s of each whole vehicle after which its lowest point just
    touches the ground: ``min over points of H(X + s e_z) = 0`` (H of all points and of the
    body's extra contact points, raising or lowering), to :data:`PLACEMENT_TOLERANCE`.

    Safeguarded Newton on F(s) = min_i H_i(s) (dF/ds = dH/dz of the lowest point), keeping
    a bracket [lo, hi] with F(lo) < 0 < F(hi) and bisecting when a step leaves it or dH/dz
    is not positive; without a bracket yet, steps of a growing multiple of the wheel radius
    towards the surface. F must grow with s (the ground below, the air above it)."""
    X = np.concatenate([batch.point_positions(), batch.contact_positions()], axis=1)
    B = batch.n_vehicles
    scale = np.maximum(np.linalg.norm(batch.rim_offset[:, :, 0], axis=-1).max(axis=1), 1e-3)
    s = np.zeros(B)
    lo, hi = np.full(B, -np.inf), np.full(B, np.inf)
    expand = scale.copy()
    done = np.zeros(B, dtype=bool)
    f = ground_numpy(scene.ground_expr, batch.terrain)
    for _ in range(max_iter):
        a = np.flatnonzero(~done)
        if a.size == 0:
            break
        H, Hx, Hy, Hz = f(X[a, :, 0], X[a, :, 1], X[a, :, 2] + s[a, None],
                          batch.ground_params[a, None, :])
        if not np.isfinite(H).all():
            i = int(a[np.flatnonzero(~np.isfinite(H).all(axis=1))[0]])
            raise SceneError(f"{scene.source}: initial.place_on_ground: H = \"{scene['ground.H']}\" "
                             f"is not defined at every point of vehicle {i}")
        j = np.argmin(H, axis=1)
        r = np.arange(a.size)
        F, dF = H[r, j], Hz[r, j]
        gn = np.sqrt(Hx[r, j] ** 2 + Hy[r, j] ** 2 + dF ** 2)
        conv = np.abs(F) <= PLACEMENT_TOLERANCE * np.where(np.isfinite(gn) & (gn > 0), gn, 1.0)
        below = F < 0
        lo[a] = np.where(below, np.maximum(lo[a], s[a]), lo[a])
        hi[a] = np.where(below, hi[a], np.minimum(hi[a], s[a]))
        bracket = np.isfinite(lo[a]) & np.isfinite(hi[a])
        conv |= bracket & (hi[a] - lo[a] <= PLACEMENT_TOLERANCE)
        with np.errstate(all="ignore"):
            newton = s[a] - F / dF
        ok = np.isfinite(newton) & (dF > 0)
        inside = ok & (newton > lo[a]) & (newton < hi[a])
        mid = 0.5 * (lo[a] + hi[a])
        step = np.where(below, expand[a], -expand[a])
        nxt = np.where(inside, newton, np.where(bracket, mid, s[a] + step))
        expand[a] = np.where(inside | bracket, expand[a], 2.0 * expand[a])
        done[a] = conv
        s[a] = np.where(conv, s[a], nxt)
    if not done.all():
        i = int(np.flatnonzero(~done)[0])
        raise SceneError(f"{scene.source}: initial.place_on_ground: found no vertical shift that "
                         f"puts vehicle {i} on the ground H = \"{scene['ground.H']}\" (H must be "
                         f"negative below the surface and positive above it)")
    return s
