"""The fused substep kernel: every pass of a step, for a pack of vehicles in SIMD lanes.

One thread per pack of L vehicles. Each thread loads the body's state into registers,
runs every substep with no host round trip and no per-point memory traffic (point
positions and velocities are temporaries computed from the group poses; the wheels' state
stays L1-resident in ``State``), records one frame every ``substeps`` steps into a record
buffer, and writes its state back at the end of the launch. One substep is the flat list
of passes in :meth:`StepKernel.advance`: commands and steering, rotate, springs, ground
contacts, drive and brake, integrate, divergence check.

:class:`StepKernel` is built from what it reads and writes, declared in its constructor:
the compile-time constants (:class:`KernelSpec`), the ground's generated functions, the
lanes, the Model, State and Control fields, the frame buffers (:class:`FrameBuffers`) and,
by scheme and ground, the coupled spokes' fields and the terrains' fields. The host side
(:class:`~taichi_vehicle.sim.simulator.Simulator`) owns one and launches it.
"""

from dataclasses import dataclass

import numpy as np
import taichi as ti

from ..model.build import BODY
from .lanes import (bc, cross, dot, fast_cos, fast_sin, load_rows, matTvec, matvec, row, select_rows,
                    store_rows, vec3, zero3)
from .passes.apply_brake import brake_torque, stopping_torque
from .passes.apply_drive import drive_torque, motor_torque
from .passes.apply_steering import turn_about_z, update_steer_angle, wheel_angle
from .passes.eval_controls import schedule_value
from .passes.eval_ground_contacts import contact_force
from .passes.eval_springs import spring_force
from .passes.integrate import angular_velocity, integrate_group
from .passes.sample_heightmap import sample_heightmap, tile_bound
from .passes.solve_friction import free_wheel_friction
from .coupled import CoupledWheels
from .passes.rotate_rigid_groups import orthonormalize, rotate_group

# per-frame record columns: body_com 3, body_vel 3, wheel_spin 4, body_R 9, body_omega 3,
# wheel_normal_force 4
RECORDS = {"body_com": 3, "body_vel": 3, "wheel_spin": 4, "body_R": 9, "body_omega": 3,
           "wheel_normal_force": 4}
RECORD_COLUMNS = sum(RECORDS.values())


@dataclass(frozen=True)
class KernelSpec:
    """The compile-time constants of the fused kernel (``ti.static``): what it is compiled for.

    n_rim: rim points per wheel; fast: polynomial sin/cos (float32 runs); split_rotation,
    implicit_spokes, implicit_friction: the scheme's traits (config/integrators.py);
    spread: loop iterations per pack (at least 16 blocks of 512, see ``advance``);
    branch_free: the ground contact computed in every lane and masked (cheap gradients,
    several lanes); heightmap: the ground calls heightmap(x, y); pure_heightmap: H is
    exactly z - heightmap(x, y)."""

    n_rim: int
    fast: bool
    split_rotation: bool
    implicit_spokes: bool
    implicit_friction: bool
    spread: int
    branch_free: bool
    heightmap: bool
    pure_heightmap: bool


@ti.data_oriented
class FrameBuffers:
    """The per-launch frame records, lane fields of ``(frames, n_packs, width)``: com (3),
    vel (3), spin (4), R (9), omega (3), fn (4), in the order and widths of ``RECORDS``."""

    def __init__(self, lanes, dtype, frames: int):
        F = (lambda w: ti.Vector.field(lanes.L, dtype, (frames, lanes.n_packs, w)))
        self.frames = int(frames)
        self.com, self.vel, self.spin, self.R, self.omega, self.fn = (F(w) for w in RECORDS.values())


