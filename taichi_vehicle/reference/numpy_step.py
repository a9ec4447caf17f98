"""A vectorised NumPy implementation of the step of ``docs/PHYSICS.md``.

It is the reference the kernels are checked against (``tests/test_reference.py``)
and the baseline they are timed against (``tools/bench.py``). Everything is a
whole-array operation over the batch: the only Python loop is over steps.

Layout: vectors are stored component first, ``(3, B, ...)``, matrices
``(3, 3, B, ...)``, so that every component is one contiguous array and a cross
product or matrix-vector product is a handful of elementwise operations. The
accessors hand out the usual batch-first arrays ``(B, W + 1, 3)`` / ``(B, W + 1, 3, 3)``.

The order of operations is the kernel's (PHYSICS.md, "One step"):

1. rotate every group with the previous Omega (exact Rodrigues on R's columns,
   skipped where Omega = 0);
2. point positions / velocities from the groups' X, U, Omega and the rotated R;
3. spring and dashpot forces, rim point <-> both axle ends of its wheel;
4. ground force on every point (rim and body) where H < 0;
5. gravity on each group;
6. drive torques (mode 0 about R_body a0_w with the reaction on the body,
   mode 1 about world +y without reaction);
7. semi-implicit Euler: U += F/M dt, X += U dt, L += tau dt, Omega = R I0^-1 R^T L;
8. divergence check (non-finite or |U| >= run.max_speed: status 1, frozen).

R is re-orthonormalised (Gram-Schmidt, Omega not recomputed) at the end of each
call of :meth:`NumpyReference.step` -- as the kernel does at the end of each
launch -- or every ``orthonormalize_every`` steps if that is given.

Usage::

    import taichi_vehicle as tv
    from taichi_vehicle.reference import NumpyReference
    scene = tv.load_scene("cosine_wave")
    batch = tv.build_batch(scene, 16, {"ground.params.A": np.linspace(0.3, 0.6, 16)})
    ref = NumpyReference(scene, batch, dtype=np.float64)
    ref.step(1000)                                     # one "launch" of 1000 steps
    ref.x, ref.v, ref.L, ref.R, ref.omega, ref.body_speed(), ref.status, ref.contact_stats()
    out = run_chunked(scene, batch, 1000, processes=2) # the batch halved over 2 processes

The ground force is evaluated on the points with H < 0 only (gathered, then scattered
back), as the kernel's branch does; the ground expression is printed from its SymPy
tree by ``taichi_vehicle.ground.expr`` into NumPy code that keeps the array dtype.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..ground.codegen import statement_lines

__all__ = ["NumpyReference", "slice_batch", "tile_batch", "ground_functions", "dot", "cross", "matvec", "matTvec"]


# ----------------------------------------------------------------------------- helpers
def dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross(a, b):
    shape = np.broadcast_shapes(a.shape, b.shape)
    out = np.empty(shape, dtype=np.result_type(a, b))
    np.subtract(a[1] * b[2], a[2] * b[1], out=out[0])
    np.subtract(a[2] * b[0], a[0] * b[2], out=out[1])
    np.subtract(a[0] * b[1], a[1] * b[0], out=out[2])
    return out


def matvec(M, v):
    """(M v)_i = sum_j M_ij v_j, summed left to right as Taichi's ``@`` does."""
    shape = np.broadcast_shapes(M.shape[1:], v.shape)
    out = np.empty(shape, dtype=np.result_type(M, v))
    for i in range(3):
        np.add(M[i, 0] * v[0] + M[i, 1] * v[1], M[i, 2] * v[2], out=out[i])
    return out


def matTvec(M, v):
    """(M^T v)_i = sum_j M_ji v_j."""
    shape = np.broadcast_shapes(M.shape[1:], v.shape)
    out = np.empty(shape, dtype=np.result_type(M, v))
    for i in range(3):
        np.add(M[0, i] * v[0] + M[1, i] * v[1], M[2, i] * v[2], out=out[i])
    return out


