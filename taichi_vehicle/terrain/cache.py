"""A disk cache of procedural terrains (generated heights saved as ``.npy``).

The file is ``$TAICHI_VEHICLE_CACHE/terrains/<key>.npy`` (default cache folder
``~/.cache/taichi_vehicle``), where ``<key>`` is the sha256 of a canonical JSON of
``(kind, params with defaults filled, seed, size, shape, origin, generator version)``.
Files are written atomically (a temporary file in the same folder, then ``os.replace``);
a cached file that cannot be read back, or holds the wrong grid, is regenerated. A cache
folder that cannot be written is not an error: the terrain is just not cached.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import warnings
from pathlib import Path

import numpy as np

from . import procedural as _procedural
from .heightmap import Heightmap, TerrainError, _pair

__all__ = ["cache_dir", "cache_key", "cached_terrain"]


def cache_dir() -> Path:
    """The folder holding cached terrains: ``$TAICHI_VEHICLE_CACHE/terrains``."""
    root = os.environ.get("TAICHI_VEHICLE_CACHE") or os.path.join("~", ".cache",
                                                                  "taichi_vehicle")
    return Path(root).expanduser() / "terrains"


def cache_key(kind, params, seed, size, shape, origin) -> str:
    """sha256 hex digest of the canonical JSON of the terrain's full description.

    ``params`` must already be filled in (:func:`procedural.validate_params`).
    """
    doc = {"kind": kind, "params": params, "seed": int(seed),
           "size": [float(v) for v in size], "shape": [int(n) for n in shape],
           "origin": [float(v) for v in origin], "version": _procedural.GENERATOR_VERSION}
    text = json.dumps(doc, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _read(path, shape):
    """The cached heights at ``path`` if present, readable, of ``shape`` and finite; else None."""
    try:
        arr = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError):
        return None
    if not isinstance(arr, np.ndarray) or arr.dtype != np.float64 or arr.shape != tuple(shape) \
            or not np.isfinite(arr).all():
        return None
    return arr


def _write(path, heights):
    """Save ``heights`` to ``path`` atomically; warn (do not fail) if the folder is unwritable."""
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.stem[:16] + ".", suffix=".tmp")
        with os.fdopen(fd, "wb") as fh:
            np.save(fh, np.ascontiguousarray(heights, dtype=np.float64))
        os.replace(tmp, path)
        tmp = None
    except OSError as exc:
        warnings.warn(f"terrain cache: could not write {str(path)!r} ({exc})", stacklevel=3)
    finally:
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass


def cached_terrain(kind, params=None, seed=0, size=(20.0, 20.0), resolution=None, shape=None,
                   origin=(0.0, 0.0)) -> Heightmap:
    """:func:`procedural.generate` with its heights cached on disk (same arguments, same result)."""
    p = _procedural.validate_params(kind, params)
    size = _pair(size, "size", kind, positive=True)
    origin = _pair(origin, "origin", kind)
    grid = _procedural.grid_shape(size, resolution, shape, kind)
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise TerrainError(f"{kind}: seed must be a non-negative integer, got {seed!r}")
    path = cache_dir() / (cache_key(kind, p, seed, size, grid, origin) + ".npy")
    heights = _read(path, grid) if path.is_file() else None
    if heights is not None:
        return Heightmap(heights, size, origin, _procedural.describe(kind, p, int(seed)))
    hm = _procedural.generate(kind, p, int(seed), size, shape=grid, origin=origin)
    _write(path, hm.heights)
    return hm
