"""The batch's terrains in Taichi fields, for grounds that call ``heightmap(x, y)``.

``nodes``: (N,) 4-vectors ``[h, dh/dx, dh/dy, d2h/dxdy]`` of every terrain's grid nodes, packed
(:class:`taichi_vehicle.terrain.TerrainSet`); per vehicle, in lanes, the grid of the terrain it
drives on (``ground.terrain_index``): ``grid_i`` (B, 6) i32 ``[offset, nx, ny, tile offset, ntx,
nty]`` and ``grid_f`` (B, 7) ``[x0, y0, 1/dx, 1/dy, dx, dy, hmax]``; ``tiles``: an upper bound of
the height per tile of 8 x 8 cells (:meth:`TerrainSet.tile_bounds`). The pass that reads them is
:func:`taichi_vehicle.sim.passes.sample_heightmap.sample_heightmap`.
"""

import numpy as np
import taichi as ti

from ..errors import SceneError
from .fields import Lanes


@ti.data_oriented
class TerrainField:
    """Fields:
      nodes: (N, 4) node data of every terrain, packed (offset + i * ny + j)
      grid_i: (B, 6) i32 [offset, nx, ny, tile offset, ntx, nty] of each vehicle's terrain
      tiles: (M,) upper bounds of the height per tile of 8 x 8 cells, every terrain packed
      grid_f: (B, 7) [x0, y0, 1/dx, 1/dy, dx, dy, hmax] of each vehicle's terrain
    """

    def __init__(self, terrain, index, dtype, lanes: Lanes):
        self.lanes, self.dtype = lanes, dtype
        self.capacity = terrain.data.shape[0]
        self.nodes = ti.Vector.field(4, dtype, shape=self.capacity)
        self.tile_capacity = terrain.tiles.shape[0]
        self.tiles = ti.field(dtype, shape=self.tile_capacity)
        self.grid_i = lanes.field(ti.i32, (6,))
        self.grid_f = lanes.field(dtype, (7,))
        self.load(terrain, index)

    def rows(self, terrain, index) -> list:
        m = terrain.meta[np.asarray(index, dtype=np.int64)]
        gi = np.concatenate([m[:, 0:3], terrain.tile_meta[np.asarray(index, dtype=np.int64)]], axis=1)
        gf = np.stack([m[:, 3], m[:, 4], 1.0 / m[:, 5], 1.0 / m[:, 6], m[:, 5], m[:, 6], m[:, 7]], axis=1)
        return [(self.grid_i, gi), (self.grid_f, gf)]

    def load(self, terrain, index) -> None:
        """Copy a TerrainSet's nodes and every vehicle's grid into the fields."""
        if terrain.data.shape[0] > self.capacity or terrain.tiles.shape[0] > self.tile_capacity:
            raise SceneError(f"reload: the terrains need {terrain.data.shape[0]} grid nodes, more than "
                             f"the {self.capacity} this Simulator was made with; make a new Simulator")
        np_dtype = np.float32 if self.dtype == ti.f32 else np.float64
        n = terrain.data.shape[0]
        if n == self.capacity and terrain.data.dtype == np_dtype:
            data = terrain.data           # no copy of the node table (it can be large)
        else:
            data = np.zeros((self.capacity, 4), np_dtype)
            data[:n] = terrain.data
        self.nodes.from_numpy(data)
        del data
        tiles = np.zeros(self.tile_capacity)
        tiles[:terrain.tiles.shape[0]] = terrain.tiles
        self.tiles.from_numpy(tiles.astype(np_dtype))
        self.lanes.put_many(self.rows(terrain, index))

    def load_rows(self, terrain, index, rows) -> None:
        """Point vehicles ``rows`` at terrains ``index`` of the (unchanged) node table."""
        self.lanes.put_rows(self.rows(terrain, index), rows)
