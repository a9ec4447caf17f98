"""Vehicle files: a vehicle's body and wheels, in TOML, strict like the scenes.

A scene names one with ``vehicle.file`` (a path, relative to the scene file, or a bundled
vehicle: ``scenes/vehicles/*.toml``, e.g. ``"trike"``); without it the vehicle is the paper's
car built from the ``[vehicle]`` keys. A file::

    name = "trike"
    description = "one steered front wheel, two driven rear wheels"
    wheelbase = 3.0              # optional: the Ackermann geometry's (default: from the wheels)

    [body]
    mass = 1.0                   # optional: replaces vehicle.body_mass
    com = [0.0, 0.0, 0.2]        # optional: its centre of mass, body frame (default: the mean of
                                 # the axle points, where its mass sits)
    box = [3.0, 2.0, 0.5]        # optional: its inertia that of a uniform box of these sides
                                 # (x, y, z, m) about the centre of mass; or
    # inertia = [0.4, 1.0, 1.2]  # its principal moments about x, y, z, kg m^2 (default:
                                 # from the axle points' masses)
    contacts = [[1.5, 1.0, 0.8], [-1.5, 1.0, 0.8]]   # optional: more points of the body the
                                 # ground pushes (body frame; massless), e.g. a roof a flipped
                                 # vehicle lands on (its axle points always are)

    [[wheel]]                    # one table a wheel, in the order of the records' wheel axis
    name = "front"
    position = [1.5, 0.0, 0.0]   # its centre in the body frame (x forward, y left, z up), m
    radius = 1.0                 # optional: default vehicle.wheel_radius
    half_axle = 0.25             # optional: default vehicle.half_axle
    mass = 0.1                   # optional: default vehicle.wheel_mass
    spring_stiffness = 200.0     # optional: its spokes' S and D (default vehicle.spring_stiffness,
    spring_damping = 20.0        # vehicle.spring_damping)
    kingpin_angle = 8.0          # optional: its steering axis' lean, degrees, top towards the centre
    caster_angle = 5.0           # line (kingpin) and rearward (caster), through the wheel's centre
                                 # (default 0: vertical); a castered axis meets the ground ahead of
                                 # the contact: the trail r tan(caster)
    driven = 0.0                 # share of vehicle.max_drive_torque at throttle 1 (0: not driven)
    braked = 1.0                 # share of vehicle.max_brake_torque at brake 1
    steer = 1.0                  # steer gain: the wheel turns gain x the steering angle (0: fixed,
                                 # negative: opposite, as a rear-steered wheel)

Several bodies joined by joints (a trailer, a rover's rockers and bogies): ``[[body]]``
tables instead of one ``[body]`` (the first is the main body: its pose is ``body_com``,
``body_R`` of the records; the others are links), each wheel naming its ``body``, and
``[[joint]]`` tables::

    [[body]]
    name = "trailer"
    mass = 0.5                   # required beside the first body
    com = [-3.0, 0.0, 0.0]       # optional where it has wheels (their axle points' mean)
    box = [2.0, 1.6, 0.3]        # or inertia; required where it has no wheels

    [[joint]]
    name = "hitch"
    type = "ball"                # ball: the two bodies share the point; pin: and an axis
    bodies = ["car", "trailer"]
    position = [-1.8, 0.0, 0.0]  # where, in the vehicle's frame (that of every position)
    axis = [0.0, 1.0, 0.0]       # a pin's axis (type = "pin")
    stiffness = 1e4              # N/m, the penalty spring holding the point together
    damping = 50.0               # N s/m
    angular_stiffness = 1e3      # N m/rad, holding a pin's axes together
    angular_damping = 5.0        # N m s/rad, on the relative spin off the axis

Every position is in one frame, the vehicle's (x forward, y left, z up); a body's offsets are
taken from its centre of mass. Joints are stiff springs and dashpots (explicit): a joint's
``stiffness`` k and ``damping`` c between bodies of reduced mass m need a time step under
2 sqrt(m / k) and 2 m / c (:func:`taichi_vehicle.config.integrators.joint_dt_limit`).

Topology (the number of wheels, bodies, joints and which body each hangs on) is one per
batch and part of the compile key; every number of a wheel is per vehicle: ``vehicle.wheel.<i>.<key>`` (``position``, ``radius``,
``half_axle``, ``mass``, ``driven``, ``braked``, ``steer``, ``spring_stiffness``,
``spring_damping``, ``kingpin_angle``, ``caster_angle``; i from 0) varies in sweeps and
``per_vehicle`` like any other per-vehicle key, as do ``vehicle.body.<j>.mass`` (j >= 1; the
first body's is ``vehicle.body_mass``) and ``vehicle.joint.<k>.<key>`` (``position``,
``stiffness``, ``damping``, ``angular_stiffness``, ``angular_damping``). The body's mass sits in its 2W axle points, as
the paper's car's, and its inertia follows from them unless ``box`` or ``inertia`` is given
(a box's inertia scales with the per-vehicle body mass; given moments do not). Steering turns
a wheel about the body's z axis through its centre, or about the axis its kingpin and caster
angles tilt (then the coupled spoke schemes are not available: they turn wheels about z).
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

from ..errors import SceneError, suggest
from .parts import JOINT_KEYS, JOINT_VALUES, bodies_of, body_index, check_connected, joints_of, table
from .schema import NONNEG, POS, Key, check_value

#: the keys of a ``[[wheel]]`` table (None: no default here, the scene's [vehicle] value)
WHEEL_KEYS = {
    "name": Key("str", ""),
    "position": Key("vec3", None),
    "radius": Key("float", None, **POS),
    "half_axle": Key("float", None, **POS),
    "mass": Key("float", None, **POS),
    "driven": Key("float", 0.0, **NONNEG),
    "braked": Key("float", 1.0, **NONNEG),
    "steer": Key("float", 0.0, lo=-1.0, hi=1.0),
    "spring_stiffness": Key("float", None, **POS),
    "spring_damping": Key("float", None, **NONNEG),
    "kingpin_angle": Key("float", None, lo=-45.0, hi=45.0),
    "caster_angle": Key("float", None, lo=-45.0, hi=45.0),
    "body": Key("str", ""),
}
#: the keys that tilt a wheel's steering axis (the kernel turns such wheels about a tilted axis)
TILT_KEYS = ("kingpin_angle", "caster_angle")
#: a wheel's per-vehicle keys, ``vehicle.wheel.<i>.<key>``, and the [vehicle] key each
#: defaults to (None: the file's value or WHEEL_KEYS' default)
WHEEL_VALUES = {"position": None, "radius": "wheel_radius", "half_axle": "half_axle", "mass": "wheel_mass",
                "driven": None, "braked": None, "steer": None, "spring_stiffness": "spring_stiffness",
                "spring_damping": "spring_damping", "kingpin_angle": None, "caster_angle": None}
TOP_KEYS = ("name", "description", "wheelbase", "body", "wheel", "joint")
#: the [vehicle] keys that describe the paper's car's layout: meaningless with a file
CAR_ONLY = ("half_length", "half_width", "driven")
MAX_WHEELS = 64


@dataclass(frozen=True)
class VehicleSpec:
    """A vehicle file, checked: ``wheels`` one dict a wheel (WHEEL_KEYS, positions as
    tuples; None where the scene's [vehicle] value applies)."""

    source: str
    name: str
    description: str
    wheels: tuple
    body_mass: float | None
    wheelbase: float | None
    body_com: tuple | None = None
    body_box: tuple | None = None
    body_inertia: tuple | None = None
    body_contacts: tuple = ()
    #: the bodies after the first (dicts of BODY_KEYS; mass, com, box, inertia, contacts)
    links: tuple = ()
    #: dicts of JOINT_KEYS, ``bodies`` as a pair of body indices (0: the first body)
    joints: tuple = ()
    body_name: str = "body"

    @property
    def n_wheels(self) -> int:
        return len(self.wheels)

    @property
    def n_bodies(self) -> int:
        return 1 + len(self.links)

    @property
    def body_names(self) -> tuple:
        return (self.body_name,) + tuple(b["name"] for b in self.links)

    def wheel_hosts(self) -> tuple:
        """The body (0..n_bodies-1) each wheel hangs on."""
        return tuple(int(w["body"]) for w in self.wheels)

    def contact_hosts(self) -> tuple:
        """The body each contact point belongs to (the first body's, then each link's)."""
        out = [0] * len(self.body_contacts)
        for j, b in enumerate(self.links, start=1):
            out += [j] * len(b["contacts"] or ())
        return tuple(out)

    def all_contacts(self) -> tuple:
        """Every body's contact points, vehicle frame, in the order of :meth:`contact_hosts`."""
        pts = list(self.body_contacts)
        for b in self.links:
            pts += list(b["contacts"] or ())
        return tuple(pts)

    @property
    def tilted_steering(self) -> bool:
        """Whether a wheel gives a kingpin or caster angle (even 0): then the kernel turns the
        steered wheels about tilted axes (a compile-time choice; per-vehicle angles need it)."""
        return any(w[k] is not None for w in self.wheels for k in TILT_KEYS)

    def topology(self) -> tuple:
        """What the compiled kernel is specialised to beyond the wheel count: the wheels'
        bodies, the contact points' bodies, each joint's (type, body a, body b), and whether
        steering axes tilt."""
        return (self.n_bodies, self.wheel_hosts(), self.contact_hosts(),
                tuple((j["type"], j["bodies"][0], j["bodies"][1]) for j in self.joints), self.tilted_steering)


def vehicles_dir(scenes_dir: Path) -> Path:
    return Path(scenes_dir) / "vehicles"


def bundled_vehicles(scenes_dir: Path) -> list[str]:
    return sorted(p.stem for p in vehicles_dir(scenes_dir).glob("*.toml"))


def resolve_vehicle_path(name: str, base: Path, scenes_dir: Path, where: str) -> Path:
    """A vehicle file (relative to ``base``, the scene's folder) or a bundled vehicle's name."""
    p = Path(name)
    for cand in ([p] if p.is_absolute() else [base / p]) + [vehicles_dir(scenes_dir) / f"{name}.toml",
                                                            vehicles_dir(scenes_dir) / name]:
        if cand.is_file():
            return cand.resolve()
    names = bundled_vehicles(scenes_dir)
    raise SceneError(f"{where}: vehicle.file = {name!r} not found: not a file, nor a bundled vehicle "
                     f"({', '.join(names)}){suggest(p.stem, names)}")


def load_vehicle(path: Path) -> VehicleSpec:
    """Read and check a vehicle file; errors name the file, the wheel and the key."""
    src = str(path)
    try:
        raw = tomllib.loads(Path(path).read_text())
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"{src}: not valid TOML: {exc}") from None
    return vehicle_from_tables(raw, src, Path(path).stem)


