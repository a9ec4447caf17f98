"""The wheels of one step with the spoke dashpots implicit (``run.integrator =
"implicit_spokes"``): a part of :class:`~taichi_vehicle.sim.kernel.StepKernel`, in lane form.

Every wheel's forces are computed explicitly first (``_wheel_forces``) and kept in a scratch
field; the coupled backward-Euler solve of :mod:`taichi_vehicle.sim.passes.implicit_spokes`
then gives each wheel the implicit part of its spoke forces and the body its exact opposite,
and the wheels are integrated (``_integrate_wheel``)."""

import taichi as ti

from .lanes import bc, dot, fast_cos, fast_sin, load_rows, matTvec, matvec, row, select_rows, store_rows, vec3
from .passes.apply_steering import wheel_angle
from .passes.implicit_spokes import body_reaction, rot_z, rot_zT, solve6, wheel_correction, wheel_part
from .passes.solve_friction import held_wheel_friction


@ti.data_oriented
class CoupledWheels:
    @ti.func
    def _wheel_turn(self, d: ti.template(), pk, w, steer):
        """cos and sin of wheel ``w``'s steering angle (1, 0 when it does not steer)."""
        m = d.m
        c, sn = steer * 0.0 + 1.0, steer * 0.0
        if (steer != 0.0).any():
            dw = wheel_angle(steer, m.wheel_lateral[pk, w], m.wheelbase[pk], m.ackermann[pk], m.wheel_steered[pk, w])
            c, sn = ti.cos(dw), ti.sin(dw)
            if ti.static(self.fast):
                c, sn = fast_cos(dw), fast_sin(dw)
        return c, sn

    @ti.func
    def _on_body(self, w, G):
        """Whether wheel ``w`` hangs on body group ``G`` (always, for a vehicle of one body)."""
        on = True
        if ti.static(self.n_bodies > 1):
            on = self._host(w) == G
        return on

    @ti.func
    def _coupled_wheels(self, d: ti.template(), pk, q, dt, xb, vb, wb, Rb, alive, steer, throttle, brake, push, ok,
                        vmax2, G):
        """Stage 4 with the spoke dashpots implicit for body group ``G`` (state ``xb``, ``vb``,
        ``wb``, ``Rb``) and the wheels on it: their explicit forces, the coupled solve, each
        wheel's implicit spoke forces and its integration; the push on the body with its
        wheels' part added, and ``ok`` false in lanes whose wheel ran away. (Several bodies:
        one such solve a body, the joints' forces explicit in its push, linked.py.)"""
        m, s, sp = d.m, d.s, d.sp
        Fb, Tb, deepest = push.F, push.T, push.deepest
        h = vmax2 * 0.0 + dt
        S = load_rows(sp.M_b, (pk, G - self.body), 36)
        rhs = ti.Matrix.rows([h * 0.0] * 6)
        for w in range(self.n_wheels):
            if self._on_body(w, G):
                wf = self._wheel_forces(d, pk, q, w, dt, xb, vb, wb, Rb, steer, throttle, brake, G)
                Fw, Tw, Fs, Ts, dw, fn_sum, Rw = wf.F, wf.T, wf.Fs, wf.Ts, wf.deepest, wf.fn, wf.R
                n_sum, r_sum, brk = wf.n_sum, wf.r_sum, wf.brake
                deepest = ti.max(deepest, dw)
                Fb += Fs
                Tb += Ts
                c, sn = self._wheel_turn(d, pk, w, steer)
                fa, ta = rot_zT(c, sn, matTvec(Rb, Fw)), rot_zT(c, sn, matTvec(Rb, Tw))
                f = ti.Matrix.rows([row(fa, 0) * h, row(fa, 1) * h, row(fa, 2) * h,
                                    row(ta, 0) * h, row(ta, 1) * h, row(ta, 2) * h])
                y, r, K = wheel_part(load_rows(sp.A_inv, (pk, w), 36), load_rows(sp.P, (pk, w), 36),
                                     load_rows(sp.G, (pk, w), 36), c, sn, load_rows(m.kingpin, (pk, w), 3), f)
                rhs += r
                S += K
                store_rows(sp.aux, (pk, w), ti.Matrix.rows([row(Fw, 0), row(Fw, 1), row(Fw, 2), row(Tw, 0),
                                                             row(Tw, 1), row(Tw, 2), row(y, 0), row(y, 1),
                                                             row(y, 2), row(y, 3), row(y, 4), row(y, 5),
                                                             row(Rw, 0), row(Rw, 1), row(Rw, 2), row(Rw, 3),
                                                             row(Rw, 4), row(Rw, 5), row(Rw, 6), row(Rw, 7),
                                                             row(Rw, 8), fn_sum, c, sn]))
                if ti.static(self._implicit_friction):
                    store_rows(sp.contact, (pk, w), ti.Matrix.rows([row(n_sum, 0), row(n_sum, 1), row(n_sum, 2),
                                                                     row(r_sum, 0), row(r_sum, 1), row(r_sum, 2), brk]))
        # the body: its explicit force and torque (spokes' explicit part included), body frame
        fb, tb = matTvec(Rb, Fb), matTvec(Rb, Tb)
        rhs += ti.Matrix.rows([row(fb, 0) * h, row(fb, 1) * h, row(fb, 2) * h,
                               row(tb, 0) * h, row(tb, 1) * h, row(tb, 2) * h])
        dqb = solve6(S, rhs)
        for w in range(self.n_wheels):
            if self._on_body(w, G):
                a = load_rows(sp.aux, (pk, w), 24)
                Fw, Tw = vec3(row(a, 0), row(a, 1), row(a, 2)), vec3(row(a, 3), row(a, 4), row(a, 5))
                y = ti.Matrix.rows([row(a, 6), row(a, 7), row(a, 8), row(a, 9), row(a, 10), row(a, 11)])
                Rw = ti.Matrix.rows([row(a, 12 + i) for i in ti.static(range(9))])
                c, sn = row(a, 22), row(a, 23)
                dqw = wheel_correction(load_rows(sp.Q, (pk, w), 36), c, sn, load_rows(m.kingpin, (pk, w), 3), y, dqb)
                # the implicit part of the spoke forces: W = M_w dq_w / h - f_w (axle frame)
                fa, ta = rot_zT(c, sn, matTvec(Rb, Fw)), rot_zT(c, sn, matTvec(Rb, Tw))
                mw = 1.0 / m.inv_mass[pk, w]
                Wf = vec3(row(dqw, 0), row(dqw, 1), row(dqw, 2)) * bc(mw / h) - fa
                Wt = matvec(load_rows(sp.I_w, (pk, w), 9), vec3(row(dqw, 3), row(dqw, 4), row(dqw, 5))) * bc(1.0 / h) - ta
                Fc, Tc = matvec(Rb, rot_z(c, sn, Wf)), matvec(Rb, rot_z(c, sn, Wt))
                v2 = vmax2 * 0.0
                if ti.static(self._implicit_friction):
                    # 4e. the rims' friction, with the wheel's response through its dashpots: an
                    # extra force and torque on the wheel, whose spoke part the body takes
                    k = load_rows(sp.contact, (pk, w), 7)
                    axis = matvec(Rb, rot_z(c, sn, load_rows(m.axle_axis, (pk, w), 3)))
                    Fx, Tx, Fy, Ty = self._braked_friction(d, pk, w, k, row(a, 21), h, dqw, mw, Rb, c, sn, axis, brake)
                    Fr, Tr = body_reaction(Fc + Fy, Tc + Ty, load_rows(s.x, (pk, w), 3), xb)
                    Fb += Fr
                    Tb += Tr
                    v2 = self._integrate_wheel(d, pk, w, dt, Fw + Fc + Fx, Tw + Tc + Tx, Rw, alive, row(a, 21))
                else:
                    Fr, Tr = body_reaction(Fc, Tc, load_rows(s.x, (pk, w), 3), xb)
                    Fb += Fr
                    Tb += Tr
                    v2 = self._integrate_wheel(d, pk, w, dt, Fw + Fc, Tw + Tc, Rw, alive, row(a, 21))
                ok = ok & (v2 < vmax2)
        return self.Push(F=Fb, T=Tb, deepest=deepest), ok

    @ti.func
    def _braked_friction(self, d: ti.template(), pk, w, k, fn_sum, h, dqw, mw, Rb, c, sn, axis, brake):
        """Stage 4e for wheel ``w`` after the coupled solve: the rims' friction (the wheel's
        extra force and torque, and the part the body takes back; solve_friction.py) with
        the brake. Where the brake holds the wheel (its axle torque ``row(k, 6)`` strictly
        inside +-limit) the friction's torque about the ``axis`` goes through it to the body,
        as long as the brake's total stays within its limit; where it does not, or the brake
        slips already (a partial brake on a rolling wheel), the wheel turns freely under the
        friction and the brake acts with its full torque, which the solve has already."""
        m, s, sp = d.m, d.s, d.sp
        limit = brake * m.max_brake_torque[pk] * m.wheel_braked[pk, w]
        brk = row(k, 6)
        held = (limit > 0.0) & (ti.abs(brk) < limit)
        n_sum, r_sum = vec3(row(k, 0), row(k, 1), row(k, 2)), vec3(row(k, 3), row(k, 4), row(k, 5))
        vw, ww = load_rows(s.v, (pk, w), 3), load_rows(s.omega, (pk, w), 3)
        Ainv, Iw, mu = load_rows(sp.A_inv, (pk, w), 36), load_rows(sp.I_w, (pk, w), 9), m.ground_friction[pk]
        Fx, Tx, Fy, Ty = held_wheel_friction(n_sum, r_sum, fn_sum, mu, h, vw, ww, dqw, Ainv, mw, Iw, Rb, c, sn,
                                             axis, held)
        if held.any():
            # the brake's total with the friction's axle torque (rc x f = Tx - Ty) on it
            total = brk - dot(axis, Tx - Ty)
            slips = held & (ti.abs(total) > limit)
            if slips.any():
                Fx2, Tx2, Fy2, Ty2 = held_wheel_friction(n_sum, r_sum, fn_sum, mu, h, vw, ww, dqw, Ainv, mw, Iw,
                                                         Rb, c, sn, axis, held & ~slips)
                # the slipping brake's full torque, opposing what it had to hold
                extra = axis * bc(ti.select(slips, ti.select(total > 0.0, limit, -limit) - brk, 0.0))
                Fx, Tx = select_rows(slips, Fx2, Fx), select_rows(slips, Tx2 + extra, Tx)
                Fy, Ty = select_rows(slips, Fy2, Fy), select_rows(slips, Ty2 + extra, Ty)
        return Fx, Tx, Fy, Ty
