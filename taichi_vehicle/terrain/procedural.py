"""Procedural heightmap terrains in NumPy, deterministic from a seed.

``generate(kind, params, seed, size, resolution | shape, origin)`` draws everything random
from ``np.random.default_rng(seed)``: the same parameters, seed and grid give bit-identical
heights. Kinds (:data:`GENERATORS`; all lengths in metres, heights in metres):

* ``fractal``: fBm of 2-D Perlin gradient noise. Octave o has wavelength
  ``wavelength / 2**o`` and weight ``roughness**o``; the sum is then scaled so that the
  MAX ``|h|`` over the grid equals ``amplitude`` exactly. Octaves finer than 2 grid spacings
  cannot be represented and are skipped. Each octave has its own seeded table, drawn for all
  12 possible octaves, so changing ``roughness``/``octaves`` keeps the coarse shape.
* ``bumps``: ``count`` Gaussian bumps ``height * exp(-(d/radius)^2)`` centred uniformly in
  the rectangle, ``sign`` "up", "down" or "both" (random), ``jitter`` shrinks heights by a
  random factor in [1 - jitter, 1].
* ``steps``: plateaus of length ``spacing`` along x from ``start_x``, alternately at
  ``height`` and 0 (plus ``jitter * height * U(-1, 1)`` each), smoothed edges.
* ``stairs``: a staircase rising by ``step_height`` every ``tread`` from ``start_x``
  (``count`` steps, 0 = up to the end of the terrain).
* ``ramp``: flat, then a ramp of ``length`` (``angle`` in degrees, or ``slope``) from
  ``start_x``, then a plateau; rounded corners.
* ``slalom``: smooth bumps or cones along x every ``spacing``, alternately at
  ``center_y + offset`` and ``center_y - offset``.

Edges are smoothed with the C2 smootherstep over ``edge_width`` (centred on the nominal
edge); ``edge_width`` and radii must be at least 2 grid spacings, or the bicubic
interpolation would ring: a smaller value is a TerrainError. (Between nodes a smoothed
step overshoots by about 4% of its height at 2 spacings, 1.6% at 3, 0.5% at 4.)
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass

import numpy as np

from .heightmap import Heightmap, TerrainError, _pair

__all__ = ["GENERATORS", "GENERATOR_VERSION", "generate", "validate_params", "grid_shape"]

GENERATOR_VERSION = "1"        # bump when any generator's output changes (cache key)
DEFAULT_RESOLUTION = 0.1       # metres between nodes when neither resolution nor shape given
MAX_NODES = 2**25


@dataclass(frozen=True)
class _Spec:
    """One parameter's type ('float', 'int', 'choice', 'float?' = float or None) and range."""
    type: str
    lo: float = -math.inf
    hi: float = math.inf
    open_lo: bool = False
    open_hi: bool = False
    choices: tuple = ()

    def text(self):
        """The allowed range as text, e.g. 'in (0, 1)' or "one of 'up', 'down'"."""
        if self.type == "choice":
            return "one of " + ", ".join(repr(c) for c in self.choices)
        lo, hi = "([" [not self.open_lo], ")]" [not self.open_hi]
        return f"in {lo}{self.lo:g}, {self.hi:g}{hi}"


_POS, _LEN = _Spec("float", 0, 1e4, open_lo=True), _Spec("float", -1e6, 1e6)
_HGT, _FRAC = _Spec("float", -100, 100), _Spec("float", 0, 1)


def _smoothstep(t):
    """C2 smootherstep of t clamped to [0, 1]: 6t^5 - 15t^4 + 10t^3."""
    t = np.clip(t, 0.0, 1.0)
    return t * t * t * (10.0 + t * (-15.0 + 6.0 * t))


def _smooth_ramp(z, w):
    """max(z, 0) with its corner rounded over [-w/2, w/2] (the integral of the smoothstep)."""
    t = np.clip((z + 0.5 * w) / w, 0.0, 1.0)
    return np.where(z >= 0.5 * w, z, w * t**4 * (2.5 + t * (-3.0 + t)))


def _need(kind, name, value, spacing):
    """TerrainError unless ``value`` (metres) spans at least 2 grid spacings."""
    if value < 2.0 * spacing:
        raise TerrainError(f"{kind}: {name} = {value:g} m is under 2 grid spacings "
                           f"({spacing:g} m each), the bicubic interpolation would ring; use "
                           f"{name} >= {2.0 * spacing:g} or a finer resolution")