def ground_functions(expr, dtype=np.float64):
    """``(H(x, y, z, p), H_grad(x, y, z, p) -> (H, Hx, Hy, Hz))`` as NumPy functions
    that keep the dtype of their arguments (``numpy_function`` casts to float64).

    ``p`` is ``(..., P)``, broadcast against the points (``p[:, None, :]`` for
    points shaped ``(B, n)``)."""
    fns = {}
    for name, with_grad in (("H", False), ("H_grad", True)):
        src = "\n".join([f"def {name}(x, y, z, p):", *statement_lines(expr, "np", with_grad, "    ")])
        ns = {"np": np}
        exec(compile(src, f"<ground {expr.key} {name}>", "exec"), ns)  # printed from a SymPy tree
        fns[name] = ns[name]

    def H(x, y, z, p):
        return np.broadcast_to(np.asarray(fns["H"](x, y, z, p), dtype=dtype), x.shape)

    def H_grad(x, y, z, p):
        return tuple(np.broadcast_to(np.asarray(v, dtype=dtype), x.shape) for v in fns["H_grad"](x, y, z, p))

    return H, H_grad


def slice_batch(batch, index):
    """The sub-batch of vehicles ``index`` (a slice or an index array)."""
    B = batch.n_vehicles
    idx = np.arange(B)[index]
    kw = {}
    for f in dataclasses.fields(batch):
        v = getattr(batch, f.name)
        if isinstance(v, np.ndarray) and f.name not in batch.TOPOLOGY and v.ndim >= 1 and v.shape[0] == B:
            kw[f.name] = v[idx].copy()
        elif f.name == "values":
            kw[f.name] = {k: (a[idx].copy() if isinstance(a, np.ndarray) and a.shape[:1] == (B,) else a)
                          for k, a in v.items()}
    kw["n_vehicles"] = len(idx)
    return dataclasses.replace(batch, **kw)


def tile_batch(batch, n):
    """A batch of ``n`` vehicles cycling through ``batch``'s vehicles (0, 1, .., B-1, 0, 1, ..)."""
    return slice_batch(batch, np.arange(n) % batch.n_vehicles)