def vehicle_from_tables(raw: dict, src: str, default_name: str = "vehicle") -> VehicleSpec:
    """Check a vehicle's tables (a file's, or a scene's ``[vehicle.inline]``); errors name
    ``src``, the part and the key."""
    for k in raw:
        if k not in TOP_KEYS:
            raise SceneError(f"{src}: unknown key {k!r}{suggest(str(k), TOP_KEYS)}; a vehicle file has "
                             f"{', '.join(TOP_KEYS)}")
    wheels_raw = raw.get("wheel", [])
    if not isinstance(wheels_raw, list) or not wheels_raw:
        raise SceneError(f"{src}: a vehicle needs at least one [[wheel]] table")
    if len(wheels_raw) > MAX_WHEELS:
        raise SceneError(f"{src}: {len(wheels_raw)} wheels; at most {MAX_WHEELS}")
    wheels = []
    for i, w in enumerate(wheels_raw):
        where = f"{src}: wheel {i}" + (f" ({w['name']})" if isinstance(w, dict) and w.get("name") else "")
        wheel = table(w, WHEEL_KEYS, where)
        if wheel["position"] is None:
            raise SceneError(f"{where}: position = [x, y, z] (vehicle frame, m) is required")
        wheels.append(wheel)
    bodies = bodies_of(raw.get("body", {}), src)
    names = [b["name"] for b in bodies]
    for i, w in enumerate(wheels):
        w["body"] = body_index(w["body"], names, f"{src}: wheel {i}" + (f" ({w['name']})" if w["name"] else ""))
    joints = joints_of(raw.get("joint", []), names, src)
    check_connected(names, joints, src)
    for j, b in enumerate(bodies[1:], start=1):
        if not any(w["body"] == j for w in wheels) and (b["com"] is None or (b["box"] is None and b["inertia"] is None)):
            raise SceneError(f"{src}: body {j} ({b['name']}): a body without wheels needs com and box or inertia")
    body = bodies[0]
    wb = raw.get("wheelbase")
    if wb is not None:
        wb = check_value(wb, Key("float", None, **POS), f"{src}: wheelbase")
    for k in ("name", "description"):
        if k in raw and not isinstance(raw[k], str):
            raise SceneError(f"{src}: {k} must be a string")
    return VehicleSpec(source=src, name=str(raw.get("name", default_name)),
                       description=str(raw.get("description", "")), wheels=tuple(wheels),
                       body_mass=body["mass"], wheelbase=wb, body_com=body["com"], body_box=body["box"],
                       body_inertia=body["inertia"], body_contacts=body["contacts"] or (),
                       links=tuple(bodies[1:]), joints=tuple(joints), body_name=body["name"])


