"""Model, State and Control: the Taichi fields of a batch of B vehicles.

Static per-vehicle parameters (Model), dynamic state (State) and control inputs
(Control) are separate objects. Inside, vehicles sit in SIMD lanes (sim/packing.py): a
field of "trailing" shape T is stored as ``(capacity, *T)`` L-vectors, vehicle b being lane
``b % L`` of pack ``p0 + b // L``. That layout is private: ``get``/``put`` and the methods
below always hand out and take ``(n_vehicles, *T)`` NumPy arrays. Built with ``load=False``
the fields are made empty, for a pool (sim/pool.py) whose batches each see them through
:meth:`Bound.bound`.
"""


import copy

import numpy as np
import taichi as ti

from ..model.build import CONTROL_RANGE, CONTROLS, Batch
from ..errors import suggest
from .packing import Lanes


class Bound:
    """Lane fields that a batch reads and writes through its :class:`Lanes` (its packs of
    fields that a pool may share between batches of one kind, sim/pool.py)."""

    def bound(self, lanes: Lanes):
        """The same fields, seen by the batch at ``lanes`` (a shallow copy: the fields are
        shared, the host-side values are the copy's own)."""
        other = copy.copy(self)
        other.lanes = lanes
        return other

    def lane_fields(self) -> list:
        """Every lane field of this object, in the order they were made."""
        return [v for v in vars(self).values() if hasattr(v, "trail")]