@ti.data_oriented
class StepKernel(CoupledWheels):
    """The fused step and its helper kernels (lane form), over the fields it is given.

    ``spec``: :class:`KernelSpec`; ``ground``: the ground's generated module
    (``ground_prep``, ``ground_H``, ``ground_H_grad``); ``lanes``: the batch's
    :class:`~taichi_vehicle.sim.lanes.Lanes`; ``dtype``: ti.f32 or ti.f64; ``model``,
    ``state``, ``control``: the batch's fields; ``frames``: :class:`FrameBuffers`;
    ``spokes``: :class:`~taichi_vehicle.sim.spoke_fields.SpokeFields` (implicit spokes
    only); ``terrain``: :class:`~taichi_vehicle.sim.terrain_field.TerrainField` (heightmap
    grounds only)."""

    def __init__(self, spec: KernelSpec, ground, lanes, dtype, model, state, control, frames: FrameBuffers,
                 spokes=None, terrain=None):
        self.spec, self.lanes, self.dtype = spec, lanes, dtype
        self.model, self.state, self.control, self.spokes, self.terrain = model, state, control, spokes, terrain
        self.n_vehicles, self.n_rim, self.fast = lanes.n_vehicles, spec.n_rim, spec.fast
        self._split_rotation, self._implicit_spokes = spec.split_rotation, spec.implicit_spokes
        self._implicit_friction, self._spread = spec.implicit_friction, spec.spread
        self._branch_free, self._heightmap, self._pure_heightmap = spec.branch_free, spec.heightmap, spec.pure_heightmap
        self._ground_prep, self._ground_H, self._ground_H_grad = ground.ground_prep, ground.ground_H, ground.ground_H_grad
        self._rec_com, self._rec_vel, self._rec_spin = frames.com, frames.vel, frames.spin
        self._rec_R, self._rec_omega, self._rec_fn = frames.R, frames.omega, frames.fn

    # ------------------------------------------------------------------ kernels
    # Everything below is lane form (taichi_vehicle.sim.lanes): one thread steps a pack of
    # L vehicles; `pk` indexes packs; L-vectors, (3, L) 3-vectors, (9, L) matrices.
    @ti.func
    def _ground_force(self, pk, q, p, u, frictionless: ti.template()):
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
            # 3a. the terrain's height and gradient; when H is exactly z - heightmap(x, y),
            # read only in lanes below their terrain's top and their tile's height bound
            tf = self.terrain
            gi, gf = load_rows(tf.grid_i, (pk,), 6), load_rows(tf.grid_f, (pk,), 7)
            if ti.static(self._pure_heightmap):
                top = row(gf, 6)
                hm = top
                need = z < top
                if need.any():
                    # below the terrain's top: then below its tile's bound? (one load a lane)
                    bound = tile_bound(tf.tiles, ti.static(self.lanes.L), gi, gf, x, y, need)
                    hm = ti.min(bound, top)
                    need = need & (z < bound)
                    if need.any():
                        h_, hx_, hy_ = sample_heightmap(tf.nodes, ti.static(self.lanes.L), gi, gf, x, y, need)
                        hm, hmx, hmy = ti.select(need, h_, hm), hx_, hy_
            else:
                hm, hmx, hmy = sample_heightmap(tf.nodes, ti.static(self.lanes.L), gi, gf, x, y, x == x)
        H = self._ground_H(x, y, z, q, hm)
        f = zero3(H)
        fn = H * 0.0
        depth = H * 0.0
        inside = H < 0.0
        if ti.static(self._branch_free):
            f, fn, depth = self._contact(pk, q, x, y, z, u, inside, f, hm, hmx, hmy, frictionless)
        else:
            if inside.any():
                f, fn, depth = self._contact(pk, q, x, y, z, u, inside, f, hm, hmx, hmy, frictionless)
        return f, fn, depth

    @ti.func
    def _contact(self, pk, q, x, y, z, u, inside, f, hm, hmx, hmy, frictionless: ti.template()):
        m = self.model
        H, gx, gy, gz = self._ground_H_grad(x, y, z, q, hm, hmx, hmy)
        mu = m.ground_friction[pk]
        if ti.static(frictionless):
            mu = mu * 0.0
        fc, fn, depth = contact_force(u, H, gx, gy, gz, m.ground_stiffness[pk], mu,
                                      m.ground_damping[pk], m.ground_friction_reg[pk])
        return select_rows(inside, fc, f), ti.select(inside, fn, 0.0), ti.select(inside, depth, 0.0)

    @ti.func
    def _axle_geometry(self, pk, w, steer):
        """Body-frame offsets of wheel ``w``'s two axle points and its unit axle direction,
        turned about its kingpin by the wheel's steering angle (pass 1b)."""
        m = self.model
        fast = ti.static(self.fast)
        a0 = load_rows(m.axle_offset, (pk, 2 * w), 3)
        a1 = load_rows(m.axle_offset, (pk, 2 * w + 1), 3)
        ax = load_rows(m.axle_axis, (pk, w), 3)
        if (steer != 0.0).any():
            kp = load_rows(m.kingpin, (pk, w), 3)
            dw = wheel_angle(steer, row(kp, 1), m.wheelbase[pk], m.ackermann[pk], m.wheel_steered[pk, w])
            c, sn = ti.cos(dw), ti.sin(dw)
            if ti.static(fast):
                c, sn = fast_cos(dw), fast_sin(dw)
            turn = dw != 0.0
            a0 = select_rows(turn, turn_about_z(a0, kp, c, sn), a0)
            a1 = select_rows(turn, turn_about_z(a1, kp, c, sn), a1)
            ax = select_rows(turn, turn_about_z(ax, zero3(dw), c, sn), ax)
        return a0, a1, ax

    @ti.func
    def _step_wheel(self, pk, q, w, dt, xb, vb, wb, Rb, alive, steer, throttle, brake):
        """Passes 1-5 for wheel ``w`` of pack ``pk``; returns the force and torque (about
        the body's COM) that its spokes put on the body, the squared speed of its centre and
        the deepest penetration of its rim points. The wheel's state and its ground normal
        force are updated in place in ``State`` (in lanes still alive)."""
        Fw, Tw, Fs, Ts, deepest, fn_sum, Rw, _n, _r, _b = self._wheel_forces(pk, q, w, dt, xb, vb, wb, Rb, steer,
                                                                             throttle, brake)
        v2 = self._integrate_wheel(pk, w, dt, Fw, Tw, Rw, alive, fn_sum)
        return Fs, Ts, v2, deepest

    @ti.func
    def _wheel_forces(self, pk, q, w, dt, xb, vb, wb, Rb, steer, throttle, brake):
        """Passes 1-4 for wheel ``w``: its force and torque (world, about its centre), the
        force and torque its spokes and motor put on the body (about the body's COM), the
        deepest penetration of its rim points, its ground normal force and its rotated
        orientation (the first half of the rotation with run.integrator's split rotation);
        with implicit friction, the sums over its rim points in contact of fn n and fn r; the
        brake's part of the axle torque (within +-limit; strictly inside where the brake holds)."""
        m, s, c = self.model, self.state, self.control
        fast = ti.static(self.fast)
        I = (pk, w)
        # 1. rotate the wheel
        R0 = load_rows(s.R, I, 9)
        ww = load_rows(s.omega, I, 3)
        Rw = rotate_group(R0, ww, dt * ti.static(0.5 if self._split_rotation else 1.0), fast)
        xw, vw = load_rows(s.x, I, 3), load_rows(s.v, I, 3)
        # 1b. steering turns the axle points about the kingpin
        a0b, a1b, axb = self._axle_geometry(pk, w, steer)
        a0 = matvec(Rb, a0b)
        a1 = matvec(Rb, a1b)
        pa0, pa1 = xb + a0, xb + a1
        ua0, ua1 = vb + cross(wb, a0), vb + cross(wb, a1)
        S, D = m.spring_stiffness[pk], m.spring_damping[pk]
        zero = S * 0.0
        Fw = vec3(zero, zero, -m.gravity[pk] / m.inv_mass[pk, w])
        Tw = zero3(zero)
        Fa0 = zero3(zero)
        Fa1 = zero3(zero)
        fn_sum = zero
        deepest = zero
        n_sum, r_sum = zero3(zero), zero3(zero)
        # 2.+3. spokes and ground on every rim point; the point's state is a temporary
        # (implicit friction: the normal force only; the wheel's contact sums for 4c)
        for r in range(self.n_rim):
            rr = matvec(Rw, load_rows(m.rim_offset, (pk, w, r), 3))
            p = xw + rr
            u = vw + cross(ww, rr)
            f0 = spring_force(p, u, pa0, ua0, S, D, m.spring_rest[pk, w, r, 0])
            f1 = spring_force(p, u, pa1, ua1, S, D, m.spring_rest[pk, w, r, 1])
            fg, fn, depth = self._ground_force(pk, q, p, u, ti.static(self._implicit_friction))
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
        # 4. motor and brake torque about the axle, the reaction on the body; extra torque
        axis = matvec(Rb, axb)
        inv_Iw = load_rows(m.inv_inertia, I, 9)
        w_rel = dot(ww - wb, axis)
        tau = motor_torque(throttle, m.max_drive_torque[pk], m.wheel_driven[pk, w], w_rel,
                           m.max_wheel_speed[pk])
        tw, tb = drive_torque(c.wheel_torque[pk, w], c.drive_mode[pk], axis)
        limit = brake * m.max_brake_torque[pk] * m.wheel_braked[pk, w]
        brk = zero
        if ti.static(self._implicit_friction and not self._implicit_spokes):
            # 4c. the rims' friction, solved for the wheel given every other force of the step
            # (before the brake, which then holds the wheel against it)
            ff, tf = free_wheel_friction(n_sum, r_sum, fn_sum, m.ground_friction[pk], dt, vw,
                                         load_rows(s.L, I, 3), Fw, Tw + tw + axis * bc(tau),
                                         m.inv_mass[pk, w], Rw, inv_Iw, axis, limit > 0.0)
            Fw += ff
            Tw += tf
        if (limit > 0.0).any():
            aw = matTvec(Rw, axis)                    # the axle in the wheel's frame
            k_inv = dot(aw, matvec(inv_Iw, aw)) + dot(axb, matvec(load_rows(m.inv_inertia, (pk, BODY), 9), axb))
            dw_other = dot(axis, matvec(Rw, matvec(inv_Iw, matTvec(Rw, Tw)))) * dt
            brk = brake_torque(stopping_torque(w_rel, dw_other, 1.0 / k_inv, dt), tau, limit)
            tau += brk
        Tw += tw + axis * bc(tau)
        tb -= axis * bc(tau)
        Fs, Ts = Fa0 + Fa1, cross(a0, Fa0) + cross(a1, Fa1) + tb
        return Fw, Tw, Fs, Ts, deepest, fn_sum, Rw, n_sum, r_sum, brk

    @ti.func
    def _integrate_wheel(self, pk, w, dt, Fw, Tw, Rw, alive, fn_sum):
        """Pass 5 for wheel ``w`` under force ``Fw`` and torque ``Tw`` from its rotated
        orientation ``Rw`` (lanes of frozen vehicles keep their state); returns the squared
        speed of its centre."""
        m, s = self.model, self.state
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
            # 5b. the second half of the rotation, with the new angular velocity
            Rw = rotate_group(Rw, angular_velocity(Rw, inv_Iw, ln), 0.5 * dt, fast)
        store_rows(s.R, I, select_rows(alive, Rw, R0))
        store_rows(s.omega, I, select_rows(alive, angular_velocity(Rw, inv_Iw, ln), ww))
        s.wheel_normal_force[I] = ti.select(alive, fn_sum, s.wheel_normal_force[I])
        return dot(vn, vn)

    @ti.kernel
    def advance(self, n_frames: ti.i32, substeps: ti.i32, dt: float, step0: ti.i64, close_last: ti.i32):
        """``n_frames`` frames of ``substeps`` steps each, recorded into the record buffers;
        with ``close_last`` = 0 the last frame is left open (not recorded, orientations not
        re-orthonormalised), so a long frame can be split over several launches with the
        same results bit for bit. Steps are counted in 64 bits (``step0``: the steps done
        before); one launch runs fewer than 2^31 (Simulator._launch_frame splits)."""
        m, s = self.model, self.state
        fast = ti.static(self.fast)
        # Taichi's CPU backend hands a parallel range-for to its threads in blocks of 512
        # iterations (measured: 512 iterations run on one thread whatever loop_config says).
        # A pack is a lot of work, so with few packs the loop is spread out: iteration t
        # steps pack t // spread when t % spread == 0, making at least 16 blocks.
        spread = ti.static(self._spread)
        for t in range(self.lanes.n_packs * spread):
            if t % spread == 0:
                pk = t // spread
                # the body's state lives in registers for the whole launch; the wheels'
                # in State (one load and store per substep, L1-resident)
                I = (pk, BODY)
                xb, vb = load_rows(s.x, I, 3), load_rows(s.v, I, 3)
                Lb, wb, Rb = load_rows(s.L, I, 3), load_rows(s.omega, I, 3), load_rows(s.R, I, 9)
                vmax2 = m.max_speed[pk] * m.max_speed[pk]
                q = self._ground_prep(load_rows(m.ground_params, (pk,), self.model.n_params))
                alive = s.status[pk] == 0
                div_step = s.diverged_step[pk]
                pen = s.max_penetration[pk]
                steer = s.steer_angle[pk]
                K = ti.static(self.control.n_knots)
                zero = vmax2 * 0.0
                nan = zero + ti.math.nan
                step = step0
                for f in range(n_frames):
                    for k in range(substeps):
                        if alive.any():
                            # 0. the commands now, from the control schedules
                            tnow = zero + ti.cast(step, self.dtype) * dt
                            c = self.control
                            throttle = schedule_value(load_rows(c.schedule_t, (pk, 0), K), load_rows(c.schedule_v, (pk, 0), K), tnow)
                            brake = schedule_value(load_rows(c.schedule_t, (pk, 1), K), load_rows(c.schedule_v, (pk, 1), K), tnow)
                            command = schedule_value(load_rows(c.schedule_t, (pk, 2), K), load_rows(c.schedule_v, (pk, 2), K), tnow)
                            # 1b. the steering angle follows its command, rate-limited
                            steer = ti.select(alive, update_steer_angle(steer, command, m.max_steer_angle[pk],
                                                                        m.steer_rate[pk], dt), steer)
                            # 1. rotate the body (the wheels rotate in _step_wheel)
                            # (split rotation: the first half, with the old angular velocity)
                            Rb_new = rotate_group(Rb, wb, dt * ti.static(0.5 if self._split_rotation else 1.0), fast)
                            Fb = vec3(zero, zero, -m.gravity[pk] / m.inv_mass[pk, BODY])
                            Tb = zero3(zero)
                            # 3. ground on the body's own points (a flipped car lands on them)
                            deepest = zero
                            for w in range(4):
                                a0b, a1b, _ax = self._axle_geometry(pk, w, steer)
                                for side in ti.static(range(2)):
                                    a = matvec(Rb_new, a0b if ti.static(side == 0) else a1b)
                                    fa, _fn, depth = self._ground_force(pk, q, xb + a, vb + cross(wb, a), False)
                                    deepest = ti.max(deepest, depth)
                                    Fb += fa
                                    Tb += cross(a, fa)
                            # 1.-5. each wheel: rotate, spokes, ground, drive, integrate
                            ok = alive
                            if ti.static(self._implicit_spokes):
                                # 5a. the spoke dashpots implicit, wheels and body together
                                Fb, Tb, ok, deepest = self._coupled_wheels(pk, q, dt, xb, vb, wb, Rb_new, alive, steer,
                                                                           throttle, brake, Fb, Tb, ok, deepest, vmax2)
                            else:
                                for w in range(4):
                                    fw, tw, v2, dw = self._step_wheel(pk, q, w, dt, xb, vb, wb, Rb_new, alive,
                                                                      steer, throttle, brake)
                                    deepest = ti.max(deepest, dw)
                                    Fb += fw
                                    Tb += tw
                                    ok = ok & (v2 < vmax2)          # False for NaN
                            # 5. integrate the body
                            xn, vn, ln = integrate_group(xb, vb, Lb, Fb, Tb, m.inv_mass[pk, BODY], dt)
                            if ti.static(self._split_rotation):
                                # 5b. the second half of the rotation, with the new angular velocity
                                Rb_new = rotate_group(Rb_new, angular_velocity(Rb_new, load_rows(m.inv_inertia, I, 9), ln),
                                                      0.5 * dt, fast)
                            wn = angular_velocity(Rb_new, load_rows(m.inv_inertia, I, 9), ln)
                            xb, vb = select_rows(alive, xn, xb), select_rows(alive, vn, vb)
                            Lb, wb = select_rows(alive, ln, Lb), select_rows(alive, wn, wb)
                            Rb = select_rows(alive, Rb_new, Rb)
                            # divergence: a non-finite or runaway velocity freezes the vehicle
                            ok = ok & (dot(vn, vn) < vmax2)
                            div_step = ti.select(alive & ~ok, step + 1, div_step)
                            pen = ti.select(alive, ti.max(pen, deepest), pen)
                            alive = ok
                        step += 1
                    if f < n_frames - 1 or close_last != 0:
                        # end of frame: remove round-off drift of the orientations, record it
                        # (frozen vehicles keep their state exactly)
                        Rb = select_rows(alive, orthonormalize(Rb), Rb)
                        for w in range(4):
                            Rw = load_rows(s.R, (pk, w), 9)
                            store_rows(s.R, (pk, w), select_rows(alive, orthonormalize(Rw), Rw))
                        nan3 = vec3(nan, nan, nan)
                        store_rows(self._rec_com, (f, pk), select_rows(alive, xb, nan3))
                        store_rows(self._rec_vel, (f, pk), select_rows(alive, vb, nan3))
                        store_rows(self._rec_omega, (f, pk), select_rows(alive, wb, nan3))
                        store_rows(self._rec_R, (f, pk), select_rows(alive, Rb, Rb * ti.math.nan))
                        for w in range(4):
                            _a0, _a1, axb = self._axle_geometry(pk, w, steer)
                            axis = matvec(Rb, axb)
                            self._rec_spin[f, pk, w] = ti.select(alive, dot(load_rows(s.omega, (pk, w), 3), axis), nan)
                            self._rec_fn[f, pk, w] = ti.select(alive, s.wheel_normal_force[pk, w], nan)
                store_rows(s.x, I, xb)
                store_rows(s.v, I, vb)
                store_rows(s.L, I, Lb)
                store_rows(s.omega, I, wb)
                store_rows(s.R, I, Rb)
                s.status[pk] = ti.select(alive, 0, 1)
                s.diverged_step[pk] = div_step
                s.max_penetration[pk] = pen
                s.steer_angle[pk] = steer

    @ti.kernel
    def write_points(self):
        """State.X <- world positions of every point (for recording and rendering)."""
        m, s = self.model, self.state
        for pk, w, r in ti.ndrange(self.lanes.n_packs, 4, self.n_rim):
            X = load_rows(s.x, (pk, w), 3) + matvec(load_rows(s.R, (pk, w), 9),
                                                    load_rows(m.rim_offset, (pk, w, r), 3))
            store_rows(s.X, (pk, w * self.n_rim + r), X)
        for pk, w in ti.ndrange(self.lanes.n_packs, 4):
            a0, a1, _ax = self._axle_geometry(pk, w, s.steer_angle[pk])
            xb, Rb = load_rows(s.x, (pk, BODY), 3), load_rows(s.R, (pk, BODY), 9)
            store_rows(s.X, (pk, 4 * self.n_rim + 2 * w), xb + matvec(Rb, a0))
            store_rows(s.X, (pk, 4 * self.n_rim + 2 * w + 1), xb + matvec(Rb, a1))

    @ti.kernel
    def _copy_records(self, k: ti.i32, out: ti.types.ndarray()):
        """The first k frames of the record buffers into a (k, n_packs, RECORD_COLUMNS, L)
        array, columns in the order of ``RECORDS``."""
        bufs = ti.static((self._rec_com, self._rec_vel, self._rec_spin, self._rec_R,
                          self._rec_omega, self._rec_fn))
        widths = ti.static(tuple(RECORDS.values()))
        for f, pk in ti.ndrange(k, self.lanes.n_packs):
            for b in ti.static(range(len(bufs))):
                c0 = ti.static(sum(widths[:b]))
                for c in range(widths[b]):
                    for j in ti.static(range(self.lanes.L)):
                        out[f, pk, c0 + c, j] = bufs[b][f, pk, c][j]

    def copy_out(self, k: int) -> dict:
        """Records of the last launch's k frames, batch axis second: (k, B, ...)."""
        P, L = self.lanes.n_packs, self.lanes.L
        dt = np.float32 if self.dtype == ti.f32 else np.float64
        buf = np.empty((k, P, RECORD_COLUMNS, L), dtype=dt)
        self._copy_records(k, buf)
        out, c0 = {}, 0
        for name, width in RECORDS.items():
            out[name] = self.lanes.unpack(buf[:, :, c0:c0 + width], 1)
            c0 += width
        out["body_R"] = out["body_R"].reshape(k, self.n_vehicles, 3, 3)
        return out