# ----------------------------------------------------------------------------- the reference
class NumpyReference:
    """B vehicles stepped with whole-array NumPy operations.

    ``dtype`` float64 or float32: every array and constant is held in it (the
    kernels' ``default_fp``). ``orthonormalize_every``: None re-orthonormalises R
    at the end of every :meth:`step` call (a kernel launch); an int k every k steps
    (and not at the end of a call). ``track_contacts`` counts rim and body points
    in contact each step (``contact_stats``). ``stick_speed``: if given, record in
    ``first_stick_step`` (B,) the first step at which a point of the vehicle is in
    contact with a tangential speed |U_t| below it (-1: none yet) -- where pure
    Coulomb friction starts to amplify round-off."""

    def __init__(self, scene, batch, dtype=np.float64, orthonormalize_every: int | None = None,
                 track_contacts: bool = True, stick_speed: float | None = None):
        self.scene = scene
        self.dtype = dt_ = np.dtype(dtype)
        if dt_ not in (np.dtype(np.float64), np.dtype(np.float32)):
            raise ValueError(f"dtype {dt_}: float64 or float32")
        self.batch = batch
        self.B = B = batch.n_vehicles
        self.n_rim = n = batch.n_rim
        self.W = W = batch.n_wheels                              # wheels; groups W.. the bodies
        self.N = batch.n_bodies
        G = W + self.N
        self.dt = dt_.type(scene["run.dt"])
        self.orthonormalize_every = orthonormalize_every
        self.track_contacts = track_contacts
        self.stick_speed = stick_speed
        cast = lambda a: np.ascontiguousarray(a, dtype=dt_)  # noqa: E731
        comp = lambda a: cast(np.moveaxis(np.asarray(a, dtype=np.float64), -1, 0))  # noqa: E731
        # model (as Model.load casts it: inverses in float64, then cast)
        self.r0 = comp(batch.rim_offset)                         # (3, B, W, n)
        # the body's points: its 2W axle points, then its C extra contact points (massless)
        offs = (batch.axle_offset if batch.n_contacts == 0
                else np.concatenate([batch.axle_offset, batch.body_contact], axis=1))
        self.a_off = comp(offs)                                  # (3, B, 2W + C)
        # the group of each of those points (its wheel's body; the contact point's body), of each axle
        self.pg = W + np.concatenate([np.repeat(batch.hosts(), 2), batch.contact_hosts()]).astype(int)
        self.hg = W + batch.hosts().astype(int)
        # joints: (type, group a, group b); their points and axes (3, B, J, 2), gains (B, J, 4)
        self.joints = [(t, W + a, W + b) for t, (a, b) in zip(batch.joint_types, batch.joint_bodies)]
        if self.joints:
            self.j_anchor, self.j_axis = comp(batch.joint_anchor), comp(batch.joint_axis)
            self.j_gain = cast(batch.joint_gain)
        self.axis0 = comp(batch.axle_axis)                       # (3, B, W)
        self.L0 = cast(np.swapaxes(batch.spring_rest, -1, -2))   # (B, W, 2, n)
        self.S = cast(batch.spring_stiffness)[:, :, None, None]   # (B, W, 1, 1): each wheel's spokes
        self.D = cast(batch.spring_damping)[:, :, None, None]
        self.inv_mass = cast(1.0 / batch.group_mass)             # (B, W + N)
        self.inv_I = cast(np.moveaxis(np.linalg.inv(batch.group_inertia), (-2, -1), (0, 1)))  # (3, 3, B, W + N)
        self.params = cast(batch.ground_params)                  # (B, P)
        self.Sg = cast(batch.ground_stiffness)
        self.mu = cast(batch.ground_friction)
        self.cg = cast(batch.ground_damping)
        self.reg = cast(batch.ground_friction_reg)
        self.vmax2 = cast(batch.max_speed) * cast(batch.max_speed)
        self.grav_force = np.zeros((3, B, G), dtype=dt_)        # [0, 0, -g] / inv_mass
        self.grav_force[2] = -cast(batch.gravity)[:, None] / self.inv_mass
        self.torque = cast(batch.wheel_torque)                   # (B, W)
        self.mode0 = (np.asarray(batch.drive_mode) == 0)[:, None]  # (B, 1)
        self.all_axle = bool(self.mode0.all())
        self._H, self._H_grad = ground_functions(scene.ground_expr, dt_)
        self.n_points = W * n + 2 * W
        self.set_state(batch.x, batch.v, batch.L, batch.R)

    # ------------------------------------------------------------------ state
    def set_state(self, x, v, L, R):
        """Load group state (B, W + N, 3) x, v, L and (B, W + N, 3, 3) R; Omega, status and
        counters as ``State.load`` sets them (Omega from R I0^-1 R^T L in float64)."""
        b = self.batch
        inv_I = np.linalg.inv(b.group_inertia)
        omega = np.einsum("bgij,bgjk,bglk,bgl->bgi", R, inv_I, R, L)
        self._x = np.ascontiguousarray(np.moveaxis(x, -1, 0), dtype=self.dtype)
        self._v = np.ascontiguousarray(np.moveaxis(v, -1, 0), dtype=self.dtype)
        self._L = np.ascontiguousarray(np.moveaxis(L, -1, 0), dtype=self.dtype)
        self._omega = np.ascontiguousarray(np.moveaxis(omega, -1, 0), dtype=self.dtype)
        self._R = np.ascontiguousarray(np.moveaxis(R, (-2, -1), (0, 1)), dtype=self.dtype)
        self.status = np.zeros(self.B, dtype=np.int32)
        self.diverged_step = np.full(self.B, -1, dtype=np.int32)
        self.step_count = 0
        self.contact_steps = 0
        self.rim_contacts = 0           # sum over steps of rim points with H < 0
        self.body_contacts = 0
        self.wheel_contacts = 0         # sum over steps of wheels with >= 1 rim point in contact
        self.vehicle_contacts = 0       # sum over steps of vehicles with >= 1 rim point in contact
        self.first_stick_step = np.full(self.B, -1, dtype=np.int64)

    def reset(self):
        self.set_state(self.batch.x, self.batch.v, self.batch.L, self.batch.R)

    @property
    def x(self):
        return np.moveaxis(self._x, 0, -1)

    @property
    def v(self):
        return np.moveaxis(self._v, 0, -1)

    @property
    def L(self):
        return np.moveaxis(self._L, 0, -1)

    @property
    def omega(self):
        return np.moveaxis(self._omega, 0, -1)

    @property
    def R(self):
        return np.moveaxis(self._R, (0, 1), (-2, -1))

    def body_speed(self):
        """(B,) speed of each main body's centre of mass."""
        v = self._v[:, :, self.W]
        return np.sqrt(dot(v, v))

    def body_state(self) -> dict:
        """The same keys as ``Simulator.body_state()``, batch axis first."""
        return {"x": self.x.copy(), "v": self.v.copy(), "L": self.L.copy(), "R": self.R.copy(),
                "omega": self.omega.copy(), "status": self.status.copy(),
                "diverged_step": self.diverged_step.copy()}

    def contact_stats(self) -> dict:
        """Mean fractions over the steps taken since the last ``set_state``/``reset``."""
        n = max(self.contact_steps, 1)
        return {"rim_fraction": self.rim_contacts / (n * self.B * self.W * self.n_rim),
                "body_fraction": self.body_contacts / (n * self.B * 2 * self.W),
                "wheels_in_contact": self.wheel_contacts / (n * self.B * self.W),
                "vehicles_in_contact": self.vehicle_contacts / (n * self.B),
                "steps": self.contact_steps}

    def points(self):
        """(B, n_points, 3) world position of every point (rim points, then the 2W axle points)."""
        B, n, W = self.B, self.n_rim, self.W
        g = self.pg[:2 * W]
        rr = matvec(self._R[:, :, :, :W, None], self.r0)
        a = matvec(self._R[:, :, :, g], self.a_off[:, :, :2 * W])
        p = np.concatenate([(self._x[:, :, :W, None] + rr).reshape(3, B, W * n),
                            self._x[:, :, g] + a], axis=2)
        return np.moveaxis(p, 0, -1)

    # ------------------------------------------------------------------ stepping
    def step(self, n_steps: int = 1) -> None:
        """Advance every vehicle by ``n_steps`` steps (one "launch")."""
        k = self.orthonormalize_every
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            for _ in range(int(n_steps)):
                self._step()
                if k is not None and self.step_count % k == 0:
                    self._orthonormalize()
            if k is None and n_steps > 0:
                self._orthonormalize()

    def _orthonormalize(self):
        R = self._R
        c0 = R[:, 0]
        c0 = (1.0 / np.sqrt(dot(c0, c0))) * c0
        c1 = R[:, 1]
        c1 = c1 - c0 * dot(c0, c1)
        c1 = (1.0 / np.sqrt(dot(c1, c1))) * c1
        c2 = cross(c0, c1)
        self._R = np.ascontiguousarray(np.stack([c0, c1, c2], axis=1), dtype=self.dtype)

    def _rotate(self, R, omega):
        """Rodrigues(omega dt) applied to the columns of R; (3, 3, B, G) arrays."""
        w = omega * self.dt
        th = np.sqrt(dot(w, w))
        k = w / th
        c = np.cos(th)
        s = np.sin(th)
        omc = 1.0 - c
        out = np.empty_like(R)
        for j in range(3):
            col = R[:, j]
            out[:, j] = col * c + cross(k, col) * s + k * (dot(k, col) * omc)
        still = ~(th > 0.0)    # the kernel rotates only where theta > 0 (not for NaN)
        if still.any():
            out = np.where(still, R, out)
        return out

    def _step(self):
        B, n, dt, W = self.B, self.n_rim, self.dt, self.W
        x, v, L, omega = self._x, self._v, self._L, self._omega
        # 1. rotate every group with the previous Omega
        R = self._rotate(self._R, omega)
        Rw = R[:, :, :, :W, None]                                # (3, 3, B, W, 1)
        # 2. point state from the groups' X, U, Omega (previous) and R (rotated)
        a, pb, ub = self._body_points(x, v, omega, R)          # (3, B, 2W + C)
        rr = matvec(Rw, self.r0)                                # (3, B, W, n)
        p = x[:, :, :W, None] + rr
        u = v[:, :, :W, None] + cross(omega[:, :, :W, None], rr)
        # 3. springs: rim point (w, r) to axle ends (w, side); axes (3, B, wheel, side, rim point)
        pa = pb[:, :, :2 * W].reshape(3, B, W, 2, 1)
        ua = ub[:, :, :2 * W].reshape(3, B, W, 2, 1)
        d = pa - p[:, :, :, None, :]                             # (3, B, W, 2, n)
        length = np.sqrt(dot(d, d))
        nv = d / length
        T = self.S * (length - self.L0) + self.D * dot(nv, ua - u[:, :, :, None, :])
        f = T * nv                                               # force on the rim point
        # 4. ground on every point, rim and body
        P = np.concatenate([p.reshape(3, B, W * n), pb], axis=2)  # (3, B, Wn + 2W + C)
        U = np.concatenate([u.reshape(3, B, W * n), ub], axis=2)
        H = self._H(P[0], P[1], P[2], self.params[:, None, :])
        contact = H < 0.0
        Fg = np.zeros_like(P)
        bi, ki = np.nonzero(contact)
        if bi.size:
            Pc, Uc = P[:, bi, ki], U[:, bi, ki]
            Hc, gx, gy, gz = self._H_grad(Pc[0], Pc[1], Pc[2], self.params[bi])
            g = np.stack([gx, gy, gz])
            inv_g = 1.0 / np.sqrt(dot(g, g))
            nrm = g * inv_g
            depth = -Hc * inv_g
            un = dot(Uc, nrm)
            Sg = self.Sg[bi]
            fn = np.maximum(Sg * depth - self.cg[bi] * un, 0.0)
            ut = Uc - un * nrm
            reg2 = self.reg[bi] * self.reg[bi]
            q = dot(ut, ut) + reg2
            fc = fn * nrm
            fric = np.where(q > 0.0, self.mu[bi] * fn / np.sqrt(q), 0.0)
            fc = fc - fric * ut
            Fg[:, bi, ki] = fc
            if self.stick_speed is not None:
                slow = np.sqrt(dot(ut, ut)) < self.stick_speed
                new = np.unique(bi[slow])
                new = new[self.first_stick_step[new] < 0]
                self.first_stick_step[new] = self.step_count + 1
        if self.track_contacts:
            rim_c = contact[:, :W * n]
            self.rim_contacts += int(np.count_nonzero(rim_c))
            self.body_contacts += int(np.count_nonzero(contact[:, W * n:]))
            wheel_c = rim_c.reshape(B, W, n).any(axis=2)
            self.wheel_contacts += int(np.count_nonzero(wheel_c))
            self.vehicle_contacts += int(np.count_nonzero(wheel_c.any(axis=1)))
            self.contact_steps += 1
        fp = (f[:, :, :, 0] + f[:, :, :, 1]) + Fg[:, :, :W * n].reshape(3, B, W, n)
        fa = Fg[:, :, W * n:]                                    # (3, B, 2W + C) ground on the body's points
        # 5.-6. forces and torques on each group: gravity, points, drive
        F = self.grav_force.copy()                               # (3, B, W + 1)
        F[:, :, :W] += fp.sum(axis=-1)
        Tq = np.zeros_like(F)
        Tq[:, :, :W] = cross(rr, fp).sum(axis=-1)
        Fa = -f.sum(axis=-1)                                     # (3, B, W, 2) spokes on the axle ends
        axle_world = matvec(R[:, :, :, self.hg], self.axis0)    # (3, B, W)
        if self.all_axle:
            tw = self.torque * axle_world
            tb = -tw
        else:
            ey = np.zeros_like(axle_world)
            ey[1] = 1.0
            tw = self.torque * np.where(self.mode0, axle_world, ey)
            tb = np.where(self.mode0, -tw, 0.0)
        Tq[:, :, :W] += tw
        self._on_bodies(F, Tq, a, fa, Fa, tb)
        self._joint_forces(x, v, omega, R, F, Tq)
        # 7. semi-implicit Euler, Omega with the rotated R
        v_new = v + F * (self.inv_mass * dt)
        x_new = x + v_new * dt
        L_new = L + Tq * dt
        omega_new = matvec(R, matvec(self.inv_I, matTvec(R, L_new)))
        self.step_count += 1
        # 8. divergence: frozen vehicles keep their state
        frozen = self.status != 0
        if frozen.any():
            keep = frozen[:, None]
            x_new = np.where(keep, x, x_new)
            v_new = np.where(keep, v, v_new)
            L_new = np.where(keep, L, L_new)
            omega_new = np.where(keep, omega, omega_new)
            R = np.where(keep, self._R, R)
        ok = (dot(v_new, v_new) < self.vmax2[:, None]).all(axis=1)   # False for NaN
        bad = ~ok & ~frozen
        if bad.any():
            self.status[bad] = 1
            self.diverged_step[bad] = self.step_count
        self._x, self._v, self._L, self._omega, self._R = x_new, v_new, L_new, omega_new, R

    def _body_points(self, x, v, omega, R):
        """Offsets (world), positions and velocities (3, B, 2W + C) of the bodies' points:
        each wheel's two axle points on its body, then the contact points."""
        g = self.pg
        a = matvec(R[:, :, :, g], self.a_off)
        return a, x[:, :, g] + a, v[:, :, g] + cross(omega[:, :, g], a)

    def _on_bodies(self, F, Tq, a, fa, Fa, tb):
        """Add to each body's force and torque: the ground ``fa`` on its points at offsets ``a``
        (3, B, 2W + C), the spokes ``Fa`` (3, B, W, 2) on its wheels' axle ends, the drive's
        reaction ``tb`` (3, B, W)."""
        B, W = self.B, self.W
        a2 = a[:, :, :2 * W]
        Fa2 = Fa.reshape(3, B, 2 * W)
        for G in range(W, W + self.N):
            on, ax, wh = self.pg == G, self.pg[:2 * W] == G, self.hg == G
            F[:, :, G] += fa[:, :, on].sum(axis=-1) + Fa2[:, :, ax].sum(axis=-1)
            Tq[:, :, G] += (cross(a[:, :, on], fa[:, :, on]).sum(axis=-1)
                            + cross(a2[:, :, ax], Fa2[:, :, ax]).sum(axis=-1) + tb[:, :, wh].sum(axis=-1))

    def _joint_forces(self, x, v, omega, R, F, Tq):
        """Add each joint's spring and dashpot (a pin's angular ones too) to its two bodies,
        from the bodies' previous x, v, Omega and rotated R (as the kernel's stage 3)."""
        for k, (kind, ga, gb) in enumerate(self.joints):
            ra = matvec(R[:, :, :, ga], self.j_anchor[:, :, k, 0])
            rb = matvec(R[:, :, :, gb], self.j_anchor[:, :, k, 1])
            gap = (x[:, :, ga] + ra) - (x[:, :, gb] + rb)
            slip = (v[:, :, ga] + cross(omega[:, :, ga], ra)) - (v[:, :, gb] + cross(omega[:, :, gb], rb))
            g = self.j_gain[:, k]
            f = -(gap * g[:, 0] + slip * g[:, 1])
            F[:, :, ga] += f
            F[:, :, gb] -= f
            Tq[:, :, ga] += cross(ra, f)
            Tq[:, :, gb] -= cross(rb, f)
            if kind == "pin":                 # (the kernel computes it for a ball joint too, with zero gains)
                na = matvec(R[:, :, :, ga], self.j_axis[:, :, k, 0])
                nb = matvec(R[:, :, :, gb], self.j_axis[:, :, k, 1])
                n = (na + nb) / np.sqrt(dot(na + nb, na + nb))
                dw = omega[:, :, ga] - omega[:, :, gb]
                t = cross(na, nb) * g[:, 2] - (dw - n * dot(n, dw)) * g[:, 3]
                Tq[:, :, ga] += t
                Tq[:, :, gb] -= t

    # ------------------------------------------------------------------ bookkeeping
    def state_nbytes(self) -> int:
        """Bytes of the persistent arrays (model, state, control); temporaries excluded."""
        arrs = [self.r0, self.a_off, self.axis0, self.L0, self.S, self.D, self.inv_mass, self.inv_I,
                self.params, self.Sg, self.mu, self.cg, self.reg, self.vmax2, self.grav_force,
                self.torque, self.mode0, self._x, self._v, self._L, self._omega, self._R,
                self.status, self.diverged_step]
        return int(sum(a.nbytes for a in arrs))
