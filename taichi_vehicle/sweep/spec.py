"""Sweep specifications: ``--vary KEY=SPEC`` and the ``[sweep]`` table, expanded into points.

A SPEC is a linear range ``lo:hi:n``, a logarithmic range ``log:lo:hi:n`` or a list
``a,b,c``. Several varied keys make a grid (the first key varies slowest); with
``samples`` the ranges are sampled instead (``random`` or Latin hypercube ``lhs``),
``n`` then being optional and ignored.

KEY is any scene value: ``ground.friction``, ``ground.params.A``, ``vehicle.rim_points``,
``control.drive`` (a list of strings), or one component of a vector value:
``initial.position[0]`` (also ``initial.position.x``), ``control.wheel_torque[2]``.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import re
from dataclasses import dataclass, field

import numpy as np

from ..errors import SweepError, suggest

from ..config.scene import SCHEMA, Key, Scene, SceneError, set_dotted, check_value, key_spec, validate




SWEEP_KEYS = {
    "vary": "table of KEY = \"SPEC\" (or a list of values); several keys make a grid",
    "samples": "draw this many samples of the ranges instead of a grid",
    "seed": "seed of the random / Latin hypercube samples (default 0)",
    "sampler": "'random' or 'lhs' (Latin hypercube), with samples",
    "chunk": "at most this many vehicles simulated at once",
    "cross_x": "x the body must reach to count as crossed: a number, 'auto' or 'none'",
    "metric": "metric drawn in phase.png (default distance_x)",
}
SAMPLERS = ("random", "lhs")
DEFAULT_CHUNK = 1024
MAX_CHUNK = 32768          # keeps the simulator's record buffer >= 25 frames (see plan.SLICE_FRAMES)
# values that cannot be swept at all
_REFUSED = {
    "run.vehicles": "the number of vehicles is the number of sweep points",
    "run.precision": "the precision is fixed per process: run one sweep per precision (--fp)",
    "vehicle.inline": "a table of tables: vary vehicle.file, or the vehicle's numbers (vehicle.wheel.0.radius, ...)",
}
_COMPONENTS = {"x": 0, "y": 1, "z": 2}


# --------------------------------------------------------------------------- keys
@dataclass(frozen=True)
class KeyInfo:
    """A varied key resolved against a scene."""

    name: str                 # as written (normalised), e.g. "initial.position[0]"
    base: str                 # the scene key, e.g. "initial.position"
    component: int | None     # index into a vector value, or None
    spec: Key                 # type and range of one value
    per_vehicle: bool         # may differ between vehicles of one batch
    numeric: bool


def valid_keys(scene: Scene) -> list[str]:
    keys = [f"{s}.{k}" for s, sec in SCHEMA.items() for k in sec]
    keys += [f"ground.params.{p}" for p in scene.values["ground"]["params"]]
    keys += [k for k in scene.per_vehicle_keys()
             if k.startswith(("ground.terrain_params.", "vehicle.wheel.", "vehicle.body.", "vehicle.joint."))]
    return keys


def resolve_key(scene: Scene, name: str, where: str = "--vary") -> KeyInfo:
    """Check that ``name`` is a scene value that can be swept; raise :class:`SweepError`."""
    text = name.strip()
    component = None
    m = re.fullmatch(r"(.+)\[(\d+)\]", text)
    if m:
        text, component = m.group(1), int(m.group(2))
    else:
        head, _, last = text.rpartition(".")
        if last in _COMPONENTS and head.count(".") == 1 and head.split(".")[1] in SCHEMA.get(
                head.split(".")[0], {}):
            text, component = head, _COMPONENTS[last]
    text = scene.canonical_key(text)           # vehicle.body.trailer.mass -> vehicle.body.1.mass
    keys = valid_keys(scene)
    if text not in keys:
        raise SweepError(f"{where} {name}: unknown key{suggest(text, keys)}; keys that can be "
                         f"varied: {', '.join(k for k in keys if k not in _REFUSED)}")
    if text in _REFUSED:
        raise SweepError(f"{where} {name}: cannot be varied ({_REFUSED[text]})")
    sec, _, key = text.partition(".")
    spec = key_spec(text)
    per_vehicle = key.startswith(("params.", "terrain_params.", "wheel.", "body.", "joint.")) or spec.per_vehicle
    current = scene[text]
    if component is not None:
        size = {"vec3": 3, "torque": scene.n_wheels}.get(spec.kind, 3 if isinstance(current, tuple) else 0)
        if size == 0:
            raise SweepError(f"{where} {name}: {text} is a single value, it has no components")
        if component >= size:
            raise SweepError(f"{where} {name}: component {component} out of range, {text} has "
                             f"{size} (0..{size - 1})")
        norm = f"{text}[{component}]"
        return KeyInfo(norm, text, component, Key("float", 0.0), per_vehicle, True)
    if spec.kind == "vec3" or (spec.kind == "spin" and isinstance(current, tuple)):
        raise SweepError(f"{where} {name}: {text} is a vector in this scene; vary one component, "
                         f"e.g. {text}[0] or {text}.x")
    if spec.kind == "torque" and isinstance(current, tuple):
        raise SweepError(f"{where} {name}: {text} is a list of torques (one a wheel) in this scene; vary one "
                         f"component, e.g. {text}[0], or set it to a number first with --set")
    numeric = spec.kind in ("float", "int", "spin", "torque", "schedule")   # a schedule: a constant command
    return KeyInfo(text, text, None, spec, per_vehicle, numeric)


# --------------------------------------------------------------------------- specs
@dataclass
class VarySpec:
    """One varied key: a range (``lin``/``log``) or a list of values."""

    key: KeyInfo
    kind: str                      # 'lin', 'log' or 'list'
    text: str                      # the SPEC as given (or as written from TOML)
    lo: float | None = None
    hi: float | None = None
    n: int | None = None
    values: list = field(default_factory=list)   # the list's values (kind 'list')

    def grid_values(self) -> np.ndarray:
        if self.kind == "list":
            return np.array(self.values, dtype=self._dtype())
        if self.n is None:
            raise SweepError(f"--vary {self.key.name}={self.text}: a grid needs the number of "
                             f"points: lo:hi:n (or use --samples)")
        if self.kind == "lin":
            v = np.linspace(self.lo, self.hi, self.n)
        else:
            v = np.geomspace(self.lo, self.hi, self.n)
        return self._cast(v)

    def sample(self, u: np.ndarray) -> np.ndarray:
        """Values at the unit-interval positions ``u``."""
        if self.kind == "list":
            idx = np.minimum((u * len(self.values)).astype(int), len(self.values) - 1)
            return self.grid_values()[idx]
        if self.kind == "lin":
            v = self.lo + u * (self.hi - self.lo)
        else:
            v = np.exp(math.log(self.lo) + u * (math.log(self.hi) - math.log(self.lo)))
        if self.key.spec.kind == "int":
            return np.round(v).astype(np.int64)
        return v

    def _dtype(self):
        if not self.key.numeric:
            return object
        return np.int64 if self.key.spec.kind == "int" else np.float64

    def _cast(self, v: np.ndarray) -> np.ndarray:
        if self.key.spec.kind == "int":
            r = np.round(v)
            if not np.allclose(r, v, rtol=0, atol=1e-9):
                raise SweepError(f"--vary {self.key.name}={self.text}: {self.key.name} takes whole "
                                 f"numbers but the range gives {v.tolist()}; choose lo, hi and n so "
                                 f"the steps are whole, or give a list")
            return r.astype(np.int64)
        return v

    def to_dict(self) -> dict:
        d = {"key": self.key.name, "kind": self.kind, "spec": self.text}
        if self.kind == "list":
            d["values"] = list(self.values)
        else:
            d.update(lo=self.lo, hi=self.hi, n=self.n)
        return d


def _number(text: str, what: str, where: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise SweepError(f"{where}: {what} '{text}' is not a number") from None
    if not math.isfinite(v):
        raise SweepError(f"{where}: {what} '{text}' must be finite")
    return v


def split_vary(item: str) -> tuple[str, str]:
    """``"KEY=SPEC"`` -> (KEY, SPEC); syntax only, raise :class:`SweepError`."""
    if "=" not in item:
        raise SweepError(f"--vary {item!r}: expected KEY=SPEC, e.g. ground.params.A=0.1:0.8:16, "
                         f"initial.wheel_spin=log:1:30:8 or ground.friction=0.3,0.5,0.9")
    key, _, spec = item.partition("=")
    key, spec = key.strip(), spec.strip()
    if not key or not spec:
        raise SweepError(f"--vary {item!r}: expected KEY=SPEC with both sides non-empty")
    return key, spec


def parse_spec(info: KeyInfo, spec, sampling: bool = False) -> VarySpec:
    """Parse a SPEC (a string, or a list of values from TOML) for the key ``info``."""
    where = f"--vary {info.name}={spec}"
    if isinstance(spec, (list, tuple)):
        items = list(spec)
        if not items:
            raise SweepError(f"{where}: the list of values is empty")
        text = ",".join(str(v) for v in items)
        return _list_spec(info, items, text, where)
    if isinstance(spec, bool) or not isinstance(spec, (str, int, float)):
        raise SweepError(f"{where}: expected a string 'lo:hi:n', 'log:lo:hi:n', 'a,b,c' or a list")
    text = str(spec).strip()
    if ":" in text:
        if not info.numeric:
            raise SweepError(f"{where}: {info.name} takes {info.spec.range_text() or 'strings'}; "
                             f"give a list a,b,c, not a range")
        parts = [p.strip() for p in text.split(":")]
        kind = "lin"
        if parts[0].lower() == "log":
            kind, parts = "log", parts[1:]
        form = "log:lo:hi:n" if kind == "log" else "lo:hi:n"
        if len(parts) == 2 and sampling:
            parts.append("")
        if len(parts) != 3:
            raise SweepError(f"{where}: a range is {form} (n points from lo to hi), e.g. "
                             f"{'log:0.1:10:9' if kind == 'log' else '0.1:0.8:8'}; got {len(parts)} "
                             f"part{'s' if len(parts) != 1 else ''}"
                             + (" (lo:hi alone is only allowed with --samples)" if len(parts) == 2 else ""))
        lo = _number(parts[0], "lo", where)
        hi = _number(parts[1], "hi", where)
        n = None
        if parts[2] != "" or not sampling:
            try:
                n = int(parts[2])
            except ValueError:
                raise SweepError(f"{where}: n '{parts[2]}' must be a whole number of points") from None
            if n < 2:
                raise SweepError(f"{where}: n = {n}: a range needs n >= 2 points (for one value "
                                 f"give it alone, or use --set)")
        if kind == "log" and (lo <= 0 or hi <= 0):
            raise SweepError(f"{where}: a log range needs lo > 0 and hi > 0")
        if lo == hi:
            raise SweepError(f"{where}: lo = hi = {lo:g}: the range is empty")
        vs = VarySpec(info, kind, text, lo=lo, hi=hi, n=n)
        for v in (lo, hi):
            _check(info, v, where)
        if n is not None:
            vs.grid_values()         # whole-number check for int keys
        return vs
    items = [p.strip() for p in text.split(",")]
    if any(p == "" for p in items):
        raise SweepError(f"{where}: empty item in the list a,b,c")
    return _list_spec(info, items, text, where)


def _list_spec(info: KeyInfo, items: list, text: str, where: str) -> VarySpec:
    values = []
    for it in items:
        if info.numeric:
            if isinstance(it, bool):
                raise SweepError(f"{where}: '{it}' is not a number")
            v = it if isinstance(it, (int, float)) else _number(str(it), "value", where)
            v = float(v)
        else:
            v = str(it).strip().strip("'\"")
        values.append(_check(info, v, where))
    if len(set(map(repr, values))) != len(values):
        raise SweepError(f"{where}: the list repeats a value")
    return VarySpec(info, "list", text, values=values)


def _check(info: KeyInfo, v, where: str):
    """Check one value against the key's type and range."""
    if info.spec.kind == "int" and isinstance(v, float):
        if not v.is_integer():
            raise SweepError(f"{where}: {info.name} takes whole numbers, not {v!r}")
    spec = info.spec
    if spec.kind in ("spin", "torque"):
        spec = Key("float", 0.0, lo=spec.lo, lo_open=spec.lo_open, hi=spec.hi)
    try:
        out = check_value(v, spec, f"{where}: {info.name}")
    except SceneError as exc:
        raise SweepError(str(exc)) from None
    if not info.numeric:
        return out
    return int(out) if info.spec.kind == "int" else float(out)


