"""The ground H(x, y, z) = 0 as a mesh over a grid of x, y, for drawing.

For every grid vertex (x, y) the z of the surface is found in a z interval [z_lo, z_hi]:
H is sampled downward from z_hi in ``n_scan`` steps, the first sign change from H > 0
(free space, above) to H <= 0 (inside the ground, below) brackets a root, and ``n_bisect``
bisections refine it. So the surface drawn is the *highest upward-facing* one in the
interval, the one a vehicle coming from above lands on. H need not be a height function:

- where H has no such sign change in the interval (no ground there, the whole interval
  inside the ground, or H is NaN, e.g. sqrt of a negative number) the vertex is invalid
  and the cells touching it are not drawn (a hole: the sky shows through);
- overhangs, caves and a second sheet under the first are not drawn, only the top sheet;
- a cell whose corners jump between sheets (a height change far larger than the slope at
  its corners predicts) is not drawn either, so no wall joins two unrelated sheets.

The normal of each vertex is the exact gradient of H (from the ground's generated NumPy
function) normalised, pointing into free space; colours go by height. This is plain,
vectorised NumPy: the mesh is solved once per render (or when the live view re-centres),
a few million evaluations of H at most, which NumPy does in a fraction of a second,
in float64 whatever the run's precision, and with no kernel to compile (a Taichi kernel
would cost more in compilation than it saves; it would also tie the mesh to one
``ti.init``).
"""

from __future__ import annotations

import numpy as np

from ..ground import numpy_function, parse_ground
from ..sim.heights import surface_z
from .common import GROUND_HIGH, GROUND_LOW

SPACINGS = (0.0625, 0.125, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0)