@ti.data_oriented
class Model(Bound):
    """Static per-vehicle parameters (shapes as handed out, batch axis first).

    W is the topology's wheel count (``n_wheels``; the paper's car: 4), groups W..W+N-1 the
    N bodies (``n_bodies``; the paper's car: 1), group W the main one. Offsets of a wheel's
    axle points, kingpin and contact points are from the COM of the body they belong to.

    Fields:
      rim_offset: (B, W, n_rim, 3) body-frame offsets of rim points from their wheel's COM
      rim_mass: (B, W) mass of one rim point of each wheel
      axle_offset: (B, 2W, 3) body-frame offsets of the axle points from the body's COM
      axle_mass: (B, 2W) mass of each axle point
      axle_axis: (B, W, 3) body-frame unit axle direction of each wheel
      spring_rest: (B, W, n_rim, 2) rest length, rim point to axle end 0 / 1
      spring_stiffness, spring_damping: (B, W) S and D of each wheel's spokes
      inv_mass: (B, W + N) 1 / mass of each group (0..W-1 wheels, W.. bodies)
      inv_inertia: (B, W + N, 9) body-frame inverse inertia tensor of each group, row-major
      ground_params: (B, P) parameters of the ground expression
      ground_stiffness, ground_friction, ground_damping, ground_friction_reg: (B,)
      gravity: (B,) m/s^2 along -z
      max_speed: (B,) speed above which a vehicle is marked diverged
      wheel_driven, wheel_braked: (B, W) each wheel's share of the drive and brake torque;
        wheel_steered: (B, W) its steer gain (0 fixed, 1 the paper's front wheels)
      contact_offset: (B, C, 3) the body's extra contact points (offsets from its COM, body
        frame), only where C > 0 (a vehicle file's [body] contacts)
      kingpin: (B, W, 3) body-frame wheel centres, the steering axes (body z through them)
      wheel_lateral: (B, W) each wheel's y in the vehicle's frame (the Ackermann geometry's)
      steer_axis: (B, W, 3) unit steering axes through the wheel centres, body frame, where
        kingpin or caster angles tilt them (else None: the body's z)
      joint_anchor: (B, J, 2, 3) each joint's point from body a's / body b's COM, their frames
      joint_axis: (B, J, 2, 3) a pin's unit axis in body a's / b's frame (J > 0 only)
      joint_gain: (B, J, 4) stiffness, damping, angular stiffness, angular damping
      wheelbase: (B,) front to rear axle (Ackermann geometry)
      max_drive_torque, max_brake_torque: (B,) N m per wheel at throttle 1 / brake 1
      max_wheel_speed: (B,) rad/s relative to the body beyond which no drive torque (0: none)
      max_steer_angle: (B,) rad at steer 1; steer_rate: (B,) rad/s; ackermann: (B,) 1 or 0
    """

    SCALARS = ("ground_stiffness", "ground_friction",
               "ground_damping", "ground_friction_reg", "gravity", "max_speed", "wheelbase",
               "max_drive_torque", "max_wheel_speed", "max_brake_torque", "max_steer_angle",
               "steer_rate", "ackermann")
    ROLES = ("wheel_driven", "wheel_steered", "wheel_braked", "spring_stiffness", "spring_damping", "wheel_lateral")

    def __init__(self, batch: Batch, dtype, lanes: Lanes, load: bool = True):
        n, W, G = batch.n_rim, batch.n_wheels, batch.n_wheels + batch.n_bodies
        self.lanes, self.n_rim, self.n_wheels, self.dtype = lanes, n, W, dtype
        F = lanes.field
        self.rim_offset = F(dtype, (W, n, 3))
        self.rim_mass = F(dtype, (W,))
        self.axle_offset = F(dtype, (2 * W, 3))
        self.axle_mass = F(dtype, (2 * W,))
        self.axle_axis = F(dtype, (W, 3))
        self.spring_rest = F(dtype, (W, n, 2))
        self.inv_mass = F(dtype, (G,))
        self.inv_inertia = F(dtype, (G, 9))
        self.n_params = batch.ground_params.shape[1]
        self.ground_params = F(dtype, (self.n_params,))
        self.kingpin = F(dtype, (W, 3))
        self.n_contacts = batch.n_contacts
        self.contact_offset = F(dtype, (self.n_contacts, 3)) if self.n_contacts else None
        self.n_joints = J = batch.n_joints
        self.joint_anchor = F(dtype, (J, 2, 3)) if J else None
        self.joint_axis = F(dtype, (J, 2, 3)) if J else None
        self.joint_gain = F(dtype, (J, 4)) if J else None
        for k in self.ROLES:
            setattr(self, k, F(dtype, (W,)))
        self.steer_axis = F(dtype, (W, 3)) if batch.steer_axis is not None else None
        for k in self.SCALARS:
            setattr(self, k, F(dtype))
        if load:
            self.load(batch)

    def load(self, b: Batch) -> None:
        """Copy a :class:`Batch`'s parameters into the fields."""
        self.lanes.put_many(self.pairs(b))

    def load_rows(self, b: Batch, rows) -> None:
        """Copy the parameters of a batch of ``len(rows)`` vehicles into vehicles ``rows``."""
        self.lanes.put_rows(self.pairs(b), rows)

    def pairs(self, b: Batch) -> list:
        """(field, values) of every parameter field for a :class:`Batch`."""
        return [
            (self.rim_offset, b.rim_offset),
            (self.rim_mass, b.rim_mass),
            (self.axle_offset, b.axle_offset),
            (self.axle_mass, b.axle_mass),
            (self.axle_axis, b.axle_axis),
            (self.spring_rest, b.spring_rest),
            (self.inv_mass, 1.0 / b.group_mass),
            (self.inv_inertia, np.linalg.inv(b.group_inertia).reshape(b.n_vehicles, -1, 9)),
            (self.ground_params, b.ground_params),
            (self.kingpin, b.kingpin),
            *([(self.contact_offset, b.body_contact)] if self.n_contacts else []),
            *([(self.joint_anchor, b.joint_anchor), (self.joint_axis, b.joint_axis), (self.joint_gain, b.joint_gain)]
              if self.n_joints else []),
            *[(getattr(self, k), getattr(b, k)) for k in self.ROLES],
            *([(self.steer_axis, b.steer_axis)] if self.steer_axis is not None else []),
            *[(getattr(self, k), getattr(b, k)) for k in self.SCALARS]]

    def set(self, name: str, values) -> None:
        """Set one per-vehicle parameter, e.g. ``set("ground_friction", mu)``, from B values
        (or one value, broadcast)."""
        self.lanes.put(getattr(self, name), values)

    def get(self, name: str) -> np.ndarray:
        return self.lanes.get(getattr(self, name))


