"""A vehicle's layout, per vehicle, in its own frame (x forward, y left, z up): where its wheels
are, their sizes and masses, and its bodies and joints, before the builder
(:mod:`taichi_vehicle.model.build`) turns it into points, groups and springs. The paper's
car (:func:`car4_layout`) or a vehicle file (:func:`file_layout`,
:mod:`taichi_vehicle.config.vehicle`)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: the paper's car: its wheel count, its wheels' corner signs (x, y)
N_WHEELS = 4
WHEEL_SIGNS = np.array([[1, -1], [1, 1], [-1, -1], [-1, 1]], dtype=float)


@dataclass
class Layout:
    """A vehicle's wheels and bodies, per vehicle, in the vehicle's frame (x forward, z up):
    ``centre`` (B, W, 3) wheel centres, ``radius``, ``half_axle``, ``wheel_mass`` (B, W);
    ``hosts`` (W,) the body each wheel hangs on; ``body_mass`` (B, N) of each body (spread
    over the axle points of its wheels); ``wheelbase`` (B,) of the Ackermann geometry;
    ``body_com`` and ``body_inertia``: one entry a body, None where it follows from its axle
    points ((3,) vehicle frame; (B, 3, 3) about the centre of mass); ``contacts`` (C, 3) more
    contact points and ``contact_hosts`` (C,) their bodies; ``joints``: one dict a joint
    (``type``, ``bodies`` (a, b), ``position`` (B, 3), ``axis`` (3,) or None, ``gain`` (B, 4):
    stiffness, damping, angular stiffness, angular damping)."""

    centre: np.ndarray
    radius: np.ndarray
    half_axle: np.ndarray
    wheel_mass: np.ndarray
    body_mass: np.ndarray
    wheelbase: np.ndarray
    hosts: np.ndarray
    body_com: list
    body_inertia: list
    contacts: np.ndarray | None = None
    contact_hosts: np.ndarray | None = None
    joints: list = field(default_factory=list)
    #: (B, W) each wheel's spokes' S and D (None: the vehicle's, vehicle.spring_*)
    spring_stiffness: np.ndarray | None = None
    spring_damping: np.ndarray | None = None
    #: (B, W) each wheel's kingpin and caster angles, degrees (None: vertical steering axes,
    #: a compile-time choice: the file gives no angle)
    kingpin_angle: np.ndarray | None = None
    caster_angle: np.ndarray | None = None

    @property
    def n_bodies(self) -> int:
        return self.body_mass.shape[1]


def car4_layout(V, B: int) -> Layout:
    """The paper's car from the scene's ``vehicle.*`` values ``V(key)`` (B,): four wheels at
    the corners (+-half_length, +-half_width), one body."""
    hl, hw = V("vehicle.half_length"), V("vehicle.half_width")
    corner = np.zeros((B, N_WHEELS, 3))
    corner[..., 0] = WHEEL_SIGNS[:, 0] * hl[:, None]
    corner[..., 1] = WHEEL_SIGNS[:, 1] * hw[:, None]
    each = lambda k: np.repeat(V(k)[:, None], N_WHEELS, axis=1)  # noqa: E731
    return Layout(centre=corner, radius=each("vehicle.wheel_radius"), half_axle=each("vehicle.half_axle"),
                  wheel_mass=each("vehicle.wheel_mass"), body_mass=V("vehicle.body_mass")[:, None],
                  wheelbase=2.0 * hl, hosts=np.zeros(N_WHEELS, dtype=int), body_com=[None], body_inertia=[None])


def _inertia(body: dict, m: np.ndarray, B: int):
    """(B, 3, 3) a body's given inertia (a box's scales with its per-vehicle mass ``m``), or None."""
    if body.get("box") is not None:
        a, b, c = (float(v) ** 2 for v in body["box"])
        return (m / 12.0)[:, None, None] * np.diag([b + c, a + c, a + b])[None]
    if body.get("inertia") is not None:
        return np.broadcast_to(np.diag(np.asarray(body["inertia"], dtype=float)), (B, 3, 3)).copy()
    return None


def file_layout(spec, V, B: int) -> Layout:
    """A vehicle file's wheels, bodies and joints (:mod:`taichi_vehicle.config.vehicle`), each
    number per vehicle (``vehicle.wheel.<i>.<key>``, ``vehicle.body.<j>.mass``,
    ``vehicle.joint.<k>.<key>``); the Ackermann wheelbase the file's, else the distance from
    the steered wheels to the fixed ones along x (their means)."""
    W = spec.n_wheels
    each = lambda k: np.stack([V(f"vehicle.wheel.{i}.{k}") for i in range(W)], axis=1)  # noqa: E731
    centre = each("position")                                # (B, W, 3)
    if spec.wheelbase is not None:
        wb = np.full(B, spec.wheelbase)
    else:
        x = centre[0, :, 0]
        steered = np.array([w["steer"] != 0.0 for w in spec.wheels])
        wb = np.full(B, abs(x[steered].mean() - x[~steered].mean()) if steered.any() and (~steered).any()
                     else max(np.ptp(x), 1e-3))
    masses = [V("vehicle.body_mass")] + [V(f"vehicle.body.{j}.mass") for j in range(1, spec.n_bodies)]
    first = {"box": spec.body_box, "inertia": spec.body_inertia, "com": spec.body_com}
    bodies = [first] + list(spec.links)
    joints = []
    for k, j in enumerate(spec.joints):
        jv = lambda key: V(f"vehicle.joint.{k}.{key}")  # noqa: E731
        axis = None if j["axis"] is None else np.asarray(j["axis"], dtype=float) / np.linalg.norm(j["axis"])
        joints.append({"type": j["type"], "bodies": j["bodies"], "position": jv("position"), "axis": axis,
                       "gain": np.stack([jv("stiffness"), jv("damping"), jv("angular_stiffness"),
                                         jv("angular_damping")], axis=1)})
    return Layout(centre=centre, radius=each("radius"), half_axle=each("half_axle"), wheel_mass=each("mass"),
                  body_mass=np.stack(masses, axis=1), wheelbase=wb, hosts=np.asarray(spec.wheel_hosts(), dtype=int),
                  body_com=[None if b["com"] is None else np.asarray(b["com"], dtype=float) for b in bodies],
                  body_inertia=[_inertia(b, m, B) for b, m in zip(bodies, masses)],
                  contacts=np.asarray(spec.all_contacts(), dtype=float).reshape(-1, 3),
                  contact_hosts=np.asarray(spec.contact_hosts(), dtype=int), joints=joints,
                  spring_stiffness=each("spring_stiffness"), spring_damping=each("spring_damping"),
                  **({"kingpin_angle": each("kingpin_angle"), "caster_angle": each("caster_angle")}
                     if spec.tilted_steering else {}))