# --------------------------------------------------------------------------- the spec
@dataclass
class SweepSpec:
    """A fully resolved sweep: the varied keys, how they are combined, and options."""

    vary: list[VarySpec]
    samples: int | None = None
    seed: int = 0
    sampler: str = "random"
    chunk: int = DEFAULT_CHUNK
    chunk_given: bool = False
    cross_x: float | str = "auto"      # a number, 'auto' or 'none'
    metric: str = "distance_x"

    @property
    def mode(self) -> str:
        return "grid" if self.samples is None else self.sampler

    @property
    def keys(self) -> list[str]:
        return [v.key.name for v in self.vary]

    @property
    def shape(self) -> tuple | None:
        """The grid's shape, or None for samples."""
        if self.samples is not None:
            return None
        return tuple(len(v.grid_values()) for v in self.vary)

    def expand(self) -> "Points":
        """All points, one row per vehicle."""
        if self.samples is None:
            axes = [v.grid_values() for v in self.vary]
            n = int(np.prod([len(a) for a in axes]))
            idx = np.unravel_index(np.arange(n), [len(a) for a in axes])
            cols = {v.key.name: a[i] for v, a, i in zip(self.vary, axes, idx)}
            return Points(self.keys, cols, n, tuple(len(a) for a in axes))
        rng = np.random.default_rng(self.seed)
        N, d = self.samples, len(self.vary)
        if self.sampler == "lhs":
            u = np.empty((N, d))
            for j in range(d):
                u[:, j] = (rng.permutation(N) + rng.random(N)) / N
        else:
            u = rng.random((N, d))
        cols = {v.key.name: v.sample(u[:, j]) for j, v in enumerate(self.vary)}
        return Points(self.keys, cols, N, None)

    def identity(self) -> dict:
        """What makes two sweeps the same (the plotted metric does not)."""
        return {"mode": self.mode, "vary": [v.to_dict() for v in self.vary],
                "samples": self.samples, "seed": self.seed if self.samples is not None else None,
                "chunk": self.chunk, "cross_x": self.cross_x}

    def to_dict(self) -> dict:
        d = self.identity()
        d["metric"] = self.metric
        return d