def wheel_keys(spec: VehicleSpec) -> list[str]:
    """The per-vehicle keys of every wheel, link body and joint of ``spec``."""
    return ([f"vehicle.wheel.{i}.{k}" for i in range(spec.n_wheels) for k in WHEEL_VALUES]
            + [f"vehicle.body.{j}.mass" for j in range(1, spec.n_bodies)]
            + [f"vehicle.joint.{k}.{key}" for k in range(len(spec.joints)) for key in JOINT_VALUES])


def part_key(dotted: str):
    """``(table, index, key)`` of ``vehicle.wheel.<i>.<key>``, ``vehicle.body.<j>.mass`` or
    ``vehicle.joint.<k>.<key>``; None for any other key."""
    parts = dotted.split(".")
    if (len(parts) != 4 or parts[0] != "vehicle" or parts[1] not in ("wheel", "body", "joint")
            or not parts[2].isdigit()):
        return None
    keys = {"wheel": WHEEL_VALUES, "body": ("mass",), "joint": JOINT_VALUES}[parts[1]]
    return (parts[1], int(parts[2]), parts[3]) if parts[3] in keys else None


def part_spec(dotted: str) -> Key | None:
    """The :class:`Key` of a wheel, link body or joint value (None: not one)."""
    pk = part_key(dotted)
    if pk is None:
        return None
    part, _, key = pk
    return {"wheel": WHEEL_KEYS, "body": {"mass": Key("float", None, **POS)}, "joint": JOINT_KEYS}[part][key]


