"""Heightmap terrains in NumPy: files, procedural generators, a disk cache and the
bicubic Hermite reference evaluation that the Taichi kernel matches.

No Taichi here. See :mod:`.heightmap` for the grid, interpolation and off-grid conventions,
:mod:`.procedural` for the generator kinds and :mod:`.cache` for the cache layout.
"""

from .cache import cached_terrain
from .heightmap import (Heightmap, TerrainError, TerrainMemoryError, evaluate, evaluate_packed,
                        file_shape, load_heightmap, node_data, pack_terrains, sample_function)
from .procedural import GENERATORS, generate, grid_shape, validate_params
from .terrain_set import TerrainSet, check_precision, terrain_for_batch

__all__ = ["TerrainError", "TerrainMemoryError", "Heightmap", "load_heightmap", "file_shape",
           "node_data", "evaluate", "sample_function", "pack_terrains", "evaluate_packed",
           "generate", "grid_shape", "validate_params", "GENERATORS", "cached_terrain",
           "TerrainSet", "check_precision", "terrain_for_batch"]
