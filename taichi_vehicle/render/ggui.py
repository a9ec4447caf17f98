"""Taichi GGUI backend: an offscreen window (software Vulkan on a headless machine).

Vertex data goes to GGUI as NumPy vertex buffers that this renderer owns and keeps alive
(the ground's filled only when the mesh changes, the vehicles' 88 points a vehicle each
frame), handed to the scene's C++ side directly; no Taichi field or copy kernel is involved,
so a frame launches no kernel and nothing is compiled. The image is read back with
``get_image_buffer_as_numpy`` (not ``save_image``: once one of them has read a frame the
other gets a blank one) and the time stamp is written on it with Pillow, so both backends
stamp alike. (GGUI's imgui overlay, ``window.get_gui().text``, does appear in offscreen
images too, but in a fixed small style.)
"""

from __future__ import annotations

import warnings

import numpy as np
import taichi as ti

from ..errors import GGUIUnavailable

from .common import BODY, GRID, SKY, View, line_colors, valid_vehicles

# GGUI's vertex layout (taichi/ui/staging_buffer.py): position 3, normal 3, texture 2, colour 4
VBO_STRIDE = 12




def open_window(size):
    """An offscreen ``ti.ui.Window``, or :class:`GGUIUnavailable` saying why not."""
    try:
        return ti.ui.Window("taichi-vehicle", tuple(int(v) for v in size), show_window=False)
    except Exception as exc:  # noqa: BLE001 - Vulkan errors surface as RuntimeError or others
        msg = str(exc).strip().splitlines()
        raise GGUIUnavailable(msg[0] if msg else type(exc).__name__) from exc


def _info(array):
    """GGUI's description of a host NumPy buffer (read by the C++ side when it draws)."""
    from taichi.ui.utils import get_field_info

    return get_field_info(array)


def _vbo(n: int) -> np.ndarray:
    v = np.zeros((max(1, n), VBO_STRIDE), dtype=np.float32)
    v[:, 11] = 1.0                                   # colour alpha
    return v


class GGUIRenderer:
    """Draws ``n_vehicles`` vehicles of topology ``topo`` on ``mesh`` into (H, W, 3) uint8 images."""

    name = "ggui"

    def __init__(self, size, topo, mesh, colors: np.ndarray, line_width: float | None = None, window=None):
        self.size = tuple(int(v) for v in size)
        self.window = window if window is not None else open_window(self.size)
        self.canvas = self.window.get_canvas()
        # The (deprecated) ti.ui.Scene, not window.get_scene(): in Taichi 1.7.4 SceneV2 copies
        # each draw's vertices into a NumPy buffer that it frees before the frame is drawn (the
        # C++ side reads host buffers when it draws, at the read-back), so a mesh now and then
        # comes out missing or garbled. Here every buffer is an attribute of the renderer, alive
        # and unchanged until the frame has been read back.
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
        # one vertex buffer per line draw (points and per-vertex colours), index buffers
        self.vbo = {k: _vbo(B * n) for k in ("rims", "spokes", "body")}
        self.idx = {k: np.zeros(max(2, 2 * B * len(getattr(topo, k))), dtype=np.int32)
                    for k in ("rims", "spokes", "body")}
        self.g_vbo = _vbo(mesh.n_vertices)
        self.g_idx = np.zeros(max(3, 3 * mesh.max_triangles), dtype=np.int32)
        self.g_lines = _vbo(max(2, mesh.max_grid_vertices))
        self.n_tri_idx = self.n_grid = self.n_valid = 0
        self._mesh_version = None
        self._valid = None
        self.view = None

    # ---------------------------------------------------------------- uploads
    def _upload_ground(self):
        m = self.mesh
        if m.n_vertices > len(self.g_vbo):
            self.g_vbo = _vbo(m.n_vertices)
        self.g_vbo[:m.n_vertices, 0:3] = m.xyz.reshape(-1, 3)
        self.g_vbo[:m.n_vertices, 3:6] = m.normal.reshape(-1, 3)
        self.g_vbo[:m.n_vertices, 8:11] = m.color.reshape(-1, 3)
        tri = m.triangles().reshape(-1)
        if tri.size > self.g_idx.size:
            self.g_idx = np.zeros(tri.size, dtype=np.int32)
        self.g_idx[:tri.size] = tri
        self.n_tri_idx = tri.size
        seg = m.grid_segments()
        if len(seg) > len(self.g_lines):
            self.g_lines = _vbo(len(seg))
        self.g_lines[:len(seg), 0:3] = seg
        self.n_grid = len(seg)
        self._mesh_version = m.version

    def _upload_topology(self, valid):
        """Index and colour buffers for the valid vehicles, packed at the front."""
        n = self.topo.n_points
        order = np.flatnonzero(valid)
        for k, buf in self.idx.items():
            pairs = getattr(self.topo, k)
            packed = (pairs[None] + n * np.arange(len(order))[:, None, None]).reshape(-1)
            buf[:] = 0
            buf[:packed.size] = packed
            col = np.zeros((self.n_vehicles, n, 3), dtype=np.float32)
            col[:len(order)] = self.lines[k][order][:, None, :]
            self.vbo[k][:, 8:11] = col.reshape(-1, 3)
        self._valid = valid.copy()
        self.n_valid = len(order)

    # ---------------------------------------------------------------- drawing
    def render(self, points: np.ndarray, view: View) -> np.ndarray:
        """Draw ``points`` (B, n_points, 3) seen from ``view``; (H, W, 3) uint8 image."""
        if self._mesh_version != self.mesh.version:
            self._upload_ground()
        valid = valid_vehicles(points)
        if self._valid is None or not np.array_equal(valid, self._valid):
            self._upload_topology(valid)
        n = self.topo.n_points
        live = points[valid].reshape(-1, 3)
        for buf in self.vbo.values():
            buf[:len(live), 0:3] = live
            buf[len(live):, 0:3] = 0.0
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
        core = sc.scene                 # the C++ scene: ti.ui.Scene.mesh/lines less their field copies
        none = _info(None)
        if self.n_tri_idx:
            core.mesh(_info(self.g_vbo), True, _info(self.g_idx), (0.5, 0.5, 0.5), True,
                      self.n_tri_idx, 0, self.mesh.n_vertices, 0, False)
        if self.n_grid:
            core.lines(_info(self.g_lines), none, False, GRID, max(1.0, 0.5 * self.width),
                       self.n_grid, 0, self.n_grid, 0)
        if self.n_valid:
            w, k, nv = self.width, self.n_valid, self.n_vehicles * n
            for key, lw, per_vertex in (("spokes", 0.7, True), ("rims", 1.6, True), ("body", 1.6, False)):
                count = 2 * k * len(getattr(self.topo, key))
                core.lines(_info(self.vbo[key]), _info(self.idx[key]), per_vertex, BODY, lw * w,
                           count, 0, nv, 0)
        self.canvas.scene(sc)
        img = self.window.get_image_buffer_as_numpy()          # (W, H, 4) float, origin bottom left
        img *= 255.0                                            # in place, contiguous: then the
        img += 0.5                                              # 4x smaller uint8 is transposed
        np.clip(img, 0.0, 255.0, out=img)
        u8 = img.astype(np.uint8)
        return np.ascontiguousarray(u8.transpose(1, 0, 2)[::-1, :, :3])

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
