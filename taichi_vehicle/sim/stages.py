"""The stages of the fused substep (lane form), a part of
:class:`~taichi_vehicle.sim.kernel.StepKernel`: each a ``ti.func`` taking the kernel's data
bundle ``d`` (:class:`~taichi_vehicle.sim.kernel.Data`) and what it uses, returning what it
makes as one of the kernel's named structs (``Commands``, ``Axle``, ``Push``,
``WheelForces``, ``Group``). :meth:`StepKernel.advance` calls them in order; the implicit
spokes' stage 4 is :mod:`taichi_vehicle.sim.coupled`.
"""

import taichi as ti

from .lanes import (bc, cross, dot, fast_cos, fast_sin, load_rows, matTvec, matvec, row, select_rows,
                    store_rows, vec3, zero3)
from .passes.apply_brake import brake_torque, stopping_torque
from .passes.apply_drive import drive_torque, motor_torque
from .passes.apply_steering import turn_about, turn_about_z, wheel_angle
from .passes.eval_controls import schedule_value
from .passes.eval_ground_contacts import contact_force
from .passes.eval_springs import spring_force
from .passes.integrate import angular_velocity, integrate_group
from .passes.rotate_rigid_groups import rotate_group
from .passes.sample_heightmap import sample_heightmap, tile_bound
from .passes.solve_friction import free_wheel_friction


