"""The terrains of one batch: every distinct heightmap its vehicles drive on, packed into one
table, and each vehicle's index into it (``ground.terrain_index``, or one terrain per
distinct procedural parameter set, e.g. per roughness of a sweep).

:func:`terrain_for_batch` resolves them from a scene's values; :class:`TerrainSet` holds the
packed node data (:func:`~.heightmap.pack_terrains`) that the Simulator copies into a Taichi
field, and evaluates heights in NumPy exactly as the kernel does (float64).
"""

from __future__ import annotations

import numpy as np

from .cache import cached_terrain
from .heightmap import Heightmap, TerrainError, evaluate_packed, load_heightmap, pack_terrains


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
            node = d[..., 0], np.abs(dx * d[..., 1]), np.abs(dy * d[..., 2]), np.abs(dx * dy * d[..., 3])
            # per cell: max over its 4 corners of each term
            cell = [np.maximum.reduce([q[:-1, :-1], q[1:, :-1], q[:-1, 1:], q[1:, 1:]]) for q in node]
            bound = cell[0] + 0.25 * (cell[1] + cell[2]) + cell[3] / 16.0      # (nx-1, ny-1)
            ntx, nty = -(-(nx - 1) // k), -(-(ny - 1) // k)
            pad = np.full((ntx * k, nty * k), -np.inf)
            pad[:nx - 1, :ny - 1] = bound
            tiles = pad.reshape(ntx, k, nty, k).max(axis=(1, 3))
            out.append(tiles.ravel())
            meta.append([off, ntx, nty])
            off += ntx * nty
        return np.concatenate(out), np.asarray(meta, dtype=np.int64)

    def save(self, path) -> None:
        """Every terrain's heights, extent and source in one .npz (a run folder's
        terrain.npz, which ``taichi-vehicle render`` reads back)."""
        from ..io import save_npz
        arrays = {f"heights_{i}": hm.heights for i, hm in enumerate(self.heightmaps)}
        arrays["size"] = np.array([hm.size for hm in self.heightmaps])
        arrays["origin"] = np.array([hm.origin for hm in self.heightmaps])
        arrays["source"] = np.array([hm.source for hm in self.heightmaps])
        save_npz(path, **arrays)

    @classmethod
    def load(cls, path) -> "TerrainSet":
        with np.load(path, allow_pickle=False) as z:
            T = len(z["size"])
            return cls([Heightmap(z[f"heights_{i}"], tuple(z["size"][i]), tuple(z["origin"][i]), str(z["source"][i]))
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
    (``values``: the per-vehicle values of :func:`taichi_vehicle.builder.resolve_values`);
    raises :class:`taichi_vehicle.SceneError` naming the file or key."""
    from ..schema import SceneError

    g = scene.values["ground"]
    where = f"{scene.source}: ground"
    try:
        if g["file"] is not None:
            hms = [load_heightmap(f, g["size"], g["origin"], g["height_scale"], g["height_offset"])
                   for f in g["file"]]
            index = _whole(values["ground.terrain_index"], f"{where}.terrain_index")
            bad = np.flatnonzero(index >= len(hms))
            if bad.size:
                raise SceneError(f"{where}.terrain_index: vehicle {bad[0]} has {index[bad[0]]}, but "
                                 f"ground.file names {len(hms)} heightmap(s) (indices 0..{len(hms) - 1})")
            return TerrainSet(hms), index
        tp = g["terrain_params"]
        names = [k for k, v in tp.items() if isinstance(v, (int, float)) and not isinstance(v, bool)]
        cols = [np.asarray(values[f"ground.terrain_params.{k}"], dtype=float) for k in names]
        seeds = _whole(values["ground.seed"], f"{where}.seed")
        keys = list(zip(seeds.tolist(), *[c.tolist() for c in cols]))
        unique = list(dict.fromkeys(keys))
        hms = []
        for key in unique:
            params = dict(tp)
            params.update((k, int(round(v)) if isinstance(tp[k], int) else v) for k, v in zip(names, key[1:]))
            hms.append(cached_terrain(g["terrain"], params, int(key[0]), g["size"],
                                      resolution=g["resolution"], origin=g["origin"]))
        where_of = {k: i for i, k in enumerate(unique)}
        return TerrainSet(hms), np.array([where_of[k] for k in keys], dtype=np.int64)
    except TerrainError as exc:
        raise SceneError(f"{where}: {exc}") from None


def _whole(values, where: str) -> np.ndarray:
    """Per-vehicle values that must be whole numbers, as int64 (a fractional one is refused)."""
    from ..schema import SceneError

    v = np.asarray(values, dtype=float)
    bad = np.flatnonzero(v != np.round(v))
    if bad.size:
        raise SceneError(f"{where}: vehicle {bad[0]} has {float(v[bad[0]])!r}, must be a whole number")
    return v.astype(np.int64)
