"""Model, State and Control: the Taichi fields of a batch of B vehicles.

Static per-vehicle parameters (Model), dynamic state (State) and control inputs
(Control) are separate objects. Inside, vehicles sit in SIMD lanes: a field of
"trailing" shape T is stored as ``(n_packs, *T)`` L-vectors, vehicle b being lane
``b % L`` of pack ``b // L`` (a short last pack is padded with copies of the last
vehicle). That layout is private: ``get``/``put`` and the methods below always
hand out and take ``(n_vehicles, *T)`` NumPy arrays.
"""


import numpy as np
import taichi as ti

from ..model.build import CONTROL_RANGE, CONTROLS, Batch
from ..errors import suggest

_NP = {ti.f32: np.float32, ti.f64: np.float64, ti.i32: np.int32, ti.i64: np.int64}


@ti.kernel
def _put_all(fields: ti.template(), offsets: ti.template(), L: ti.template(), flat: ti.types.ndarray()):
    """fields[k][I][l] = flat[offsets[k] + (linear index of I) * L + l] for every field."""
    for k in ti.static(range(len(fields))):
        f = ti.static(fields[k])
        for I in ti.grouped(f):
            lin = 0
            for d in ti.static(range(len(f.shape))):
                lin = lin * f.shape[d] + I[d]
            for j in ti.static(range(L)):
                f[I][j] = ti.cast(flat[offsets[k] + lin * L + j], f.dtype)


@ti.kernel
def _get_all(fields: ti.template(), offsets: ti.template(), L: ti.template(), flat: ti.types.ndarray()):
    """flat[offsets[k] + (linear index of I) * L + l] = fields[k][I][l] for every field."""
    for k in ti.static(range(len(fields))):
        f = ti.static(fields[k])
        for I in ti.grouped(f):
            lin = 0
            for d in ti.static(range(len(f.shape))):
                lin = lin * f.shape[d] + I[d]
            for j in ti.static(range(L)):
                flat[offsets[k] + lin * L + j] = ti.cast(f[I][j], ti.f64)


