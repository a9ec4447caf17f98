"""Model, State and Control: the Taichi fields of a batch of B vehicles.

Static per-vehicle parameters (Model), dynamic state (State) and control inputs
(Control) are separate objects. Each field's shape is batch axis first. The
fields' inner layout is private to this module and the kernels: read and write
them through ``to_numpy``/``from_numpy``-style methods, which always hand out
``(n_vehicles, ...)`` arrays.
"""

from __future__ import annotations

import numpy as np
import taichi as ti

from .builder import Batch


def _put(f, arr) -> None:
    """Copy a NumPy array into field ``f``, cast to the field's dtype."""
    dt = {ti.f32: np.float32, ti.f64: np.float64, ti.i32: np.int32}[f.dtype]
    f.from_numpy(np.ascontiguousarray(arr, dtype=dt))


def _vec(n, dtype, shape):
    return ti.Vector.field(n, dtype, shape=shape)


@ti.data_oriented
class Model:
    """Static per-vehicle parameters.

    Fields:
      rim_offset: (B, 4, n_rim) vec3 body-frame offsets of rim points from their wheel's COM
      rim_mass: (B, 4) mass of one rim point of each wheel
      axle_offset: (B, 8) vec3 body-frame offsets of the axle points from the body's COM
      axle_mass: (B, 8) mass of each axle point
      axle_axis: (B, 4) vec3 body-frame unit axle direction of each wheel
      spring_rest: (B, 4, n_rim, 2) rest length, rim point to axle end 0 / 1
      spring_stiffness, spring_damping: (B,) S and D of every spoke
      inv_mass: (B, 5) 1 / mass of each group (0..3 wheels, 4 body)
      inv_inertia: (B, 5) mat3 body-frame inverse inertia tensor of each group
      ground_params: (B,) vecP parameters of the ground expression
      ground_stiffness, ground_friction, ground_damping, ground_friction_reg: (B,)
      gravity: (B,) m/s^2 along -z
      max_speed: (B,) speed above which a vehicle is marked diverged
    """

    def __init__(self, batch: Batch, dtype):
        B, n = batch.n_vehicles, batch.n_rim
        self.n_vehicles, self.n_rim, self.dtype = B, n, dtype
        self.rim_offset = _vec(3, dtype, (B, 4, n))
        self.rim_mass = ti.field(dtype, (B, 4))
        self.axle_offset = _vec(3, dtype, (B, 8))
        self.axle_mass = ti.field(dtype, (B, 8))
        self.axle_axis = _vec(3, dtype, (B, 4))
        self.spring_rest = ti.field(dtype, (B, 4, n, 2))
        self.spring_stiffness = ti.field(dtype, B)
        self.spring_damping = ti.field(dtype, B)
        self.inv_mass = ti.field(dtype, (B, 5))
        self.inv_inertia = ti.Matrix.field(3, 3, dtype, (B, 5))
        self.ground_params = _vec(batch.ground_params.shape[1], dtype, B)
        self.ground_stiffness = ti.field(dtype, B)
        self.ground_friction = ti.field(dtype, B)
        self.ground_damping = ti.field(dtype, B)
        self.ground_friction_reg = ti.field(dtype, B)
        self.gravity = ti.field(dtype, B)
        self.max_speed = ti.field(dtype, B)
        self.load(batch)

    def load(self, b: Batch):
        """Copy a :class:`Batch`'s parameters into the fields."""
        _put(self.rim_offset, b.rim_offset)
        _put(self.rim_mass, b.rim_mass)
        _put(self.axle_offset, b.axle_offset)
        _put(self.axle_mass, b.axle_mass)
        _put(self.axle_axis, b.axle_axis)
        _put(self.spring_rest, b.spring_rest)
        _put(self.spring_stiffness, b.spring_stiffness)
        _put(self.spring_damping, b.spring_damping)
        _put(self.inv_mass, 1.0 / b.group_mass)
        _put(self.inv_inertia, np.linalg.inv(b.group_inertia))
        _put(self.ground_params, b.ground_params)
        for k in ("ground_stiffness", "ground_friction", "ground_damping", "ground_friction_reg",
                  "gravity", "max_speed"):
            _put(getattr(self, k), getattr(b, k))

    def set(self, name: str, values) -> None:
        """Set one per-vehicle parameter field, e.g. ``set("ground_friction", mu)``, from
        an array of B values (or one value, broadcast)."""
        f = getattr(self, name)
        shape = f.shape + ((f.n,) if isinstance(f, ti.MatrixField) else ())
        _put(f, np.broadcast_to(np.asarray(values, dtype=float), shape))


