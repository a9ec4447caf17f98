"""The terrains of one batch: every distinct heightmap its vehicles drive on, packed into one
table, and each vehicle's index into it (``ground.terrain_index``, or one terrain per
distinct procedural parameter set, e.g. per roughness of a sweep).

:func:`terrain_for_batch` resolves them from a scene's values; :class:`TerrainSet` holds the
packed node data (:func:`~.heightmap.pack_terrains`) that the Simulator copies into a Taichi
field, and evaluates heights in NumPy exactly as the kernel does (float64).
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import SceneError
from ..io import save_npz
from ..memory import check_batch_memory
from .cache import cached_terrain
from .heightmap import (Heightmap, TerrainError, evaluate_packed, file_shape, load_heightmap,
                        pack_terrains)
from .procedural import grid_shape


class TerrainSet:
    """Heightmaps packed for one batch: ``data`` (N, 4) node data, ``meta`` (T, 8) rows
    ``[offset, nx, ny, x0, y0, dx, dy, hmax]``, ``heightmaps`` the T terrains."""

    #: cells per side of a tile of :meth:`tile_bounds`
    TILE = 8

    def __init__(self, heightmaps: list[Heightmap]):
        self.heightmaps = list(heightmaps)
        self.data, self.meta = pack_terrains(self.heightmaps)
        self.tiles, self.tile_meta = self.tile_bounds()

    def tile_bounds(self):
        """An upper bound of the interpolated height over each tile of TILE x TILE cells of
        every terrain: ``(tiles (M,), tile_meta (T, 3) [offset, ntx, nty])``, tile (a, b) of
        terrain t at ``offset + a * nty + b``. In a cell the Hermite patch is at most its
        corners' max h + (max |dx hx| + max |dy hy|) / 4 + max |dx dy hxy| / 16 (the value
        weights are >= 0 and sum to 1; the slope weights' magnitudes sum to t (1 - t) <= 1/4),
        so a point above its tile's bound is above the ground (the kernel skips it)."""
        k = self.TILE
        out, meta, off = [], [], 0
        for hm, (o, nx, ny, _x0, _y0, dx, dy, _top) in zip(self.heightmaps, self.meta):
            nx, ny, o = int(nx), int(ny), int(o)
            d = self.data[o:o + nx * ny].reshape(nx, ny, 4)
            ntx, nty = -(-(nx - 1) // k), -(-(ny - 1) // k)
            tiles = np.empty((ntx, nty))
            with np.errstate(over="ignore", invalid="ignore"):   # see check_precision
                self._tile_rows(d, dx, dy, k, nx, ny, nty, tiles)
            out.append(tiles.ravel())
            meta.append([off, ntx, nty])
            off += ntx * nty
        return np.concatenate(out), np.asarray(meta, dtype=np.int64)

    @staticmethod
    def _tile_rows(d, dx, dy, k, nx, ny, nty, tiles):
        """Fill ``tiles`` (ntx, nty) from node data ``d`` (nx, ny, 4), one row of tiles at a time."""
        for a in range(tiles.shape[0]):        # one row of tiles at a time: small temporaries
            i0, i1 = a * k, min(nx - 1, (a + 1) * k)      # its cells i0..i1-1
            s = d[i0:i1 + 1]
            node = (s[..., 0], np.abs(dx * s[..., 1]), np.abs(dy * s[..., 2]),
                    np.abs(dx * dy * s[..., 3]))
            # per cell: max over its 4 corners of each term
            cell = [np.maximum(np.maximum(q[:-1, :-1], q[1:, :-1]), np.maximum(q[:-1, 1:], q[1:, 1:]))
                    for q in node]
            bound = cell[0] + 0.25 * (cell[1] + cell[2]) + cell[3] / 16.0   # (i1-i0, ny-1)
            pad = np.full((k, nty * k), -np.inf)
            pad[:i1 - i0, :ny - 1] = bound
            tiles[a] = pad.reshape(k, nty, k).max(axis=(0, 2))

    def save(self, path) -> None:
        """Every terrain's heights, extent and source in one .npz (a run folder's
        terrain.npz, which ``taichi-vehicle render`` reads back)."""
        arrays = {f"heights_{i}": hm.heights for i, hm in enumerate(self.heightmaps)}
        arrays["size"] = np.array([hm.size for hm in self.heightmaps])
        arrays["origin"] = np.array([hm.origin for hm in self.heightmaps])
        arrays["source"] = np.array([hm.source for hm in self.heightmaps])
        save_npz(path, **arrays)

    @classmethod
    def load(cls, path) -> "TerrainSet":
        with np.load(path, allow_pickle=False) as z:
            T = len(z["size"])
            return cls([Heightmap._adopt(np.ascontiguousarray(z[f"heights_{i}"], dtype=np.float64), tuple(z["size"][i]),
                                         tuple(z["origin"][i]), str(z["source"][i]))
                        for i in range(T)])

    @property
    def n_terrains(self) -> int:
        return len(self.heightmaps)

    def evaluate(self, index, x, y):
        """``(h, dh/dx, dh/dy)`` at (x, y) on terrain ``index`` (float or int array,
        broadcast): the ground parameter vector's last column carries it as a float."""
        k = np.rint(np.asarray(index, dtype=float)).astype(np.int64)
        return evaluate_packed(self.data, self.meta, k, x, y)

    def describe(self) -> list[dict]:
        return [{"source": hm.source, "shape": list(hm.shape), "size": list(hm.size),
                 "origin": list(hm.origin), "hmin": hm.hmin, "hmax": hm.hmax} for hm in self.heightmaps]


def terrain_for_batch(scene, values: dict, n: int):
    """``(TerrainSet, index (n,) int)`` for a scene whose ground calls ``heightmap(x, y)``
    (``values``: the per-vehicle values of :func:`taichi_vehicle.model.build.resolve_values`);
    raises :class:`taichi_vehicle.SceneError` naming the file or key.

    Before any terrain is read or generated, the memory of the batch's vehicles and of its
    distinct terrains (grid shapes from the files' headers, or from ground.size and
    ground.resolution) is checked (:func:`taichi_vehicle.memory.check_batch_memory`,
    MemoryLimitError with both figures); afterwards every terrain is checked to be
    representable in the run's precision (:func:`check_precision`)."""

    g = scene.values["ground"]
    src, rim, precision = scene.source, scene["vehicle.rim_points"], scene["run.precision"]
    where = f"{src}: ground"
    try:
        if g["file"] is not None:
            where = f"{src}: ground.file"
            shapes = [file_shape(f) for f in g["file"]]          # headers only
            check_batch_memory(n, rim, f"{where}: ", sum(nx * ny for nx, ny in shapes), len(shapes),
                               "use smaller or coarser heightmap files, or fewer vehicles")
            hms = [load_heightmap(f, g["size"], g["origin"], g["height_scale"], g["height_offset"])
                   for f in g["file"]]
            index = _whole(values["ground.terrain_index"], f"{src}: ground.terrain_index")
            bad = np.flatnonzero(index >= len(hms))
            if bad.size:
                raise SceneError(f"{src}: ground.terrain_index: vehicle {bad[0]} has {index[bad[0]]}, but "
                                 f"ground.file names {len(hms)} heightmap(s) (indices 0..{len(hms) - 1})")
            ts = TerrainSet(hms)
            where = src
            size, origin = list(g["size"]), list(g["origin"])
            scale = f"ground.height_scale = {g['height_scale']:g}"
            check_precision(ts, precision, {
                "extent": (f"ground.origin = {origin}, ground.size = {size}",
                           "move ground.origin nearer to 0 or use a smaller ground.size"),
                "spacing": (f"ground.size = {size}", "use a larger ground.size (node spacing)"),
                "slopes": (f"ground.size = {size}, {scale}",
                           "use a larger ground.size (node spacing) or a smaller ground.height_scale"),
                "heights": (f"{scale}, ground.height_offset = {g['height_offset']:g}",
                            "use a smaller ground.height_scale or ground.height_offset")})
            return ts, index
        tp = g["terrain_params"]
        names = [k for k, v in tp.items() if isinstance(v, (int, float)) and not isinstance(v, bool)]
        cols = [np.asarray(values[f"ground.terrain_params.{k}"], dtype=float) for k in names]
        seeds = _whole(values["ground.seed"], f"{src}: ground.seed")
        keys = list(zip(seeds.tolist(), *[c.tolist() for c in cols]))
        unique = list(dict.fromkeys(keys))
        grid_text = f"ground.size = {list(g['size'])} at ground.resolution = {g['resolution']:g}"
        where = src
        nx, ny = grid_shape(g["size"], g["resolution"], None, grid_text)
        check_batch_memory(n, rim, f"{src}: ground.terrain = {g['terrain']!r} ({len(unique)} distinct "
                           f"seeds and parameter sets of {nx} x {ny} nodes): ", len(unique) * nx * ny,
                           len(unique), "use fewer distinct seeds or terrain parameters per batch "
                           "(a sweep: a smaller --chunk), a coarser ground.resolution or a smaller "
                           "ground.size, or fewer vehicles")
        where = f"{src}: ground.terrain_params"
        hms = []
        for key in unique:
            params = dict(tp)
            params.update((k, int(round(v)) if isinstance(tp[k], int) else v) for k, v in zip(names, key[1:]))
            hms.append(cached_terrain(g["terrain"], params, int(key[0]), g["size"],
                                      resolution=g["resolution"], origin=g["origin"]))
        where_of = {k: i for i, k in enumerate(unique)}
        ts = TerrainSet(hms)
        where = src
        origin = list(g["origin"])
        check_precision(ts, precision, {
            "extent": (f"ground.origin = {origin}, ground.size = {list(g['size'])}",
                       "move ground.origin nearer to 0 or use a smaller ground.size"),
            "spacing": (grid_text, "use a larger ground.size or ground.resolution"),
            "slopes": (grid_text, "use a larger ground.size or ground.resolution"),
            "heights": ("ground.terrain_params", "change ground.terrain_params")})
        return ts, np.array([where_of[k] for k in keys], dtype=np.int64)
    except TerrainError as exc:
        raise SceneError(f"{where}: {exc}") from None


#: headroom kept below the largest finite number of the run's precision: the kernel sums
#: 16 products of node values and Hermite weights and squares the slopes (the contact normal)
HEADROOM = 2.0**10


def precision_limits(precision: str) -> dict:
    """The largest magnitudes a terrain may have to run at ``precision`` ('f32' or 'f64'):
    ``value`` (heights, tile bounds, cross derivatives, coordinates, 1/spacing):
    ``finfo.max / 1024``; ``slope`` (dh/dx, dh/dy): ``sqrt(finfo.max) / 16``, so that the
    contact normal's ``1 + hx^2 + hy^2`` stays finite."""
    fin = np.finfo(np.float32 if precision == "f32" else np.float64)
    return {"value": float(fin.max) / HEADROOM, "slope": math.sqrt(float(fin.max)) / 16.0}


def _absmax(a) -> float:
    """max |a| without a temporary copy (NaN if any value is NaN)."""
    return float(max(a.max(), -a.min())) if a.size else 0.0


def check_precision(ts: TerrainSet, precision: str, keys: dict | None = None) -> None:
    """TerrainError unless every terrain of ``ts`` is finite and representable at
    ``precision``: its grid coordinates, 1/spacing, cross derivatives, heights and tile
    bounds within ``precision_limits(precision)["value"]``, its slopes within ``["slope"]``.
    ``keys`` maps 'extent', 'spacing', 'slopes' and 'heights' to ``(scene keys and values
    that made them, what to change)``, named in the message."""
    keys = keys or {}
    lim = precision_limits(precision)
    lim64 = precision_limits("f64")
    name = {"f32": "float32", "f64": "float64"}.get(precision, precision)
    for t, (hm, (o, nx, ny, x0, y0, dx, dy, _top)) in enumerate(zip(ts.heightmaps, ts.meta)):
        o, nn = int(o), int(nx) * int(ny)
        d = ts.data[o:o + nn]
        toff, ntx, nty = (int(v) for v in ts.tile_meta[t])
        with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
            inv = max(1.0 / dx, 1.0 / dy)
        checks = [       # the causes first: a tiny spacing makes huge slopes and bounds
            ("extent", "grid coordinates", max(abs(x0), abs(y0), abs(x0 + hm.size[0]), abs(y0 + hm.size[1])),
             "value", " m"),
            ("spacing", "inverse node spacings 1/dx, 1/dy", inv, "value", " 1/m"),
            ("heights", "heights", _absmax(d[:, 0]), "value", " m"),
            ("slopes", "slopes dh/dx, dh/dy", max(_absmax(d[:, 1]), _absmax(d[:, 2])), "slope", ""),
            ("slopes", "cross derivatives d2h/dxdy", _absmax(d[:, 3]), "value", " 1/m"),
            ("slopes", "height bounds of the tiles", _absmax(ts.tiles[toff:toff + ntx * nty]), "value", " m")]
        for what, label, value, kind, unit in checks:
            if value <= lim[kind]:                 # (NaN and inf fail)
                continue
            key, fix = keys.get(what, ("", "use a different terrain"))
            if precision != "f64" and value <= lim64[kind]:
                fix += ", or run.precision = 'f64'"
            raise TerrainError(
                f"{key + ': ' if key else ''}terrain {hm.source!r} ({int(nx)} x {int(ny)} nodes, "
                f"spacing {dx:.3g} x {dy:.3g} m) cannot run at run.precision = {precision!r}: its "
                f"{label} reach {value:.3g}{unit}, beyond the {lim[kind]:.3g}{unit} that {name} "
                f"holds with the interpolation's headroom; {fix}")


def _whole(values, where: str) -> np.ndarray:
    """Per-vehicle values that must be whole numbers, as int64 (a fractional one is refused)."""

    v = np.asarray(values, dtype=float)
    bad = np.flatnonzero(v != np.round(v))
    if bad.size:
        raise SceneError(f"{where}: vehicle {bad[0]} has {float(v[bad[0]])!r}, must be a whole number")
    return v.astype(np.int64)
