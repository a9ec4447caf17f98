"""Scene files: TOML parsed into a strict, validated :class:`Scene`.

Every key is declared in :mod:`taichi_vehicle.config.schema` with its type, default, allowed range
and whether a sweep may vary it per vehicle. Unknown keys are refused with a "did you
mean" suggestion; errors name the file, the key and the allowed range.
"""

from __future__ import annotations

import ast
import copy
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

from ..ground import BUNDLED, GroundExpressionError, parse_ground
from ..terrain import TerrainError, validate_params
from .integrators import TILT_SCHEMES
from .vehicle import (CAR_ONLY, VehicleSpec, load_vehicle, part_default, part_spec, resolve_vehicle_path,
                      vehicle_from_tables, wheel_keys)
from .schema import (NONNEG, POS, SCHEMA, SECTIONS, TERRAIN_GENERATORS, Key, SceneError, _check_number,  # noqa: F401
                     suggest, check_value)

def _scenes_dir() -> Path:
    """The bundled scenes: package data ``taichi_vehicle.scenes`` (the checkout's top-level
    ``scenes/``, mapped into the package by pyproject.toml, so a plain ``pip install``
    has them), else the checkout's folder when the package is run from its source tree
    without being installed."""
    try:
        return Path(str(resources.files("taichi_vehicle.scenes")))
    except ModuleNotFoundError:
        return Path(__file__).resolve().parents[2] / "scenes"


SCENES_DIR = _scenes_dir()