@ti.data_oriented
class Stages:
    # Everything below is lane form (taichi_vehicle.sim.lanes): one thread steps a pack of
    # L vehicles; `pk` indexes packs; L-vectors, (3, L) 3-vectors, (9, L) matrices.
    @ti.func
    def _ground_force(self, d: ti.template(), pk, q, p, u, frictionless: ti.template()):
        """Ground force on points ``p`` moving with ``u``, its normal part's magnitude and the
        penetration depth (all zero in lanes above the ground); ``q`` holds the ground's
        parameter-only subexpressions of the pack.

        Where the gradient is cheap (no transcendental function in it: plane, slope,
        parabola, cone) and there are several lanes, the contact force is computed in every
        lane and masked, with no branch: the branch mispredicts often enough to cost more
        (plane: 2.1 against 2.9 M vehicle-steps/s). Otherwise it is computed only when some
        lane is in contact. ``frictionless``: the normal force only (the friction solved
        per wheel by run.integrator's implicit friction)."""
        x, y, z = row(p, 0), row(p, 1), row(p, 2)
        hm, hmx, hmy = x * 0.0, x * 0.0, x * 0.0
        if ti.static(self._heightmap):
            # the terrain's height and gradient; when H is exactly z - heightmap(x, y),
            # read only in lanes below their terrain's top and their tile's height bound
            tf = d.tf
            gi, gf = load_rows(tf.grid_i, (pk,), 6), load_rows(tf.grid_f, (pk,), 7)
            if ti.static(self._pure_heightmap):
                top = row(gf, 6)
                hm = top
                need = z < top
                if need.any():
                    # below the terrain's top: then below its tile's bound? (one load a lane)
                    bound = tile_bound(tf.tiles, ti.static(self.L), gi, gf, x, y, need)
                    hm = ti.min(bound, top)
                    need = need & (z < bound)
                    if need.any():
                        h_, hx_, hy_ = sample_heightmap(tf.nodes, ti.static(self.L), gi, gf, x, y, need)
                        hm, hmx, hmy = ti.select(need, h_, hm), hx_, hy_
            else:
                hm, hmx, hmy = sample_heightmap(tf.nodes, ti.static(self.L), gi, gf, x, y, x == x)
        H = self._ground_H(x, y, z, q, hm)
        f = zero3(H)
        fn = H * 0.0
        depth = H * 0.0
        inside = H < 0.0
        if ti.static(self._branch_free):
            f, fn, depth = self._contact(d, pk, q, x, y, z, u, inside, f, hm, hmx, hmy, frictionless)
        else:
            if inside.any():
                f, fn, depth = self._contact(d, pk, q, x, y, z, u, inside, f, hm, hmx, hmy, frictionless)
        return f, fn, depth

    @ti.func
    def _contact(self, d: ti.template(), pk, q, x, y, z, u, inside, f, hm, hmx, hmy, frictionless: ti.template()):
        m = d.m
        H, gx, gy, gz = self._ground_H_grad(x, y, z, q, hm, hmx, hmy)
        mu = m.ground_friction[pk]
        if ti.static(frictionless):
            mu = mu * 0.0
        fc, fn, depth = contact_force(u, H, gx, gy, gz, m.ground_stiffness[pk], mu,
                                      m.ground_damping[pk], m.ground_friction_reg[pk])
        return select_rows(inside, fc, f), ti.select(inside, fn, 0.0), ti.select(inside, depth, 0.0)

    @ti.func
    def _axle_geometry(self, d: ti.template(), pk, w, steer):
        """The :class:`Axle` of wheel ``w``: the body-frame offsets of its two axle points
        and its unit axle direction, turned about its kingpin by its steering angle."""
        m = d.m
        fast = ti.static(self.fast)
        a0 = load_rows(m.axle_offset, (pk, 2 * w), 3)
        a1 = load_rows(m.axle_offset, (pk, 2 * w + 1), 3)
        ax = load_rows(m.axle_axis, (pk, w), 3)
        if (steer != 0.0).any():
            kp = load_rows(m.kingpin, (pk, w), 3)
            dw = wheel_angle(steer, m.wheel_lateral[pk, w], m.wheelbase[pk], m.ackermann[pk], m.wheel_steered[pk, w])
            c, sn = ti.cos(dw), ti.sin(dw)
            if ti.static(fast):
                c, sn = fast_cos(dw), fast_sin(dw)
            turn = dw != 0.0
            if ti.static(self.spec.tilted_steering):
                # about the wheel's own steering axis through its centre (kingpin, caster angles)
                k = load_rows(m.steer_axis, (pk, w), 3)
                a0 = select_rows(turn, kp + turn_about(a0 - kp, k, c, sn), a0)
                a1 = select_rows(turn, kp + turn_about(a1 - kp, k, c, sn), a1)
                ax = select_rows(turn, turn_about(ax, k, c, sn), ax)
            else:
                a0 = select_rows(turn, turn_about_z(a0, kp, c, sn), a0)
                a1 = select_rows(turn, turn_about_z(a1, kp, c, sn), a1)
                ax = select_rows(turn, turn_about_z(ax, zero3(dw), c, sn), ax)
        return self.Axle(a0=a0, a1=a1, axis=ax)

    @ti.func
    def _wheel_forces(self, d: ti.template(), pk, q, w, dt, xb, vb, wb, Rb, steer, throttle, brake, G):
        """Stage 4 for wheel ``w`` up to its integration: its :class:`WheelForces`; ``xb``,
        ``vb``, ``wb``, ``Rb`` the state of the body it hangs on, group ``G``."""
        m, s, c = d.m, d.s, d.c
        fast = ti.static(self.fast)
        I = (pk, w)
        # 4a. rotate the wheel
        R0 = load_rows(s.R, I, 9)
        ww = load_rows(s.omega, I, 3)
        Rw = rotate_group(R0, ww, dt * ti.static(0.5 if self._split_rotation else 1.0), fast)
        xw, vw = load_rows(s.x, I, 3), load_rows(s.v, I, 3)
        # 4b. steering turns the axle points about the kingpin
        geo = self._axle_geometry(d, pk, w, steer)
        a0b, a1b, axb = geo.a0, geo.a1, geo.axis
        a0 = matvec(Rb, a0b)
        a1 = matvec(Rb, a1b)
        pa0, pa1 = xb + a0, xb + a1
        ua0, ua1 = vb + cross(wb, a0), vb + cross(wb, a1)
        S, D = m.spring_stiffness[pk, w], m.spring_damping[pk, w]
        zero = S * 0.0
        Fw = vec3(zero, zero, -m.gravity[pk] / m.inv_mass[pk, w])
        Tw = zero3(zero)
        Fa0 = zero3(zero)
        Fa1 = zero3(zero)
        fn_sum = zero
        deepest = zero
        n_sum, r_sum = zero3(zero), zero3(zero)
        # 4c. spokes and ground on every rim point; the point's state is a temporary
        # (implicit friction: the normal force only; the wheel's contact sums for 4e)
        for r in range(self.n_rim):
            rr = matvec(Rw, load_rows(m.rim_offset, (pk, w, r), 3))
            p = xw + rr
            u = vw + cross(ww, rr)
            f0 = spring_force(p, u, pa0, ua0, S, D, m.spring_rest[pk, w, r, 0])
            f1 = spring_force(p, u, pa1, ua1, S, D, m.spring_rest[pk, w, r, 1])
            fg, fn, depth = self._ground_force(d, pk, q, p, u, ti.static(self._implicit_friction))
            fp = f0 + f1 + fg
            fn_sum += fn
            if ti.static(self._implicit_friction):
                n_sum += fg
                r_sum += rr * bc(fn)
            deepest = ti.max(deepest, depth)
            Fw += fp
            Tw += cross(rr, fp)
            Fa0 -= f0
            Fa1 -= f1
        # 4d. motor and brake torque about the axle, the reaction on the body; extra torque
        axis = matvec(Rb, axb)
        inv_Iw = load_rows(m.inv_inertia, I, 9)
        w_rel = dot(ww - wb, axis)
        tau = motor_torque(throttle, m.max_drive_torque[pk], m.wheel_driven[pk, w], w_rel,
                           m.max_wheel_speed[pk])
        tw, tb = drive_torque(c.wheel_torque[pk, w], c.drive_mode[pk], axis)
        limit = brake * m.max_brake_torque[pk] * m.wheel_braked[pk, w]
        brk = zero
        if ti.static(self._implicit_friction and not self._implicit_spokes):
            # 4e. the rims' friction, solved for the wheel given every other force of the step
            # (before the brake, which then holds the wheel against it)
            ff, tf = free_wheel_friction(n_sum, r_sum, fn_sum, m.ground_friction[pk], dt, vw,
                                         load_rows(s.L, I, 3), Fw, Tw + tw + axis * bc(tau),
                                         m.inv_mass[pk, w], Rw, inv_Iw, axis, limit > 0.0)
            Fw += ff
            Tw += tf
        if (limit > 0.0).any():
            aw = matTvec(Rw, axis)                    # the axle in the wheel's frame
            k_inv = dot(aw, matvec(inv_Iw, aw)) + dot(axb, matvec(load_rows(m.inv_inertia, (pk, G), 9), axb))
            dw_other = dot(axis, matvec(Rw, matvec(inv_Iw, matTvec(Rw, Tw)))) * dt
            brk = brake_torque(stopping_torque(w_rel, dw_other, 1.0 / k_inv, dt), tau, limit)
            tau += brk
        Tw += tw + axis * bc(tau)
        tb -= axis * bc(tau)
        return self.WheelForces(F=Fw, T=Tw, Fs=Fa0 + Fa1, Ts=cross(a0, Fa0) + cross(a1, Fa1) + tb, deepest=deepest,
                                fn=fn_sum, R=Rw, n_sum=n_sum, r_sum=r_sum, brake=brk)

    @ti.func
    def _integrate_wheel(self, d: ti.template(), pk, w, dt, Fw, Tw, Rw, alive, fn_sum):
        """Pass 5 for wheel ``w`` under force ``Fw`` and torque ``Tw`` from its rotated
        orientation ``Rw`` (lanes of frozen vehicles keep their state); returns the squared
        speed of its centre."""
        m, s = d.m, d.s
        fast = ti.static(self.fast)
        I = (pk, w)
        R0 = load_rows(s.R, I, 9)
        ww = load_rows(s.omega, I, 3)
        xw, vw = load_rows(s.x, I, 3), load_rows(s.v, I, 3)
        inv_Iw = load_rows(m.inv_inertia, I, 9)
        xn, vn, ln = integrate_group(xw, vw, load_rows(s.L, I, 3), Fw, Tw, m.inv_mass[pk, w], dt)
        store_rows(s.x, I, select_rows(alive, xn, xw))
        store_rows(s.v, I, select_rows(alive, vn, vw))
        store_rows(s.L, I, select_rows(alive, ln, load_rows(s.L, I, 3)))
        if ti.static(self._split_rotation):
            # 4f. (split rotation) the second half of the rotation, with the new angular velocity
            Rw = rotate_group(Rw, angular_velocity(Rw, inv_Iw, ln), 0.5 * dt, fast)
        store_rows(s.R, I, select_rows(alive, Rw, R0))
        store_rows(s.omega, I, select_rows(alive, angular_velocity(Rw, inv_Iw, ln), ww))
        s.wheel_normal_force[I] = ti.select(alive, fn_sum, s.wheel_normal_force[I])
        return dot(vn, vn)

    # ------------------------------------------------------------------ stages of a substep
    @ti.func
    def _commands(self, d: ti.template(), pk, tnow):
        """Stage 0: throttle, brake and steering command at time ``tnow`` from the control
        schedules (:class:`Commands`)."""
        c = d.c
        K = ti.static(self.n_knots)
        return self.Commands(
            throttle=schedule_value(load_rows(c.schedule_t, (pk, 0), K), load_rows(c.schedule_v, (pk, 0), K), tnow),
            brake=schedule_value(load_rows(c.schedule_t, (pk, 1), K), load_rows(c.schedule_v, (pk, 1), K), tnow),
            steer=schedule_value(load_rows(c.schedule_t, (pk, 2), K), load_rows(c.schedule_v, (pk, 2), K), tnow))

    @ti.func
    def _body_contacts(self, d: ti.template(), pk, q, xb, vb, wb, Rb, steer, zero):
        """Stage 3: gravity on the body and the ground on its own points (the axle points,
        turned with the steering, and its extra contact points) at orientation ``Rb``: the :class:`Push` on the body
        (``zero``: zeros in the lanes' type)."""
        m = d.m
        Fb = vec3(zero, zero, -m.gravity[pk] / m.inv_mass[pk, self.body])
        Tb = zero3(zero)
        deepest = zero
        for w in range(self.n_wheels):
            ax = self._axle_geometry(d, pk, w, steer)
            for side in ti.static(range(2)):
                a = matvec(Rb, ax.a0 if ti.static(side == 0) else ax.a1)
                fa, _fn, depth = self._ground_force(d, pk, q, xb + a, vb + cross(wb, a), False)
                deepest = ti.max(deepest, depth)
                Fb += fa
                Tb += cross(a, fa)
        if ti.static(self.spec.n_contacts > 0):
            # the body's own contact points (a vehicle file's [body] contacts: a roof, a bumper)
            for c in range(self.spec.n_contacts):
                a = matvec(Rb, load_rows(m.contact_offset, (pk, c), 3))
                fa, _fn, depth = self._ground_force(d, pk, q, xb + a, vb + cross(wb, a), False)
                deepest = ti.max(deepest, depth)
                Fb += fa
                Tb += cross(a, fa)
        return self.Push(F=Fb, T=Tb, deepest=deepest)

    @ti.func
    def _explicit_wheels(self, d: ti.template(), pk, q, dt, xb, vb, wb, Rb, alive, steer, throttle, brake,
                         push, ok, vmax2):
        """Stage 4 with explicit spokes: each wheel's forces (:meth:`_wheel_forces`), then its
        integration; the push on the body with its spokes' and motor's part added, and
        ``ok`` false in lanes whose wheel ran away (or is NaN)."""
        Fb, Tb, deepest = push.F, push.T, push.deepest
        for w in range(self.n_wheels):
            wf = self._wheel_forces(d, pk, q, w, dt, xb, vb, wb, Rb, steer, throttle, brake, ti.static(self.body))
            v2 = self._integrate_wheel(d, pk, w, dt, wf.F, wf.T, wf.R, alive, wf.fn)
            deepest = ti.max(deepest, wf.deepest)
            Fb += wf.Fs
            Tb += wf.Ts
            ok = ok & (v2 < vmax2)          # False for NaN
        return self.Push(F=Fb, T=Tb, deepest=deepest), ok

    @ti.func
    def _integrate_body(self, d: ti.template(), pk, dt, xb, vb, Lb, Rb, push, G):
        """Stage 5: the new :class:`Group` state of body group ``G`` under the push, from
        orientation ``Rb`` (rotated by stage 2; split rotation: the second half, with the new
        angular velocity)."""
        m = d.m
        inv_I = load_rows(m.inv_inertia, (pk, G), 9)
        xn, vn, ln = integrate_group(xb, vb, Lb, push.F, push.T, m.inv_mass[pk, G], dt)
        Rn = Rb
        if ti.static(self._split_rotation):
            Rn = rotate_group(Rb, angular_velocity(Rb, inv_I, ln), 0.5 * dt, ti.static(self.fast))
        return self.Group(x=xn, v=vn, L=ln, omega=angular_velocity(Rn, inv_I, ln), R=Rn)

