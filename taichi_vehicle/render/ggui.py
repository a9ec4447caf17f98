"""Taichi GGUI backend: an offscreen window (software Vulkan on a headless machine).

Every field is allocated once per renderer and refilled each frame. The image is read
back with ``get_image_buffer_as_numpy`` (not ``save_image``: once one of them has read a
frame the other gets a blank one) and the time stamp is written on it with Pillow, so
both backends stamp alike. (GGUI's imgui overlay, ``window.get_gui().text``, does appear in
offscreen images too, but in a fixed small style.)
"""

from __future__ import annotations

import warnings

import numpy as np
import taichi as ti

from .common import GRID, SKY, View, line_colors, valid_vehicles


_LEVELS = ("trace", "debug", "info", "warn", "error", "critical")


class _QuietTaichi:
    """Silence Taichi's warnings while GGUI compiles its own copy kernels (under fp64 they
    warn about f64 -> f32 stores in Taichi's code, not ours); restore the level after."""

    def __enter__(self):
        self.level = next((lv for lv in _LEVELS if ti._logging.is_logging_effective(lv)), "critical")
        ti.set_logging_level(ti.ERROR)

    def __exit__(self, *exc):
        ti.set_logging_level(self.level)


class GGUIUnavailable(RuntimeError):
    """GGUI cannot open a window here (usually: no Vulkan driver)."""


def open_window(size):
    """An offscreen ``ti.ui.Window``, or :class:`GGUIUnavailable` saying why not."""
    try:
        return ti.ui.Window("taichi-vehicle", tuple(int(v) for v in size), show_window=False)
    except Exception as exc:  # noqa: BLE001 - Vulkan errors surface as RuntimeError or others
        msg = str(exc).strip().splitlines()
        raise GGUIUnavailable(msg[0] if msg else type(exc).__name__) from exc