def _perlin(px, py, perm, grads):
    """2-D Perlin gradient noise at (px, py), lattice period 256; about [-0.71, 0.71]."""
    fx, fy = np.floor(px), np.floor(py)
    tx, ty = px - fx, py - fy
    ix, iy = fx.astype(np.int64) & 255, fy.astype(np.int64) & 255

    def corner(cx, cy, ox, oy):
        g = grads[perm[(perm[(ix + cx) & 255] + ((iy + cy) & 255)) & 255]]
        return g[..., 0] * (tx - ox) + g[..., 1] * (ty - oy)

    u = tx * tx * tx * (10.0 + tx * (-15.0 + 6.0 * tx))
    v = ty * ty * ty * (10.0 + ty * (-15.0 + 6.0 * ty))
    n0 = corner(0, 0, 0, 0) + u * (corner(1, 0, 1, 0) - corner(0, 0, 0, 0))
    n1 = corner(0, 1, 0, 1) + u * (corner(1, 1, 1, 1) - corner(0, 1, 0, 1))
    return n0 + v * (n1 - n0)


def _fractal(X, Y, p, rng, g):
    """fBm of Perlin noise, scaled so that max |h| on the grid is ``amplitude``."""
    tables = []
    for _ in range(12):
        perm = rng.permutation(256)
        ang = rng.uniform(0.0, 2.0 * np.pi, 256)
        tables.append((perm, np.stack([np.cos(ang), np.sin(ang)], axis=-1),
                       rng.uniform(0.0, 256.0, 2)))
    _need("fractal", "wavelength", p["wavelength"], g.spacing)
    f = np.zeros(X.shape)
    for o in range(p["octaves"]):
        lam = p["wavelength"] / 2.0**o
        if lam < 2.0 * g.spacing:
            break
        perm, grads, off = tables[o]
        f += p["roughness"]**o * _perlin(X / lam + off[0], Y / lam + off[1], perm, grads)
    m = np.abs(f).max()
    return p["amplitude"] * f / m if m > 0 else f


def _bumps(X, Y, p, rng, g):
    """Gaussian bumps ``height * exp(-(d/radius)^2)``, truncated at 6 radii (< 3e-16)."""
    n, r = p["count"], p["radius"]
    cx = g.x0 + g.Lx * rng.uniform(size=n)
    cy = g.y0 + g.Ly * rng.uniform(size=n)
    signs = rng.choice(np.array([-1.0, 1.0]), size=n)
    scale = 1.0 - p["jitter"] * rng.uniform(size=n)
    if p["sign"] != "both":
        signs = np.full(n, 1.0 if p["sign"] == "up" else -1.0)
    if n:
        _need("bumps", "radius", r, g.spacing)
    H = np.zeros(X.shape)
    for k in range(n):
        _add(H, X, Y, g, cx[k], cy[k], 6.0 * r,
             lambda d2, a=signs[k] * scale[k] * p["height"]: a * np.exp(-d2 / (r * r)))
    return H


def _add(H, X, Y, g, cx, cy, reach, shape):
    """``H += shape(d^2)`` on the nodes within ``reach`` of (cx, cy) along each axis."""
    i0, i1 = np.searchsorted(g.xs, [cx - reach, cx + reach])
    j0, j1 = np.searchsorted(g.ys, [cy - reach, cy + reach])
    if i1 > i0 and j1 > j0:
        sx, sy = X[i0:i1, j0:j1], Y[i0:i1, j0:j1]
        H[i0:i1, j0:j1] += shape((sx - cx)**2 + (sy - cy)**2)


def _edges(start, step, w, g, count=0):
    """Edge positions start + k*step that touch the terrain (all earlier ones included)."""
    n = max(0, int(math.floor((g.x0 + g.Lx + 0.5 * w - start) / step)) + 1)
    return start + step * np.arange(min(n, count) if count else n)


def _steps(X, Y, p, rng, g):
    """Plateaus alternately at ``height`` and 0 (with jitter) along x, smoothed edges."""
    w, sp = p["edge_width"], p["spacing"]
    _need("steps", "edge_width", w, g.dx)
    if w > sp:
        raise TerrainError(f"steps: edge_width = {w:g} m must not exceed spacing = {sp:g} m")
    xe = _edges(p["start_x"], sp, w, g)
    k = np.arange(xe.size)
    levels = p["height"] * ((k % 2 == 0) + p["jitter"] * rng.uniform(-1.0, 1.0, xe.size))
    jumps = np.diff(np.concatenate([[0.0], levels]))
    h = np.zeros(g.xs.shape)
    for xk, dk in zip(xe, jumps):
        h += dk * _smoothstep((g.xs - xk) / w + 0.5)
    return np.broadcast_to(h[:, None], X.shape).copy()


def _stairs(X, Y, p, rng, g):
    """A staircase rising along x by ``step_height`` every ``tread`` from ``start_x``."""
    w, tr = p["edge_width"], p["tread"]
    _need("stairs", "edge_width", w, g.dx)
    if w > tr:
        raise TerrainError(f"stairs: edge_width = {w:g} m must not exceed tread = {tr:g} m")
    h = np.zeros(g.xs.shape)
    for xk in _edges(p["start_x"], tr, w, g, p["count"]):
        h += p["step_height"] * _smoothstep((g.xs - xk) / w + 0.5)
    return np.broadcast_to(h[:, None], X.shape).copy()