@ti.func
def _put_row(f: ti.template(), pk, e, lane, L: ti.template(), value):
    """f[pk, (e as an index of f's trailing shape)][lane] = value."""
    trail = ti.static(f.shape[1:])
    if ti.static(len(trail) == 0):
        for j in ti.static(range(L)):
            if j == lane:
                f[pk][j] = ti.cast(value, f.dtype)
    elif ti.static(len(trail) == 1):
        for j in ti.static(range(L)):
            if j == lane:
                f[pk, e][j] = ti.cast(value, f.dtype)
    elif ti.static(len(trail) == 2):
        for j in ti.static(range(L)):
            if j == lane:
                f[pk, e // trail[1], e % trail[1]][j] = ti.cast(value, f.dtype)
    else:
        for j in ti.static(range(L)):
            if j == lane:
                f[pk, e // (trail[1] * trail[2]), (e // trail[2]) % trail[1], e % trail[2]][j] = ti.cast(value, f.dtype)


@ti.kernel
def _put_rows(fields: ti.template(), offsets: ti.template(), sizes: ti.template(), L: ti.template(),
              rows: ti.types.ndarray(), flat: ti.types.ndarray()):
    """Vehicle rows[i] of every field k <- flat[offsets[k] + i * sizes[k] + e], e over the
    field's trailing entries (row-major)."""
    for k in ti.static(range(len(fields))):
        f = ti.static(fields[k])
        for i, e in ti.ndrange(rows.shape[0], sizes[k]):
            b = rows[i]
            _put_row(f, b // L, e, b % L, L, flat[offsets[k] + i * sizes[k] + e])


@ti.data_oriented
class Lanes:
    """Packing of B vehicles into ``n_packs`` packs of L lanes."""

    def __init__(self, n_vehicles: int, lanes: int):
        self.n_vehicles, self.L = int(n_vehicles), int(lanes)
        self.n_packs = -(-self.n_vehicles // self.L)

    def field(self, dtype, trail=()):
        """A lane field holding ``(n_vehicles, *trail)`` values."""
        f = ti.Vector.field(self.L, dtype, shape=(self.n_packs, *trail))
        f.trail = tuple(trail)
        return f

    def pack(self, f, arr) -> np.ndarray:
        """``(n_vehicles, *trail)`` values (or a broadcastable array) in lane field f's
        layout, ``(n_packs, *trail, L)``."""
        B, L = self.n_vehicles, self.L
        a = np.broadcast_to(np.asarray(arr), (B, *f.trail))
        pad = self.n_packs * L - B
        if pad:
            a = np.concatenate([a, np.repeat(a[-1:], pad, axis=0)])
        return np.moveaxis(a.reshape(self.n_packs, L, *f.trail), 1, -1)

    def put(self, f, arr) -> None:
        """Copy ``(n_vehicles, *trail)`` values (or a broadcastable array) into lane field f."""
        f.from_numpy(np.ascontiguousarray(self.pack(f, arr), dtype=_NP[f.dtype]))

    def put_many(self, pairs) -> None:
        """:meth:`put` for several ``(field, values)`` pairs in one kernel launch (Taichi
        compiles a copy kernel per field for ``from_numpy``: 26 of them cost ~0.4 s at
        every start). Values travel as float64, exact for the i32 fields too."""
        fields, chunks, offsets, off = [], [], [], 0
        for f, arr in pairs:
            packed = np.asarray(self.pack(f, arr), dtype=np.float64).ravel()
            fields.append(f)
            chunks.append(packed)
            offsets.append(off)
            off += packed.size
        _put_all(tuple(fields), tuple(offsets), self.L, np.concatenate(chunks))

    def put_rows(self, pairs, rows) -> None:
        """Set only the vehicles ``rows`` (n,) of several fields, in one launch: each pair is
        ``(field, values)`` with values of shape ``(n, *trail)`` (or broadcastable)."""
        rows = np.ascontiguousarray(rows, dtype=np.int32)
        if rows.size == 0:
            return
        fields, chunks, offsets, sizes, off = [], [], [], [], 0
        for f, arr in pairs:
            size = int(np.prod(f.trail)) if f.trail else 1
            a = np.broadcast_to(np.asarray(arr, dtype=np.float64), (rows.size, *f.trail)).reshape(rows.size, size)
            fields.append(f)
            chunks.append(a.ravel())
            offsets.append(off)
            sizes.append(size)
            off += a.size
        _put_rows(tuple(fields), tuple(offsets), tuple(sizes), self.L, rows, np.concatenate(chunks))

    def get_many(self, fields) -> list:
        """:meth:`get` of several fields in one launch (values as float64; exact for the i32
        and float fields)."""
        offsets, shapes, off = [], [], 0
        for f in fields:
            shape = (self.n_packs, *f.trail, self.L)
            offsets.append(off)
            shapes.append(shape)
            off += int(np.prod(shape))
        flat = np.empty(off, dtype=np.float64)
        _get_all(tuple(fields), tuple(offsets), self.L, flat)
        out = []
        for f, o, shape in zip(fields, offsets, shapes):
            a = self.unpack(flat[o:o + int(np.prod(shape))].reshape(shape))
            out.append(a.astype(_NP[f.dtype]) if f.dtype in _NP else a)
        return out

    def get(self, f, lead: int = 0) -> np.ndarray:
        """Values of lane field f as ``(*lead_dims, n_vehicles, *trail)``; ``lead`` counts the
        field's leading non-vehicle axes (e.g. the frame axis of a record buffer)."""
        return self.unpack(f.to_numpy(), lead)

    def unpack(self, a: np.ndarray, lead: int = 0) -> np.ndarray:
        """``(*lead, n_packs, *trail, L)`` lane-packed values -> ``(*lead, n_vehicles, *trail)``."""
        a = np.moveaxis(a, -1, lead + 1)                   # (*lead, n_packs, L, *trail)
        shape = a.shape[:lead] + (self.n_packs * self.L,) + a.shape[lead + 2:]
        return a.reshape(shape)[(slice(None),) * lead + (slice(0, self.n_vehicles),)]


@ti.data_oriented
class Model:
    """Static per-vehicle parameters (shapes as handed out, batch axis first).

    Fields:
      rim_offset: (B, 4, n_rim, 3) body-frame offsets of rim points from their wheel's COM
      rim_mass: (B, 4) mass of one rim point of each wheel
      axle_offset: (B, 8, 3) body-frame offsets of the axle points from the body's COM
      axle_mass: (B, 8) mass of each axle point
      axle_axis: (B, 4, 3) body-frame unit axle direction of each wheel
      spring_rest: (B, 4, n_rim, 2) rest length, rim point to axle end 0 / 1
      spring_stiffness, spring_damping: (B,) S and D of every spoke
      inv_mass: (B, 5) 1 / mass of each group (0..3 wheels, 4 body)
      inv_inertia: (B, 5, 9) body-frame inverse inertia tensor of each group, row-major
      ground_params: (B, P) parameters of the ground expression
      ground_stiffness, ground_friction, ground_damping, ground_friction_reg: (B,)
      gravity: (B,) m/s^2 along -z
      max_speed: (B,) speed above which a vehicle is marked diverged
      wheel_driven, wheel_steered, wheel_braked: (B, 4) wheel roles, 1 or 0
      kingpin: (B, 4, 3) body-frame wheel centres, the steering axes (body z through them)
      wheelbase: (B,) front to rear axle (Ackermann geometry)
      max_drive_torque, max_brake_torque: (B,) N m per wheel at throttle 1 / brake 1
      max_wheel_speed: (B,) rad/s relative to the body beyond which no drive torque (0: none)
      max_steer_angle: (B,) rad at steer 1; steer_rate: (B,) rad/s; ackermann: (B,) 1 or 0
    """

    SCALARS = ("spring_stiffness", "spring_damping", "ground_stiffness", "ground_friction",
               "ground_damping", "ground_friction_reg", "gravity", "max_speed", "wheelbase",
               "max_drive_torque", "max_wheel_speed", "max_brake_torque", "max_steer_angle",
               "steer_rate", "ackermann")
    ROLES = ("wheel_driven", "wheel_steered", "wheel_braked")

    def __init__(self, batch: Batch, dtype, lanes: Lanes):
        n = batch.n_rim
        self.lanes, self.n_rim, self.dtype = lanes, n, dtype
        F = lanes.field
        self.rim_offset = F(dtype, (4, n, 3))
        self.rim_mass = F(dtype, (4,))
        self.axle_offset = F(dtype, (8, 3))
        self.axle_mass = F(dtype, (8,))
        self.axle_axis = F(dtype, (4, 3))
        self.spring_rest = F(dtype, (4, n, 2))
        self.inv_mass = F(dtype, (5,))
        self.inv_inertia = F(dtype, (5, 9))
        self.n_params = batch.ground_params.shape[1]
        self.ground_params = F(dtype, (self.n_params,))
        self.kingpin = F(dtype, (4, 3))
        for k in self.ROLES:
            setattr(self, k, F(dtype, (4,)))
        for k in self.SCALARS:
            setattr(self, k, F(dtype))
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
            (self.inv_inertia, np.linalg.inv(b.group_inertia).reshape(b.n_vehicles, 5, 9)),
            (self.ground_params, b.ground_params),
            (self.kingpin, b.kingpin),
            *[(getattr(self, k), getattr(b, k)) for k in self.ROLES],
            *[(getattr(self, k), getattr(b, k)) for k in self.SCALARS]]

    def set(self, name: str, values) -> None:
        """Set one per-vehicle parameter, e.g. ``set("ground_friction", mu)``, from B values
        (or one value, broadcast)."""
        self.lanes.put(getattr(self, name), values)

    def get(self, name: str) -> np.ndarray:
        return self.lanes.get(getattr(self, name))


@ti.data_oriented
class State:
    """Dynamic state of each rigid group (0..3 wheels, 4 body) and per-vehicle status.

    Fields (shapes as handed out by :meth:`to_numpy`):
      x: (B, 5, 3) centre of mass, world
      v: (B, 5, 3) velocity of the centre of mass
      L: (B, 5, 3) angular momentum about the centre of mass
      R: (B, 5, 3, 3) orientation, body frame -> world (stored row-major as 9 values)
      omega: (B, 5, 3) angular velocity (R I0^-1 R^T L)
      status: (B,) i32 0 ok, 1 diverged (then frozen)
      diverged_step: (B,) i64 step at which the vehicle diverged, -1 if it did not
      max_penetration: (B,) deepest penetration of any point below the ground so far, m
      wheel_normal_force: (B, 4) ground normal force on each wheel's rim at the last step, N
      steer_angle: (B,) steering angle now (rate-limited towards steer * max_steer_angle), rad
      X: (B, n_points, 3) world positions of all points, filled by ``write_points``
    """

    def __init__(self, batch: Batch, dtype, lanes: Lanes):
        self.lanes = lanes
        F = lanes.field
        self.x = F(dtype, (5, 3))
        self.v = F(dtype, (5, 3))
        self.L = F(dtype, (5, 3))
        self.R = F(dtype, (5, 9))
        self.omega = F(dtype, (5, 3))
        self.status = F(ti.i32)
        self.diverged_step = F(ti.i64)
        self.max_penetration = F(dtype)
        self.wheel_normal_force = F(dtype, (4,))
        self.steer_angle = F(dtype)
        self.X = F(dtype, (batch.n_points, 3))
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
            (self.R, b.R.reshape(B, 5, 9)),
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
        out["R"] = out["R"].reshape(-1, 5, 3, 3)
        return out

    def points(self) -> np.ndarray:
        return self.lanes.get(self.X)


@ti.data_oriented
class Control:
    """Control inputs, changeable between calls of ``step`` (e.g. by an RL policy).

    Fields:
      schedule_t: (B, 3, K) knot times (s) of the throttle, brake and steer schedules
      schedule_v: (B, 3, K) knot values; piecewise linear in time, held before the first
        and after the last knot (a constant command has all K values equal)
      wheel_torque: (B, 4) extra drive torque on each wheel, N m
      drive_mode: (B,) i32 0 about the axle with reaction on the body, 1 external about world +y
    """

    NAMES = CONTROLS                 # the schedules' rows (model/build.py)
    RANGES = CONTROL_RANGE

    def __init__(self, batch: Batch, dtype, lanes: Lanes):
        self.lanes = lanes
        self.n_knots = batch.schedule_t.shape[2]
        self.schedule_t = lanes.field(dtype, (3, self.n_knots))
        self.schedule_v = lanes.field(dtype, (3, self.n_knots))
        self.wheel_torque = lanes.field(dtype, (4,))
        self.drive_mode = lanes.field(ti.i32)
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
        """Set the extra drive torque: one value, (B,) per vehicle or (B, 4) per wheel."""
        t = np.asarray(torque, dtype=float)
        if t.ndim == 1:
            t = t[:, None]
        self.lanes.put(self.wheel_torque, np.broadcast_to(t, (self.lanes.n_vehicles, 4)))
