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

Limits (TerrainError, with the figures, before the work starts): a grid of at most
:data:`MAX_NODES` nodes; at most :data:`MAX_WORK` node evaluations, i.e. the sum over the
bumps (slalom obstacles) of the grid nodes within their reach, or nodes x octaves drawn for
``fractal``; at most :data:`MAX_EDGES` edges for ``steps``/``stairs`` (those before the
terrain count: the staircase adds them up) and slalom obstacles on the terrain. The work is
done in blocks of rows (small temporaries: about 8 bytes per node in all), and
steps/stairs in O(nodes + edges); the heights are bit for bit those of the node-by-node
formulas above.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import suggest
from .heightmap import BLOCK, Heightmap, TerrainError, _pair

__all__ = ["GENERATORS", "GENERATOR_VERSION", "generate", "validate_params", "grid_shape"]

GENERATOR_VERSION = "1"        # bump when any generator's output changes (cache key)
DEFAULT_RESOLUTION = 0.1       # metres between nodes when neither resolution nor shape given
MAX_NODES = 2**25
#: most node evaluations of a generator's obstacles (bumps, slalom: the grid nodes within
#: reach of each, summed), and of a fractal (nodes x octaves): a few seconds of set-up each
MAX_WORK = 2**27
#: most edges of steps and stairs (those before the terrain included) and slalom obstacles
MAX_EDGES = 2**22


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
    """2-D Perlin gradient noise on the grid ``px`` (1-D, along the first axis) x ``py``
    (1-D, along the second), lattice period 256; about [-0.71, 0.71]. Everything that
    depends on one coordinate only is computed once per row or column (the same arithmetic
    as point by point)."""
    fx, fy = np.floor(px), np.floor(py)
    tx, ty = px - fx, py - fy
    ix, iy = fx.astype(np.int64) & 255, fy.astype(np.int64) & 255
    gx, gy = np.ascontiguousarray(grads[:, 0]), np.ascontiguousarray(grads[:, 1])

    def corner(cx, cy, ox, oy):
        k = perm[(perm[(ix + cx) & 255][:, None] + ((iy + cy) & 255)[None, :]) & 255]
        return gx[k] * (tx - ox)[:, None] + gy[k] * (ty - oy)[None, :]

    u = (tx * tx * tx * (10.0 + tx * (-15.0 + 6.0 * tx)))[:, None]
    v = (ty * ty * ty * (10.0 + ty * (-15.0 + 6.0 * ty)))[None, :]
    c00, c01 = corner(0, 0, 0, 0), corner(0, 1, 0, 1)
    n0 = c00 + u * (corner(1, 0, 1, 0) - c00)
    n1 = c01 + u * (corner(1, 1, 1, 1) - c01)
    return n0 + v * (n1 - n0)