def _ramp(X, Y, p, rng, g):
    """Flat, a ramp of ``length`` from ``start_x``, then a plateau; rounded corners."""
    w, length = p["edge_width"], p["length"]
    slope = math.tan(math.radians(p["angle"])) if p["slope"] is None else p["slope"]
    _need("ramp", "edge_width", w, g.dx)
    if w > length:
        raise TerrainError(f"ramp: edge_width = {w:g} m must not exceed length = {length:g} m")
    z = g.xs - p["start_x"]
    h = slope * (_smooth_ramp(z, w) - _smooth_ramp(z - length, w))
    return np.broadcast_to(h[:, None], X.shape).copy()


def _slalom(X, Y, p, rng, g):
    """Bumps ``height*(1 - smoothstep(d/radius))`` or rounded cones, alternately +-offset."""
    r, w, h0 = p["radius"], p["edge_width"], p["height"]
    _need("slalom", "radius", r, g.spacing)
    if p["shape"] == "cone":
        _need("slalom", "edge_width", w, g.spacing)
        if w > r:
            raise TerrainError(f"slalom: edge_width = {w:g} m must not exceed radius = {r:g} m")
        c2 = 0.25 * w * w
        shape, reach = (lambda d2: h0 / r * _smooth_ramp(r + 0.5 * w - np.sqrt(d2 + c2), w),
                        r + w)
    else:
        shape, reach = (lambda d2: h0 * (1.0 - _smoothstep(np.sqrt(d2) / r))), r
    H = np.zeros(X.shape)
    for k, xk in enumerate(_edges(p["start_x"], p["spacing"], 2.0 * reach, g, p["count"])):
        _add(H, X, Y, g, xk, p["center_y"] + (p["offset"] if k % 2 == 0 else -p["offset"]),
             reach, shape)
    return H


_SPECS = {
    "fractal": dict(amplitude=(0.3, _Spec("float", 0, 100)), roughness=(0.5, _Spec(
        "float", 0, 1, True, True)), wavelength=(4.0, _POS), octaves=(5, _Spec("int", 1, 12))),
    "bumps": dict(count=(20, _Spec("int", 0, 100000)), height=(0.2, _Spec("float", 0, 100)),
                  radius=(0.8, _POS), sign=(
                      "up", _Spec("choice", choices=("up", "down", "both"))), jitter=(0.0, _FRAC)),
    "steps": dict(height=(0.1, _HGT), spacing=(2.0, _POS), edge_width=(0.3, _POS),
                  jitter=(0.0, _FRAC), start_x=(2.0, _LEN)),
    "stairs": dict(step_height=(0.15, _HGT), tread=(1.0, _POS), edge_width=(0.3, _POS),
                   start_x=(2.0, _LEN), count=(0, _Spec("int", 0, 10**6))),
    "ramp": dict(angle=(10.0, _Spec("float", -60, 60)), slope=(None, _Spec("float?", -10, 10)),
                 start_x=(2.0, _LEN), length=(5.0, _POS), edge_width=(0.5, _POS)),
    "slalom": dict(spacing=(4.0, _POS), offset=(1.0, _Spec("float", 0, 1e4)),
                   height=(0.3, _HGT), radius=(0.5, _POS), shape=(
                       "bump", _Spec("choice", choices=("bump", "cone"))),
                   edge_width=(0.3, _POS), start_x=(3.0, _LEN), center_y=(0.0, _LEN),
                   count=(0, _Spec("int", 0, 10**6))),
}
_FUNCS = {"fractal": _fractal, "bumps": _bumps, "steps": _steps, "stairs": _stairs,
          "ramp": _ramp, "slalom": _slalom}

#: kind -> (generator function, default parameters)
GENERATORS = {k: (_FUNCS[k], {n: d for n, (d, _) in specs.items()}) for k, specs in _SPECS.items()}


