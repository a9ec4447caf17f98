"""The builder: a scene and per-vehicle values -> NumPy geometry, topology and state.

Everything here is plain NumPy, vectorised over the batch axis (first axis, B);
:mod:`taichi_vehicle.sim.fields` copies the result into Taichi fields.

Topology is data: a batch has ``n_wheels`` wheels (W) and ``n_bodies`` bodies (N), groups
``0..W-1`` the wheels and ``W..W+N-1`` the bodies, group ``W`` (``Batch.body``) the main one;
each wheel hangs on one body (``wheel_host``), joints join bodies (``joint_*``). The paper's
car has W = 4 (front right, front left, rear right, rear left: x = +hl, +hl, -hl, -hl;
y = -hw, +hw, -hw, +hw) and N = 1.
Points: wheel w's rim points are ``w*n_rim + r``; the 2W axle points follow (each on its
wheel's body), wheel w's two axle ends being ``W*n_rim + 2*w`` (y - half_axle) and ``+ 1``
(y + half_axle); for drawing, each joint's point on its two bodies after them (``n_drawn``).
Springs: each rim point to both axle points of its wheel.

Wheel roles are data: ``wheel_driven``, ``wheel_steered`` and ``wheel_braked`` (B, W) masks
(front wheels steered, ``vehicle.driven`` driven, all braked), so another layout changes
the Model, not the kernel. Steered wheels turn about their body's z axis through their centre
(``kingpin``), or about a tilted axis (``steer_axis``: a vehicle file's kingpin and caster
angles). Controls are piecewise-linear schedules (``schedule_t``, ``schedule_v``).

Initial placement (``initial.place_on_ground``, the start-below-ground check) is in
:mod:`taichi_vehicle.model.placement`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..config.scene import Key, Scene, key_spec
from ..errors import SceneError, suggest
from ..terrain import terrain_for_batch
from .layout import car4_layout, file_layout
from .placement import ground_contact_shift

#: the paper's car: the group index of its body
BODY = 4
CONTROLS = ("throttle", "brake", "steer")        # rows of the control schedules
CONTROL_RANGE = {"throttle": (-1.0, 1.0), "brake": (0.0, 1.0), "steer": (-1.0, 1.0)}
FRONT, REAR = (0, 1), (2, 3)
DRIVEN = {"rear": REAR, "front": FRONT, "all": (0, 1, 2, 3)}


@dataclass
class Batch:
    """NumPy arrays describing B vehicles; shapes are given batch axis first."""

    n_vehicles: int
    n_rim: int
    rim_offset: np.ndarray       # (B, W, n_rim, 3) body-frame rim offsets from the wheel's COM
    rim_mass: np.ndarray         # (B, W) mass of one rim point of each wheel
    axle_offset: np.ndarray      # (B, 2W, 3) body-frame axle-point offsets from the body's COM
    axle_mass: np.ndarray        # (B, 2W)
    axle_axis: np.ndarray        # (B, W, 3) body-frame unit axle direction of each wheel
    spring_rest: np.ndarray      # (B, W, n_rim, 2) rest length of rim point -> axle end 0/1
    spring_stiffness: np.ndarray  # (B, W) S of each wheel's spokes
    spring_damping: np.ndarray   # (B, W) D of each wheel's spokes
    group_mass: np.ndarray       # (B, W + N): the wheels, then the N bodies
    group_inertia: np.ndarray    # (B, W + N, 3, 3) body-frame inertia tensor about the COM
    ground_params: np.ndarray    # (B, P) in the order of scene.ground_expr.param_names
    ground_stiffness: np.ndarray  # (B,)
    ground_friction: np.ndarray  # (B,)
    ground_damping: np.ndarray   # (B,)
    ground_friction_reg: np.ndarray  # (B,)
    gravity: np.ndarray          # (B,)
    max_speed: np.ndarray        # (B,)
    # initial state
    x: np.ndarray                # (B, W + N, 3) group centres of mass
    v: np.ndarray                # (B, W + N, 3)
    L: np.ndarray                # (B, W + N, 3) angular momentum about each COM
    R: np.ndarray                # (B, W + N, 3, 3) orientation (body frame -> world)
    # control
    wheel_torque: np.ndarray     # (B, W)
    drive_mode: np.ndarray       # (B,) int: 0 axle, 1 external_world_y
    values: dict = field(default_factory=dict)  # the per-vehicle value arrays used, by dotted key
    # (B,) vertical shift applied to initial.position by initial.place_on_ground (0 without it)
    placement_shift: np.ndarray | None = None
    # (B, C, 3) more contact points of the body (a vehicle file's [body] contacts), offsets from
    # its COM in its frame; massless, pushed by the ground like the axle points; C may be 0
    body_contact: np.ndarray | None = None
    # several bodies (a vehicle file's [[body]] tables): groups W..W+N-1 the bodies, W the main one
    wheel_host: np.ndarray | None = None      # (W,) int: the body (0..N-1) each wheel hangs on
    contact_host: np.ndarray | None = None    # (C,) int: the body each contact point belongs to
    joint_types: tuple = ()                   # (J,) "ball" or "pin"
    joint_bodies: tuple = ()                  # (J,) pairs (a, b) of body indices
    joint_anchor: np.ndarray | None = None    # (B, J, 2, 3) the joint's point from body a's / b's COM, their frames
    joint_axis: np.ndarray | None = None      # (B, J, 2, 3) a pin's unit axis in body a's / b's frame (a ball's: z)
    joint_gain: np.ndarray | None = None      # (B, J, 4) stiffness, damping, angular stiffness, angular damping
    # steering geometry: each wheel's lateral position in the vehicle's frame (Ackermann) and,
    # where the vehicle file gives kingpin or caster angles, its unit steering axis (B, W, 3)
    # in its body's frame, through its centre (None: the body's z axis)
    wheel_lateral: np.ndarray | None = None   # (B, W)
    steer_axis: np.ndarray | None = None
    #                                           (a ball joint's angular gains 0)
    # driving: wheel roles and limits (Model), schedules (Control)
    wheel_driven: np.ndarray | None = None    # (B, W) 1 where throttle drives the wheel
    wheel_steered: np.ndarray | None = None   # (B, W) 1 where the wheel steers
    wheel_braked: np.ndarray | None = None    # (B, W) 1 where the wheel brakes
    kingpin: np.ndarray | None = None         # (B, W, 3) body-frame wheel centre (steering axis)
    terrain: object = None                    # TerrainSet of a heightmap ground, else None
    terrain_index: np.ndarray | None = None   # (B,) each vehicle's terrain in it
    wheelbase: np.ndarray | None = None       # (B,) front to rear axle, for Ackermann
    max_drive_torque: np.ndarray | None = None  # (B,) N m per driven wheel at throttle 1
    max_wheel_speed: np.ndarray | None = None   # (B,) rad/s, 0: no motor limit
    max_brake_torque: np.ndarray | None = None  # (B,) N m per braked wheel at brake 1
    max_steer_angle: np.ndarray | None = None   # (B,) rad at steer 1
    steer_rate: np.ndarray | None = None        # (B,) rad/s
    ackermann: np.ndarray | None = None         # (B,) 1: Ackermann geometry
    schedule_t: np.ndarray | None = None      # (B, 3, K) knot times of throttle, brake, steer
    schedule_v: np.ndarray | None = None      # (B, 3, K) knot values

    @property
    def n_wheels(self) -> int:
        """W, the topology's wheel count (the rim offsets' second axis)."""
        return self.rim_offset.shape[1]

    @property
    def body(self) -> int:
        """The body's group index (after the wheels)."""
        return self.n_wheels

    #: the arrays that are topology, not per vehicle (no batch axis, whatever their length)
    TOPOLOGY = ("wheel_host", "contact_host")

    def per_vehicle_arrays(self) -> dict:
        """Every array with a batch axis (first), by field name."""
        return {k: v for k, v in vars(self).items()
                if isinstance(v, np.ndarray) and k not in self.TOPOLOGY and v.ndim >= 1 and v.shape[0] == self.n_vehicles}

    @property
    def n_bodies(self) -> int:
        """N, the rigid bodies beside the wheels (groups W..W+N-1; the paper's car: 1)."""
        return self.group_mass.shape[1] - self.n_wheels

    @property
    def n_joints(self) -> int:
        return len(self.joint_types)

    def hosts(self) -> np.ndarray:
        """(W,) the body each wheel hangs on (0: the main body)."""
        return np.zeros(self.n_wheels, dtype=int) if self.wheel_host is None else np.asarray(self.wheel_host)

    def contact_hosts(self) -> np.ndarray:
        """(C,) the body each extra contact point belongs to."""
        return (np.zeros(self.n_contacts, dtype=int) if self.contact_host is None
                else np.asarray(self.contact_host))

    def topology(self) -> tuple:
        """The compile-time topology beyond the wheel and contact counts: (n_bodies, the
        wheels' bodies, the contact points' bodies, each joint's (type, a, b), whether
        steering axes tilt)."""
        return (self.n_bodies, tuple(int(h) for h in self.hosts()), tuple(int(h) for h in self.contact_hosts()),
                tuple((t, int(a), int(b)) for t, (a, b) in zip(self.joint_types, self.joint_bodies)),
                self.steer_axis is not None)

    @property
    def n_points(self) -> int:
        """The points of the model: W n_rim rim points, then 2W axle points."""
        return self.n_wheels * (self.n_rim + 2)

    @property
    def n_drawn(self) -> int:
        """The points drawn and recorded (``Simulator.points``): the model's, then each
        joint's point twice (its copy on body a, then on body b), massless, for drawing."""
        return self.n_points + 2 * self.n_joints

    def joint_positions(self) -> np.ndarray:
        """(B, 2J, 3) initial world positions of each joint's two copies (a's, b's)."""
        W, J = self.n_wheels, self.n_joints
        out = np.zeros((self.n_vehicles, 2 * J, 3))
        for k, (a, b) in enumerate(self.joint_bodies):
            for side, g in enumerate((W + a, W + b)):
                out[:, 2 * k + side] = self.x[:, g] + np.einsum("bij,bj->bi", self.R[:, g], self.joint_anchor[:, k, side])
        return out

    def body_lines(self) -> np.ndarray | None:
        """(n, 2) index pairs into the drawn points of the lines that draw the bodies: each
        wheel's axle, and for each body a ring through its wheels' inner axle ends and its
        joints' points, in order around it (None for a vehicle of one body and no joints: the
        renderer's own frame through the wheels' inner axle ends, render/common.py)."""
        if self.n_bodies == 1 and self.n_joints == 0:
            return None
        W, a0 = self.n_wheels, self.n_wheels * self.n_rim
        pos = np.concatenate([self.point_positions()[0], self.joint_positions()[0]])
        R0 = self.R[0, W]
        local = (pos - self.x[0, W]) @ R0            # the vehicle's frame
        hosts = self.hosts()
        lines = [(a0 + 2 * w, a0 + 2 * w + 1) for w in range(W)]
        for j in range(self.n_bodies):
            # each wheel's inner axle end: the one nearer the vehicle's centre line
            ring = [a0 + 2 * w + int(abs(local[a0 + 2 * w + 1, 1]) < abs(local[a0 + 2 * w, 1]))
                    for w in range(W) if hosts[w] == j]
            for k, (a, b) in enumerate(self.joint_bodies):
                ring += [self.n_points + 2 * k + s for s, g in enumerate((a, b)) if g == j]
            if len(ring) < 2:
                continue
            c = local[ring, :2]
            order = np.argsort(np.arctan2(c[:, 1] - c[:, 1].mean(), c[:, 0] - c[:, 0].mean()), kind="stable")
            ring = [ring[i] for i in order]
            lines += [(ring[i], ring[(i + 1) % len(ring)]) for i in range(len(ring) if len(ring) > 2 else 1)]
        return np.array(lines, dtype=np.int64)

    def springs(self) -> np.ndarray:
        """(n_springs, 2) point indices (rim point, axle point) of every spring."""
        W = self.n_wheels
        w, r, side = np.meshgrid(np.arange(W), np.arange(self.n_rim), np.arange(2), indexing="ij")
        rim = (w * self.n_rim + r).ravel()
        axle = (W * self.n_rim + 2 * w + side).ravel()
        return np.stack([rim, axle], axis=1)

    def point_group(self) -> np.ndarray:
        """(n_points,) the group (0..W-1 wheel, W + j body j) each point belongs to."""
        W = self.n_wheels
        return np.concatenate([np.repeat(np.arange(W), self.n_rim), W + np.repeat(self.hosts(), 2)])

    def point_mass(self) -> np.ndarray:
        """(B, n_points) mass of every point."""
        return np.concatenate([np.repeat(self.rim_mass, self.n_rim, axis=1), self.axle_mass], axis=1)

    def point_offsets(self) -> np.ndarray:
        """(B, n_points, 3) body-frame offset of every point from its group's COM."""
        B = self.n_vehicles
        return np.concatenate([self.rim_offset.reshape(B, -1, 3), self.axle_offset], axis=1)

    @property
    def n_contacts(self) -> int:
        """C, the body's contact points beside its axle points (topology)."""
        return 0 if self.body_contact is None else self.body_contact.shape[1]

    def contact_positions(self) -> np.ndarray:
        """(B, C, 3) initial world positions of the body's extra contact points."""
        W = self.n_wheels
        if self.n_contacts == 0:
            return np.zeros((self.n_vehicles, 0, 3))
        if self.n_bodies == 1:
            return self.x[:, W, None] + self.body_contact @ np.swapaxes(self.R[:, W], -1, -2)
        g = W + self.contact_hosts()
        return self.x[:, g] + np.einsum("bcij,bcj->bci", self.R[:, g], self.body_contact)

    def point_positions(self) -> np.ndarray:
        """(B, n_points, 3) initial world position of every point: x + R offset of its group."""
        B, W = self.n_vehicles, self.n_wheels
        rim = self.x[:, :W, None] + self.rim_offset @ np.swapaxes(self.R[:, :W], -1, -2)
        if self.n_bodies == 1:
            axle = self.x[:, W, None] + self.axle_offset @ np.swapaxes(self.R[:, W], -1, -2)
        else:
            g = W + np.repeat(self.hosts(), 2)
            axle = self.x[:, g] + np.einsum("bpij,bpj->bpi", self.R[:, g], self.axle_offset)
        return np.concatenate([rim.reshape(B, -1, 3), axle], axis=1)