@dataclass
class Points:
    """The expanded points: ``columns[key]`` holds one value per vehicle."""

    keys: list[str]
    columns: dict
    n: int
    shape: tuple | None

    def sha256(self) -> str:
        h = hashlib.sha256()
        for k in self.keys:
            c = self.columns[k]
            h.update(k.encode() + b"\0")
            if c.dtype == object:
                h.update(json.dumps(c.tolist()).encode())
            else:
                h.update(np.ascontiguousarray(c, dtype=np.float64).tobytes())
        return h.hexdigest()


def _int_option(v, name: str, lo: int, hi: int | None = None) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or (
            isinstance(v, float) and not v.is_integer()):
        raise SweepError(f"{name} = {v!r}: expected a whole number")
    v = int(v)
    if v < lo or (hi is not None and v > hi):
        raise SweepError(f"{name} = {v}: must be >= {lo}" + (f" and <= {hi}" if hi is not None else ""))
    return v


def parse_cross_x(v, where: str = "--cross-x") -> float | str:
    if isinstance(v, str):
        t = v.strip().lower()
        if t in ("auto", "none"):
            return t
        v = _number(t, "value", where)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise SweepError(f"{where} = {v!r}: expected a number, 'auto' or 'none'")
    return float(v)


def resolve_spec(scene: Scene, vary: list | None = None, samples=None, seed=None, sampler=None,
                 chunk=None, cross_x=None, metric=None) -> SweepSpec:
    """Combine the scene's ``[sweep]`` table with command-line options (which win).

    ``vary`` is a list of ``"KEY=SPEC"`` strings or (KEY, SPEC) pairs; when given it
    replaces the table's ``vary`` as a whole.
    """
    table = scene.values.get("sweep", {}) or {}
    src = f"{scene.source}: [sweep]"
    for k in table:
        if k not in SWEEP_KEYS:
            raise SweepError(f"{src}: unknown key sweep.{k}{suggest(k, SWEEP_KEYS)}; keys of "
                             f"[sweep] are {', '.join(SWEEP_KEYS)}")
    pick = lambda cli, k, default: cli if cli is not None else table.get(k, default)  # noqa: E731
    samples = pick(samples, "samples", None)
    if samples is not None:
        samples = _int_option(samples, "samples", 1, 100_000_000)
    seed = _int_option(pick(seed, "seed", 0), "seed", 0)
    sampler = pick(sampler, "sampler", "random")
    if sampler not in SAMPLERS:
        raise SweepError(f"sampler = {sampler!r}: must be one of {', '.join(SAMPLERS)}"
                         f"{suggest(str(sampler), SAMPLERS)}")
    chunk_given = chunk is not None or "chunk" in table
    chunk = _int_option(pick(chunk, "chunk", DEFAULT_CHUNK), "chunk", 1, MAX_CHUNK)
    cross = parse_cross_x(pick(cross_x, "cross_x", "auto"),
                          "--cross-x" if cross_x is not None else f"{src} cross_x")
    metric = pick(metric, "metric", "distance_x")
    if not isinstance(metric, str):
        raise SweepError(f"metric = {metric!r}: expected a metric name")

    sampling = samples is not None
    pairs: list[tuple[str, object, str]] = []
    if vary:
        for item in vary:
            k, s = split_vary(item) if isinstance(item, str) else item
            pairs.append((k, s, "--vary"))
    else:
        tv = table.get("vary", {})
        if not isinstance(tv, dict):
            raise SweepError(f"{src}: vary must be a table of KEY = \"SPEC\", e.g. "
                             f"vary = {{ \"ground.params.A\" = \"0.1:0.8:16\" }}")
        pairs = [(k, s, f"{src} vary") for k, s in tv.items()]
    if not pairs:
        raise SweepError(f"{scene.source}: nothing to vary: give --vary KEY=SPEC or a [sweep] table "
                         f"with vary = {{ KEY = \"SPEC\" }}")
    specs: list[VarySpec] = []
    for k, s, where in pairs:
        info = resolve_key(scene, k, where)
        for other in specs:
            if other.key.base == info.base and (other.key.component is None or info.component is None
                                                or other.key.component == info.component):
                raise SweepError(f"{where} {info.name}: varied twice (also as {other.key.name})")
        try:
            specs.append(parse_spec(info, s, sampling))
        except SweepError as exc:
            if where != "--vary":
                raise SweepError(str(exc).replace("--vary", where, 1)) from None
            raise
    spec = SweepSpec(specs, samples, seed, sampler, chunk, chunk_given, cross, metric)
    if spec.samples is None:
        n = int(np.prod(spec.shape))
        if n > 100_000_000:
            raise SweepError(f"the grid has {n} points: more than 100 million vehicles")
    return spec


