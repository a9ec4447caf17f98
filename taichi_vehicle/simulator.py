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
from .lanes import cross, dot, load_rows, matvec, row, select_rows, store_rows, vec3, zero3
from .passes.apply_drive import drive_torque
from .passes.eval_ground_contacts import contact_force
from .passes.eval_springs import spring_force
from .passes.integrate import angular_velocity, integrate_group
from .passes.rotate_rigid_groups import orthonormalize, rotate_group
from .record import Records
from .scene import Scene, SceneError

_RECORD_BYTES = 64 * 2**20   # bound of the per-launch frame buffer


def default_lanes(n_vehicles: int, fp, threads: int | None = None) -> int:
    """The widest lane width (a power of two, at most 8 in float32 and 2 in float64) that
    still gives each CPU thread a pack of vehicles; 1 for a single vehicle. The widest
    widths are what paid on the 2-core development machine at B = 4,096
    (``tools/lane_study.py``, docs/PERFORMANCE.md: float32 3.98 M vehicle-steps/s with 8
    lanes against 2.30 M with 4; float64 0.82 M with 2 lanes and 0.85 M with 4, equal
    within the noise, and 2 compile in half the time)."""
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
        self.batch: Batch = build_batch(scene, n_vehicles, per_vehicle)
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
        bytes_per_frame = self.lanes.n_packs * self.lanes.L * 10 * np.dtype(np.float64).itemsize
        self.max_chunk = int(max(1, min(4096, _RECORD_BYTES // bytes_per_frame)))
        C = self.max_chunk
        self._rec_com = ti.Vector.field(self.lanes.L, fp, (C, self.lanes.n_packs, 3))
        self._rec_vel = ti.Vector.field(self.lanes.L, fp, (C, self.lanes.n_packs, 3))
        self._rec_spin = ti.Vector.field(self.lanes.L, fp, (C, self.lanes.n_packs, 4))

    # ------------------------------------------------------------------ kernels
    # Everything below is lane form (taichi_vehicle.lanes): one thread steps a pack of
    # L vehicles; `pk` indexes packs; L-vectors, (3, L) 3-vectors, (9, L) matrices.
    @ti.func
    def _ground_force(self, pk, q, p, u):
        """Ground force on points ``p`` moving with ``u`` (zero in lanes above the ground);
        ``q`` holds the ground's parameter-only subexpressions of the pack.

        Where the gradient is cheap (no transcendental function in it: plane, slope,
        parabola, cone) and there are several lanes, the contact force is computed in every
        lane and masked, with no branch: the branch mispredicts often enough to cost more
        (plane: 2.1 against 2.9 M vehicle-steps/s). Otherwise it is computed only when some
        lane is in contact."""
        m = self.model
        x, y, z = row(p, 0), row(p, 1), row(p, 2)
        H = self._ground_H(x, y, z, q)
        f = zero3(H)
        inside = H < 0.0
        if ti.static(self._branch_free):
            f = self._contact(pk, q, x, y, z, u, inside, f)
        else:
            if inside.any():
                f = self._contact(pk, q, x, y, z, u, inside, f)
        return f

    @ti.func
    def _contact(self, pk, q, x, y, z, u, inside, f):
        m = self.model
        H, gx, gy, gz = self._ground_H_grad(x, y, z, q)
        fc = contact_force(u, H, gx, gy, gz, m.ground_stiffness[pk], m.ground_friction[pk],
                           m.ground_damping[pk], m.ground_friction_reg[pk])
        return select_rows(inside, fc, f)

    @ti.func
    def _step_wheel(self, pk, q, w, dt, xb, vb, wb, Rb, alive):
        """Passes 1-5 for wheel ``w`` of pack ``pk``; returns the force and torque (about
        the body's COM) that its spokes put on the body. The wheel's state is updated in
        place in ``State`` (in lanes still alive)."""
        m, s, c = self.model, self.state, self.control
        fast = ti.static(self.fast)
        I = (pk, w)
        # 1. rotate the wheel
        R0 = load_rows(s.R, I, 9)
        ww = load_rows(s.omega, I, 3)
        Rw = rotate_group(R0, ww, dt, fast)
        xw, vw = load_rows(s.x, I, 3), load_rows(s.v, I, 3)
        a0 = matvec(Rb, load_rows(m.axle_offset, (pk, 2 * w), 3))
        a1 = matvec(Rb, load_rows(m.axle_offset, (pk, 2 * w + 1), 3))
        pa0, pa1 = xb + a0, xb + a1
        ua0, ua1 = vb + cross(wb, a0), vb + cross(wb, a1)
        S, D = m.spring_stiffness[pk], m.spring_damping[pk]
        zero = S * 0.0
        Fw = vec3(zero, zero, -m.gravity[pk] / m.inv_mass[pk, w])
        Tw = zero3(zero)
        Fa0 = zero3(zero)
        Fa1 = zero3(zero)
        # 2.+3. spokes and ground on every rim point; the point's state is a temporary
        for r in range(self.n_rim):
            rr = matvec(Rw, load_rows(m.rim_offset, (pk, w, r), 3))
            p = xw + rr
            u = vw + cross(ww, rr)
            f0 = spring_force(p, u, pa0, ua0, S, D, m.spring_rest[pk, w, r, 0])
            f1 = spring_force(p, u, pa1, ua1, S, D, m.spring_rest[pk, w, r, 1])
            fp = f0 + f1 + self._ground_force(pk, q, p, u)
            Fw += fp
            Tw += cross(rr, fp)
            Fa0 -= f0
            Fa1 -= f1
        # 4. drive torque on the wheel, its reaction on the body
        tw, tb = drive_torque(c.wheel_torque[pk, w], c.drive_mode[pk], matvec(Rb, load_rows(m.axle_axis, I, 3)))
        Tw += tw
        # 5. integrate the wheel (lanes of frozen vehicles keep their state)
        xn, vn, ln = integrate_group(xw, vw, load_rows(s.L, I, 3), Fw, Tw, m.inv_mass[pk, w], dt)
        store_rows(s.x, I, select_rows(alive, xn, xw))
        store_rows(s.v, I, select_rows(alive, vn, vw))
        store_rows(s.L, I, select_rows(alive, ln, load_rows(s.L, I, 3)))
        store_rows(s.R, I, select_rows(alive, Rw, R0))
        store_rows(s.omega, I, select_rows(alive, angular_velocity(Rw, load_rows(m.inv_inertia, I, 9), ln), ww))
        return Fa0 + Fa1, cross(a0, Fa0) + cross(a1, Fa1) + tb, dot(vn, vn)

    @ti.kernel
    def _advance(self, n_frames: ti.i32, substeps: ti.i32, dt: float, step0: ti.i32):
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
                zero = vmax2 * 0.0
                nan = zero + ti.math.nan
                step = step0
                for f in range(n_frames):
                    for k in range(substeps):
                        if alive.any():
                            # 1. rotate the body (the wheels rotate in _step_wheel)
                            Rb_new = rotate_group(Rb, wb, dt, fast)
                            Fb = vec3(zero, zero, -m.gravity[pk] / m.inv_mass[pk, BODY])
                            Tb = zero3(zero)
                            # 3. ground on the body's own points (a flipped car lands on them)
                            for j in range(8):
                                a = matvec(Rb_new, load_rows(m.axle_offset, (pk, j), 3))
                                fa = self._ground_force(pk, q, xb + a, vb + cross(wb, a))
                                Fb += fa
                                Tb += cross(a, fa)
                            # 1.-5. each wheel: rotate, spokes, ground, drive, integrate
                            ok = alive
                            for w in range(4):
                                fw, tw, v2 = self._step_wheel(pk, q, w, dt, xb, vb, wb, Rb_new, alive)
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
                            alive = ok
                        step += 1
                    # end of frame: remove round-off drift of the orientations, record the frame
                    Rb = orthonormalize(Rb)
                    for w in range(4):
                        store_rows(s.R, (pk, w), orthonormalize(load_rows(s.R, (pk, w), 9)))
                    store_rows(self._rec_com, (f, pk), select_rows(alive, xb, vec3(nan, nan, nan)))
                    store_rows(self._rec_vel, (f, pk), select_rows(alive, vb, vec3(nan, nan, nan)))
                    for w in range(4):
                        axis = matvec(Rb, load_rows(m.axle_axis, (pk, w), 3))
                        self._rec_spin[f, pk, w] = ti.select(alive, dot(load_rows(s.omega, (pk, w), 3), axis), nan)
                store_rows(s.x, I, xb)
                store_rows(s.v, I, vb)
                store_rows(s.L, I, Lb)
                store_rows(s.omega, I, wb)
                store_rows(s.R, I, Rb)
                s.status[pk] = ti.select(alive, 0, 1)
                s.diverged_step[pk] = div_step

    @ti.kernel
    def _write_points(self):
        """State.X <- world positions of every point (for recording and rendering)."""
        m, s = self.model, self.state
        for pk, w, r in ti.ndrange(self.lanes.n_packs, 4, self.n_rim):
            X = load_rows(s.x, (pk, w), 3) + matvec(load_rows(s.R, (pk, w), 9),
                                                    load_rows(m.rim_offset, (pk, w, r), 3))
            store_rows(s.X, (pk, w * self.n_rim + r), X)
        for pk, j in ti.ndrange(self.lanes.n_packs, 8):
            X = load_rows(s.x, (pk, BODY), 3) + matvec(load_rows(s.R, (pk, BODY), 9),
                                                       load_rows(m.axle_offset, (pk, j), 3))
            store_rows(s.X, (pk, 4 * self.n_rim + j), X)

    @ti.kernel
    def _copy_records(self, k: ti.i32, com: ti.types.ndarray(), vel: ti.types.ndarray(),
                      spin: ti.types.ndarray()):
        """The first k frames of the record buffers into (k, n_packs, 3|4, L) arrays."""
        for f, pk in ti.ndrange(k, self.lanes.n_packs):
            for c, j in ti.static(ti.ndrange(3, self.lanes.L)):
                com[f, pk, c, j] = self._rec_com[f, pk, c][j]
                vel[f, pk, c, j] = self._rec_vel[f, pk, c][j]
            for c, j in ti.static(ti.ndrange(4, self.lanes.L)):
                spin[f, pk, c, j] = self._rec_spin[f, pk, c][j]

    def _copy_out(self, k: int) -> dict:
        """Records of the last launch's k frames, batch axis second: (k, B, ...)."""
        P, L = self.lanes.n_packs, self.lanes.L
        dt = np.float32 if self.dtype == ti.f32 else np.float64
        com, vel, spin = (np.empty((k, P, n, L), dtype=dt) for n in (3, 3, 4))
        self._copy_records(k, com, vel, spin)
        un = self.lanes.unpack
        return {"body_com": un(com, 1), "body_vel": un(vel, 1), "wheel_spin": un(spin, 1)}

    # ------------------------------------------------------------------ host API
    def compile(self) -> None:
        """Compile the kernels now (a launch that advances nothing)."""
        self._advance(0, 1, self.dt, self.step_count)
        self._write_points()
        self._copy_out(1)                     # compiles the copy-out kernels too
        self.state.X.to_numpy()

    @property
    def time(self) -> float:
        return self.step_count * self.dt

    def advance(self, n_frames: int, substeps: int | None = None) -> dict:
        """Run ``n_frames`` frames of ``substeps`` steps (default: the scene's frame
        interval) in launches of at most ``max_chunk`` frames; return the frames'
        records as arrays ``body_com (F, B, 3)``, ``body_vel (F, B, 3)``, ``wheel_spin (F, B, 4)``."""
        substeps = self.steps_per_frame if substeps is None else int(substeps)
        if n_frames < 0 or substeps < 1:
            raise ValueError(f"advance: n_frames = {n_frames} must be >= 0 and substeps = {substeps} >= 1")
        out = {"body_com": [], "body_vel": [], "wheel_spin": []}
        done = 0
        while done < n_frames:
            k = min(self.max_chunk, n_frames - done)
            self._advance(k, substeps, self.dt, self.step_count)
            self.step_count += k * substeps
            recs = self._copy_out(k)
            for key, arr in recs.items():
                out[key].append(arr)
            done += k
        B = self.n_vehicles
        empty = {"body_com": (0, B, 3), "body_vel": (0, B, 3), "wheel_spin": (0, B, 4)}
        return {k: (np.concatenate(v) if v else np.zeros(empty[k])) for k, v in out.items()}

    def step(self, n_steps: int = 1) -> None:
        """Advance every vehicle by ``n_steps`` steps in one launch."""
        if n_steps > 0:
            self._advance(1, int(n_steps), self.dt, self.step_count)
            self.step_count += int(n_steps)

    def run(self, n_frames: int | None = None, points: bool = False, on_frames=None,
            chunk_frames: int | None = None, records: Records | None = None) -> Records:
        """Run ``n_frames`` frames (default: the scene's whole duration) and return
        :class:`Records` (frame 0 is the state the run started from). Frames are
        appended to ``records`` if given, so an interrupted run keeps what it did.
        ``on_frames(records, k)`` is called after each chunk of k frames (progress,
        rendering); ``points`` also records every point's position at every frame."""
        n_frames = self.scene.n_frames if n_frames is None else int(n_frames)
        rec = records if records is not None else Records.start(self, points)
        chunk = 1 if points else (chunk_frames or self.max_chunk)
        done = 0
        while done < n_frames:
            k = min(chunk, n_frames - done)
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
        self.scene = scene
        self.batch = build_batch(scene, self.n_vehicles, per_vehicle)
        self.model.load(self.batch)
        self.control.load(self.batch)
        self.dt = float(scene["run.dt"])
        self.steps_per_frame = scene.steps_per_frame
        self.reset()

    def reset(self) -> None:
        """Back to the initial state of the batch."""
        self.state.load(self.batch)
        self.step_count = 0
