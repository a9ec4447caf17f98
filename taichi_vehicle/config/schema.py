"""The scene schema: every key with its type, default, allowed range, and whether a sweep
may vary it per vehicle; and the checks of single values (:func:`check_value`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..errors import SceneError, suggest  # noqa: F401 (SceneError: raised by the checks, imported from here)

from ..ground import BUNDLED
from .integrators import INTEGRATORS
from ..terrain.procedural import GENERATORS

TERRAIN_GENERATORS = tuple(GENERATORS)




@dataclass(frozen=True)
class Key:
    """One scene value: kind is 'float', 'int', 'str', 'bool', 'vec3', 'spin', 'torque' or
    'schedule' (a number, or a piecewise-linear schedule ``{t = [...], value = [...]}``
    held constant before its first and after its last time)."""

    kind: str
    default: object
    lo: float | None = None          # lower bound
    lo_open: bool = False            # True: value must be > lo, else >= lo
    hi: float | None = None
    choices: tuple = ()
    per_vehicle: bool = False        # may differ between vehicles of one batch
    doc: str = ""

    def range_text(self) -> str:
        if self.choices:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        parts = []
        if self.lo is not None:
            parts.append(f"{'>' if self.lo_open else '>='} {self.lo:g}")
        if self.hi is not None:
            parts.append(f"<= {self.hi:g}")
        return " and ".join(parts) if parts else "any finite value"


POS = dict(lo=0.0, lo_open=True)
NONNEG = dict(lo=0.0)

SCHEMA: dict[str, dict[str, Key]] = {
    "run": {
        "duration": Key("float", 5.0, **POS, doc="simulated seconds"),
        "dt": Key("float", 5e-5, **POS, hi=0.01, doc="time step (s)"),
        "frame_interval": Key("float", 0.02, **POS, doc="seconds between recorded frames"),
        "vehicles": Key("int", 1, lo=1, hi=10_000_000, doc="vehicles in the batch"),
        "precision": Key("str", "f64", choices=("f32", "f64")),
        "integrator": Key("str", "semi_implicit_euler", choices=tuple(INTEGRATORS),
                          doc="semi_implicit_euler: the paper's; split_euler: the rotation split in "
                              "two halves around the forces (more accurate at larger run.dt, same "
                              "cost); implicit_spokes: split_euler with the spoke dashpots implicit, "
                              "wheels and body solved together (stable at any run.dt on damped "
                              "scenes); implicit_friction: split_euler with the rims' friction "
                              "solved at the velocity level (stick or slip, no chatter); "
                              "implicit_spokes_friction: both (the dashpots by the theta method, theta = 0.6); "
                              "see docs/ACCURACY.md"),
        "max_speed": Key("float", 1000.0, **POS, per_vehicle=True,
                         doc="a vehicle faster than this (m/s), or non-finite, is marked diverged"),
        "max_penetration": Key("float", 0.05, **POS,
                               doc="deepest penetration below the ground, as a fraction of the "
                                   "wheel radius, beyond which a run is flagged (dt too large?)"),
    },
    "ground": {
        "kind": Key("str", "plane", choices=tuple(BUNDLED) + ("custom",)),
        "H": Key("str", None, doc="expression of x, y, z and [ground.params]; replaces kind. "
                                   "Not given: the kind's expression (an empty string is an error)"),
        "stiffness": Key("float", 2000.0, **POS, per_vehicle=True, doc="S of equation (10), N/m"),
        "friction": Key("float", 0.5, **NONNEG, per_vehicle=True, doc="Coulomb mu"),
        "damping": Key("float", 0.0, **NONNEG, per_vehicle=True,
                       doc="normal damping, N/(m/s); 0 = the paper's elastic contact"),
        "friction_reg": Key("float", 0.0, **NONNEG, per_vehicle=True,
                            doc="regularisation speed of friction (m/s); 0 = pure Coulomb"),
        # terrain: what heightmap(x, y) is (kind = "heightmap", or H calling it); docs/TERRAIN.md
        "file": Key("paths", None, doc="heightmap file (.npy array of heights, or a greyscale PNG "
                                       "scaled by height_scale, 16-bit kept), relative to the scene "
                                       "file; a list of files: each vehicle's is ground.terrain_index"),
        "terrain": Key("str", None, choices=TERRAIN_GENERATORS,
                       doc="a procedural terrain instead of a file, its parameters in "
                           "[ground.terrain_params] (sweepable)"),
        "size": Key("vec2", (20.0, 20.0), lo=0.0, lo_open=True,
                    doc="[Lx, Ly]: the grid's extent, m (h[i, j] at origin + (i Lx/(nx-1), j Ly/(ny-1)))"),
        "origin": Key("vec2", (0.0, 0.0), doc="[x0, y0]: where h[0, 0] is, m"),
        "height_scale": Key("float", 1.0, doc="PNG: the height of full white, m; .npy: a factor"),
        "height_offset": Key("float", 0.0, doc="added to every height, m"),
        "resolution": Key("float", 0.1, **POS, doc="procedural terrain: grid spacing, m"),
        "seed": Key("int", 0, lo=0, hi=2**31 - 1, per_vehicle=True, doc="procedural terrain: random seed"),
        "terrain_index": Key("int", 0, lo=0, per_vehicle=True,
                             doc="which of the ground.file list a vehicle drives on"),
    },
    "vehicle": {
        "file": Key("str", None, doc="a vehicle file (config/vehicle.py): its wheels and body; a path "
                                     "relative to the scene, or a bundled vehicle (scenes/vehicles/); "
                                     "none: the paper's car from the keys below"),
        "inline": Key("table", None, doc="a vehicle file's tables in the scene ([vehicle.inline], "
                                         "[[vehicle.inline.wheel]], ...) instead of vehicle.file"),
        "rim_points": Key("int", 20, lo=3, hi=512),
        "wheel_radius": Key("float", 1.0, **POS, per_vehicle=True),
        "half_length": Key("float", 1.5, **POS, per_vehicle=True),
        "half_width": Key("float", 1.0, **POS, per_vehicle=True),
        "half_axle": Key("float", 0.25, **POS, per_vehicle=True),
        "wheel_mass": Key("float", 0.1, **POS, per_vehicle=True, doc="mass of one wheel (kg)"),
        "body_mass": Key("float", 1.0, **POS, per_vehicle=True, doc="mass of the body's 8 points"),
        "spring_stiffness": Key("float", 20.0, **POS, per_vehicle=True),
        "spring_damping": Key("float", 0.0, **NONNEG, per_vehicle=True),
        "gravity": Key("float", 9.8, **NONNEG, per_vehicle=True, doc="m/s^2 along -z"),
        "driven": Key("str", "rear", choices=("rear", "front", "all"),
                      doc="the wheels control.throttle drives"),
        "max_drive_torque": Key("float", 1.0, **NONNEG, per_vehicle=True,
                                doc="drive torque per driven wheel at throttle 1, N m"),
        "max_wheel_speed": Key("float", 0.0, **NONNEG, per_vehicle=True,
                               doc="motor limit: no drive torque beyond this wheel spin relative "
                                   "to the body, rad/s (0: no limit)"),
        "max_brake_torque": Key("float", 2.0, **NONNEG, per_vehicle=True,
                                doc="brake torque per wheel at brake 1, N m"),
        "max_steer_angle": Key("float", 30.0, **NONNEG, hi=80.0, per_vehicle=True,
                               doc="steering angle of the front wheels at steer 1, degrees"),
        "steer_rate": Key("float", 360.0, **POS, per_vehicle=True,
                          doc="fastest change of the steering angle, degrees/s"),
        "ackermann": Key("bool", False, doc="Ackermann steering: the inner front wheel turns more"),
    },
    "initial": {
        "position": Key("vec3", (0.0, 0.0, 1.0), per_vehicle=True, doc="body centre of mass"),
        "velocity": Key("vec3", (0.0, 0.0, 0.0), per_vehicle=True),
        "yaw": Key("float", 0.0, lo=-360.0, hi=360.0, per_vehicle=True,
                   doc="heading: rotation about +z, degrees (applied last)"),
        "pitch": Key("float", 0.0, lo=-180.0, hi=180.0, per_vehicle=True,
                     doc="rotation about +y, degrees (positive: nose down)"),
        "roll": Key("float", 0.0, lo=-180.0, hi=180.0, per_vehicle=True,
                    doc="rotation about +x, degrees (applied first)"),
        "wheel_spin": Key("spin", 0.0, per_vehicle=True,
                          doc="rad/s about each axle (number) or a world angular velocity [wx, wy, wz]"),
        "body_spin": Key("vec3", (0.0, 0.0, 0.0), per_vehicle=True,
                         doc="angular velocity of the whole vehicle, rad/s"),
        "place_on_ground": Key("bool", False,
                               doc="move each vehicle (all its groups) along z so that its lowest "
                                   "point just touches the ground (H = 0 there), raising or "
                                   "lowering it from initial.position"),
    },
    "control": {
        "throttle": Key("schedule", 0.0, lo=-1.0, hi=1.0, per_vehicle=True,
                        doc="drive command in [-1, 1] (torque throttle * vehicle.max_drive_torque "
                            "on the driven wheels): a number or a schedule {t = [...], value = [...]}"),
        "brake": Key("schedule", 0.0, lo=0.0, hi=1.0, per_vehicle=True,
                     doc="brake command in [0, 1] (up to brake * vehicle.max_brake_torque on the "
                         "braked wheels): a number or a schedule"),
        "steer": Key("schedule", 0.0, lo=-1.0, hi=1.0, per_vehicle=True,
                     doc="steering command in [-1, 1] (+: left; angle steer * "
                         "vehicle.max_steer_angle): a number or a schedule"),
        "throttle_delay": Key("float", 0.0, per_vehicle=True,
                              doc="shift of the throttle schedule's times, s (a sweep may vary it)"),
        "brake_delay": Key("float", 0.0, per_vehicle=True, doc="shift of the brake schedule's times, s"),
        "steer_delay": Key("float", 0.0, per_vehicle=True, doc="shift of the steer schedule's times, s"),
        "throttle_scale": Key("float", 1.0, per_vehicle=True,
                              doc="factor on the throttle schedule's values (then clipped to [-1, 1])"),
        "brake_scale": Key("float", 1.0, per_vehicle=True,
                           doc="factor on the brake schedule's values (then clipped to [0, 1])"),
        "steer_scale": Key("float", 1.0, per_vehicle=True,
                           doc="factor on the steer schedule's values (then clipped to [-1, 1])"),
        "wheel_torque": Key("torque", 0.0, per_vehicle=True,
                            doc="extra drive torque per wheel, N m (number or one a wheel), added "
                                "to the throttle's"),
        "drive": Key("str", "axle", choices=("axle", "external_world_y"),
                     doc="axle: about each axle, reaction on the body; external_world_y: the "
                         "original scripts' torque about world +y on the wheels only"),
    },
}
SECTIONS = tuple(SCHEMA) + ("sweep",)


def _check_number(v, spec: Key, where: str, integer: bool = False):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise SceneError(f"{where} = {v!r}: expected a {'whole number' if integer else 'number'}, "
                         f"{spec.range_text()}")
    if integer and (isinstance(v, float) and not v.is_integer()):
        raise SceneError(f"{where} = {v!r}: expected a whole number, {spec.range_text()}")
    if not math.isfinite(v):
        raise SceneError(f"{where} = {v!r}: must be finite")
    bad = (spec.lo is not None and (v <= spec.lo if spec.lo_open else v < spec.lo)) or (
        spec.hi is not None and v > spec.hi)
    if bad:
        raise SceneError(f"{where} = {v!r}: out of range, must be {spec.range_text()}")
    return int(v) if integer else float(v)


def check_value(v, spec: Key, where: str):
    """Convert and check one value against its :class:`Key`; raise :class:`SceneError`."""
    k = spec.kind
    if k == "float":
        return _check_number(v, spec, where)
    if k == "int":
        return _check_number(v, spec, where, integer=True)
    if k == "bool":
        if not isinstance(v, bool):
            raise SceneError(f"{where} = {v!r}: expected true or false")
        return v
    if k == "str":
        if not isinstance(v, str):
            raise SceneError(f"{where} = {v!r}: expected a string, {spec.range_text() if spec.choices else ''}")
        if spec.choices and v not in spec.choices:
            raise SceneError(f"{where} = {v!r}: must be {spec.range_text()}{suggest(v, spec.choices)}")
        return v
    if k == "table":
        if not isinstance(v, dict):
            raise SceneError(f"{where}: expected a table ([...] or {{...}})")
        return v
    if k == "vec2":
        if not isinstance(v, (list, tuple)) or len(v) != 2:
            raise SceneError(f"{where} = {v!r}: expected a list of 2 numbers")
        return tuple(_check_number(c, Key("float", 0, lo=spec.lo, lo_open=spec.lo_open), f"{where}[{i}]")
                     for i, c in enumerate(v))
    if k == "paths":
        items = [v] if isinstance(v, str) else v
        if not isinstance(items, (list, tuple)) or not items or not all(isinstance(f, str) and f for f in items):
            raise SceneError(f"{where} = {v!r}: expected a file name or a non-empty list of file names")
        return tuple(items)
    if k == "vec3" or (k == "spin" and isinstance(v, (list, tuple))):
        if not isinstance(v, (list, tuple)) or len(v) != 3:
            raise SceneError(f"{where} = {v!r}: expected a list of 3 numbers")
        return tuple(_check_number(c, Key("float", 0), f"{where}[{i}]") for i, c in enumerate(v))
    if k == "spin":
        return _check_number(v, spec, where)
    if k == "torque":
        if isinstance(v, (list, tuple)):
            if not 1 <= len(v) <= 64:
                raise SceneError(f"{where} = {v!r}: expected a number or a list of one number a wheel")
            return tuple(_check_number(c, Key("float", 0), f"{where}[{i}]") for i, c in enumerate(v))
        return _check_number(v, spec, where)
    if k == "schedule":
        if isinstance(v, dict):
            return _check_schedule(v, spec, where)
        return _check_number(v, spec, where)
    raise AssertionError(k)


MAX_KNOTS = 64


def _check_schedule(v: dict, spec: Key, where: str) -> dict:
    """``{t = [...], value = [...]}``: as many times as values (1 to MAX_KNOTS), times
    finite and not decreasing (a time given twice is a step change: the value jumps there),
    values within the key's range."""
    extra = sorted(set(v) - {"t", "value"})
    if extra:
        raise SceneError(f"{where}: unknown key {extra[0]!r} in a schedule{suggest(extra[0], ['t', 'value'])}; "
                         f"a schedule is {{t = [times, s], value = [values]}}")
    if "t" not in v or "value" not in v:
        raise SceneError(f"{where}: a schedule needs both t = [...] and value = [...]")
    t, val = v["t"], v["value"]
    if not isinstance(t, list) or not isinstance(val, list) or len(t) != len(val) or not 1 <= len(t) <= MAX_KNOTS:
        raise SceneError(f"{where}: t and value must be lists of the same length, 1 to {MAX_KNOTS} "
                         f"(got {len(t) if isinstance(t, list) else t!r} and "
                         f"{len(val) if isinstance(val, list) else val!r})")
    ts = [_check_number(x, Key("float", 0.0), f"{where}.t[{i}]") for i, x in enumerate(t)]
    vs = [_check_number(x, spec, f"{where}.value[{i}]") for i, x in enumerate(val)]
    for i in range(1, len(ts)):
        if ts[i] < ts[i - 1]:
            raise SceneError(f"{where}.t = {ts}: times must not decrease (t[{i}] = {ts[i]} < {ts[i - 1]}; "
                             f"a time given twice is a step change)")
    return {"t": ts, "value": vs}