def _fractal(p, rng, g):
    """fBm of Perlin noise, scaled so that max |h| on the grid is ``amplitude``."""
    tables = []
    for _ in range(12):
        perm = rng.permutation(256)
        ang = rng.uniform(0.0, 2.0 * np.pi, 256)
        tables.append((perm, np.stack([np.cos(ang), np.sin(ang)], axis=-1),
                       rng.uniform(0.0, 256.0, 2)))
    _need("fractal", "wavelength", p["wavelength"], g.spacing)
    octaves = _fractal_octaves(p, g)
    f = np.zeros((g.nx, g.ny))
    step = max(1, BLOCK // g.ny)
    for s0 in range(0, g.nx, step):        # blocks of rows: the noise's temporaries stay small
        s1 = min(g.nx, s0 + step)
        fb = f[s0:s1]
        for o in range(octaves):
            lam = p["wavelength"] / 2.0**o
            perm, grads, off = tables[o]
            fb += p["roughness"]**o * _perlin(g.xs[s0:s1] / lam + off[0], g.ys / lam + off[1],
                                              perm, grads)
    m = np.abs(f).max()
    if m > 0:
        f *= p["amplitude"]          # amplitude * f / m, in place
        f /= m
    return f


def _fractal_octaves(p, g):
    """The octaves drawn: those of wavelength >= 2 grid spacings."""
    n = 0
    for o in range(p["octaves"]):
        if p["wavelength"] / 2.0**o < 2.0 * g.spacing:
            break
        n += 1
    return n


def _check_work(kind, work, what, hint="use fewer or smaller obstacles, or a coarser resolution"):
    """TerrainError when a generator would evaluate more than MAX_WORK node terms."""
    if work > MAX_WORK:
        raise TerrainError(
            f"{kind}: {what} make {work:,.0f} node evaluations, more than the limit of "
            f"{MAX_WORK:,} (it keeps the set-up to seconds; docs/TERRAIN.md); {hint}")


def _boxes(g, cx, cy, reach):
    """Index ranges ``(i0, i1, j0, j1)`` of the nodes within ``reach`` of each centre along
    each axis (``cx - reach <= x < cx + reach``), and their node counts."""
    i0, i1 = np.searchsorted(g.xs, cx - reach), np.searchsorted(g.xs, cx + reach)
    j0, j1 = np.searchsorted(g.ys, cy - reach), np.searchsorted(g.ys, cy + reach)
    return i0, i1, j0, j1, np.maximum(i1 - i0, 0) * np.maximum(j1 - j0, 0)


def _bumps(p, rng, g):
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
    H = np.zeros((g.nx, g.ny))
    i0, i1, j0, j1, nodes = _boxes(g, cx, cy, 6.0 * r)
    _check_work("bumps", float(nodes.sum()),
                f"count = {n:,} bumps of radius = {r:g} m, each reaching up to "
                f"{int(nodes.max(initial=0)):,} nodes (6 radii),")
    for k in np.flatnonzero(nodes):
        a = signs[k] * scale[k] * p["height"]
        _add(H, g, cx[k], cy[k], (i0[k], i1[k], j0[k], j1[k]),
             lambda d2, a=a: a * np.exp(-d2 / (r * r)))
    return H


def _add(H, g, cx, cy, box, shape):
    """``H += shape(d^2)`` on the nodes of ``box`` (from :func:`_boxes`), in blocks of rows."""
    i0, i1, j0, j1 = (int(v) for v in box)
    dy2 = (g.ys[j0:j1] - cy)**2
    step = max(1, BLOCK // (j1 - j0))
    for s0 in range(i0, i1, step):
        s1 = min(i1, s0 + step)
        H[s0:s1, j0:j1] += shape((g.xs[s0:s1] - cx)[:, None]**2 + dy2)


def _n_edges(kind, start, step, w, g, count=0):
    """How many edges start + k*step touch the terrain or lie before it (the staircase
    accumulates them all); at most ``count`` when it is > 0. TerrainError beyond MAX_EDGES."""
    n = max(0.0, math.floor((g.x0 + g.Lx + 0.5 * w - start) / step) + 1.0)
    n = min(n, count) if count else n
    if n > MAX_EDGES:
        raise TerrainError(f"{kind}: {n:,.0f} edges from start_x = {start:g} m every {step:g} m "
                           f"up to the terrain's end, more than the limit of {MAX_EDGES:,}; "
                           "start nearer to the terrain or space the edges further apart")
    return int(n)


def _edge_profile(xs, xe, d, w):
    """``h = sum_k d_k smoothstep((xs - xe_k)/w + 0.5)``, added in the order of k from 0, in
    O(nodes + edges): every edge's full steps (t >= 1) by one running sum (the same
    additions, in the same order, as node by node), then each edge's transition nodes,
    where 0 < t < 1 may hold, with exactly its arithmetic; adding ``d_k * 0`` changes nothing.
    The edges ``xe`` must increase."""
    h = np.zeros(xs.shape)
    if xe.size == 0:
        return h
    # a margin for the rounding of t: nodes below lo_k surely have t <= 0, from hi_k on t >= 1
    margin = 1e-9 * w + 8.0 * np.spacing(max(abs(float(xs[0])), abs(float(xs[-1])),
                                             float(np.abs(xe).max())))
    lo = np.searchsorted(xs, xe - 0.5 * w - margin, side="left")
    hi = np.searchsorted(xs, xe + 0.5 * w + margin, side="right")
    full = np.cumsum(np.concatenate([[0.0], d]))           # sequential, like node by node
    h += full[np.searchsorted(hi, np.arange(xs.size), side="right")]
    n = hi - lo
    ks = np.flatnonzero(n > 0)
    if ks.size:
        n = n[ks]
        kk = np.repeat(ks, n)
        nodes = np.arange(int(n.sum())) + np.repeat(lo[ks] - (np.cumsum(n) - n), n)
        np.add.at(h, nodes, d[kk] * _smoothstep((xs[nodes] - xe[kk]) / w + 0.5))   # in order of k
    return h


def _steps(p, rng, g):
    """Plateaus alternately at ``height`` and 0 (with jitter) along x, smoothed edges."""
    w, sp = p["edge_width"], p["spacing"]
    _need("steps", "edge_width", w, g.dx)
    if w > sp:
        raise TerrainError(f"steps: edge_width = {w:g} m must not exceed spacing = {sp:g} m")
    n = _n_edges("steps", p["start_x"], sp, w, g)
    xe = p["start_x"] + sp * np.arange(n)
    k = np.arange(xe.size)
    levels = p["height"] * ((k % 2 == 0) + p["jitter"] * rng.uniform(-1.0, 1.0, xe.size))
    jumps = np.diff(np.concatenate([[0.0], levels]))
    return _along_x(g, _edge_profile(g.xs, xe, jumps, w))


def _along_x(g, h):
    """The (nx, ny) grid of a profile ``h`` along x."""
    out = np.empty((g.nx, g.ny))
    out[...] = h[:, None]
    return out


def _stairs(p, rng, g):
    """A staircase rising along x by ``step_height`` every ``tread`` from ``start_x``."""
    w, tr = p["edge_width"], p["tread"]
    _need("stairs", "edge_width", w, g.dx)
    if w > tr:
        raise TerrainError(f"stairs: edge_width = {w:g} m must not exceed tread = {tr:g} m")
    n = _n_edges("stairs", p["start_x"], tr, w, g, p["count"])
    xe = p["start_x"] + tr * np.arange(n)
    return _along_x(g, _edge_profile(g.xs, xe, np.full(n, p["step_height"]), w))


def _ramp(p, rng, g):
    """Flat, a ramp of ``length`` from ``start_x``, then a plateau; rounded corners."""
    w, length = p["edge_width"], p["length"]
    slope = math.tan(math.radians(p["angle"])) if p["slope"] is None else p["slope"]
    _need("ramp", "edge_width", w, g.dx)
    if w > length:
        raise TerrainError(f"ramp: edge_width = {w:g} m must not exceed length = {length:g} m")
    z = g.xs - p["start_x"]
    h = slope * (_smooth_ramp(z, w) - _smooth_ramp(z - length, w))
    return _along_x(g, h)


def _slalom(p, rng, g):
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
    start, sp, count = p["start_x"], p["spacing"], p["count"]
    n = max(0.0, math.floor((g.x0 + g.Lx + reach - start) / sp) + 1.0)   # obstacles up to the end
    n = min(n, count) if count else n
    # only the obstacles that reach the grid add anything: those from k0 on
    k0 = min(n, max(0.0, math.floor((g.x0 - reach - start) / sp) - 1.0))
    if n - k0 > MAX_EDGES:
        raise TerrainError(f"slalom: spacing = {sp:g} m puts {n - k0:,.0f} obstacles on the terrain, "
                           f"more than the limit of {MAX_EDGES:,}; space them further apart")
    k = np.arange(int(k0), int(n))
    xk = start + sp * k.astype(float)
    yk = p["center_y"] + np.where(k % 2 == 0, p["offset"], -p["offset"])
    i0, i1, j0, j1, nodes = _boxes(g, xk, yk, reach)
    _check_work("slalom", float(nodes.sum()),
                f"{int(np.count_nonzero(nodes)):,} obstacles of radius = {r:g} m, each reaching up "
                f"to {int(nodes.max(initial=0)):,} nodes,")
    H = np.zeros((g.nx, g.ny))
    for q in np.flatnonzero(nodes):
        _add(H, g, xk[q], yk[q], (i0[q], i1[q], j0[q], j1[q]), shape)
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


def validate_params(kind, params=None) -> dict:
    """The parameters of ``kind`` with defaults filled in and numbers normalised.

    Raises TerrainError for an unknown kind or parameter (with a "did you mean" suggestion),
    a wrong type or a value out of range (naming the parameter and its range).
    """
    if kind not in _SPECS:
        raise TerrainError(f"unknown terrain kind {kind!r}{suggest(kind, _SPECS)}; known: "
                           + ", ".join(_SPECS))
    params = {} if params is None else params
    if not isinstance(params, dict):
        raise TerrainError(f"{kind}: params must be a dict, got {type(params).__name__}")
    specs = _SPECS[kind]
    for name in params:
        if name not in specs:
            raise TerrainError(f"{kind}: unknown parameter {name!r}{suggest(name, specs)}; "
                               "known: " + ", ".join(specs))
    if kind == "ramp" and params.get("slope") is not None and "angle" in params:
        raise TerrainError("ramp: give angle or slope, not both")
    out = {}
    for name, (default, spec) in specs.items():
        value = params.get(name, default)
        bad = f"{kind}: {name} must be {spec.text()}"
        if spec.type == "choice":
            if value not in spec.choices:
                raise TerrainError(f"{bad}, got {value!r}{suggest(value, spec.choices)}")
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
    def nx(self):
        return self.xs.size

    @property
    def ny(self):
        return self.ys.size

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
    if kind == "fractal":
        _check_work("fractal", float(nx * ny * _fractal_octaves(p, g)),
                    f"{nx:,} x {ny:,} nodes x {_fractal_octaves(p, g)} octaves",
                    "use fewer octaves, a smaller terrain or a coarser resolution")
    heights = GENERATORS[kind][0](p, np.random.default_rng(int(seed)), g)
    return Heightmap._adopt(heights, (Lx, Ly), (x0, y0), describe(kind, p, int(seed)))
