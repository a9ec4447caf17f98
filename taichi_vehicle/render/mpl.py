"""matplotlib backend (Agg, 3-D axes): the fallback where Vulkan is missing.

The same mesh (coarser), the same lines and colours, the same camera direction and the
same frame size as the GGUI backend; the ground is shaded by hand with its normals
(ambient + diffuse). matplotlib does not depth-sort across collections, so the ground is
always drawn first and the vehicles over it (``computed_zorder=False``); a crest in front
of a vehicle does not hide it. The ground drawn is a patch of four times the view box around the
view's target.
"""

from __future__ import annotations

import numpy as np

from .common import GRID, LIGHT_DIR, SKY, View, line_colors, valid_vehicles


GROUND_REACH = 4.0


class MplRenderer:
    name = "mpl"

    def __init__(self, size, topo, mesh, colors: np.ndarray, line_width: float | None = None, dpi: int = 100):
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        self.size = tuple(int(v) for v in size)
        W, H = self.size
        self.fig = Figure(figsize=(W / dpi, H / dpi), dpi=dpi, facecolor=SKY)
        self.agg = FigureCanvasAgg(self.fig)
        self.ax = self.fig.add_axes((0, 0, 1, 1), projection="3d")
        self.topo, self.mesh = topo, mesh
        self.lines = line_colors(colors)
        self.width = line_width if line_width is not None else max(0.6, H / 400)
        self._mesh_version = None
        self._ground = None
        self.view = None

    def _ground_polys(self):
        """Quads (n, 4, 3) of the drawn cells, shaded colours (n, 3), grid segments (m, 2, 3)."""
        m = self.mesh
        j, i = np.nonzero(m.quads_ok())
        corners = [(j, i), (j, i + 1), (j + 1, i + 1), (j + 1, i)]
        quads = np.stack([m.xyz[c] for c in corners], axis=1)
        nrm = sum(m.normal[c] for c in corners)
        nrm /= np.linalg.norm(nrm, axis=-1, keepdims=True)
        col = sum(m.color[c] for c in corners) / 4
        shade = 0.45 + 0.65 * np.clip(np.abs(nrm @ LIGHT_DIR), 0, 1)
        self._ground = (quads, np.clip(col * shade[:, None], 0, 1), m.grid_segments().reshape(-1, 2, 3))
        self._mesh_version = m.version

    def render(self, points: np.ndarray, view: View) -> np.ndarray:
        """Draw ``points`` (B, n_points, 3) seen from ``view``; (H, W, 3) uint8 image."""
        from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

        if self._mesh_version != self.mesh.version:
            self._ground_polys()
        ax = self.ax
        ax.cla()
        ax.set_axis_off()
        ax.set_facecolor(SKY)
        ax.computed_zorder = False
        ax.set_proj_type("persp", focal_length=1 / np.tan(np.radians(view.fov) / 2))
        elev, azim = view.elev_azim
        ax.view_init(elev=elev, azim=azim, roll=0)
        lo, hi = view.target - view.half, view.target + view.half
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_zlim(lo[2], hi[2])
        ax.set_box_aspect(tuple(2 * view.half), zoom=1.35)
        quads, col, grid = self._ground
        # the ground within GROUND_REACH half sizes of the target in x and y (mplot3d does not
        # clip to the view, and far polygons would only cost time)
        glo, ghi = view.target[:2] - GROUND_REACH * view.half[:2], view.target[:2] + GROUND_REACH * view.half[:2]
        box = lambda p: ((p[..., :2] >= glo) & (p[..., :2] <= ghi)).all(axis=-1).all(axis=-1)  # noqa: E731
        keep = box(quads)
        if keep.any():
            ax.add_collection3d(Poly3DCollection(quads[keep], facecolors=col[keep], edgecolors="none",
                                                 linewidths=0, zorder=1, clip_on=False))
        gk = box(grid)
        if gk.any():
            ax.add_collection3d(Line3DCollection(grid[gk], colors=[GRID], linewidths=0.4 * self.width, zorder=2,
                                                 clip_on=False))
        valid = np.flatnonzero(valid_vehicles(points))
        if len(valid):
            for key, lw, z in (("spokes", 0.6, 3), ("rims", 1.4, 4), ("body", 1.4, 5)):
                pairs = getattr(self.topo, key)
                segs = points[valid][:, pairs].reshape(-1, 2, 3)
                cols = np.repeat(self.lines[key][valid], len(pairs), axis=0)
                ax.add_collection3d(Line3DCollection(segs, colors=cols, linewidths=lw * self.width,
                                                     zorder=z, clip_on=False))
        self.agg.draw()
        self.view = view
        return np.asarray(self.agg.buffer_rgba())[..., :3].copy()

    def project(self, xyz: np.ndarray) -> np.ndarray:
        """(N, 2) pixel (column, row from the top) of world points in the last frame."""
        from mpl_toolkits.mplot3d import proj3d

        x, y, _ = proj3d.proj_transform(*np.asarray(xyz, dtype=float).T, self.ax.get_proj())
        disp = self.ax.transData.transform(np.stack([x, y], axis=1))
        return np.stack([disp[:, 0], self.size[1] - disp[:, 1]], axis=1)

    def close(self):
        self.fig.clear()