class GroundMesh:
    """A fixed-size grid (``nx`` by ``ny`` vertices, spacing ``h``) over which H = 0 is
    solved; :meth:`cover` moves it (re-solving) when the drawn vehicles leave it."""

    def __init__(self, source: str, param_names, params, extent, max_vertices: int = 40000,
                 margin: float = 10.0, line_step: float | None = None, terrain=None):
        # terrain: the batch's TerrainSet where H calls heightmap(x, y); params then end
        # with the drawn vehicle's terrain index
        self.fn = numpy_function(parse_ground(source, tuple(param_names)), terrain)
        self.params = np.asarray(params, dtype=float).reshape(-1)
        if self.params.size == 0:
            self.params = np.zeros(1)
        wx, wy = (max(float(v), 1.0) for v in extent)
        self.h = next((s for s in SPACINGS if (wx / s + 2) * (wy / s + 2) <= max_vertices), SPACINGS[-1])
        if line_step is None:        # at most about 60 grid lines across the larger side
            line_step = next(s for s in (1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 1e9) if max(wx, wy) / s <= 60)
        self.stride = max(1, int(round(line_step / self.h)))
        self.line_step = self.stride * self.h
        self.nx, self.ny = int(np.ceil(wx / self.h)) + 2, int(np.ceil(wy / self.h)) + 2
        self.margin = float(margin)
        self.origin = None       # (x0, y0) of vertex (0, 0)
        self.version = 0         # bumped by every solve, so backends know to re-upload
        self.xyz = np.zeros((self.ny, self.nx, 3))
        self.normal = np.zeros((self.ny, self.nx, 3))
        self.color = np.zeros((self.ny, self.nx, 3))
        self.valid = np.zeros((self.ny, self.nx), dtype=bool)

    @property
    def n_vertices(self) -> int:
        return self.nx * self.ny

    @property
    def max_triangles(self) -> int:
        return 2 * (self.nx - 1) * (self.ny - 1)

    @property
    def max_grid_vertices(self) -> int:
        """Bound on the vertices of :meth:`grid_segments` (two per segment)."""
        return 2 * ((self.ny // self.stride + 1) * (self.nx - 1) + (self.nx // self.stride + 1) * (self.ny - 1))

    def cover(self, lo, hi, z_range=None) -> bool:
        """Make the grid cover the box ``lo``..``hi`` (x, y, z) with half the margin to spare,
        re-centring and re-solving if it does not; True when it re-solved."""
        lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
        need = self.margin / 2
        if self.origin is not None:
            x0, y0 = self.origin
            x1, y1 = x0 + (self.nx - 1) * self.h, y0 + (self.ny - 1) * self.h
            if lo[0] - need >= x0 and hi[0] + need <= x1 and lo[1] - need >= y0 and hi[1] + need <= y1:
                return False
        c = 0.5 * (lo + hi)
        step = self.line_step
        x0 = np.floor((c[0] - 0.5 * (self.nx - 1) * self.h) / step) * step
        y0 = np.floor((c[1] - 0.5 * (self.ny - 1) * self.h) / step) * step
        span = max(self.nx, self.ny) * self.h
        dz = max(5.0, 0.6 * span)
        zl, zh = z_range if z_range is not None else (lo[2], hi[2])
        self.solve(x0, y0, zl - dz, zh + dz)
        return True

    def solve(self, x0: float, y0: float, z_lo: float, z_hi: float) -> None:
        """Solve H = 0 on the grid whose vertex (0, 0) is at (x0, y0)."""
        self.origin = (float(x0), float(y0))
        xs = x0 + self.h * np.arange(self.nx)
        ys = y0 + self.h * np.arange(self.ny)
        X, Y = np.meshgrid(xs, ys)                      # (ny, nx): row j is y, column i is x
        height = getattr(self.fn, "height", None)       # H = z - heightmap(x, y): z = h directly
        Z = (height(X, Y, self.params) if height is not None
             else surface_z(self.fn, self.params, X, Y, z_lo, z_hi).reshape(X.shape))
        valid = np.isfinite(Z)
        Zs = np.where(valid, Z, 0.0)
        with np.errstate(all="ignore"):
            _, gx, gy, gz = self.fn(X, Y, Zs, self.params)
            g = np.stack([gx, gy, gz], axis=-1)
            n = g / np.linalg.norm(g, axis=-1, keepdims=True)
        bad_n = ~np.isfinite(n).all(axis=-1)
        n[bad_n] = (0.0, 0.0, 1.0)
        self.slope = np.where(valid, np.hypot(n[..., 0], n[..., 1]) / np.maximum(np.abs(n[..., 2]), 1e-6), 0.0)
        self.xyz = np.stack([X, Y, Zs], axis=-1)
        self.normal, self.valid = n, valid
        if valid.any():
            lo, hi = Z[valid].min(), Z[valid].max()
            s = (Zs - lo) / (hi - lo) if hi - lo > 1e-9 else np.full(Z.shape, 0.5)
        else:
            s = np.zeros(Z.shape)
        s = np.clip(s, 0, 1)[..., None]
        self.color = (1 - s) * np.array(GROUND_LOW) + s * np.array(GROUND_HIGH)
        self.version += 1

    def _edge_ok(self, a, b, za, zb, sa, sb):
        """Both ends valid and no jump between sheets along the edge."""
        pred = self.h * 1.5 * np.maximum(sa, sb)
        return a & b & (np.abs(za - zb) <= 2 * pred + self.h)

    def quads_ok(self) -> np.ndarray:
        """(ny-1, nx-1) cells drawn: four valid corners, no jump between sheets."""
        v, z, s = self.valid, self.xyz[..., 2], self.slope
        ok = v[:-1, :-1] & v[1:, :-1] & v[:-1, 1:] & v[1:, 1:]
        for (a, b) in (((slice(None, -1), slice(None, -1)), (slice(None, -1), slice(1, None))),
                       ((slice(None, -1), slice(None, -1)), (slice(1, None), slice(None, -1))),
                       ((slice(1, None), slice(1, None)), (slice(None, -1), slice(1, None))),
                       ((slice(1, None), slice(1, None)), (slice(1, None), slice(None, -1)))):
            ok &= self._edge_ok(v[a], v[b], z[a], z[b], s[a], s[b])
        return ok

    def triangles(self) -> np.ndarray:
        """(n, 3) flat vertex indices (``j*nx + i``) of the drawn triangles, counter-clockwise
        seen from +z."""
        j, i = np.nonzero(self.quads_ok())
        v00 = j * self.nx + i
        v10, v01 = v00 + 1, v00 + self.nx
        v11 = v01 + 1
        return np.concatenate([np.stack([v00, v10, v11], 1), np.stack([v00, v11, v01], 1)]).astype(np.int32)

    def grid_segments(self, lift: float = 0.03) -> np.ndarray:
        """(2n, 3) end points of the grid lines (every ``line_step`` metres in x and y) on the
        surface, lifted along the normal so that they are not hidden by it."""
        p = self.xyz + lift * self.normal
        v, z, s = self.valid, self.xyz[..., 2], self.slope
        out = []
        x0, y0 = self.origin
        r0 = int(round((np.ceil(y0 / self.line_step) * self.line_step - y0) / self.h)) % self.stride
        c0 = int(round((np.ceil(x0 / self.line_step) * self.line_step - x0) / self.h)) % self.stride
        rows = np.arange(r0, self.ny, self.stride)
        cols = np.arange(c0, self.nx, self.stride)
        a, b = (rows, slice(None, -1)), (rows, slice(1, None))        # along x on grid rows
        ok = self._edge_ok(v[a], v[b], z[a], z[b], s[a], s[b])
        out.append(np.stack([p[a][ok], p[b][ok]], axis=1))
        a, b = (slice(None, -1), cols), (slice(1, None), cols)        # along y on grid columns
        ok = self._edge_ok(v[a], v[b], z[a], z[b], s[a], s[b])
        out.append(np.stack([p[a][ok], p[b][ok]], axis=1))
        return np.concatenate(out).reshape(-1, 3)


def ground_for(scene_dict: dict, params_row, lo, hi, max_vertices: int, margin: float = 10.0,
               extra=(0.0, 0.0), terrain=None) -> GroundMesh:
    """A :class:`GroundMesh` for the scene's ground with one vehicle's parameters, sized to
    the box ``lo``..``hi`` plus ``margin`` on each side (plus ``extra`` room in x, y)."""
    g = scene_dict["ground"]
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    extent = (hi[0] - lo[0] + 2 * margin + extra[0], hi[1] - lo[1] + 2 * margin + extra[1])
    mesh = GroundMesh(g["H"], tuple(g.get("params", {})), params_row, extent, max_vertices, margin,
                      terrain=terrain)
    mesh.cover(lo, hi)
    return mesh