@ti.data_oriented
class State(Bound):
    """Dynamic state of each rigid group (0..W-1 wheels, W..W+N-1 bodies) and per-vehicle status.

    Fields (shapes as handed out by :meth:`to_numpy`; G = W + N groups):
      x: (B, G, 3) centre of mass, world
      v: (B, G, 3) velocity of the centre of mass
      L: (B, G, 3) angular momentum about the centre of mass
      R: (B, G, 3, 3) orientation, body frame -> world (stored row-major as 9 values)
      omega: (B, G, 3) angular velocity (R I0^-1 R^T L)
      status: (B,) i32 0 ok, 1 diverged (then frozen)
      diverged_step: (B,) i64 step at which the vehicle diverged, -1 if it did not
      max_penetration: (B,) deepest penetration of any point below the ground so far, m
      wheel_normal_force: (B, W) ground normal force on each wheel's rim at the last step, N
      steer_angle: (B,) steering angle now (rate-limited towards steer * max_steer_angle), rad
      X: (B, n_drawn, 3) world positions of all points (and the joints' points, drawn), filled
        by ``write_points``
      push_F, push_T: (B, N, 3) scratch of the kernel's substep: the force and torque on each
        body (several bodies only, linked.py)
    """

    def __init__(self, batch: Batch, dtype, lanes: Lanes, load: bool = True):
        self.lanes = lanes
        F = lanes.field
        G = batch.n_wheels + batch.n_bodies
        self.x = F(dtype, (G, 3))
        self.v = F(dtype, (G, 3))
        self.L = F(dtype, (G, 3))
        self.R = F(dtype, (G, 9))
        self.omega = F(dtype, (G, 3))
        self.status = F(ti.i32)
        self.diverged_step = F(ti.i64)
        self.max_penetration = F(dtype)
        self.wheel_normal_force = F(dtype, (batch.n_wheels,))
        self.steer_angle = F(dtype)
        self.X = F(dtype, (batch.n_drawn, 3))
        if batch.n_bodies > 1:
            self.push_F = F(dtype, (batch.n_bodies, 3))
            self.push_T = F(dtype, (batch.n_bodies, 3))
        if load:
            self.load(batch)

    def load(self, b: Batch) -> None:
        """Set the state to a :class:`Batch`'s initial state."""
        self.lanes.put_many(self.initial_pairs(b))

    def load_rows(self, b: Batch, rows) -> None:
        """Set vehicles ``rows`` to the initial state of a batch of ``len(rows)`` vehicles."""
        self.lanes.put_rows(self.initial_pairs(b), rows)

    def initial_pairs(self, b: Batch) -> list:
        """(field, values) of the initial state of a :class:`Batch`."""
        B = b.n_vehicles
        inv_I = np.linalg.inv(b.group_inertia)
        return [
            (self.x, b.x),
            (self.v, b.v),
            (self.L, b.L),
            (self.R, b.R.reshape(B, -1, 9)),
            (self.omega, np.einsum("bgij,bgjk,bglk,bgl->bgi", b.R, inv_I, b.R, b.L)),
            (self.status, 0),
            (self.diverged_step, -1),
            (self.max_penetration, 0.0),
            (self.wheel_normal_force, 0.0),
            (self.steer_angle, 0.0)]

    def to_numpy(self) -> dict:
        """Group state as NumPy arrays, batch axis first."""
        names = ("x", "v", "L", "omega", "status", "diverged_step", "max_penetration",
                 "wheel_normal_force", "steer_angle", "R")
        out = dict(zip(names, self.lanes.get_many([getattr(self, k) for k in names])))
        out["R"] = out["R"].reshape(out["R"].shape[0], -1, 3, 3)
        return out

    def points(self) -> np.ndarray:
        return self.lanes.get(self.X)


