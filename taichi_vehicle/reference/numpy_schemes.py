"""NumPy references of the non-default schemes (``run.integrator``), for the kernel tests.

:class:`ImplicitFrictionReference` is :class:`numpy_reference.NumpyReference` with the step of
``run.integrator = "implicit_friction"`` (taichi_vehicle/sim/passes/solve_friction.py), written
out independently with whole-array operations:

1. rotate every group by half a step with its angular velocity (split rotation);
2. spokes and the ground's normal force on the rim points (no friction there), the full
   contact force (friction included) on the body's points, gravity, drive torques;
3. per wheel, its contacts as one: the normal-force-weighted mean of the offsets r and the
   normals of its rim points in contact; the velocity that point would have after the step
   under every other force (v + dt F/m, Omega from L + dt tau with the half-rotated R);
   the tangential impulse j with K j = -u_t in the tangent plane (K = I/m - [r]x I^-1 [r]x,
   solved as a 3x3 system with the normal row replaced), if |j| <= mu N dt, else mu N dt
   opposing u_t, applied at r;
4. semi-implicit Euler, then the second half of the rotation with the new angular velocity.

Brakes, steering and schedules are not modelled here (as in NumpyReference).
"""

from __future__ import annotations

import numpy as np

from .numpy_step import NumpyReference, cross, dot, matTvec, matvec


def _rotate(R, omega, dt):
    """Rodrigues(omega dt) on the columns of R ((3, 3, B, G) arrays); identity where omega = 0."""
    w = omega * dt
    th = np.sqrt(dot(w, w))
    k = w / np.where(th > 0, th, 1.0)
    c, s = np.cos(th), np.sin(th)
    out = np.empty_like(R)
    for j in range(3):
        col = R[:, j]
        out[:, j] = col * c + cross(k, col) * s + k * (dot(k, col) * (1.0 - c))
    return np.where(th > 0, out, R)


class ImplicitFrictionReference(NumpyReference):
    """B vehicles stepped with ``run.integrator = "implicit_friction"`` (see the module)."""

    def _step(self):
        B, n, dt, W = self.B, self.n_rim, self.dt, self.W
        x, v, L, omega = self._x, self._v, self._L, self._omega
        R = _rotate(self._R, omega, 0.5 * dt)
        Rw = R[:, :, :, :W, None]
        a, pb, ub = self._body_points(x, v, omega, R)
        rr = matvec(Rw, self.r0)
        p, u = x[:, :, :W, None] + rr, v[:, :, :W, None] + cross(omega[:, :, :W, None], rr)
        d = pb[:, :, :2 * W].reshape(3, B, W, 2, 1) - p[:, :, :, None, :]
        length = np.sqrt(dot(d, d))
        nv = d / length
        T = self.S * (length - self.L0) + self.D * dot(nv, ub[:, :, :2 * W].reshape(3, B, W, 2, 1) - u[:, :, :, None, :])
        f = T * nv
        # ground: every point; friction only on the body's points
        P = np.concatenate([p.reshape(3, B, W * n), pb], axis=2)
        U = np.concatenate([u.reshape(3, B, W * n), ub], axis=2)
        H, gx, gy, gz = self._H_grad(P[0], P[1], P[2], self.params[:, None, :])
        H = np.broadcast_to(H, P[0].shape)
        g = np.stack(np.broadcast_arrays(gx, gy, gz))
        nrm = g / np.sqrt(dot(g, g))
        depth = -H / np.sqrt(dot(g, g))
        un = dot(U, nrm)
        fn = np.where(H < 0, np.maximum(self.Sg[:, None] * depth - self.cg[:, None] * un, 0.0), 0.0)
        ut = U - un * nrm
        q = dot(ut, ut) + (self.reg * self.reg)[:, None]
        fric = np.where(q > 0, self.mu[:, None] * fn / np.sqrt(np.where(q > 0, q, 1.0)), 0.0)
        fric[:, :W * n] = 0.0
        Fg = fn * nrm - fric * ut
        fp = f[:, :, :, 0] + f[:, :, :, 1] + Fg[:, :, :W * n].reshape(3, B, W, n)
        F = self.grav_force.copy()
        F[:, :, :W] += fp.sum(axis=-1)
        Tq = np.zeros_like(F)
        Tq[:, :, :W] = cross(rr, fp).sum(axis=-1)
        axle = matvec(R[:, :, :, self.hg], self.axis0)
        ey = np.zeros_like(axle)
        ey[1] = 1.0
        tw = self.torque * np.where(self.mode0, axle, ey)
        Tq[:, :, :W] += tw
        self._on_bodies(F, Tq, a, Fg[:, :, W * n:], -f.sum(axis=-1), np.where(self.mode0, -tw, 0.0))
        self._joint_forces(x, v, omega, R, F, Tq)
        # 3. each wheel's friction, solved
        fnr = fn[:, :W * n].reshape(B, W, n)
        N = fnr.sum(-1)
        has = N > 0
        w = fnr / np.where(has, N, 1.0)[..., None]
        rc = (rr * w).sum(-1)
        nc = (nrm[:, :, :W * n].reshape(3, B, W, n) * w).sum(-1)
        nc = nc / np.sqrt(np.where(has, dot(nc, nc), 1.0))
        inv_m = self.inv_mass[:, :W]
        Iinv = np.einsum("ikbw,klbw,jlbw->ijbw", R[:, :, :, :W], self.inv_I[:, :, :, :W], R[:, :, :, :W])
        us = v[:, :, :W] + F[:, :, :W] * inv_m * dt + cross(np.einsum("ijbw,jbw->ibw", Iinv, L[:, :, :W] + Tq[:, :, :W] * dt), rc)
        uts = us - nc * dot(nc, us)
        Sx = np.zeros((3, 3) + rc.shape[1:])
        Sx[0, 1], Sx[0, 2], Sx[1, 0], Sx[1, 2], Sx[2, 0], Sx[2, 1] = -rc[2], rc[1], rc[2], -rc[0], -rc[1], rc[0]
        K = np.eye(3)[:, :, None, None] * inv_m - np.einsum("ikbw,klbw,ljbw->ijbw", Sx, Iinv, Sx)
        Pn = np.eye(3)[:, :, None, None] - np.einsum("ibw,jbw->ijbw", nc, nc)
        A = np.einsum("ikbw,klbw,ljbw->ijbw", Pn, K, Pn) + np.einsum("ibw,jbw->ijbw", nc, nc)
        A = np.where(has, A, np.eye(3)[:, :, None, None])
        j = np.linalg.solve(np.moveaxis(A, (0, 1), (-2, -1)), -np.moveaxis(uts, 0, -1)[..., None])[..., 0]
        f_stick = np.moveaxis(j, -1, 0) / dt
        lim = self.mu[:, None] * N
        slip = np.sqrt(dot(uts, uts))
        f_slip = -lim * uts / np.where(slip > 0, slip, 1.0)
        ff = np.where(has, np.where(np.sqrt(dot(f_stick, f_stick)) <= lim, f_stick, f_slip), 0.0)
        F[:, :, :W] += ff
        Tq[:, :, :W] += cross(rc, ff)
        # 4. integrate; the second half of the rotation
        v_new = v + F * (self.inv_mass * dt)
        L_new = L + Tq * dt
        R = _rotate(R, matvec(R, matvec(self.inv_I, matTvec(R, L_new))), 0.5 * dt)
        self._x, self._v, self._L, self._R = x + v_new * dt, v_new, L_new, R
        self._omega = matvec(R, matvec(self.inv_I, matTvec(R, L_new)))
        self.step_count += 1
