"""A disk cache of procedural terrains (generated heights saved as ``.npy``).

The file is ``$TAICHI_VEHICLE_CACHE/terrains/<key>.npy`` (default cache folder
``~/.cache/taichi_vehicle``), where ``<key>`` is the sha256 of a canonical JSON of
``(kind, params with defaults filled, seed, size, shape, origin, generator version)``.
Files are written atomically (a temporary file in the same folder, then ``os.replace``);
a cached file that cannot be read back, or holds the wrong grid, is regenerated. A cache
folder that cannot be written is not an error: the terrain is just not cached.

The folder is bounded: at most ``$TAICHI_VEHICLE_TERRAIN_CACHE_MB`` MiB of terrains
(default :data:`DEFAULT_LIMIT_MB`, 1024; 0 turns the cache off). A terrain read from the
cache is marked used (its modification time set to now); after each write the least
recently used files are removed until the folder is within the bound (a terrain larger
than the bound alone is not kept).
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from . import procedural as _procedural
from .heightmap import Heightmap, TerrainError, _pair

__all__ = ["cache_dir", "cache_key", "cache_limit_bytes", "cached_terrain", "prune"]

LIMIT_ENV = "TAICHI_VEHICLE_TERRAIN_CACHE_MB"
DEFAULT_LIMIT_MB = 1024


def cache_dir() -> Path:
    """The folder holding cached terrains: ``$TAICHI_VEHICLE_CACHE/terrains``."""
    root = os.environ.get("TAICHI_VEHICLE_CACHE") or os.path.join("~", ".cache",
                                                                  "taichi_vehicle")
    return Path(root).expanduser() / "terrains"


def cache_limit_bytes() -> int:
    """The cache's bound in bytes: ``$TAICHI_VEHICLE_TERRAIN_CACHE_MB`` MiB (default 1024;
    0: nothing is cached). TerrainError for a value that is not a number >= 0."""
    text = os.environ.get(LIMIT_ENV, "").strip()
    if not text:
        return DEFAULT_LIMIT_MB * 2**20
    try:
        mb = float(text)
    except ValueError:
        mb = float("nan")
    if not (mb >= 0 and mb < float("inf")):
        raise TerrainError(f"{LIMIT_ENV} = {text!r}: expected the terrain cache's size limit in "
                           f"MiB, a number >= 0 (0 turns the cache off; default {DEFAULT_LIMIT_MB})")
    return int(mb * 2**20)


def prune(limit=None, keep=None) -> int:
    """Remove the least recently used cached terrains (oldest modification time first)
    until the folder holds at most ``limit`` bytes (default :func:`cache_limit_bytes`);
    ``keep``, the file just written, goes last. Returns the bytes removed. Files that
    vanish meanwhile (another process pruning) are skipped."""
    limit = cache_limit_bytes() if limit is None else int(limit)
    keep = None if keep is None else Path(keep).name
    entries, stale = [], time.time() - 3600.0
    try:
        with os.scandir(cache_dir()) as it:
            for e in it:
                try:
                    if not e.is_file():
                        continue
                    st = e.stat()
                    if e.name.endswith(".npy"):
                        entries.append((e.name == keep, st.st_mtime_ns, st.st_size, e.path))
                    elif e.name.endswith(".tmp") and st.st_mtime < stale:
                        os.unlink(e.path)       # left by a writer that died an hour ago
                except OSError:
                    continue
    except OSError:
        return 0
    total = sum(size for _, _, size, _ in entries)
    removed = 0
    for _, _, size, path in sorted(entries):
        if total <= limit:
            break
        try:
            os.unlink(path)
        except OSError:
            continue
        total -= size
        removed += size
    return removed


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
    try:
        os.utime(path)                  # used now: the last to go when the cache is pruned
    except OSError:
        pass
    return np.ascontiguousarray(arr)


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
    limit = cache_limit_bytes()
    path = cache_dir() / (cache_key(kind, p, seed, size, grid, origin) + ".npy")
    heights = _read(path, grid) if limit > 0 and path.is_file() else None
    if heights is not None:
        return Heightmap._adopt(heights, size, origin, _procedural.describe(kind, p, int(seed)))
    hm = _procedural.generate(kind, p, int(seed), size, shape=grid, origin=origin)
    if 0 < hm.heights.nbytes + 128 <= limit:          # (128: the .npy header)
        _write(path, hm.heights)
        prune(limit, keep=path)
    return hm
