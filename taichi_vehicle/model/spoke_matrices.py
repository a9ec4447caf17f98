"""The constant matrices of the coupled implicit spoke dashpots (``run.integrator =
"implicit_spokes"``), built in NumPy from the rest geometry, per vehicle and wheel.

For wheel w, spoke k (rim point r_k, axle end e_s, both offsets from the wheel centre c_w
in the wheel's axle frame, n = (e_s - r_k)/|e_s - r_k|) the rate of stretch is j'.q'_b - j.q_w
with j = (n, r_k x n) on the wheel's twist q_w (about its centre) and j' = (n, e_s x n) on the
body's twist q'_b at c_w, both in the axle frame. With D the dashpot constant:

    C11 = D sum j j^T,   C12 = -D sum j j'^T,   C22 = D sum j' j'^T.

For a ring of n_rim >= 3 equally spaced rim points these sums do not change as the wheel
spins (every entry is quadratic in cos, sin of the rim angles), and the axle frame turns only
with the steering, so in it they are constants. Backward Euler in the dashpots couples the
wheels and the body (h = dt, M_w = diag(m_w I, I_w), forces f in the axle frame):

    (M_w + h C11) dq_w + h C12 dq'_b = h f_w                              (each wheel)
    (M_b + sum_w T_w^T h C22 T_w) dq_b + sum_w T_w^T h C21 dq_w = h f_b     (the body)

where dq'_b = T_w dq_b moves the body's twist (body frame, about its centre) to c_w in the
axle frame. Eliminating the wheels (A = M_w + h C11):

    S dq_b = h f_b - sum_w T_w^T P h f_w,      S = M_b + sum_w T_w^T G T_w,
    dq_w = A^-1 h f_w - Q T_w dq_b,

with P = h C21 A^-1, G = h C22 - h^2 C21 A^-1 C12, Q = h A^-1 C12: what :func:`coupled_matrices`
returns, per vehicle and wheel, for one dt. A rigid motion of the whole vehicle stretches no
spoke, so gravity (the same acceleration for every group) passes through exactly.

The theta method: with the dashpot force taken at q + theta dq instead of the new velocity
(f holds it at the step's start velocity q), M dq = h (f - theta C dq), the same equations
with C scaled by theta: ``theta = 1`` is backward Euler (first order, L-stable),
``theta = 1/2`` the trapezoidal rule (second order, A-stable: a mode far stiffer than 1/h
flips sign each step with a factor near -1 instead of being damped out at once).
"""

from __future__ import annotations

import numpy as np


def spoke_blocks(rim_offset, axle_offset, kingpin, damping):
    """(C11, C12, C22), each (B, W, 6, 6), of every wheel at rest (axle frame = body frame);
    ``damping`` (B, W) each wheel's spokes' D (or (B,) one a vehicle)."""
    B, W, n_rim, _ = rim_offset.shape
    ends = axle_offset.reshape(B, W, 2, 3) - kingpin[:, :, None, :]           # e_s
    r = rim_offset[:, :, :, None, :]                                          # (B, W, n, 1, 3)
    e = ends[:, :, None, :, :]                                                # (B, W, 1, 2, 3)
    d = e - r
    n = d / np.linalg.norm(d, axis=-1, keepdims=True)                         # (B, W, n, 2, 3)
    j = np.concatenate([n, np.cross(np.broadcast_to(r, n.shape), n)], axis=-1)
    jp = np.concatenate([n, np.cross(np.broadcast_to(e, n.shape), n)], axis=-1)
    D = np.broadcast_to(np.asarray(damping, dtype=float).reshape(B, -1), (B, W))[:, :, None, None]
    C11 = D * np.einsum("bwksi,bwksj->bwij", j, j)
    C12 = -D * np.einsum("bwksi,bwksj->bwij", j, jp)
    C22 = D * np.einsum("bwksi,bwksj->bwij", jp, jp)
    return C11, C12, C22


def coupled_matrices(batch, dt: float, theta: float = 1.0) -> dict:
    """``{A_inv, P, G, Q}`` (B, W, 6, 6) and each body's ``M_b`` (B, N, 6, 6; the paper's car:
    N = 1, ``M_b[:, 0]`` its body's) for time step ``dt``
    and the theta method's ``theta`` (see the module docstring); zero damping gives
    A_inv = M_w^-1 and P = G = Q = 0."""
    h = float(dt)
    C11, C12, C22 = spoke_blocks(batch.rim_offset, batch.axle_offset, batch.kingpin,
                                 float(theta) * np.asarray(batch.spring_damping, dtype=float))
    B, W = batch.n_vehicles, batch.n_wheels
    Mw = np.zeros((B, W, 6, 6))
    Mw[:, :, :3, :3] = batch.group_mass[:, :W, None, None] * np.eye(3)
    Mw[:, :, 3:, 3:] = batch.group_inertia[:, :W]
    A_inv = np.linalg.inv(Mw + h * C11)
    C21 = np.swapaxes(C12, -1, -2)
    P = h * C21 @ A_inv
    G = h * C22 - h * h * C21 @ A_inv @ C12
    G = 0.5 * (G + np.swapaxes(G, -1, -2))
    Q = h * A_inv @ C12
    N = batch.n_bodies
    Mb = np.zeros((B, N, 6, 6))
    Mb[:, :, :3, :3] = batch.group_mass[:, W:, None, None] * np.eye(3)
    Mb[:, :, 3:, 3:] = batch.group_inertia[:, W:]
    return {"A_inv": A_inv, "P": P, "G": G, "Q": Q, "M_b": Mb}