@dataclass
class Scene:
    """A validated scene: ``values[section][key]`` plus the ground's parameters.

    ``warnings`` are things worth telling the user that are not errors (e.g. an empty scene
    file running the defaults), one sentence each, for the command line to print and record.
    """

    values: dict
    source: str = "<scene>"
    warnings: list[str] = field(default_factory=list)

    def __getitem__(self, dotted: str):
        sec, _, key = dotted.partition(".")
        if sec == "vehicle" and key.startswith(("wheel.", "body.", "joint.")):
            return self._part_value(dotted)
        if sec == "ground" and key.startswith("params."):
            return self.values["ground"]["params"][key[7:]]
        if sec == "ground" and key.startswith("terrain_params."):
            return self.values["ground"]["terrain_params"][key[15:]]
        return self.values[sec][key]

    @property
    def ground_expr(self):
        g = self.values["ground"]
        return parse_ground(g["H"], tuple(g["params"]), where=f"{self.source}: ground.H")

    @property
    def has_sweep(self) -> bool:
        """True when the scene has a non-empty [sweep] table (``taichi-vehicle sweep`` runs it;
        ``run`` ignores it)."""
        return bool(self.values.get("sweep"))

    @property
    def n_frames(self) -> int:
        return int(round(self["run.duration"] / self["run.frame_interval"]))

    @property
    def steps_per_frame(self) -> int:
        return max(1, int(round(self["run.frame_interval"] / self["run.dt"])))

    @property
    def vehicle(self) -> VehicleSpec | None:
        """The vehicle file's contents (``vehicle.file``), or None for the paper's car."""
        path, inline = self.values["vehicle"]["file"], self.values["vehicle"]["inline"]
        if path is None and inline is None:
            return None
        src = path if inline is None else f"{self.source}: [vehicle.inline]"
        cached = self.__dict__.get("_vehicle")
        if cached is None or cached.source != src or (inline is not None and self.__dict__.get("_inline") != inline):
            cached = self.__dict__["_vehicle"] = (load_vehicle(Path(path)) if inline is None
                                                  else vehicle_from_tables(inline, src, "inline"))
            self.__dict__["_inline"] = inline
        return cached

    @property
    def n_wheels(self) -> int:
        """The vehicle's wheel count (its topology; the paper's car: 4)."""
        return 4 if self.vehicle is None else self.vehicle.n_wheels

    @property
    def n_contacts(self) -> int:
        """The body's contact points beside its axle points (topology; the paper's car: 0)."""
        return 0 if self.vehicle is None else len(self.vehicle.body_contacts)

    @property
    def n_bodies(self) -> int:
        """The vehicle's rigid bodies beside its wheels (topology; the paper's car: 1)."""
        return 1 if self.vehicle is None else self.vehicle.n_bodies

    @property
    def topology(self) -> tuple:
        """(n_bodies, each wheel's body, each contact point's body, each joint's (type, a, b)):
        what a compiled kernel is specialised to beyond the wheel and contact counts."""
        if self.vehicle is None:
            return (1, (0,) * 4, (), (), False)
        return self.vehicle.topology()

    def canonical_key(self, dotted: str) -> str:
        """A wheel, body or joint key with the part named (``vehicle.body.trailer.mass``,
        ``vehicle.wheel.front_left.radius``) as its index form (``vehicle.body.1.mass``); any
        other key as it is."""
        parts = dotted.split(".")
        spec = self.vehicle
        if (spec is None or len(parts) != 4 or parts[0] != "vehicle" or parts[2].isdigit()
                or parts[1] not in ("wheel", "body", "joint")):
            return dotted
        names = {"wheel": [w["name"] for w in spec.wheels], "body": list(spec.body_names),
                 "joint": [j["name"] for j in spec.joints]}[parts[1]]
        if parts[2] in names and parts[2] != "":
            return ".".join([parts[0], parts[1], str(names.index(parts[2])), parts[3]])
        return dotted

    def _part_value(self, dotted: str):
        """A vehicle file's wheel, link body or joint value (``vehicle.wheel.2.radius``)."""
        if self.vehicle is None:
            raise KeyError(dotted)
        return part_default(self.vehicle, self.values["vehicle"], dotted)

    def per_vehicle_keys(self) -> list[str]:
        keys = [f"{s}.{k}" for s, sec in SCHEMA.items() for k, spec in sec.items() if spec.per_vehicle]
        if self.vehicle is not None:
            keys += wheel_keys(self.vehicle)
        keys += [f"ground.params.{p}" for p in self.values["ground"]["params"]]
        keys += [f"ground.terrain_params.{p}" for p, v in self.values["ground"]["terrain_params"].items()
                 if isinstance(v, (int, float)) and not isinstance(v, bool)]
        return keys

    def to_dict(self) -> dict:
        return copy.deepcopy(self.values)

    def with_overrides(self, overrides: dict) -> "Scene":
        """This scene with dotted overrides, validated again. An override of ``ground.H``
        replaces the ground's kind, one of ``ground.kind`` its expression (see
        :func:`load_scene`); the warnings are kept."""
        raw = self.to_dict()
        if raw["ground"]["kind"] != "custom":
            raw["ground"].pop("H")          # resolved from the kind again
        pairs = list(overrides.items())
        apply_ground_precedence(raw, pairs, self.source, "override")
        for k, v in pairs:
            set_dotted(raw, k, v, f"{self.source}: override")
        out = validate(raw, self.source)
        out.warnings = list(self.warnings)
        return out


