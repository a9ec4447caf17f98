"""The Simulator: B vehicles advanced by one fused kernel, many substeps per launch.

One thread per vehicle. Each thread loads its five rigid groups (4 wheels, body)
into registers, runs every substep with no host round trip and no per-point
memory traffic (point positions and velocities are temporaries computed from
the group poses), records one frame every ``substeps`` steps into a record
buffer, and writes its state back at the end of the launch.
"""


import os
import time

import numpy as np
import taichi as ti

from .builder import BODY, Batch, build_batch
from .fields import Control, Lanes, Model, State
from .ground import ground_module
from .lanes import (bc, cross, dot, fast_cos, fast_sin, load_rows, matTvec, matvec, row, select_rows,
                    store_rows, vec3, zero3)
from .passes.apply_brake import brake_torque, stopping_torque
from .passes.apply_drive import drive_torque, motor_torque
from .passes.apply_steering import turn_about_z, update_steer_angle, wheel_angle
from .passes.eval_controls import schedule_value
from .passes.eval_ground_contacts import contact_force
from .passes.eval_springs import spring_force
from .passes.integrate import angular_velocity, integrate_group
from .passes.rotate_rigid_groups import orthonormalize, rotate_group
from .memory import check_batch_memory
from .record import Records
from .scene import Scene, SceneError

_RECORD_BYTES = 64 * 2**20   # bound of the per-launch frame buffer
# per-frame record columns: body_com 3, body_vel 3, wheel_spin 4, body_R 9, body_omega 3,
# wheel_normal_force 4
RECORDS = {"body_com": 3, "body_vel": 3, "wheel_spin": 4, "body_R": 9, "body_omega": 3,
           "wheel_normal_force": 4}
RECORD_COLUMNS = sum(RECORDS.values())
# Mesa's lavapipe (software Vulkan) ends every loop of a shader invocation, silently, once
# all its loops together have come round 65535 times (gallivm's LP_MAX_TGSI_LOOP_ITERATIONS,
# a loop of n iterations counting n + 1): a longer launch stops stepping and recording
# mid-run. On Vulkan, launches are kept under that count (with a margin).
_VULKAN_LOOP_BUDGET = 65535 - 64


def default_lanes(n_vehicles: int, fp, threads: int | None = None) -> int:
    """The widest lane width (a power of two, at most 8 in float32 and 2 in float64) that
    still gives each CPU thread a pack of vehicles; 1 for a single vehicle. The widest
    widths are what paid on the 2-core development machine at B = 4,096
    (``tools/lane_study.py``, docs/PERFORMANCE.md: float32 3.98 M vehicle-steps/s with 8
    lanes against 2.30 M with 4; float64 0.82 M with 2 lanes and 0.85 M with 4, equal
    within the noise, and 2 compile in half the time)."""
    if ti.lang.impl.current_cfg().arch not in (ti.x64, ti.arm64):
        return 1                     # GPU threads are SIMT already
    widest = 8 if fp == ti.f32 else 2
    threads = threads or max(1, os.cpu_count() or 1)
    L = 1
    while L < widest and 2 * L * threads <= n_vehicles:
        L *= 2
    return L


def current_fp():
    """The default float type Taichi was initialised with."""
    return ti.lang.impl.get_runtime().default_fp