class GGUIRenderer:
    """Draws ``n_vehicles`` vehicles of topology ``topo`` on ``mesh`` into (H, W, 3) uint8 images."""

    name = "ggui"

    def __init__(self, size, topo, mesh, colors: np.ndarray, line_width: float | None = None, window=None):
        self.size = tuple(int(v) for v in size)
        self.window = window if window is not None else open_window(self.size)
        self.canvas = self.window.get_canvas()
        # The (deprecated) ti.ui.Scene, not window.get_scene(): in Taichi 1.7.4 SceneV2 copies
        # each draw's vertices into a NumPy buffer that it frees before the frame is drawn, so
        # a mesh now and then comes out missing or garbled; Scene keeps one buffer per field.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            self.scene = ti.ui.Scene()
        self.camera = ti.ui.Camera()
        self.topo, self.mesh = topo, mesh
        B, n = len(colors), topo.n_points
        self.n_vehicles = B
        self.lines = line_colors(colors)
        W, H = self.size
        self.width = line_width if line_width is not None else max(1.0, H / 300)
        f3 = lambda k: ti.Vector.field(3, ti.f32, max(1, k))  # noqa: E731
        # one vertex field per draw call: Scene's buffer per field also holds the colours
        self.points = {k: f3(B * n) for k in ("rims", "spokes", "body")}
        self.rim_col, self.spoke_col = f3(B * n), f3(B * n)
        self.idx = {k: ti.field(ti.i32, max(1, 2 * B * len(getattr(topo, k)))) for k in ("rims", "spokes", "body")}
        self.g_pos, self.g_nrm, self.g_col = f3(mesh.n_vertices), f3(mesh.n_vertices), f3(mesh.n_vertices)
        self.g_idx = ti.field(ti.i32, max(3, 3 * mesh.max_triangles))
        self.g_lines = f3(max(2, mesh.max_grid_vertices))
        self._rgb = np.empty((H, W, 3), dtype=np.float32)
        self._mesh_version = None
        self._valid = None
        self.view = None

    # ---------------------------------------------------------------- uploads
    def _upload_ground(self):
        m = self.mesh
        f32 = lambda a: np.ascontiguousarray(a.reshape(-1, 3), dtype=np.float32)  # noqa: E731
        self.g_pos.from_numpy(f32(m.xyz))
        self.g_nrm.from_numpy(f32(m.normal))
        self.g_col.from_numpy(f32(m.color))
        tri = m.triangles().reshape(-1)
        self.n_tri_idx = tri.size
        buf = np.zeros(self.g_idx.shape[0], dtype=np.int32)
        buf[:tri.size] = tri
        self.g_idx.from_numpy(buf)
        seg = m.grid_segments()
        self.n_grid = seg.shape[0]
        gbuf = np.zeros((self.g_lines.shape[0], 3), dtype=np.float32)
        gbuf[:self.n_grid] = seg
        self.g_lines.from_numpy(gbuf)
        self._mesh_version = m.version

    def _upload_topology(self, valid):
        """Index and colour buffers for the valid vehicles, packed at the front."""
        n = self.topo.n_points
        order = np.flatnonzero(valid)
        for k, field in self.idx.items():
            pairs = getattr(self.topo, k)
            full = np.zeros(field.shape[0], dtype=np.int32)
            packed = (pairs[None] + n * np.arange(len(order))[:, None, None]).reshape(-1)
            full[:packed.size] = packed
            field.from_numpy(full)
        B = self.n_vehicles
        for field, key in ((self.rim_col, "rims"), (self.spoke_col, "spokes")):
            col = np.zeros((B, n, 3), dtype=np.float32)
            col[:len(order)] = self.lines[key][order][:, None, :]
            field.from_numpy(col.reshape(-1, 3))
        self._valid = valid.copy()
        self.n_valid = len(order)

    # ---------------------------------------------------------------- drawing
    def render(self, points: np.ndarray, view: View) -> np.ndarray:
        """Draw ``points`` (B, n_points, 3) seen from ``view``; (H, W, 3) uint8 image."""
        with _QuietTaichi():
            return self._render(points, view)

    def _render(self, points: np.ndarray, view: View) -> np.ndarray:
        if self._mesh_version != self.mesh.version:
            self._upload_ground()
        valid = valid_vehicles(points)
        if self._valid is None or not np.array_equal(valid, self._valid):
            self._upload_topology(valid)
        buf = np.zeros((self.n_vehicles, self.topo.n_points, 3), dtype=np.float32)
        buf[:self.n_valid] = points[valid]
        for field in self.points.values():
            field.from_numpy(buf.reshape(-1, 3))
        self.view = view
        cam, sc = self.camera, self.scene
        cam.position(*view.eye)
        cam.lookat(*view.target)
        cam.up(*view.up)
        cam.fov(view.fov)
        dist = float(np.linalg.norm(view.eye - view.target))
        cam.z_near(max(0.01, dist * 0.01))
        cam.z_far(dist * 50 + 100)
        self.canvas.set_background_color(SKY)
        sc.set_camera(cam)
        sc.ambient_light((0.45, 0.45, 0.45))
        sc.point_light(tuple(view.target + np.array([-15.0, -25.0, 40.0])), (0.65, 0.65, 0.65))
        if self.n_tri_idx:
            sc.mesh(self.g_pos, indices=self.g_idx, normals=self.g_nrm, per_vertex_color=self.g_col,
                    two_sided=True, index_count=self.n_tri_idx)
        if self.n_grid:
            sc.lines(self.g_lines, max(1.0, 0.5 * self.width), color=GRID, vertex_count=self.n_grid)
        if self.n_valid:
            w = self.width
            k = self.n_valid
            pt = self.points
            sc.lines(pt["spokes"], 0.7 * w, indices=self.idx["spokes"], per_vertex_color=self.spoke_col,
                     index_count=2 * k * len(self.topo.spokes))
            sc.lines(pt["rims"], 1.6 * w, indices=self.idx["rims"], per_vertex_color=self.rim_col,
                     index_count=2 * k * len(self.topo.rims))
            sc.lines(pt["body"], 1.6 * w, indices=self.idx["body"], color=(0.0, 0.0, 0.0),
                     index_count=2 * k * len(self.topo.body))
        self.canvas.scene(sc)
        img = self.window.get_image_buffer_as_numpy()          # (W, H, 4) float, origin bottom left
        out = self._rgb
        np.multiply(img.transpose(1, 0, 2)[::-1, :, :3], 255.0, out=out)
        out += 0.5
        np.clip(out, 0, 255, out=out)
        return out.astype(np.uint8)

    def project(self, xyz: np.ndarray) -> np.ndarray:
        """(N, 2) pixel (column, row from the top) of world points in the last frame."""
        W, H = self.size
        V = np.array(self.camera.get_view_matrix())
        P = np.array(self.camera.get_projection_matrix(W / H))
        h = np.concatenate([np.asarray(xyz, dtype=float), np.ones((len(xyz), 1))], axis=1) @ V @ P
        ndc = h[:, :2] / h[:, 3:4]
        return np.stack([(ndc[:, 0] + 1) / 2 * W, (1 - (ndc[:, 1] + 1) / 2) * H], axis=1)

    def close(self):
        destroy_window(self.window)
        try:  # ti.ui.Scene keeps a buffer per field in module-level caches: let ours go
            from taichi.ui import staging_buffer as sb

            for f in [*self.points.values(), *self.idx.values(), self.g_pos, self.g_idx, self.g_lines]:
                sb.vbo_field_cache.pop(f, None)
                sb.indices_ndarray_cache.pop(f, None)
        except (ImportError, AttributeError):
            pass


def destroy_window(window) -> None:
    """Destroy a GGUI window. Its imgui context writes ``imgui.ini`` into the current folder
    when it goes, so it goes from inside a temporary folder."""
    import os
    import tempfile

    cwd = os.getcwd()
    with tempfile.TemporaryDirectory() as tmp:
        os.chdir(tmp)
        try:
            window.destroy()
        except Exception:  # noqa: BLE001 - already gone with its Taichi runtime
            pass
        finally:
            os.chdir(cwd)