def _suggest(name, options):
    """' (did you mean 'x'?)' for the closest of ``options``, or ''."""
    close = difflib.get_close_matches(str(name), list(options), n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def validate_params(kind, params=None) -> dict:
    """The parameters of ``kind`` with defaults filled in and numbers normalised.

    Raises TerrainError for an unknown kind or parameter (with a "did you mean" suggestion),
    a wrong type or a value out of range (naming the parameter and its range).
    """
    if kind not in _SPECS:
        raise TerrainError(f"unknown terrain kind {kind!r}{_suggest(kind, _SPECS)}; known: "
                           + ", ".join(_SPECS))
    params = {} if params is None else params
    if not isinstance(params, dict):
        raise TerrainError(f"{kind}: params must be a dict, got {type(params).__name__}")
    specs = _SPECS[kind]
    for name in params:
        if name not in specs:
            raise TerrainError(f"{kind}: unknown parameter {name!r}{_suggest(name, specs)}; "
                               "known: " + ", ".join(specs))
    if kind == "ramp" and params.get("slope") is not None and "angle" in params:
        raise TerrainError("ramp: give angle or slope, not both")
    out = {}
    for name, (default, spec) in specs.items():
        value = params.get(name, default)
        bad = f"{kind}: {name} must be {spec.text()}"
        if spec.type == "choice":
            if value not in spec.choices:
                raise TerrainError(f"{bad}, got {value!r}{_suggest(value, spec.choices)}")
        elif value is None and spec.type == "float?":
            pass
        else:
            num = isinstance(value, (int, float, np.integer, np.floating)) and \
                not isinstance(value, (bool, np.bool_))
            if not num or (spec.type == "int" and not (math.isfinite(value)
                                                       and value == int(value))):
                raise TerrainError(f"{bad} ({'an integer' if spec.type == 'int' else 'a number'})"
                                   f", got {value!r}")
            value = int(value) if spec.type == "int" else float(value)
            if not (math.isfinite(value) and (spec.lo < value if spec.open_lo else spec.lo <= value)
                    and (value < spec.hi if spec.open_hi else value <= spec.hi)):
                raise TerrainError(f"{bad}, got {value!r}")
        out[name] = value
    return out


def grid_shape(size, resolution=None, shape=None, where="terrain") -> tuple[int, int]:
    """(nx, ny) from ``shape`` or from ``resolution`` (metres between nodes, default 0.1)."""
    Lx, Ly = _pair(size, "size", where, positive=True)
    if shape is not None and resolution is not None:
        raise TerrainError(f"{where}: give resolution or shape, not both")
    if shape is not None:
        try:
            nx, ny = (int(n) for n in shape)
        except (TypeError, ValueError):
            raise TerrainError(f"{where}: shape must be two integers, got {shape!r}") from None
    else:
        res = DEFAULT_RESOLUTION if resolution is None else resolution
        if not isinstance(res, (int, float, np.integer, np.floating)) or isinstance(res, bool) \
                or not math.isfinite(res) or res <= 0:
            raise TerrainError(f"{where}: resolution must be a positive number, got {res!r}")
        nx, ny = (max(2, int(round(L / res)) + 1) for L in (Lx, Ly))
    if nx < 2 or ny < 2 or nx * ny > MAX_NODES:
        raise TerrainError(f"{where}: grid {nx} x {ny} must have 2..{MAX_NODES} nodes and at "
                           "least 2 per axis")
    return nx, ny


@dataclass(frozen=True)
class _Grid:
    """Node coordinates handed to the generators."""
    xs: np.ndarray
    ys: np.ndarray
    x0: float
    y0: float
    Lx: float
    Ly: float
    dx: float
    dy: float

    @property
    def spacing(self):
        """The coarser of the two node spacings."""
        return max(self.dx, self.dy)


def describe(kind, params, seed) -> str:
    """The Heightmap source text, e.g. ``"fractal(seed=3, amplitude=0.3, ...)"``."""
    return f"{kind}(seed={seed}, " + ", ".join(f"{k}={v!r}" for k, v in params.items()) + ")"


def generate(kind, params=None, seed=0, size=(20.0, 20.0), resolution=None, shape=None,
             origin=(0.0, 0.0)) -> Heightmap:
    """A procedural Heightmap of ``kind`` (see the module docstring), deterministic in seed.

    ``resolution`` is the node spacing in metres (the grid gets round(L/resolution)+1 nodes
    per axis); ``shape`` = (nx, ny) instead. ``size`` = (Lx, Ly), ``origin`` = (x0, y0).
    """
    p = validate_params(kind, params)
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise TerrainError(f"{kind}: seed must be a non-negative integer, got {seed!r}")
    Lx, Ly = _pair(size, "size", kind, positive=True)
    x0, y0 = _pair(origin, "origin", kind)
    nx, ny = grid_shape((Lx, Ly), resolution, shape, kind)
    dx, dy = Lx / (nx - 1), Ly / (ny - 1)
    g = _Grid(x0 + np.arange(nx) * dx, y0 + np.arange(ny) * dy, x0, y0, Lx, Ly, dx, dy)
    X, Y = np.meshgrid(g.xs, g.ys, indexing="ij")
    heights = GENERATORS[kind][0](X, Y, p, np.random.default_rng(int(seed)), g)
    return Heightmap(heights, (Lx, Ly), (x0, y0), describe(kind, p, int(seed)))