@ti.data_oriented
class Simulator:
    """B vehicles of one scene, each with its own parameters.

    ``per_vehicle`` maps any per-vehicle scene key (``Scene.per_vehicle_keys()``,
    e.g. ``"ground.params.A"``, ``"vehicle.body_mass"``) to an array of B values.
    Precision follows ``ti.init(default_fp=...)``; the scene's ``run.precision``
    must agree (see :func:`taichi_vehicle.init`). ``lanes`` vehicles share one thread
    in SIMD lanes (default: :func:`default_lanes`, from B and the precision; see
    docs/PERFORMANCE.md). Results do not depend on the lane width nor on the batch:
    vehicle i of any batch is bit for bit the same vehicle run alone (Taichi runs
    without fast-math, see :func:`taichi_vehicle.init`).
    """

    def __init__(self, scene: Scene, n_vehicles: int | None = None, per_vehicle: dict | None = None,
                 check_precision: bool = True, lanes: int | None = None):
        self.scene = scene
        fp = current_fp()
        want = ti.f32 if scene["run.precision"] == "f32" else ti.f64
        if check_precision and fp != want:
            raise SceneError(
                f"{scene.source}: run.precision = {scene['run.precision']!r} but Taichi was "
                f"initialised with default_fp={fp}; call taichi_vehicle.init(fp="
                f"{32 if want == ti.f32 else 64}) or pass --fp")
        self.dtype = fp
        B = int(n_vehicles if n_vehicles is not None else scene["run.vehicles"])
        check_batch_memory(B, scene["vehicle.rim_points"], f"{scene.source}: ")
        self.batch: Batch = build_batch(scene, n_vehicles, per_vehicle)
        self._per_vehicle = dict(per_vehicle or {})
        self.n_vehicles = self.batch.n_vehicles
        self.n_rim = self.batch.n_rim
        self.fast = fp == ti.f32       # polynomial sin/cos (~1e-7) in float32 runs
        self.lanes = Lanes(self.n_vehicles, lanes or default_lanes(self.n_vehicles, fp))
        # at least 16 blocks of 512 loop iterations (see _advance)
        self._spread = int(min(512, max(1, -(-16 * 512 // self.lanes.n_packs))))
        self.model = Model(self.batch, fp, self.lanes)
        self.state = State(self.batch, fp, self.lanes)
        self.control = Control(self.batch, fp, self.lanes)
        g = ground_module(scene.ground_expr, fast_trig=self.fast)
        self._ground_prep, self._ground_H, self._ground_H_grad = g.ground_prep, g.ground_H, g.ground_H_grad
        # (one vehicle per thread predicts the branch well: there it is faster, 0.10 against
        # 0.13 s for the plain-ground scene)
        self._branch_free = g.CHEAP_GRADIENT and self.lanes.L > 1
        self.dt = float(scene["run.dt"])
        self.steps_per_frame = scene.steps_per_frame
        self.step_count = 0
        bytes_per_frame = self.lanes.n_packs * self.lanes.L * RECORD_COLUMNS * np.dtype(np.float64).itemsize
        self.max_chunk = int(max(1, min(4096, _RECORD_BYTES // bytes_per_frame)))
        C = self.max_chunk
        self._rec_com = ti.Vector.field(self.lanes.L, fp, (C, self.lanes.n_packs, 3))
        self._rec_vel = ti.Vector.field(self.lanes.L, fp, (C, self.lanes.n_packs, 3))
        self._rec_spin = ti.Vector.field(self.lanes.L, fp, (C, self.lanes.n_packs, 4))
        self._rec_R = ti.Vector.field(self.lanes.L, fp, (C, self.lanes.n_packs, 9))
        self._rec_omega = ti.Vector.field(self.lanes.L, fp, (C, self.lanes.n_packs, 3))
        self._rec_fn = ti.Vector.field(self.lanes.L, fp, (C, self.lanes.n_packs, 4))
        self._rate = None          # measured vehicle-steps per second of the last launches
        # loop iterations of _advance per substep and per frame (exit tests included, no
        # loop unrolled), for the Vulkan launch limit; None: no limit
        self._step_loops = 1 + 5 + 5 + 4 * (self.n_rim + 1) + 4
        self._frame_loops = 12
        vulkan = ti.lang.impl.current_cfg().arch == ti.vulkan
        self._max_steps = ((_VULKAN_LOOP_BUDGET - self._frame_loops) // self._step_loops
                           if vulkan else None)
        self.launch_seconds = 0.25  # target wall time of one launch (Ctrl-C acts between launches)

    # ------------------------------------------------------------------ kernels
    # Everything below is lane form (taichi_vehicle.lanes): one thread steps a pack of
    # L vehicles; `pk` indexes packs; L-vectors, (3, L) 3-vectors, (9, L) matrices.
    @ti.func
    def _ground_force(self, pk, q, p, u):
        """Ground force on points ``p`` moving with ``u``, its normal part's magnitude and the
        penetration depth (all zero in lanes above the ground); ``q`` holds the ground's
        parameter-only subexpressions of the pack.

        Where the gradient is cheap (no transcendental function in it: plane, slope,
        parabola, cone) and there are several lanes, the contact force is computed in every
        lane and masked, with no branch: the branch mispredicts often enough to cost more
        (plane: 2.1 against 2.9 M vehicle-steps/s). Otherwise it is computed only when some
        lane is in contact."""
        m = self.model
        x, y, z = row(p, 0), row(p, 1), row(p, 2)
        H = self._ground_H(x, y, z, q)
        f = zero3(H)
        fn = H * 0.0
        depth = H * 0.0
        inside = H < 0.0
        if ti.static(self._branch_free):
            f, fn, depth = self._contact(pk, q, x, y, z, u, inside, f)
        else:
            if inside.any():
                f, fn, depth = self._contact(pk, q, x, y, z, u, inside, f)
        return f, fn, depth

    @ti.func
    def _contact(self, pk, q, x, y, z, u, inside, f):
        m = self.model
        H, gx, gy, gz = self._ground_H_grad(x, y, z, q)
        fc, fn, depth = contact_force(u, H, gx, gy, gz, m.ground_stiffness[pk], m.ground_friction[pk],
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
        m, s, c = self.model, self.state, self.control
        fast = ti.static(self.fast)
        I = (pk, w)
        # 1. rotate the wheel
        R0 = load_rows(s.R, I, 9)
        ww = load_rows(s.omega, I, 3)
        Rw = rotate_group(R0, ww, dt, fast)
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
        # 2.+3. spokes and ground on every rim point; the point's state is a temporary
        for r in range(self.n_rim):
            rr = matvec(Rw, load_rows(m.rim_offset, (pk, w, r), 3))
            p = xw + rr
            u = vw + cross(ww, rr)
            f0 = spring_force(p, u, pa0, ua0, S, D, m.spring_rest[pk, w, r, 0])
            f1 = spring_force(p, u, pa1, ua1, S, D, m.spring_rest[pk, w, r, 1])
            fg, fn, depth = self._ground_force(pk, q, p, u)
            fp = f0 + f1 + fg
            fn_sum += fn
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
        limit = brake * m.max_brake_torque[pk] * m.wheel_braked[pk, w]
        if (limit > 0.0).any():
            aw = matTvec(Rw, axis)                    # the axle in the wheel's frame
            k_inv = dot(aw, matvec(inv_Iw, aw)) + dot(axb, matvec(load_rows(m.inv_inertia, (pk, BODY), 9), axb))
            dw_other = dot(axis, matvec(Rw, matvec(inv_Iw, matTvec(Rw, Tw)))) * dt
            tau += brake_torque(stopping_torque(w_rel, dw_other, 1.0 / k_inv, dt), tau, limit)
        tw, tb = drive_torque(c.wheel_torque[pk, w], c.drive_mode[pk], axis)
        Tw += tw + axis * bc(tau)
        tb -= axis * bc(tau)
        # 5. integrate the wheel (lanes of frozen vehicles keep their state)
        xn, vn, ln = integrate_group(xw, vw, load_rows(s.L, I, 3), Fw, Tw, m.inv_mass[pk, w], dt)
        store_rows(s.x, I, select_rows(alive, xn, xw))
        store_rows(s.v, I, select_rows(alive, vn, vw))
        store_rows(s.L, I, select_rows(alive, ln, load_rows(s.L, I, 3)))
        store_rows(s.R, I, select_rows(alive, Rw, R0))
        store_rows(s.omega, I, select_rows(alive, angular_velocity(Rw, inv_Iw, ln), ww))
        s.wheel_normal_force[I] = ti.select(alive, fn_sum, s.wheel_normal_force[I])
        return Fa0 + Fa1, cross(a0, Fa0) + cross(a1, Fa1) + tb, dot(vn, vn), deepest

    @ti.kernel
    def _advance(self, n_frames: ti.i32, substeps: ti.i32, dt: float, step0: ti.i32, close_last: ti.i32):
        """``n_frames`` frames of ``substeps`` steps each, recorded into the record buffers;
        with ``close_last`` = 0 the last frame is left open (not recorded, orientations not
        re-orthonormalised), so a long frame can be split over several launches with the
        same results bit for bit."""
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
                            tnow = zero + step * dt
                            c = self.control
                            throttle = schedule_value(load_rows(c.schedule_t, (pk, 0), K), load_rows(c.schedule_v, (pk, 0), K), tnow)
                            brake = schedule_value(load_rows(c.schedule_t, (pk, 1), K), load_rows(c.schedule_v, (pk, 1), K), tnow)
                            command = schedule_value(load_rows(c.schedule_t, (pk, 2), K), load_rows(c.schedule_v, (pk, 2), K), tnow)
                            # 1b. the steering angle follows its command, rate-limited
                            steer = ti.select(alive, update_steer_angle(steer, command, m.max_steer_angle[pk],
                                                                        m.steer_rate[pk], dt), steer)
                            # 1. rotate the body (the wheels rotate in _step_wheel)
                            Rb_new = rotate_group(Rb, wb, dt, fast)
                            Fb = vec3(zero, zero, -m.gravity[pk] / m.inv_mass[pk, BODY])
                            Tb = zero3(zero)
                            # 3. ground on the body's own points (a flipped car lands on them)
                            deepest = zero
                            for w in range(4):
                                a0b, a1b, _ax = self._axle_geometry(pk, w, steer)
                                for side in ti.static(range(2)):
                                    a = matvec(Rb_new, a0b if ti.static(side == 0) else a1b)
                                    fa, _fn, depth = self._ground_force(pk, q, xb + a, vb + cross(wb, a))
                                    deepest = ti.max(deepest, depth)
                                    Fb += fa
                                    Tb += cross(a, fa)
                            # 1.-5. each wheel: rotate, spokes, ground, drive, integrate
                            ok = alive
                            for w in range(4):
                                fw, tw, v2, dw = self._step_wheel(pk, q, w, dt, xb, vb, wb, Rb_new, alive,
                                                                  steer, throttle, brake)
                                deepest = ti.max(deepest, dw)
                                Fb += fw
                                Tb += tw
                                ok = ok & (v2 < vmax2)          # False for NaN
                            # 5. integrate the body
                            xn, vn, ln = integrate_group(xb, vb, Lb, Fb, Tb, m.inv_mass[pk, BODY], dt)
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
                        Rb = orthonormalize(Rb)
                        for w in range(4):
                            store_rows(s.R, (pk, w), orthonormalize(load_rows(s.R, (pk, w), 9)))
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
    def _write_points(self):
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

    def _copy_out(self, k: int) -> dict:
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

    # ------------------------------------------------------------------ host API
    def compile(self) -> None:
        """Compile the kernels now (a launch that advances nothing)."""
        self._advance(0, 1, self.dt, self.step_count, 1)
        self._write_points()
        self._copy_out(1)                     # compiles the copy-out kernels too
        self.state.X.to_numpy()

    @property
    def time(self) -> float:
        return self.step_count * self.dt

    def _launch(self, n_frames: int, substeps: int, close_last: bool = True) -> None:
        t = time.perf_counter()
        self._advance(n_frames, substeps, self.dt, self.step_count, int(close_last))
        ti.sync()
        elapsed = time.perf_counter() - t
        self.step_count += n_frames * substeps
        if elapsed > 1e-3:
            self._rate = n_frames * substeps * self.n_vehicles / elapsed

    def frames_per_launch(self, substeps: int | None = None) -> int:
        """Frames that fit in one launch of about ``launch_seconds`` wall time, from the
        rate measured so far (1 before any launch); at most ``max_chunk`` (and on Vulkan
        within its loop limit)."""
        substeps = self.steps_per_frame if substeps is None else int(substeps)
        k = self.max_chunk
        if self._rate is None:
            k = 1
        else:
            k = min(k, int(self._rate * self.launch_seconds / self.n_vehicles) // substeps)
        if self._max_steps is not None:
            k = min(k, _VULKAN_LOOP_BUDGET // (self._frame_loops + substeps * self._step_loops))
        return int(max(1, k))

    def _piece_steps(self, time_bound: bool = True) -> int | None:
        """The most steps one launch should run: about ``launch_seconds`` of wall time
        (from the measured rate) and within Vulkan's loop limit; None: no bound."""
        caps = []
        if time_bound and self._rate is not None:
            caps.append(max(1, int(self._rate * self.launch_seconds / self.n_vehicles)))
        if self._max_steps is not None:
            caps.append(self._max_steps)
        return min(caps) if caps else None

    def _launch_frame(self, substeps: int, time_bound: bool = True) -> None:
        """One frame, its first steps in open launches where it is longer than a launch
        should be (the same arithmetic as one launch)."""
        per = self._piece_steps(time_bound)
        left = substeps
        while per is not None and left > per:
            self._launch(1, per, close_last=False)
            left -= per
        self._launch(1, left)

    def advance(self, n_frames: int, substeps: int | None = None) -> dict:
        """Run ``n_frames`` frames of ``substeps`` steps (default: the scene's frame
        interval); return the frames' records as arrays batch axis second:
        ``body_com (F, B, 3)``, ``body_vel (F, B, 3)``, ``wheel_spin (F, B, 4)``,
        ``body_R (F, B, 3, 3)``, ``body_omega (F, B, 3)``, ``wheel_normal_force (F, B, 4)``.

        Launches last about ``launch_seconds`` each (from the measured rate), so Ctrl-C
        acts soon: a frame longer than that is split over several launches. How frames
        are grouped into launches does not change the results."""
        substeps = self.steps_per_frame if substeps is None else int(substeps)
        if n_frames < 0 or substeps < 1:
            raise ValueError(f"advance: n_frames = {n_frames} must be >= 0 and substeps = {substeps} >= 1")
        out = {key: [] for key in RECORDS}
        done = 0
        while done < n_frames:
            k = min(self.frames_per_launch(substeps), n_frames - done)
            if k == 1:
                self._launch_frame(substeps)
            else:
                self._launch(k, substeps)
            recs = self._copy_out(k)
            for key, arr in recs.items():
                out[key].append(arr)
            done += k
        B = self.n_vehicles
        return {key: (np.concatenate(v) if v else
                      np.zeros((0, B, 3, 3) if key == "body_R" else (0, B, RECORDS[key])))
                for key, v in out.items()}

    def step(self, n_steps: int = 1) -> None:
        """Advance every vehicle by ``n_steps`` steps in one launch (on Vulkan, in as many
        as its loop limit needs); the orientations are re-orthonormalised at the end, as at
        the end of a frame."""
        if n_steps > 0:
            self._launch_frame(int(n_steps), time_bound=False)

    def run(self, n_frames: int | None = None, points: bool = False, on_frames=None,
            chunk_frames: int | None = None, records: Records | None = None) -> Records:
        """Run ``n_frames`` frames (default: the scene's whole duration) and return
        :class:`Records` (frame 0 is the state the run started from). Frames are
        appended to ``records`` if given, so an interrupted run keeps what it did.
        ``on_frames(records, k)`` is called after each chunk of k frames (progress,
        rendering); ``points`` also records every point's position at every frame.
        Chunks are at most ``chunk_frames`` frames and about ``launch_seconds`` of wall
        time (:meth:`frames_per_launch`), so Ctrl-C (KeyboardInterrupt) acts within about
        that time, the frames done so far being in the records."""
        n_frames = self.scene.n_frames if n_frames is None else int(n_frames)
        rec = records if records is not None else Records.start(self, points)
        chunk = 1 if points else (chunk_frames or self.max_chunk)
        done = 0
        while done < n_frames:
            k = min(chunk, self.frames_per_launch(), n_frames - done)
            t = time.perf_counter()
            new = self.advance(k)
            rec.physics_s += time.perf_counter() - t
            rec.append(self, new, points)
            done += k
            if on_frames is not None:
                on_frames(rec, k)
        return rec

    def points(self) -> np.ndarray:
        """(B, n_points, 3) world positions of every point now."""
        self._write_points()
        return self.state.points()

    def body_state(self) -> dict:
        """Current group state as NumPy arrays (see :class:`State`)."""
        return self.state.to_numpy()

    def reload(self, per_vehicle: dict | None = None, scene: Scene | None = None) -> None:
        """Load new per-vehicle values (same B, same compiled kernel) and reset the state.

        ``scene`` may change any value except those fixed at compile time: the ground
        expression, ``vehicle.rim_points`` and ``run.precision``. Used by sweeps to run
        chunk after chunk without recompiling."""
        scene = scene or self.scene
        if (scene["ground.H"] != self.scene["ground.H"] or scene["vehicle.rim_points"] != self.n_rim
                or scene["run.precision"] != self.scene["run.precision"]):
            raise SceneError("reload: ground.H, vehicle.rim_points and run.precision cannot change")
        batch = build_batch(scene, self.n_vehicles, per_vehicle)
        if batch.schedule_t.shape[2] != self.control.n_knots:
            raise SceneError(f"reload: control schedules of {batch.schedule_t.shape[2]} knots, "
                             f"this simulator was compiled for {self.control.n_knots}")
        self.scene, self.batch = scene, batch
        self._per_vehicle = dict(per_vehicle or {})
        self.model.load(self.batch)
        self.control.load(self.batch)
        self.dt = float(scene["run.dt"])
        self.steps_per_frame = scene.steps_per_frame
        self.reset()

    def reset(self) -> None:
        """Back to the initial state of the batch."""
        self.state.load(self.batch)
        self.step_count = 0

    def reset_vehicles(self, mask, per_vehicle: dict | None = None) -> None:
        """Put the vehicles where ``mask`` (B,) is true back to their initial state, the
        others untouched (the same compiled kernel, no recompilation). ``per_vehicle``
        (keys as for the constructor, arrays of B values) gives those vehicles new values
        first, e.g. a new start or new ground parameters; the rows of other vehicles are
        ignored. The clock (``step_count``, which control schedules follow) goes on."""
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != (self.n_vehicles,):
            raise ValueError(f"reset_vehicles: mask of shape {mask.shape}, expected ({self.n_vehicles},)")
        if per_vehicle:
            merged = dict(self._per_vehicle)
            for k, v in per_vehicle.items():
                old = merged.get(k)
                if old is None:
                    old = self.batch.values[k]
                    old = old["value"] if isinstance(old, dict) else old
                new = np.array(old, dtype=float, copy=True)
                given = np.asarray(v, dtype=float)
                if given.shape[:1] != (self.n_vehicles,):
                    raise ValueError(f"reset_vehicles: per-vehicle {k} must have {self.n_vehicles} rows")
                new[mask] = given[mask]
                merged[k] = new
            self.batch = build_batch(self.scene, self.n_vehicles, merged)
            self._per_vehicle = merged
            self.model.load(self.batch)
        if not mask.any():
            return
        now = self.state.to_numpy()
        b = self.batch
        init = {"x": b.x, "v": b.v, "L": b.L, "R": b.R.reshape(-1, 5, 9),
                "omega": np.einsum("bgij,bgjk,bglk,bgl->bgi", b.R, np.linalg.inv(b.group_inertia), b.R, b.L),
                "status": 0, "diverged_step": -1, "max_penetration": 0.0,
                "wheel_normal_force": 0.0, "steer_angle": 0.0}
        pairs = []
        for k, v0 in init.items():
            cur = now[k].reshape(-1, 5, 9) if k == "R" else now[k]
            cur = np.array(cur, dtype=np.float64, copy=True)
            cur[mask] = np.broadcast_to(v0, cur.shape)[mask]
            pairs.append((getattr(self.state, k), cur))
        self.state.lanes.put_many(pairs)

    def observe(self) -> dict:
        """Observations of every vehicle now: see :func:`taichi_vehicle.observe.observe`."""
        from .observe import observe
        return observe(self)

    def ground_heights(self, xy_offsets) -> np.ndarray:
        """(B, n) ground heights around each vehicle: :func:`taichi_vehicle.observe.ground_heights`."""
        from .observe import ground_heights
        return ground_heights(self, xy_offsets)