def rotation(axis: int, deg: np.ndarray) -> np.ndarray:
    """(B, 3, 3) rotations by ``deg`` degrees about coordinate axis 0 (x), 1 (y) or 2 (z)."""
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R = np.zeros(a.shape + (3, 3))
    R[..., axis, axis] = 1.0
    R[..., i, i] = c
    R[..., j, j] = c
    R[..., i, j] = -s
    R[..., j, i] = s
    return R


def inertia(offsets: np.ndarray, masses: np.ndarray) -> np.ndarray:
    """Inertia tensor sum m (|r|^2 I - r r^T); offsets (..., n, 3), masses (..., n)."""
    r2 = np.einsum("...ni,...ni->...n", offsets, offsets)
    I = np.einsum("...n,...n->...", masses, r2)[..., None, None] * np.eye(3)
    return I - np.einsum("...n,...ni,...nj->...ij", masses, offsets, offsets)


def _per_vehicle_shape(spec: Key, n_wheels: int) -> tuple:
    return {"vec3": (3,), "torque": (n_wheels,)}.get(spec.kind, ())


def resolve_values(scene: Scene, n: int, per_vehicle: dict | None) -> dict:
    """Arrays of B values for every per-vehicle key: given ones checked, others broadcast."""
    per_vehicle = {scene.canonical_key(k): v for k, v in (per_vehicle or {}).items()}  # parts by name too
    allowed = scene.per_vehicle_keys()
    W = scene.n_wheels
    out = {}
    for key in allowed:
        spec = key_spec(key)
        default = scene[key]
        if spec.kind == "schedule":
            out[key] = _schedule_values(key, default, per_vehicle.pop(key, None), n, spec)
            continue
        if spec.kind == "spin":
            shape = (3,) if isinstance(default, tuple) or np.ndim(per_vehicle.get(key, 0.0)) == 2 else ()
        else:
            shape = _per_vehicle_shape(spec, W)
        if key in per_vehicle:
            arr = np.array(per_vehicle.pop(key), dtype=float)        # a copy: never the caller's
            if spec.kind == "torque" and arr.ndim == 1:
                arr = np.repeat(arr[:, None], W, axis=1)
            if arr.shape != (n,) + shape:
                raise SceneError(f"per-vehicle {key}: expected shape {(n,) + shape}, got {arr.shape}")
        else:
            d = np.asarray(default, dtype=float)
            if spec.kind == "torque" and d.ndim == 0:
                d = np.full(W, float(d))
            if spec.kind == "spin" and shape == (3,) and d.ndim == 0:
                raise SceneError(f"per-vehicle {key}: mixing scalar and vector spins")
            arr = np.broadcast_to(d, (n,) + shape).copy()
        bad = ~np.isfinite(arr)
        if spec.lo is not None:
            bad |= (arr <= spec.lo) if spec.lo_open else (arr < spec.lo)
        if spec.hi is not None:
            bad |= arr > spec.hi
        if bad.any():
            i = int(np.argwhere(bad)[0][0])
            raise SceneError(f"per-vehicle {key}: vehicle {i} has {arr[i]!r}, must be {spec.range_text()}")
        out[key] = arr
    if per_vehicle:
        k = next(iter(per_vehicle))
        raise SceneError(f"per-vehicle key {k!r} cannot vary per vehicle{suggest(k, allowed)}; "
                         f"keys that can: {', '.join(allowed)}")
    return out


