"""Scene files: TOML parsed into a strict, validated :class:`Scene`.

Every key is declared below with its type, default, allowed range and whether a
sweep may vary it per vehicle. Unknown keys are refused with a "did you mean"
suggestion; errors name the file, the key and the allowed range.
"""

from __future__ import annotations

import copy
import difflib
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

from .ground import BUNDLED, GroundExpressionError, parse_ground

SCENES_DIR = Path(__file__).resolve().parent.parent / "scenes"


class SceneError(ValueError):
    """A scene file or override that is invalid; the message names file and key."""


@dataclass(frozen=True)
class Key:
    """One scene value: kind is 'float', 'int', 'str', 'bool', 'vec3', 'spin' or 'torque'."""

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
        "max_speed": Key("float", 1000.0, **POS, per_vehicle=True,
                         doc="a vehicle faster than this (m/s), or non-finite, is marked diverged"),
    },
    "ground": {
        "kind": Key("str", "plane", choices=tuple(BUNDLED) + ("custom",)),
        "H": Key("str", "", doc="expression of x, y, z and [ground.params]; overrides kind"),
        "stiffness": Key("float", 2000.0, **POS, per_vehicle=True, doc="S of equation (10), N/m"),
        "friction": Key("float", 0.5, **NONNEG, per_vehicle=True, doc="Coulomb mu"),
        "damping": Key("float", 0.0, **NONNEG, per_vehicle=True,
                       doc="normal damping, N/(m/s); 0 = the paper's elastic contact"),
        "friction_reg": Key("float", 0.0, **NONNEG, per_vehicle=True,
                            doc="regularisation speed of friction (m/s); 0 = pure Coulomb"),
    },
    "vehicle": {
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
    },
    "control": {
        "wheel_torque": Key("torque", 0.0, per_vehicle=True,
                            doc="drive torque per wheel, N m (number or list of 4)"),
        "drive": Key("str", "axle", choices=("axle", "external_world_y"),
                     doc="axle: about each axle, reaction on the body; external_world_y: the "
                         "original scripts' torque about world +y on the wheels only"),
    },
}
SECTIONS = tuple(SCHEMA) + ("sweep",)


@dataclass
class Scene:
    """A validated scene: ``values[section][key]`` plus the ground's parameters."""

    values: dict
    source: str = "<scene>"

    def __getitem__(self, dotted: str):
        sec, _, key = dotted.partition(".")
        if sec == "ground" and key.startswith("params."):
            return self.values["ground"]["params"][key[7:]]
        return self.values[sec][key]

    @property
    def ground_expr(self):
        g = self.values["ground"]
        return parse_ground(g["H"], tuple(g["params"]), where=f"{self.source}: ground.H")

    @property
    def n_frames(self) -> int:
        return int(round(self["run.duration"] / self["run.frame_interval"]))

    @property
    def steps_per_frame(self) -> int:
        return max(1, int(round(self["run.frame_interval"] / self["run.dt"])))

    def per_vehicle_keys(self) -> list[str]:
        keys = [f"{s}.{k}" for s, sec in SCHEMA.items() for k, spec in sec.items() if spec.per_vehicle]
        keys += [f"ground.params.{p}" for p in self.values["ground"]["params"]]
        return keys

    def to_dict(self) -> dict:
        return copy.deepcopy(self.values)

    def with_overrides(self, overrides: dict) -> "Scene":
        raw = self.to_dict()
        if raw["ground"]["kind"] != "custom":
            raw["ground"].pop("H")          # resolved from the kind again
        for k, v in overrides.items():
            _set_dotted(raw, k, v, f"{self.source}: override")
        return validate(raw, self.source)


def _suggest(name: str, options) -> str:
    hint = difflib.get_close_matches(name, list(options), n=1, cutoff=0.5)
    return f" (did you mean '{hint[0]}'?)" if hint else ""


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
    if k == "str":
        if not isinstance(v, str):
            raise SceneError(f"{where} = {v!r}: expected a string, {spec.range_text() if spec.choices else ''}")
        if spec.choices and v not in spec.choices:
            raise SceneError(f"{where} = {v!r}: must be {spec.range_text()}{_suggest(v, spec.choices)}")
        return v
    if k == "vec3" or (k == "spin" and isinstance(v, (list, tuple))):
        if not isinstance(v, (list, tuple)) or len(v) != 3:
            raise SceneError(f"{where} = {v!r}: expected a list of 3 numbers")
        return tuple(_check_number(c, Key("float", 0), f"{where}[{i}]") for i, c in enumerate(v))
    if k == "spin":
        return _check_number(v, spec, where)
    if k == "torque":
        if isinstance(v, (list, tuple)):
            if len(v) != 4:
                raise SceneError(f"{where} = {v!r}: expected a number or a list of 4 numbers")
            return tuple(_check_number(c, Key("float", 0), f"{where}[{i}]") for i, c in enumerate(v))
        return _check_number(v, spec, where)
    raise AssertionError(k)