@ti.data_oriented
class State:
    """Dynamic state of each rigid group (0..3 wheels, 4 body) and per-vehicle status.

    Fields:
      x: (B, 5) vec3 centre of mass, world
      v: (B, 5) vec3 velocity of the centre of mass
      L: (B, 5) vec3 angular momentum about the centre of mass
      R: (B, 5) mat3 orientation, body frame -> world
      omega: (B, 5) vec3 angular velocity (R I0^-1 R^T L)
      status: (B,) i32 0 ok, 1 diverged (then frozen)
      diverged_step: (B,) i32 step at which the vehicle diverged, -1 if it did not
      X: (B, n_points) vec3 world positions of all points, filled by ``write_points``
    """

    def __init__(self, batch: Batch, dtype):
        B = batch.n_vehicles
        self.x = _vec(3, dtype, (B, 5))
        self.v = _vec(3, dtype, (B, 5))
        self.L = _vec(3, dtype, (B, 5))
        self.R = ti.Matrix.field(3, 3, dtype, (B, 5))
        self.omega = _vec(3, dtype, (B, 5))
        self.status = ti.field(ti.i32, B)
        self.diverged_step = ti.field(ti.i32, B)
        self.X = _vec(3, dtype, (B, batch.n_points))
        self.load(batch)

    def load(self, b: Batch):
        """Set the state to a :class:`Batch`'s initial state."""
        _put(self.x, b.x)
        _put(self.v, b.v)
        _put(self.L, b.L)
        _put(self.R, b.R)
        inv_I = np.linalg.inv(b.group_inertia)
        omega = np.einsum("bgij,bgjk,bglk,bgl->bgi", b.R, inv_I, b.R, b.L)
        _put(self.omega, omega)
        self.status.fill(0)
        self.diverged_step.fill(-1)

    def to_numpy(self) -> dict:
        """Group state as NumPy arrays, batch axis first."""
        return {k: getattr(self, k).to_numpy() for k in ("x", "v", "L", "R", "omega", "status",
                                                          "diverged_step")}


@ti.data_oriented
class Control:
    """Control inputs, changeable between calls of ``step`` (e.g. by an RL policy).

    Fields:
      wheel_torque: (B, 4) drive torque on each wheel, N m
      drive_mode: (B,) i32 0 about the axle with reaction on the body, 1 external about world +y
    """

    def __init__(self, batch: Batch, dtype):
        B = batch.n_vehicles
        self.wheel_torque = ti.field(dtype, (B, 4))
        self.drive_mode = ti.field(ti.i32, B)
        self.load(batch)

    def load(self, batch: Batch) -> None:
        """Set the controls to a :class:`Batch`'s values."""
        _put(self.wheel_torque, batch.wheel_torque)
        _put(self.drive_mode, batch.drive_mode)

    def set_wheel_torque(self, torque):
        """Set the drive torque: one value, (B,) per vehicle or (B, 4) per wheel."""
        t = np.asarray(torque, dtype=float)
        B = self.wheel_torque.shape[0]
        if t.ndim == 1:
            t = t[:, None]
        _put(self.wheel_torque, np.ascontiguousarray(np.broadcast_to(t, (B, 4))))