def _schedule_values(key: str, default, given, n: int, spec: Key) -> dict:
    """``{"t": (K,), "value": (B, K)}`` of a control: the scene's schedule (or constant), the
    values optionally given per vehicle as (B,) constants or (B, K) knot values."""
    t = np.asarray(default["t"] if isinstance(default, dict) else [0.0], dtype=float)
    base = np.asarray(default["value"] if isinstance(default, dict) else [default], dtype=float)
    if given is None:
        vals = np.broadcast_to(base, (n, t.size)).copy()
    else:
        arr = np.asarray(given, dtype=float)
        if arr.shape == (n,):
            arr = np.repeat(arr[:, None], t.size, axis=1)
        if arr.shape != (n, t.size):
            raise SceneError(f"per-vehicle {key}: expected shape ({n},) or ({n}, {t.size}) (one "
                             f"value per knot of the scene's schedule), got {arr.shape}")
        vals = arr
    lo, hi = spec.lo, spec.hi
    bad = ~np.isfinite(vals) | (vals < lo) | (vals > hi)
    if bad.any():
        i = int(np.argwhere(bad)[0][0])
        raise SceneError(f"per-vehicle {key}: vehicle {i} has {vals[i]!r}, must be {spec.range_text()}")
    return {"t": t, "value": vals}