def validate(raw: dict, source: str = "<scene>") -> Scene:
    """Check a raw scene dict (as read from TOML) and fill in defaults."""
    if not isinstance(raw, dict):
        raise SceneError(f"{source}: a scene is a table of sections")
    for sec in raw:
        if sec not in SECTIONS:
            raise SceneError(f"{source}: unknown section [{sec}]{_suggest(sec, SECTIONS)}; "
                             f"sections are {', '.join(SECTIONS)}")
    values: dict = {}
    for sec, keys in SCHEMA.items():
        given = raw.get(sec, {})
        if not isinstance(given, dict):
            raise SceneError(f"{source}: [{sec}] must be a table")
        allowed = list(keys) + (["params"] if sec == "ground" else [])
        for k in given:
            if k not in allowed:
                raise SceneError(f"{source}: unknown key {sec}.{k}{_suggest(k, allowed)}; "
                                 f"keys of [{sec}] are {', '.join(allowed)}")
        values[sec] = {k: check_value(given.get(k, spec.default), spec, f"{source}: {sec}.{k}")
                       for k, spec in keys.items()}
    g = values["ground"]
    params_in = raw.get("ground", {}).get("params", {})
    if not isinstance(params_in, dict):
        raise SceneError(f"{source}: ground.params must be a table of numbers")
    if g["H"]:
        if g["kind"] not in ("custom",) and "kind" in raw.get("ground", {}):
            raise SceneError(f"{source}: give either ground.kind = {g['kind']!r} or ground.H, not both")
        g["kind"] = "custom"
        defaults = {}
    elif g["kind"] == "custom":
        raise SceneError(f"{source}: ground.kind = 'custom' needs ground.H = \"...\"")
    else:
        g["H"], defaults = BUNDLED[g["kind"]]
        for p in params_in:
            if p not in defaults:
                raise SceneError(f"{source}: unknown key ground.params.{p} for kind {g['kind']!r}"
                                 f"{_suggest(p, defaults)}; its parameters are "
                                 f"{', '.join(defaults) or 'none'}")
    params = dict(defaults)
    for p, v in params_in.items():
        params[p] = check_value(v, Key("float", 0.0), f"{source}: ground.params.{p}")
    g["params"] = params
    try:
        parse_ground(g["H"], tuple(params), where=f"{source}: ground.H")
    except GroundExpressionError as exc:
        raise SceneError(str(exc)) from None
    r = values["run"]
    if r["frame_interval"] < r["dt"]:
        raise SceneError(f"{source}: run.frame_interval = {r['frame_interval']} must be >= run.dt = {r['dt']}")
    if r["duration"] < r["frame_interval"]:
        raise SceneError(f"{source}: run.duration = {r['duration']} must be >= run.frame_interval")
    ratio = r["frame_interval"] / r["dt"]
    if abs(ratio - round(ratio)) > 1e-6 * ratio:
        raise SceneError(f"{source}: run.frame_interval = {r['frame_interval']} must be a whole "
                         f"number of steps of run.dt = {r['dt']} (it is {ratio:.4g})")
    sweep = raw.get("sweep", {})
    if not isinstance(sweep, dict):
        raise SceneError(f"{source}: [sweep] must be a table")
    values["sweep"] = copy.deepcopy(sweep)
    return Scene(values, source)


def parse_value(text: str):
    """Parse the right-hand side of ``--set key=value`` as a TOML value, else a string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _set_dotted(raw: dict, dotted: str, value, where: str):
    parts = dotted.split(".")
    if len(parts) < 2 or not all(parts):
        raise SceneError(f"{where}: '{dotted}' is not a dotted key like ground.friction")
    sec = parts[0]
    if sec not in SECTIONS:
        raise SceneError(f"{where}: unknown section '{sec}' in '{dotted}'{_suggest(sec, SECTIONS)}")
    node = raw.setdefault(sec, {})
    for p in parts[1:-1]:
        node = node.setdefault(p, {})
        if not isinstance(node, dict):
            raise SceneError(f"{where}: '{dotted}' does not name a table")
    node[parts[-1]] = value


def resolve_scene_path(name: str | Path | None) -> Path:
    """A path as given, or the name of a bundled scene (with or without .toml)."""
    if name is None:
        name = "plain_ground"
    p = Path(name)
    if p.exists():
        return p
    for cand in (SCENES_DIR / f"{name}.toml", SCENES_DIR / str(name)):
        if cand.exists():
            return cand
    bundled = sorted(q.stem for q in SCENES_DIR.glob("*.toml"))
    raise SceneError(f"scene '{name}' not found: not a file, nor a bundled scene "
                     f"({', '.join(bundled)}){_suggest(str(p.stem), bundled)}")


def load_scene(path: str | Path | None = None, overrides: dict | list | None = None) -> Scene:
    """Read and validate a scene file (or bundled scene name) with dotted overrides.

    ``overrides`` is a dict ``{"ground.friction": 0.9}`` or a list of ``"k=v"`` strings.
    """
    p = resolve_scene_path(path)
    try:
        raw = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"{p}: not valid TOML: {exc}") from None
    for k, v in _as_pairs(overrides):
        _set_dotted(raw, k, v, f"{p}: --set {k}")
    return validate(raw, str(p))


def _as_pairs(overrides):
    if not overrides:
        return []
    if isinstance(overrides, dict):
        return list(overrides.items())
    pairs = []
    for item in overrides:
        if "=" not in item:
            raise SceneError(f"--set {item!r}: expected key=value, e.g. ground.friction=0.9")
        k, _, v = item.partition("=")
        pairs.append((k.strip(), parse_value(v.strip())))
    return pairs
