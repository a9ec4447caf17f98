"""The fused substep kernel: every pass of a step, for a pack of vehicles in SIMD lanes.

One thread per pack of L vehicles. Each thread loads the body's state into registers,
runs every substep with no host round trip and no per-point memory traffic (point
positions and velocities are temporaries computed from the group poses; the wheels' state
stays L1-resident in ``State``), records one frame every ``substeps`` steps into a record
buffer, and writes its state back at the end of the launch. One substep of
:meth:`StepKernel.advance` is a flat list of numbered stages, each a ``ti.func`` taking what
it uses and returning what it makes as a named struct (types built per lane width and
precision in the constructor):

0. ``_commands`` -> ``Commands`` (throttle, brake, steer from the control schedules);
1. the steering angle follows its command (rate-limited);
2. rotate the body (Rodrigues; split rotation: the first half);
3. ``_body_contacts`` -> ``Push`` (gravity and the ground on the body's own points);
4. ``_explicit_wheels`` or ``_coupled_wheels`` (implicit spokes, coupled.py) -> ``Push``:
   each wheel rotated, its spokes and rim contacts (``_wheel_forces`` -> ``WheelForces``),
   drive, brake, friction, integrated (``_integrate_wheel``);
5. ``_integrate_body`` -> ``Group`` (the body's new state; split rotation: the second half);
6. divergence check.

A vehicle of several bodies joined by joints runs the same stages over every body
(``_linked_bodies``, linked.py), the joints' forces added in stage 3.

:class:`StepKernel` is built from what it reads and writes, declared in its constructor:
the compile-time constants (:class:`KernelSpec`), the ground's generated functions, the
lanes, the Model, State and Control fields, the frame buffers (:class:`FrameBuffers`) and,
by scheme and ground, the coupled spokes' fields and the terrains' fields, bundled as
:class:`Data` (``d``), the first argument of every stage. The host side
(:class:`~taichi_vehicle.sim.simulator.Simulator`) owns one and launches it.
"""

from collections import namedtuple
from dataclasses import dataclass

import numpy as np
import taichi as ti

from .lanes import dot, load_rows, matvec, select_rows, store_cols, store_rows, vec3
from .passes.apply_steering import update_steer_angle
from .passes.rotate_rigid_groups import orthonormalize, rotate_group
from .coupled import CoupledWheels
from .linked import LinkedBodies
from .stages import Stages


def record_columns(n_wheels: int, n_bodies: int = 1) -> dict:
    """The per-frame records and their widths for W = ``n_wheels`` wheels, in column order:
    body_com 3, body_vel 3, wheel_spin W, body_R 9, body_omega 3, wheel_normal_force W; with
    N = ``n_bodies`` > 1 the other bodies' poses, link_com 3 (N - 1), link_R 9 (N - 1)."""
    out = {"body_com": 3, "body_vel": 3, "wheel_spin": n_wheels, "body_R": 9, "body_omega": 3,
           "wheel_normal_force": n_wheels}
    if n_bodies > 1:
        out.update(link_com=3 * (n_bodies - 1), link_R=9 * (n_bodies - 1))
    return out


def first_columns(n_wheels: int, n_bodies: int = 1) -> dict:
    """Each record's first column."""
    widths = record_columns(n_wheels, n_bodies)
    return {k: sum(list(widths.values())[:i]) for i, k in enumerate(widths)}


def n_record_columns(n_wheels: int, n_bodies: int = 1) -> int:
    """The record columns of a frame with W = ``n_wheels`` wheels and ``n_bodies`` bodies."""
    return sum(record_columns(n_wheels, n_bodies).values())


@dataclass(frozen=True)
class KernelSpec:
    """The compile-time constants of the fused kernel (``ti.static``): what it is compiled for.

    n_wheels: the topology's wheel count W (the body is group W); n_contacts: the body's
    contact points beside its axle points; n_rim: rim points per wheel; fast: polynomial
    sin/cos (float32 runs); split_rotation, implicit_spokes, implicit_friction: the scheme's
    traits (config/integrators.py);
    branch_free: the ground contact computed in every lane and masked (cheap gradients,
    several lanes); heightmap: the ground calls heightmap(x, y); pure_heightmap: H is
    exactly z - heightmap(x, y)."""

    n_wheels: int
    n_contacts: int
    n_rim: int
    fast: bool
    split_rotation: bool
    implicit_spokes: bool
    implicit_friction: bool
    branch_free: bool
    heightmap: bool
    pure_heightmap: bool
    #: several bodies: their number N (groups W..W+N-1), the body (0..N-1) of each wheel and
    #: of each contact point (empty: all the first's), each joint's (type, body a, body b)
    n_bodies: int = 1
    wheel_host: tuple = ()
    contact_host: tuple = ()
    joints: tuple = ()
    #: steered wheels turn about tilted axes (kingpin and caster angles; Model.steer_axis)
    tilted_steering: bool = False


