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
    driven = 0.0                 # share of vehicle.max_drive_torque at throttle 1 (0: not driven)
    braked = 1.0                 # share of vehicle.max_brake_torque at brake 1
    steer = 1.0                  # steer gain: the wheel turns gain x the steering angle (0: fixed,
                                 # negative: opposite, as a rear-steered wheel)

Topology (the number of wheels) is one per batch and part of the compile key; every number
of a wheel is per vehicle: ``vehicle.wheel.<i>.<key>`` (``position``, ``radius``,
``half_axle``, ``mass``, ``driven``, ``braked``, ``steer``; i from 0) varies in sweeps and
``per_vehicle`` like any other per-vehicle key. The body's mass sits in its 2W axle points, as
the paper's car's, and its inertia follows from them unless ``box`` or ``inertia`` is given
(a box's inertia scales with the per-vehicle body mass; given moments do not). Steering turns
a wheel about the body's z axis through its centre.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

from ..errors import SceneError, suggest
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
}
#: a wheel's per-vehicle keys, ``vehicle.wheel.<i>.<key>``, and the [vehicle] key each
#: defaults to (None: the file's value or WHEEL_KEYS' default)
WHEEL_VALUES = {"position": None, "radius": "wheel_radius", "half_axle": "half_axle", "mass": "wheel_mass",
                "driven": None, "braked": None, "steer": None}
BODY_KEYS = {"name": Key("str", "body"), "mass": Key("float", None, **POS), "com": Key("vec3", None),
             "box": Key("vec3", None), "inertia": Key("vec3", None), "contacts": Key("points", None)}
MAX_CONTACTS = 64
TOP_KEYS = ("name", "description", "wheelbase", "body", "wheel")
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

    @property
    def n_wheels(self) -> int:
        return len(self.wheels)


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


def _points(v, where: str) -> tuple:
    """A list of [x, y, z] points."""
    if not isinstance(v, list) or not v or len(v) > MAX_CONTACTS:
        raise SceneError(f"{where} = {v!r}: expected a list of 1 to {MAX_CONTACTS} points [x, y, z]")
    return tuple(check_value(p, Key("vec3", None), f"{where}[{i}]") for i, p in enumerate(v))


def _table(raw, keys: dict, where: str) -> dict:
    if not isinstance(raw, dict):
        raise SceneError(f"{where} must be a table")
    for k in raw:
        if k not in keys:
            raise SceneError(f"{where}: unknown key {k!r}{suggest(str(k), list(keys))}; keys are "
                             f"{', '.join(keys)}")
    return {k: (None if raw.get(k) is None and spec.default is None
                else _points(raw[k], f"{where}: {k}") if spec.kind == "points"
                else check_value(raw.get(k, spec.default), spec, f"{where}: {k}"))
            for k, spec in keys.items()}


def load_vehicle(path: Path) -> VehicleSpec:
    """Read and check a vehicle file; errors name the file, the wheel and the key."""
    src = str(path)
    try:
        raw = tomllib.loads(Path(path).read_text())
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"{src}: not valid TOML: {exc}") from None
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
        wheel = _table(w, WHEEL_KEYS, where)
        if wheel["position"] is None:
            raise SceneError(f"{where}: position = [x, y, z] (body frame, m) is required")
        wheels.append(wheel)
    body = _table(raw.get("body", {}), BODY_KEYS, f"{src}: [body]")
    if body["box"] is not None and body["inertia"] is not None:
        raise SceneError(f"{src}: [body]: give box or inertia, not both")
    for k in ("box", "inertia"):
        if body[k] is not None and min(body[k]) <= 0.0:
            raise SceneError(f"{src}: [body]: {k} = {list(body[k])}: every value must be > 0")
    if body["inertia"] is not None:
        a, b, c = body["inertia"]
        if a + b < c or b + c < a or a + c < b:
            raise SceneError(f"{src}: [body]: inertia = {[a, b, c]}: not the moments of a body "
                             f"(each must be at most the sum of the other two)")
    wb = raw.get("wheelbase")
    if wb is not None:
        wb = check_value(wb, Key("float", None, **POS), f"{src}: wheelbase")
    for k in ("name", "description"):
        if k in raw and not isinstance(raw[k], str):
            raise SceneError(f"{src}: {k} must be a string")
    return VehicleSpec(source=src, name=str(raw.get("name", Path(path).stem)),
                       description=str(raw.get("description", "")), wheels=tuple(wheels),
                       body_mass=body["mass"], wheelbase=wb, body_com=body["com"], body_box=body["box"],
                       body_inertia=body["inertia"], body_contacts=body["contacts"] or ())


def wheel_keys(spec: VehicleSpec) -> list[str]:
    """The per-vehicle keys of every wheel of ``spec``."""
    return [f"vehicle.wheel.{i}.{k}" for i in range(spec.n_wheels) for k in WHEEL_VALUES]


def wheel_default(spec: VehicleSpec, vehicle: dict, i: int, key: str):
    """The value of ``vehicle.wheel.<i>.<key>`` before any per-vehicle value: the file's, else
    the scene's [vehicle] value it defaults to (a position: a tuple)."""
    v = spec.wheels[i][key]
    if key == "position":
        return tuple(float(c) for c in v)
    return float(vehicle[WHEEL_VALUES[key]] if v is None else v)
