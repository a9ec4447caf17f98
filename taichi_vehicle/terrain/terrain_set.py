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

    def __init__(self, heightmaps: list[Heightmap]):
        self.heightmaps = list(heightmaps)
        self.data, self.meta = pack_terrains(self.heightmaps)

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