# --------------------------------------------------------------------------- scenes
def scene_raw(scene: Scene) -> dict:
    """A raw dict that :func:`validate` turns back into ``scene`` (without [sweep])."""
    raw = scene.to_dict()
    raw.pop("sweep", None)
    if raw["ground"]["kind"] != "custom":
        raw["ground"].pop("H")          # H is implied by the kind
    else:
        raw["ground"].pop("kind")
    return raw


def scene_with(scene: Scene, overrides: dict) -> Scene:
    """``scene`` with dotted overrides, validated (keeps the [sweep] table).

    Works around ``Scene.with_overrides`` refusing scenes of a bundled ground kind.
    Changing ``ground.kind`` resets the parameters to the new kind's defaults unless
    ``ground.params.*`` are overridden too; setting ``ground.H`` makes the ground custom.
    """
    raw = scene_raw(scene)
    g = raw["ground"]
    if "ground.H" in overrides:
        g.pop("kind", None)
    if "ground.kind" in overrides and overrides["ground.kind"] != scene["ground.kind"]:
        g.pop("H", None)
        g["params"] = {}
    for k, v in overrides.items():
        set_dotted(raw, k, v, f"{scene.source}: sweep value")
    raw["sweep"] = copy.deepcopy(scene.values.get("sweep", {}))
    return validate(raw, scene.source)