def part_default(spec: VehicleSpec, vehicle: dict, dotted: str):
    """The value of a wheel, link body or joint key before any per-vehicle value (KeyError:
    no such part)."""
    pk = part_key(dotted)
    if pk is None:
        raise KeyError(dotted)
    part, i, key = pk
    n = {"wheel": spec.n_wheels, "body": spec.n_bodies, "joint": len(spec.joints)}[part]
    if not (i < n and (part != "body" or i >= 1)):
        raise KeyError(dotted)
    if part == "wheel":
        return wheel_default(spec, vehicle, i, key)
    v = spec.links[i - 1]["mass"] if part == "body" else spec.joints[i][key]
    return tuple(float(c) for c in v) if key == "position" else float(v)


def wheel_default(spec: VehicleSpec, vehicle: dict, i: int, key: str):
    """The value of ``vehicle.wheel.<i>.<key>`` before any per-vehicle value: the file's, else
    the scene's [vehicle] value it defaults to (a position: a tuple)."""
    v = spec.wheels[i][key]
    if key == "position":
        return tuple(float(c) for c in v)
    if v is None and WHEEL_VALUES[key] is None:       # kingpin and caster angles: 0 unless given
        return 0.0
    return float(vehicle[WHEEL_VALUES[key]] if v is None else v)