@ti.data_oriented
class Control(Bound):
    """Control inputs, changeable between calls of ``step`` (e.g. by an RL policy).

    Fields:
      schedule_t: (B, 3, K) knot times (s) of the throttle, brake and steer schedules
      schedule_v: (B, 3, K) knot values; piecewise linear in time, held before the first
        and after the last knot (a constant command has all K values equal)
      wheel_torque: (B, W) extra drive torque on each wheel, N m
      drive_mode: (B,) i32 0 about the axle with reaction on the body, 1 external about world +y
    """

    NAMES = CONTROLS                 # the schedules' rows (model/build.py)
    RANGES = CONTROL_RANGE

    def __init__(self, batch: Batch, dtype, lanes: Lanes, load: bool = True):
        self.lanes = lanes
        self.n_knots = batch.schedule_t.shape[2]
        self.schedule_t = lanes.field(dtype, (3, self.n_knots))
        self.schedule_v = lanes.field(dtype, (3, self.n_knots))
        self.n_wheels = batch.n_wheels
        self.wheel_torque = lanes.field(dtype, (batch.n_wheels,))
        self.drive_mode = lanes.field(ti.i32)
        if load:
            self.load(batch)

    def load(self, batch: Batch) -> None:
        """Set the controls to a :class:`Batch`'s values (its schedules)."""
        self._t = batch.schedule_t.copy()
        self._v = batch.schedule_v.copy()
        self.lanes.put_many([(self.schedule_t, self._t), (self.schedule_v, self._v),
                             (self.wheel_torque, batch.wheel_torque),
                             (self.drive_mode, batch.drive_mode)])

    def set(self, throttle=None, brake=None, steer=None) -> None:
        """Hold commands constant from now on: each a scalar or (B,) values (replacing that
        control's schedule). Values must be finite; they are clipped to their range
        (throttle and steer [-1, 1], brake [0, 1]). Raises ValueError naming a bad input."""
        B = self.lanes.n_vehicles
        given = {"throttle": throttle, "brake": brake, "steer": steer}
        for i, name in enumerate(self.NAMES):
            if given[name] is None:
                continue
            a = np.asarray(given[name], dtype=float)
            if a.ndim > 1 or (a.ndim == 1 and a.shape[0] != B):
                raise ValueError(f"control.set({name}=...): expected a number or {B} values, got shape {a.shape}")
            if not np.isfinite(a).all():
                bad = int(np.flatnonzero(~np.isfinite(np.broadcast_to(a, (B,))))[0])
                raise ValueError(f"control.set({name}=...): vehicle {bad} has a non-finite value")
            self._v[:, i, :] = np.clip(np.broadcast_to(a, (B,)), *self.RANGES[name])[:, None]
        self.lanes.put(self.schedule_v, self._v)

    def set_schedule(self, name: str, t, value) -> None:
        """Replace one control's schedule: ``t`` (K,) or (B, K) times, not decreasing (a
        time repeated is a step change), ``value`` of the same shape; K from 1 to this
        batch's number of knots, ``n_knots`` (fewer are padded by repeating the last knot,
        which changes nothing). Values are clipped to the control's range."""
        if name not in self.NAMES:
            raise ValueError(f"set_schedule: unknown control {name!r}{suggest(str(name), self.NAMES)}; "
                             f"controls are {', '.join(self.NAMES)}")
        i = self.NAMES.index(name)
        B, K = self.lanes.n_vehicles, self.n_knots
        try:
            t, v = np.asarray(t, dtype=float), np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"set_schedule({name!r}): times and values must be numbers") from None
        if t.ndim == 0 or t.ndim > 2 or t.shape != v.shape or (t.ndim == 2 and t.shape[0] != B):
            raise ValueError(f"set_schedule({name!r}): t and value must both have shape (k,) or ({B}, k), "
                             f"got {t.shape} and {v.shape}")
        k = t.shape[-1]
        if not 1 <= k <= K:
            raise ValueError(f"set_schedule({name!r}): {k} knots, but this simulator holds 1 to {K} "
                             f"(its scene's longest schedule; build it with Simulator(..., knots=N) for more)")
        t, v = np.broadcast_to(t, (B, k)), np.broadcast_to(v, (B, k))
        if not (np.isfinite(t).all() and np.isfinite(v).all()) or (np.diff(t, axis=1) < 0).any():
            raise ValueError(f"set_schedule({name!r}): times must be finite and not decreasing, values finite")
        self._t[:, i, :k], self._v[:, i, :k] = t, np.clip(v, *self.RANGES[name])
        self._t[:, i, k:], self._v[:, i, k:] = self._t[:, i, k - 1:k], self._v[:, i, k - 1:k]
        self.lanes.put_many([(self.schedule_t, self._t), (self.schedule_v, self._v)])

    def set_wheel_torque(self, torque) -> None:
        """Set the extra drive torque: one value, (B,) per vehicle or (B, W) per wheel."""
        t = np.asarray(torque, dtype=float)
        if t.ndim == 1:
            t = t[:, None]
        self.lanes.put(self.wheel_torque, np.broadcast_to(t, (self.lanes.n_vehicles, self.n_wheels)))