def validate(raw: dict, source: str = "<scene>") -> Scene:
    """Check a raw scene dict (as read from TOML) and fill in defaults."""
    if not isinstance(raw, dict):
        raise SceneError(f"{source}: a scene is a table of sections")
    for sec in raw:
        if sec not in SECTIONS:
            raise SceneError(f"{source}: unknown section [{sec}]{suggest(sec, SECTIONS)}; "
                             f"sections are {', '.join(SECTIONS)}")
    values: dict = {}
    for sec, keys in SCHEMA.items():
        given = raw.get(sec, {})
        if not isinstance(given, dict):
            raise SceneError(f"{source}: [{sec}] must be a table")
        allowed = list(keys) + (["params", "terrain_params"] if sec == "ground" else [])
        for k in given:
            if k not in allowed:
                raise SceneError(f"{source}: unknown key {sec}.{k}{suggest(k, allowed)}; "
                                 f"keys of [{sec}] are {', '.join(allowed)}")
        values[sec] = {k: (None if given.get(k) is None and spec.default is None
                           else check_value(given.get(k, spec.default), spec, f"{source}: {sec}.{k}"))
                       for k, spec in keys.items()}
    g = values["ground"]
    params_in = raw.get("ground", {}).get("params", {})
    if not isinstance(params_in, dict):
        raise SceneError(f"{source}: ground.params must be a table of numbers")
    if g["H"] is not None and not g["H"].strip():
        raise SceneError(f"{source}: ground.H is empty; give an expression or remove the key "
                         f"to use ground.kind")
    if g["H"] is not None:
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
                                 f"{suggest(p, defaults)}; its parameters are "
                                 f"{', '.join(defaults) or 'none'}")
    params = dict(defaults)
    for p, v in params_in.items():
        params[p] = check_value(v, Key("float", 0.0), f"{source}: ground.params.{p}")
    g["params"] = params
    try:
        expr = parse_ground(g["H"], tuple(params), where=f"{source}: ground.H")
    except GroundExpressionError as exc:
        raise SceneError(str(exc)) from None
    _check_terrain(g, raw.get("ground", {}), expr, source)
    _check_vehicle(values, raw.get("vehicle", {}), source)
    r = values["run"]
    if r["frame_interval"] < r["dt"]:
        raise SceneError(f"{source}: run.frame_interval = {r['frame_interval']} must be >= run.dt = {r['dt']}")
    if r["duration"] < r["frame_interval"]:
        raise SceneError(f"{source}: run.duration = {r['duration']} must be >= run.frame_interval")
    if r["duration"] / r["dt"] > 2**53:
        raise SceneError(f"{source}: run.duration / run.dt = {r['duration'] / r['dt']:.3g} steps: at most "
                         f"2^53 = {2**53:.3g} can be counted (the time step * dt is exact below it)")
    ratio = r["frame_interval"] / r["dt"]
    if abs(ratio - round(ratio)) > 1e-6 * ratio:
        raise SceneError(f"{source}: run.frame_interval = {r['frame_interval']} must be a whole "
                         f"number of steps of run.dt = {r['dt']} (it is {ratio:.4g})")
    sweep = raw.get("sweep", {})
    if not isinstance(sweep, dict):
        raise SceneError(f"{source}: [sweep] must be a table")
    values["sweep"] = copy.deepcopy(sweep)
    return Scene(values, source)


def key_spec(dotted: str) -> Key:
    """The :class:`Key` of a scene key, the ground's parameters (``ground.params.A``) and a
    vehicle file's wheel, link body and joint values (``vehicle.wheel.2.radius``,
    ``vehicle.body.1.mass``, ``vehicle.joint.0.stiffness``) included."""
    sec, _, name = dotted.partition(".")
    if sec == "ground" and name.startswith(("params.", "terrain_params.")):
        return Key("float", 0.0)
    if sec == "vehicle" and name.startswith(("wheel.", "body.", "joint.")):
        spec = part_spec(dotted)
        if spec is None:
            raise KeyError(dotted)
        return spec
    return SCHEMA[sec][name]


def _check_vehicle(values: dict, given: dict, source: str) -> None:
    """``vehicle.file``: made absolute (relative to the scene file, or a bundled vehicle) and
    read; the paper's car's layout keys are refused beside it (unless left at their defaults);
    what the file gives wins over the scene's [vehicle] values (its body mass is
    ``vehicle.body_mass``; a wheel's radius, half axle and mass fill in from the scene's where
    the file has none); a list of wheel torques has one a wheel."""
    v = values["vehicle"]
    n_wheels = 4
    if v["file"] is not None and v["inline"] is not None:
        raise SceneError(f"{source}: give vehicle.file or [vehicle.inline], not both")
    if v["file"] is not None or v["inline"] is not None:
        if v["inline"] is not None:
            spec = vehicle_from_tables(v["inline"], f"{source}: [vehicle.inline]", "inline")
            path = Path("[vehicle.inline]")
        else:
            base = Path(source).parent if Path(source).is_file() else Path.cwd()
            path = resolve_vehicle_path(v["file"], base, SCENES_DIR, source)
            v["file"] = str(path)
            spec = load_vehicle(path)
        for k in CAR_ONLY:
            if k in given and given[k] != SCHEMA["vehicle"][k].default:
                raise SceneError(f"{source}: vehicle.{k} describes the paper's car; with vehicle.file "
                                 f"the file places the wheels and gives their roles ({path.name})")
        if spec.body_mass is not None:          # the file's values win over the scene's
            v["body_mass"] = spec.body_mass
        n_wheels = spec.n_wheels
        scheme = values["run"]["integrator"]
        if spec.tilted_steering and scheme not in TILT_SCHEMES:
            raise SceneError(f"{source}: run.integrator = {scheme!r} turns steered wheels about vertical axes "
                             f"only, and {path.name} gives kingpin or caster angles; use one of "
                             f"{', '.join(TILT_SCHEMES)}")
    tq = values["control"]["wheel_torque"]
    if isinstance(tq, tuple) and len(tq) != n_wheels:
        raise SceneError(f"{source}: control.wheel_torque = {list(tq)}: {len(tq)} torques for a vehicle "
                         f"of {n_wheels} wheels (give a number or one a wheel)")


