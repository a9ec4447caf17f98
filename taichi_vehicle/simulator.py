"""The Simulator: B vehicles advanced by one fused kernel, many substeps per launch.

One thread per vehicle. Each thread loads its five rigid groups (4 wheels, body)
into registers, runs every substep with no host round trip and no per-point
memory traffic (point positions and velocities are temporaries computed from
the group poses), records one frame every ``substeps`` steps into a record
buffer, and writes its state back at the end of the launch.
"""


import time

import numpy as np
import taichi as ti

from .builder import BODY, Batch, build_batch
from .fields import Control, Model, State
from .ground import ground_module
from .passes.apply_drive import drive_torque
from .passes.eval_ground_contacts import contact_force
from .passes.eval_springs import spring_force
from .passes.integrate import angular_velocity, integrate_group
from .passes.rotate_rigid_groups import orthonormalize, rotate_group
from .record import Records
from .scene import Scene, SceneError

_RECORD_BYTES = 64 * 2**20   # bound of the per-launch frame buffer


def current_fp():
    """The default float type Taichi was initialised with."""
    return ti.lang.impl.get_runtime().default_fp


@ti.data_oriented
class Simulator:
    """B vehicles of one scene, each with its own parameters.

    ``per_vehicle`` maps any per-vehicle scene key (``Scene.per_vehicle_keys()``,
    e.g. ``"ground.params.A"``, ``"vehicle.body_mass"``) to an array of B values.
    Precision follows ``ti.init(default_fp=...)``; the scene's ``run.precision``
    must agree (see :func:`taichi_vehicle.init`).
    """

    def __init__(self, scene: Scene, n_vehicles: int | None = None, per_vehicle: dict | None = None,
                 check_precision: bool = True):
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
        self.model = Model(self.batch, fp)
        self.state = State(self.batch, fp)
        self.control = Control(self.batch, fp)
        g = ground_module(scene.ground_expr)
        self._ground_H, self._ground_H_grad = g.ground_H, g.ground_H_grad
        self.dt = float(scene["run.dt"])
        self.steps_per_frame = scene.steps_per_frame
        self.step_count = 0
        bytes_per_frame = self.n_vehicles * 10 * np.dtype(np.float64).itemsize
        self.max_chunk = int(max(1, min(4096, _RECORD_BYTES // bytes_per_frame)))
        B, C = self.n_vehicles, self.max_chunk
        self._rec_com = ti.Vector.field(3, fp, (C, B))
        self._rec_vel = ti.Vector.field(3, fp, (C, B))
        self._rec_spin = ti.Vector.field(4, fp, (C, B))

    # ------------------------------------------------------------------ kernels
    @ti.func
    def _ground_force(self, b, p, u):
        """Ground force on a point at ``p`` moving with ``u`` (zero above the ground)."""
        m = self.model
        prm = m.ground_params[b]
        f = ti.Vector([0.0, 0.0, 0.0])
        H = self._ground_H(p[0], p[1], p[2], prm)
        if H < 0.0:
            H2, gx, gy, gz = self._ground_H_grad(p[0], p[1], p[2], prm)
            f = contact_force(u, H2, ti.Vector([gx, gy, gz]), m.ground_stiffness[b],
                              m.ground_friction[b], m.ground_damping[b], m.ground_friction_reg[b])
        return f

    @ti.func
    def _step_wheel(self, b, w, dt, xb, vb, wb, Rb):
        """Passes 1-5 for wheel ``w`` of vehicle ``b``; returns the force and torque
        (about the body's COM) that its spokes and its axle ends' ground contact put
        on the body. The wheel's state is updated in place in ``State``."""
        m, s, c = self.model, self.state, self.control
        # 1. rotate the wheel
        Rw = rotate_group(s.R[b, w], s.omega[b, w], dt)
        xw, vw, ww = s.x[b, w], s.v[b, w], s.omega[b, w]
        a0 = Rb @ m.axle_offset[b, 2 * w]
        a1 = Rb @ m.axle_offset[b, 2 * w + 1]
        pa0, pa1 = xb + a0, xb + a1
        ua0, ua1 = vb + wb.cross(a0), vb + wb.cross(a1)
        S, D = m.spring_stiffness[b], m.spring_damping[b]
        Fw = ti.Vector([0.0, 0.0, -m.gravity[b]]) / m.inv_mass[b, w]
        Tw = ti.Vector([0.0, 0.0, 0.0])
        Fa0 = ti.Vector([0.0, 0.0, 0.0])
        Fa1 = ti.Vector([0.0, 0.0, 0.0])
        # 2.+3. spokes and ground on every rim point; the point's state is a temporary
        for r in range(self.n_rim):
            rr = Rw @ m.rim_offset[b, w, r]
            p = xw + rr
            u = vw + ww.cross(rr)
            f0 = spring_force(p, u, pa0, ua0, S, D, m.spring_rest[b, w, r, 0])
            f1 = spring_force(p, u, pa1, ua1, S, D, m.spring_rest[b, w, r, 1])
            fp = f0 + f1 + self._ground_force(b, p, u)
            Fw += fp
            Tw += rr.cross(fp)
            Fa0 -= f0
            Fa1 -= f1
        # 4. drive torque on the wheel, its reaction on the body
        tw, tb = drive_torque(c.wheel_torque[b, w], c.drive_mode[b], Rb @ m.axle_axis[b, w])
        Tw += tw
        # 5. integrate the wheel
        xn, vn, ln = integrate_group(xw, vw, s.L[b, w], Fw, Tw, m.inv_mass[b, w], dt)
        s.x[b, w], s.v[b, w], s.L[b, w], s.R[b, w] = xn, vn, ln, Rw
        s.omega[b, w] = angular_velocity(Rw, m.inv_inertia[b, w], ln)
        return Fa0 + Fa1, a0.cross(Fa0) + a1.cross(Fa1) + tb

    @ti.kernel
    def _advance(self, n_frames: ti.i32, substeps: ti.i32, dt: float, step0: ti.i32):
        m, s = self.model, self.state
        for b in range(self.n_vehicles):
            # the body's state lives in registers for the whole launch; the wheels'
            # in State (one load and store per substep, L1-resident)
            xb, vb, Lb, wb, Rb = s.x[b, BODY], s.v[b, BODY], s.L[b, BODY], s.omega[b, BODY], s.R[b, BODY]
            vmax2 = m.max_speed[b] * m.max_speed[b]
            alive = s.status[b] == 0
            step = step0
            for f in range(n_frames):
                if alive:
                    for k in range(substeps):
                        # 1. rotate the body (wheels rotate in _step_wheel)
                        Rb = rotate_group(Rb, wb, dt)
                        Fb = ti.Vector([0.0, 0.0, -m.gravity[b]]) / m.inv_mass[b, BODY]
                        Tb = ti.Vector([0.0, 0.0, 0.0])
                        # 3. ground on the body's own points (a flipped car lands on them)
                        for j in range(8):
                            a = Rb @ m.axle_offset[b, j]
                            fa = self._ground_force(b, xb + a, vb + wb.cross(a))
                            Fb += fa
                            Tb += a.cross(fa)
                        # 1.-5. each wheel: rotate, spokes, ground, drive, integrate
                        ok = True
                        for w in range(4):
                            fw, tw = self._step_wheel(b, w, dt, xb, vb, wb, Rb)
                            Fb += fw
                            Tb += tw
                            ok = ok and (s.v[b, w].norm_sqr() < vmax2)  # False for NaN
                        # 5. integrate the body
                        xb, vb, Lb = integrate_group(xb, vb, Lb, Fb, Tb, m.inv_mass[b, BODY], dt)
                        wb = angular_velocity(Rb, m.inv_inertia[b, BODY], Lb)
                        step += 1
                        # divergence: a non-finite or runaway velocity freezes the vehicle
                        if not (ok and vb.norm_sqr() < vmax2):
                            alive = False
                            s.status[b] = 1
                            s.diverged_step[b] = step
                            break
                # record frame f (NaN once the vehicle is frozen)
                nan = ti.math.nan
                self._rec_com[f, b] = ti.Vector([nan, nan, nan])
                self._rec_vel[f, b] = ti.Vector([nan, nan, nan])
                self._rec_spin[f, b] = ti.Vector([nan, nan, nan, nan])
                if alive:
                    self._rec_com[f, b] = xb
                    self._rec_vel[f, b] = vb
                    for w in ti.static(range(4)):
                        self._rec_spin[f, b][w] = s.omega[b, w].dot(Rb @ m.axle_axis[b, w])
            if n_frames > 0:
                s.x[b, BODY], s.v[b, BODY], s.L[b, BODY], s.omega[b, BODY] = xb, vb, Lb, wb
                s.R[b, BODY] = orthonormalize(Rb)
                for w in range(4):
                    s.R[b, w] = orthonormalize(s.R[b, w])

    @ti.kernel
    def _write_points(self):
        """State.X <- world positions of every point (for recording and rendering)."""
        m, s = self.model, self.state
        for b, w, r in ti.ndrange(self.n_vehicles, 4, self.n_rim):
            s.X[b, w * self.n_rim + r] = s.x[b, w] + s.R[b, w] @ m.rim_offset[b, w, r]
        for b, j in ti.ndrange(self.n_vehicles, 8):
            s.X[b, 4 * self.n_rim + j] = s.x[b, BODY] + s.R[b, BODY] @ m.axle_offset[b, j]

    # ------------------------------------------------------------------ host API
    def compile(self) -> None:
        """Compile the kernels now (a launch that advances nothing)."""
        self._advance(0, 1, self.dt, self.step_count)
        self._write_points()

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
            out["body_com"].append(self._rec_com.to_numpy()[:k])
            out["body_vel"].append(self._rec_vel.to_numpy()[:k])
            out["wheel_spin"].append(self._rec_spin.to_numpy()[:k])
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
        return self.state.X.to_numpy()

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