def pad_knots(batch: "Batch", k: int, where: str = "") -> "Batch":
    """Pad the batch's control schedules to ``k`` knots in place by repeating each one's last
    knot (a knot repeated at the same time and value changes nothing); more knots than ``k``
    are refused."""
    have = batch.schedule_t.shape[2]
    if have > k:
        raise SceneError(f"{where}control schedules of {have} knots, but room for {k} (the knots "
                         f"this simulator was compiled for)")
    if have < k:
        reps = [1] * (have - 1) + [k - have + 1]
        batch.schedule_t = np.repeat(batch.schedule_t, reps, axis=2)
        batch.schedule_v = np.repeat(batch.schedule_v, reps, axis=2)
    return batch


def control_schedules(val: dict, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(B, 3, K) knot times and values of throttle, brake and steer with each vehicle's
    delay and scale applied (values clipped to the control's range); shorter schedules are
    padded by repeating their last knot."""
    K = max(val[f"control.{c}"]["t"].size for c in CONTROLS)
    T = np.empty((n, 3, K))
    Vv = np.empty((n, 3, K))
    for i, c in enumerate(CONTROLS):
        sch = val[f"control.{c}"]
        k = sch["t"].size
        t = sch["t"][None, :] + val[f"control.{c}_delay"][:, None]
        v = np.clip(sch["value"] * val[f"control.{c}_scale"][:, None], *CONTROL_RANGE[c])
        T[:, i, :k], Vv[:, i, :k] = t, v
        T[:, i, k:], Vv[:, i, k:] = t[:, -1:], v[:, -1:]
    return T, Vv


def steer_axis(lay) -> np.ndarray | None:
    """(B, W, 3) each wheel's unit steering axis, vehicle frame (= its body's at rest): the z
    axis leant by its caster angle rearward (top towards -x) and by its kingpin angle towards
    the vehicle's centre line (y = 0); None where the layout gives no angles."""
    if lay.kingpin_angle is None:
        return None
    side = np.sign(lay.centre[:, :, 1])
    k = np.stack([-np.tan(np.radians(lay.caster_angle)), -side * np.tan(np.radians(lay.kingpin_angle)),
                  np.ones_like(lay.caster_angle)], axis=-1)
    return k / np.linalg.norm(k, axis=-1, keepdims=True)


def build_batch(scene: Scene, n_vehicles: int | None = None, per_vehicle: dict | None = None) -> Batch:
    """Build B vehicles from ``scene``; ``per_vehicle`` maps dotted keys to arrays of B values."""
    B = int(n_vehicles if n_vehicles is not None else scene["run.vehicles"])
    if B < 1:
        raise SceneError(f"n_vehicles = {B}: must be >= 1")
    val = resolve_values(scene, B, per_vehicle)
    V = lambda k: val[k]  # noqa: E731
    n_rim = scene["vehicle.rim_points"]
    lay = car4_layout(V, B) if scene.vehicle is None else file_layout(scene.vehicle, V, B)
    W = lay.centre.shape[1]

    # Geometry in the body frame (vehicle level, x forward, z up).
    phi = 2 * np.pi * np.arange(n_rim) / n_rim
    circle = np.stack([np.cos(phi), np.zeros_like(phi), np.sin(phi)], axis=1)  # (n_rim, 3)
    rim_offset = np.broadcast_to(lay.radius[:, :, None, None] * circle, (B, W, n_rim, 3)).copy()
    corner = lay.centre
    axle = np.repeat(corner, 2, axis=1)                      # (B, 2W, 3)
    axle[:, 0::2, 1] -= lay.half_axle
    axle[:, 1::2, 1] += lay.half_axle
    rim_mass = lay.wheel_mass / n_rim
    N, hosts = lay.n_bodies, lay.hosts
    ph = np.repeat(hosts, 2)                                 # (2W,) each axle point's body
    # each body's mass spread over the axle points of its wheels (a body without wheels: none)
    per_body = np.bincount(ph, minlength=N)
    axle_mass = np.ascontiguousarray(lay.body_mass[:, ph] / (2 * W if N == 1 else per_body[ph]))
    of = lambda a, sel: a if sel.all() else a[:, sel]  # noqa: E731  (the whole array: the same sums, bit for bit)
    coms = np.empty((B, N, 3))                               # each body's centre of mass, vehicle frame
    for j in range(N):
        sel = ph == j
        coms[:, j] = (np.einsum("bn,bni->bi", of(axle_mass, sel), of(axle, sel)) / of(axle_mass, sel).sum(1)[:, None]
                      if lay.body_com[j] is None else np.broadcast_to(lay.body_com[j], (B, 3)))
    body_com = coms[:, 0]
    axle_offset = axle - coms[:, ph]
    wheel_com_body = corner - body_com[:, None, :]           # rim points are symmetric about the centre
    kingpin = corner - coms[:, hosts]                        # each wheel's centre from its body's COM
    # rest lengths: rim point (world = wheel centre + offset) to both axle ends, at rest
    rim_pos = corner[:, :, None, :] + rim_offset              # (B, W, n_rim, 3)
    ends = axle.reshape(B, W, 2, 3)
    spring_rest = np.linalg.norm(rim_pos[:, :, :, None, :] - ends[:, :, None, :, :], axis=-1)
    axis_vec = ends[:, :, 1] - ends[:, :, 0]
    axle_axis = axis_vec / np.linalg.norm(axis_vec, axis=-1, keepdims=True)

    body_mass, body_inertia = np.empty((B, N)), np.empty((B, N, 3, 3))
    for j in range(N):
        sel = ph == j
        body_mass[:, j] = of(axle_mass, sel).sum(1) if sel.any() else lay.body_mass[:, j]
        body_inertia[:, j] = (inertia(of(axle_offset, sel), of(axle_mass, sel)) if lay.body_inertia[j] is None
                              else lay.body_inertia[j])
    group_mass = np.concatenate([rim_mass * n_rim, body_mass], axis=1)
    group_inertia = np.concatenate([
        inertia(rim_offset, np.repeat(rim_mass[:, :, None], n_rim, axis=2)), body_inertia], axis=1)
    G = W + N

    # Initial pose and motion in the world frame.
    R0 = rotation(2, V("initial.yaw")) @ rotation(1, V("initial.pitch")) @ rotation(0, V("initial.roll"))
    pos = V("initial.position")
    x = np.empty((B, G, 3))
    x[:, W] = pos
    x[:, :W] = pos[:, None, :] + np.einsum("bij,bwj->bwi", R0, wheel_com_body - 0.0)
    if N > 1:
        x[:, W + 1:] = pos[:, None, :] + np.einsum("bij,bwj->bwi", R0, coms[:, 1:] - body_com[:, None, :])
    w_body = V("initial.body_spin")
    v = V("initial.velocity")[:, None, :] + np.cross(w_body[:, None, :], x - pos[:, None, :])
    spin = V("initial.wheel_spin")
    omega = np.repeat(w_body[:, None, :], G, axis=1)
    if spin.ndim == 2:                                        # world angular velocity of each wheel
        omega[:, :W] = spin[:, None, :]
    else:
        axle_world = np.einsum("bij,bwj->bwi", R0, axle_axis)
        omega[:, :W] += spin[:, None, None] * axle_world
    R = np.repeat(R0[:, None], G, axis=1)
    I_world = np.einsum("bgij,bgjk,bglk->bgil", R, group_inertia, R)
    L = np.einsum("bgij,bgj->bgi", I_world, omega)

    expr = scene.ground_expr
    P = len(expr.param_names)
    gp = np.stack([V(f"ground.params.{p}") for p in expr.param_names], axis=1) if P else np.zeros((B, 1))
    terrain, terrain_index = None, np.zeros(B, dtype=np.int64)
    if expr.uses_heightmap:         # the terrain index rides in the parameters' last column
        terrain, terrain_index = terrain_for_batch(scene, val, B)
        gp = np.concatenate([gp[:, :P], terrain_index[:, None].astype(float)], axis=1)
    drive = {"axle": 0, "external_world_y": 1}[scene["control.drive"]]
    if scene.vehicle is None:
        roles = np.zeros((3, B, W))
        roles[0][:, list(DRIVEN[scene["vehicle.driven"]])] = 1.0
        roles[1][:, list(FRONT)] = 1.0
        roles[2][:] = 1.0
    else:
        roles = np.stack([np.stack([V(f"vehicle.wheel.{i}.{k}") for i in range(W)], axis=1)
                          for k in ("driven", "steer", "braked")])
    sched_t, sched_v = control_schedules(val, B)
    contact = None                             # the bodies' extra contact points, from their COM
    if lay.contacts is not None and len(lay.contacts):
        contact = lay.contacts[None, :, :] - coms[:, lay.contact_hosts]
    J = len(lay.joints)                        # joints: their points from each body's COM
    anchor, jaxis, gain = np.zeros((B, J, 2, 3)), np.zeros((B, J, 2, 3)), np.zeros((B, J, 4))
    for k, j in enumerate(lay.joints):
        a, b = j["bodies"]
        anchor[:, k, 0], anchor[:, k, 1] = j["position"] - coms[:, a], j["position"] - coms[:, b]
        gain[:, k] = j["gain"]
        if j["axis"] is not None:
            jaxis[:, k] = j["axis"]
        else:                                  # a ball joint: a pin with no angular spring and dashpot
            jaxis[:, k] = (0.0, 0.0, 1.0)
            gain[:, k, 2:] = 0.0
    batch = Batch(
        n_vehicles=B, n_rim=n_rim, rim_offset=rim_offset, rim_mass=rim_mass,
        axle_offset=axle_offset, axle_mass=axle_mass, axle_axis=axle_axis, spring_rest=spring_rest,
        spring_stiffness=(np.repeat(V("vehicle.spring_stiffness")[:, None], W, axis=1) if lay.spring_stiffness is None
                          else lay.spring_stiffness),
        spring_damping=(np.repeat(V("vehicle.spring_damping")[:, None], W, axis=1) if lay.spring_damping is None
                        else lay.spring_damping),
        wheel_lateral=corner[:, :, 1].copy(), steer_axis=steer_axis(lay),
        group_mass=group_mass, group_inertia=group_inertia, ground_params=gp,
        ground_stiffness=V("ground.stiffness"), ground_friction=V("ground.friction"),
        ground_damping=V("ground.damping"), ground_friction_reg=V("ground.friction_reg"),
        gravity=V("vehicle.gravity"), max_speed=V("run.max_speed"),
        x=x, v=v, L=L, R=R, wheel_torque=V("control.wheel_torque"),
        drive_mode=np.full(B, drive, dtype=np.int32), values=val, placement_shift=np.zeros(B),
        wheel_driven=roles[0], wheel_steered=roles[1], wheel_braked=roles[2],
        kingpin=kingpin, wheelbase=lay.wheelbase,
        max_drive_torque=V("vehicle.max_drive_torque"), max_wheel_speed=V("vehicle.max_wheel_speed"),
        max_brake_torque=V("vehicle.max_brake_torque"),
        max_steer_angle=np.radians(V("vehicle.max_steer_angle")),
        steer_rate=np.radians(V("vehicle.steer_rate")),
        ackermann=np.full(B, float(scene["vehicle.ackermann"])),
        schedule_t=sched_t, schedule_v=sched_v, terrain=terrain, terrain_index=terrain_index,
        body_contact=contact, wheel_host=hosts.copy(),
        contact_host=None if lay.contact_hosts is None else lay.contact_hosts.copy(),
        joint_types=tuple(j["type"] for j in lay.joints), joint_bodies=tuple(tuple(j["bodies"]) for j in lay.joints),
        joint_anchor=anchor, joint_axis=jaxis, joint_gain=gain,
    )
    if scene["initial.place_on_ground"]:
        shift = ground_contact_shift(batch, scene)
        batch.x[:, :, 2] += shift[:, None]
        batch.placement_shift = shift
    return batch