@ti.data_oriented
class FrameBuffers:
    """The per-launch frame records: one lane field ``rec`` of ``(frames, capacity,
    columns)`` L-vectors (a batch writes its own packs), columns in the order and widths of
    :func:`record_columns` (first columns: :func:`first_columns`)."""

    def __init__(self, lanes, dtype, frames: int, n_wheels: int, n_bodies: int = 1):
        self.frames = int(frames)
        self.rec = ti.Vector.field(lanes.L, dtype, (self.frames, lanes.capacity, n_record_columns(n_wheels, n_bodies)))


#: what the kernel reads and writes, by name (a compile-time bundle the stages take as ``d``):
#: m Model, s State, c Control, sp SpokeFields (implicit spokes, else None), tf TerrainField
#: (heightmap grounds, else None), rec the frame records (FrameBuffers.rec)
Data = namedtuple("Data", "m s c sp tf rec")


@ti.data_oriented
class StepKernel(Stages, CoupledWheels, LinkedBodies):
    """The fused step and its helper kernels (lane form), over the fields it is given.

    ``spec``: :class:`KernelSpec`; ``ground``: the ground's generated module
    (``ground_prep``, ``ground_H``, ``ground_H_grad``); ``lanes``: the fields'
    :class:`~taichi_vehicle.sim.packing.Lanes` (the lane width; each launch names the packs
    it steps, so batches of any size share one compiled kernel, sim/pool.py); ``dtype``:
    ti.f32 or ti.f64; ``model``,
    ``state``, ``control``: the batch's fields; ``frames``: :class:`FrameBuffers`;
    ``spokes``: :class:`~taichi_vehicle.sim.spoke_fields.SpokeFields` (implicit spokes
    only); ``terrain``: :class:`~taichi_vehicle.sim.terrain_field.TerrainField` (heightmap
    grounds only). They are held in one bundle, :class:`Data` (``self.d``), that every stage
    takes as its first argument: no stage reads them off ``self``."""

    def __init__(self, spec: KernelSpec, ground, lanes, dtype, model, state, control, frames: FrameBuffers,
                 spokes=None, terrain=None):
        self.spec, self.lanes, self.dtype = spec, lanes, dtype
        self.d = Data(model, state, control, spokes, terrain, frames.rec)
        self.L, self.n_knots, self.n_params = lanes.L, control.n_knots, model.n_params
        self.n_rim, self.fast = spec.n_rim, spec.fast
        #: the wheel count W and the body's group index (W): compile-time constants
        self.n_wheels = self.body = spec.n_wheels
        #: the bodies (groups W..W+N-1) and joints (linked.py): compile-time constants
        self.n_bodies, self.n_joints = spec.n_bodies, len(spec.joints)
        #: each record's first column (a named tuple: compile-time constants in the kernel)
        self.col = namedtuple("Columns", list(record_columns(1, spec.n_bodies)))(
            **first_columns(spec.n_wheels, spec.n_bodies))
        self._split_rotation, self._implicit_spokes = spec.split_rotation, spec.implicit_spokes
        self._implicit_friction = spec.implicit_friction
        self._branch_free, self._heightmap, self._pure_heightmap = spec.branch_free, spec.heightmap, spec.pure_heightmap
        self._ground_prep, self._ground_H, self._ground_H_grad = ground.ground_prep, ground.ground_H, ground.ground_H_grad
        # what the stages return, in lane form: per-vehicle scalars are L-vectors, 3-vectors
        # (3, L) and 3x3 matrices (9, L) (sim/lanes.py)
        V = ti.types.vector(self.L, self.dtype)
        V3, M9 = ti.types.matrix(3, self.L, self.dtype), ti.types.matrix(9, self.L, self.dtype)
        #: stage 0: the commands now
        self.Commands = ti.types.struct(throttle=V, brake=V, steer=V)
        #: a wheel's axle points (offsets from the body's COM) and axle direction, body frame
        self.Axle = ti.types.struct(a0=V3, a1=V3, axis=V3)
        #: force and torque on the body (about its COM, world) and the deepest penetration so far
        self.Push = ti.types.struct(F=V3, T=V3, deepest=V)
        #: stage 4, one wheel before its integration: its force F and torque T (world, about
        #: its centre); Fs, Ts: what its spokes and motor put on the body (about the body's COM);
        #: the deepest penetration of its rim points, its ground normal force fn, its rotated
        #: orientation R (the first half of the rotation with split rotation); with implicit
        #: friction the sums over its rim points in contact of fn n and fn r; the brake's part
        #: of the axle torque (within +-limit; strictly inside where the brake holds)
        self.WheelForces = ti.types.struct(F=V3, T=V3, Fs=V3, Ts=V3, deepest=V, fn=V, R=M9, n_sum=V3, r_sum=V3,
                                           brake=V)
        #: a rigid group's state: centre of mass, velocity, angular momentum and velocity, orientation
        self.Group = ti.types.struct(x=V3, v=V3, L=V3, omega=V3, R=M9)

    @ti.kernel
    def advance(self, n_frames: ti.i32, substeps: ti.i32, dt: float, step0: ti.i64, close_last: ti.i32,
                p0: ti.i32, n_packs: ti.i32, spread: ti.i32):
        """Packs ``[p0, p0 + n_packs)``: ``n_frames`` frames of ``substeps`` steps each,
        recorded into the record buffers;
        with ``close_last`` = 0 the last frame is left open (not recorded, orientations not
        re-orthonormalised), so a long frame can be split over several launches with the
        same results bit for bit. Steps are counted in 64 bits (``step0``: the steps done
        before); one launch runs fewer than 2^31 (Simulator._launch_frame splits).
        # Model, Control, spokes, terrains: read; State: read and written; records: written"""
        d = ti.static(self.d)
        m, s = d.m, d.s
        fast = ti.static(self.fast)
        # Taichi's CPU backend hands a parallel range-for to its threads in blocks of 512
        # iterations (measured: 512 iterations run on one thread whatever loop_config says).
        # A pack is a lot of work, so with few packs the loop is spread out: iteration t
        # steps pack p0 + t // spread when t % spread == 0, making at least 16 blocks.
        for t in range(n_packs * spread):
            if t % spread == 0:
                pk = p0 + t // spread
                # the body's state lives in registers for the whole launch; the wheels'
                # in State (one load and store per substep, L1-resident)
                I = (pk, ti.static(self.body))
                xb, vb = load_rows(s.x, I, 3), load_rows(s.v, I, 3)
                Lb, wb, Rb = load_rows(s.L, I, 3), load_rows(s.omega, I, 3), load_rows(s.R, I, 9)
                vmax2 = m.max_speed[pk] * m.max_speed[pk]
                q = self._ground_prep(load_rows(m.ground_params, (pk,), self.n_params))
                alive = s.status[pk] == 0
                div_step = s.diverged_step[pk]
                pen = s.max_penetration[pk]
                steer = s.steer_angle[pk]
                zero = vmax2 * 0.0
                nan = zero + ti.math.nan
                step = step0
                for f in range(n_frames):
                    for k in range(substeps):
                        if alive.any():
                            tnow = zero + ti.cast(step, self.dtype) * dt
                            # 0. the commands now, from the control schedules
                            cmd = self._commands(d, pk, tnow)
                            # 1. the steering angle follows its command, rate-limited
                            steer = ti.select(alive, update_steer_angle(steer, cmd.steer, m.max_steer_angle[pk],
                                                                        m.steer_rate[pk], dt), steer)
                            if ti.static(self.n_bodies > 1):
                                # 2.-6. several bodies joined by joints (linked.py): every body's
                                # state in State, the main one's registers stored and reloaded
                                store_rows(s.x, I, xb)
                                store_rows(s.v, I, vb)
                                store_rows(s.L, I, Lb)
                                store_rows(s.omega, I, wb)
                                store_rows(s.R, I, Rb)
                                ok, deepest = self._linked_bodies(d, pk, q, dt, alive, steer, cmd.throttle, cmd.brake,
                                                                  vmax2)
                                xb, vb = load_rows(s.x, I, 3), load_rows(s.v, I, 3)
                                Lb, wb, Rb = load_rows(s.L, I, 3), load_rows(s.omega, I, 3), load_rows(s.R, I, 9)
                                div_step = ti.select(alive & ~ok, step + 1, div_step)
                                pen = ti.select(alive, ti.max(pen, deepest), pen)
                                alive = ok
                            else:
                                # 2. rotate the body (split rotation: the first half, with the old
                                # angular velocity); the wheels rotate in stage 4
                                Rb_new = rotate_group(Rb, wb, dt * ti.static(0.5 if self._split_rotation else 1.0), fast)
                                # 3. gravity and the ground on the body's own points (a flipped car lands on them)
                                push = self._body_contacts(d, pk, q, xb, vb, wb, Rb_new, steer, zero)
                                # 4. each wheel: rotate, spokes, ground, drive and brake, integrate;
                                # what its spokes and motor put on the body added to the push
                                ok = alive
                                if ti.static(self._implicit_spokes):
                                    # the spoke dashpots implicit, wheels and body together (coupled.py)
                                    push, ok = self._coupled_wheels(d, pk, q, dt, xb, vb, wb, Rb_new, alive, steer,
                                                                    cmd.throttle, cmd.brake, push, ok, vmax2,
                                                                    ti.static(self.body))
                                else:
                                    push, ok = self._explicit_wheels(d, pk, q, dt, xb, vb, wb, Rb_new, alive, steer,
                                                                     cmd.throttle, cmd.brake, push, ok, vmax2)
                                # 5. integrate the body (split rotation: the second half of the rotation)
                                body = self._integrate_body(d, pk, dt, xb, vb, Lb, Rb_new, push, ti.static(self.body))
                                xb, vb = select_rows(alive, body.x, xb), select_rows(alive, body.v, vb)
                                Lb, wb = select_rows(alive, body.L, Lb), select_rows(alive, body.omega, wb)
                                Rb = select_rows(alive, body.R, Rb)
                                # 6. divergence: a non-finite or runaway velocity freezes the vehicle
                                ok = ok & (dot(body.v, body.v) < vmax2)
                                div_step = ti.select(alive & ~ok, step + 1, div_step)
                                pen = ti.select(alive, ti.max(pen, push.deepest), pen)
                                alive = ok
                        step += 1
                    if f < n_frames - 1 or close_last != 0:
                        # end of frame: remove round-off drift of the orientations, record it
                        # (frozen vehicles keep their state exactly)
                        Rb = select_rows(alive, orthonormalize(Rb), Rb)
                        for w in range(self.n_wheels):
                            Rw = load_rows(s.R, (pk, w), 9)
                            store_rows(s.R, (pk, w), select_rows(alive, orthonormalize(Rw), Rw))
                        for j in range(1, self.n_bodies):           # the other bodies (several bodies only)
                            Rj = load_rows(s.R, (pk, self.body + j), 9)
                            store_rows(s.R, (pk, self.body + j), select_rows(alive, orthonormalize(Rj), Rj))
                        nan3 = vec3(nan, nan, nan)
                        out = ti.static(d.rec)
                        col = ti.static(self.col)
                        store_cols(out, (f, pk), col.body_com, select_rows(alive, xb, nan3))
                        store_cols(out, (f, pk), col.body_vel, select_rows(alive, vb, nan3))
                        store_cols(out, (f, pk), col.body_omega, select_rows(alive, wb, nan3))
                        store_cols(out, (f, pk), col.body_R, select_rows(alive, Rb, Rb * ti.math.nan))
                        if ti.static(self.n_bodies > 1):
                            store_rows(s.R, I, Rb)
                        for w in range(self.n_wheels):
                            Rh = Rb                              # the orientation of the wheel's body
                            if ti.static(self.n_bodies > 1):
                                Rh = load_rows(s.R, (pk, self._host(w)), 9)
                            axis = matvec(Rh, self._axle_geometry(d, pk, w, steer).axis)
                            out[f, pk, col.wheel_spin + w] = ti.select(
                                alive, dot(load_rows(s.omega, (pk, w), 3), axis), nan)
                            out[f, pk, col.wheel_normal_force + w] = ti.select(
                                alive, s.wheel_normal_force[pk, w], nan)
                        if ti.static(self.n_bodies > 1):
                            for j in ti.static(range(1, self.n_bodies)):
                                G = ti.static(self.body + j)
                                store_cols(out, (f, pk), col.link_com + 3 * (j - 1),
                                           select_rows(alive, load_rows(s.x, (pk, G), 3), nan3))
                                Rj = load_rows(s.R, (pk, G), 9)
                                store_cols(out, (f, pk), col.link_R + 9 * (j - 1), select_rows(alive, Rj, Rj * ti.math.nan))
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
    def write_points(self, p0: ti.i32, n_packs: ti.i32):
        """State.X <- world positions of every point of packs ``[p0, p0 + n_packs)`` and of
        the joints' points (for recording and rendering).
        # Model: rim_offset, axle geometry; Data in: State x, R, steer_angle; Data out: State X"""
        d = ti.static(self.d)
        m, s = d.m, d.s
        for p, w, r in ti.ndrange(n_packs, self.n_wheels, self.n_rim):
            pk = p0 + p
            X = load_rows(s.x, (pk, w), 3) + matvec(load_rows(s.R, (pk, w), 9),
                                                    load_rows(m.rim_offset, (pk, w, r), 3))
            store_rows(s.X, (pk, w * self.n_rim + r), X)
        for p, w in ti.ndrange(n_packs, self.n_wheels):
            pk = p0 + p
            geo = self._axle_geometry(d, pk, w, s.steer_angle[pk])
            G = self._host(w)
            xb, Rb = load_rows(s.x, (pk, G), 3), load_rows(s.R, (pk, G), 9)
            store_rows(s.X, (pk, self.n_wheels * self.n_rim + 2 * w), xb + matvec(Rb, geo.a0))
            store_rows(s.X, (pk, self.n_wheels * self.n_rim + 2 * w + 1), xb + matvec(Rb, geo.a1))
        if ti.static(self.n_joints > 0):
            for p, k in ti.ndrange(n_packs, self.n_joints):
                pk = p0 + p
                Ga, Gb = self._joint_groups(k)
                base = self.n_wheels * (self.n_rim + 2) + 2 * k
                store_rows(s.X, (pk, base), load_rows(s.x, (pk, Ga), 3) + matvec(
                    load_rows(s.R, (pk, Ga), 9), load_rows(m.joint_anchor, (pk, k, 0), 3)))
                store_rows(s.X, (pk, base + 1), load_rows(s.x, (pk, Gb), 3) + matvec(
                    load_rows(s.R, (pk, Gb), 9), load_rows(m.joint_anchor, (pk, k, 1), 3)))

    @ti.kernel
    def _copy_records(self, k: ti.i32, p0: ti.i32, out: ti.types.ndarray()):
        """The first k frames of packs [p0, p0 + n) of the record field into a (k, n,
        columns, L) array."""
        rec = ti.static(self.d.rec)
        for f, p, c in ti.ndrange(k, out.shape[1], out.shape[2]):
            for j in ti.static(range(self.L)):
                out[f, p, c, j] = rec[f, p0 + p, c][j]

    def copy_out(self, k: int, lanes) -> dict:
        """Records of the last launch's k frames of the batch at ``lanes`` (its packs), batch
        axis second: (k, B, ...)."""
        dt = np.float32 if self.dtype == ti.f32 else np.float64
        widths = record_columns(self.n_wheels, self.n_bodies)
        buf = np.empty((k, lanes.n_packs, sum(widths.values()), lanes.L), dtype=dt)
        self._copy_records(k, lanes.p0, buf)
        out, c0 = {}, 0
        for name, width in widths.items():
            out[name] = lanes.unpack(buf[:, :, c0:c0 + width], 1)
            c0 += width
        out["body_R"] = out["body_R"].reshape(k, lanes.n_vehicles, 3, 3)
        if self.n_bodies > 1:
            out["link_com"] = out["link_com"].reshape(k, lanes.n_vehicles, self.n_bodies - 1, 3)
            out["link_R"] = out["link_R"].reshape(k, lanes.n_vehicles, self.n_bodies - 1, 3, 3)
        return out