def _check_terrain(g: dict, given: dict, expr, source: str) -> None:
    """The terrain keys: ``heightmap(x, y)`` in H needs exactly one of ground.file and
    ground.terrain, and they need it; file names are made absolute (relative to the scene
    file); the generator's parameters are checked and completed with their defaults."""

    tp = given.get("terrain_params", {})
    if not isinstance(tp, dict):
        raise SceneError(f"{source}: ground.terrain_params must be a table")
    if expr.uses_heightmap:
        if (g["file"] is None) == (g["terrain"] is None):
            raise SceneError(f"{source}: ground H = \"{g['H']}\" uses heightmap(x, y): give "
                             f"{'either' if g['file'] is None else 'only one of'} ground.file "
                             "(a .npy or PNG heightmap) or ground.terrain (a procedural one)")
    else:
        for k in ("file", "terrain"):
            if g[k] is not None:
                raise SceneError(f"{source}: ground.{k} is given but the ground does not use it: "
                                 "set ground.kind = \"heightmap\" (or call heightmap(x, y) in ground.H)")
    if tp and g["terrain"] is None:
        raise SceneError(f"{source}: ground.terrain_params need ground.terrain (a generator: "
                         f"{', '.join(TERRAIN_GENERATORS)})")
    if g["file"] is not None:
        base = Path(source).parent if Path(source).is_file() else Path.cwd()
        g["file"] = tuple(str((base / f).resolve()) if not Path(f).is_absolute() else f for f in g["file"])
    try:
        g["terrain_params"] = validate_params(g["terrain"], tp) if g["terrain"] is not None else {}
    except TerrainError as exc:
        raise SceneError(f"{source}: ground.terrain_params: {exc}") from None


def parse_value(text: str):
    """Parse the right-hand side of ``--set key=value`` as a TOML value, else a string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _names_in(expr) -> set[str] | None:
    """The names an expression text uses, or None when it does not parse."""
    if not isinstance(expr, str):
        return None
    try:
        tree = ast.parse(expr.strip(), mode="eval")
    except (SyntaxError, RecursionError, MemoryError, ValueError):
        return None
    return {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)}


def apply_ground_precedence(raw: dict, pairs: list, source: str, what: str = "--set") -> None:
    """Make overrides of the ground win over the file's ground (``raw`` is changed in place;
    the overrides themselves are applied afterwards by the caller).

    * an override of ``ground.H`` drops the file's ``ground.kind`` and those of the file's
      ``ground.params`` that the new expression does not use (overridden params apply);
    * an override of ``ground.kind`` other than the file's (and not ``'custom'``) drops the
      file's ``ground.H`` and its params, so the new kind starts from its defaults;
    * giving both ``ground.H`` and ``ground.kind`` in the overrides is an error (as it is
      within a file), except ``ground.kind = 'custom'`` with ``ground.H``.
    """
    ov = dict(pairs)
    sets_h, sets_kind = "ground.H" in ov, "ground.kind" in ov
    if sets_h and sets_kind and ov["ground.kind"] != "custom":
        raise SceneError(f"{source}: {what} ground.kind = {ov['ground.kind']!r} and {what} "
                         f"ground.H: give either, not both")
    g = raw.get("ground")
    if not isinstance(g, dict):
        return
    # a file that gives both is refused whatever the overrides say
    if (isinstance(g.get("H"), str) and g["H"].strip() and "kind" in g
            and g["kind"] != "custom" and (sets_h or sets_kind)):
        raise SceneError(f"{source}: give either ground.kind = {g['kind']!r} or "
                         f"ground.H, not both")
    if sets_h:
        g.pop("kind", None)
        params = g.get("params")
        if isinstance(params, dict):
            used = _names_in(ov["ground.H"]) or set()
            g["params"] = {k: v for k, v in params.items() if k in used}
    elif sets_kind and ov["ground.kind"] != "custom":
        file_kind = "custom" if "H" in g else g.get("kind", SCHEMA["ground"]["kind"].default)
        if ov["ground.kind"] != file_kind:
            g.pop("H", None)
            g.pop("params", None)


def _has_keys(table: dict) -> bool:
    return any(not isinstance(v, dict) or _has_keys(v) for v in table.values())


def _defaults_text() -> str:
    r, i = SCHEMA["run"], SCHEMA["initial"]
    return (f"plain ground H = z, {r['vehicles'].default} vehicle at rest with its body at "
            f"{list(i['position'].default)}, {r['duration'].default:g} s at dt = "
            f"{r['dt'].default:g} s")


def set_dotted(raw: dict, dotted: str, value, where: str):
    parts = dotted.split(".")
    if len(parts) < 2 or not all(parts):
        raise SceneError(f"{where}: '{dotted}' is not a dotted key like ground.friction")
    sec = parts[0]
    if sec not in SECTIONS:
        raise SceneError(f"{where}: unknown section '{sec}' in '{dotted}'{suggest(sec, SECTIONS)}")
    node = raw.setdefault(sec, {})
    for p in parts[1:-1]:
        node = node.setdefault(p, {})
        if not isinstance(node, dict):
            raise SceneError(f"{where}: '{dotted}' does not name a table")
    node[parts[-1]] = value


def resolve_scene_path(name: str | Path | None) -> Path:
    """A scene file as given, or the name of a bundled scene (with or without .toml). A
    folder is not a scene file: a folder named like a bundled scene (an output folder
    ``circle/`` of an earlier run, say) does not hide the bundled scene."""
    if name is None:
        name = "plain_ground"
    p = Path(name)
    if p.is_file():
        return p
    for cand in (SCENES_DIR / f"{name}.toml", SCENES_DIR / str(name)):
        if cand.is_file():
            return cand
    bundled = sorted(q.stem for q in SCENES_DIR.glob("*.toml"))
    if p.is_dir():
        raise SceneError(f"scene '{name}' is a folder, not a scene file; give a .toml file or a "
                         f"bundled scene ({', '.join(bundled)}){suggest(str(p.name), bundled)}")
    raise SceneError(f"scene '{name}' not found: not a file, nor a bundled scene "
                     f"({', '.join(bundled)}){suggest(str(p.stem), bundled)}")


def load_scene(path: str | Path | None = None, overrides: dict | list | None = None) -> Scene:
    """Read and validate a scene file (or bundled scene name) with dotted overrides.

    ``overrides`` is a dict ``{"ground.friction": 0.9}`` or a list of ``"k=v"`` strings.
    An override wins over the file, the ground's form included: ``ground.H`` given as an
    override replaces the file's ``ground.kind``, and ``ground.kind`` the file's ``ground.H``
    (see :func:`apply_ground_precedence`); one source giving both is an error.

    A file with no keys still loads (the defaults) but says so in ``scene.warnings``.
    """
    p = resolve_scene_path(path)
    try:
        raw = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"{p}: not valid TOML: {exc}") from None
    warnings = []
    pairs = _as_pairs(overrides)
    if not _has_keys(raw):
        more = " apart from the --set overrides" if pairs else ""
        warnings.append(f"scene file {p} is empty: running the defaults{more} ({_defaults_text()})")
    apply_ground_precedence(raw, pairs, str(p))
    for k, v in pairs:
        set_dotted(raw, k, v, f"{p}: --set {k}")
    scene = validate(raw, str(p))
    scene.warnings = warnings
    return scene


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
