"""Rendering runs into PNG frames and a video: Taichi GGUI offscreen, or matplotlib.

    from taichi_vehicle.render import Options, render_dir
    render_dir("runs/cosine_wave", opts=Options(size=(1280, 720), camera="follow"))

See ``docs/RENDERING.md``. Nothing here initialises Taichi at import.
"""

from .command import LiveRenderer, live_options, live_renderer, render_dir
from .common import Topology, View, make_view, parse_size, vehicle_colors
from .ground_mesh import GroundMesh, surface_z
from .outputs import clear_render, read_manifest
from .session import LIVE_DEFAULTS, FrameRenderer, Options, make_backend
from .video import VideoWriter, count_frames

__all__ = ["FrameRenderer", "GroundMesh", "LIVE_DEFAULTS", "LiveRenderer", "Options", "Topology", "VideoWriter",
           "View", "clear_render", "count_frames", "live_options", "live_renderer", "make_backend", "make_view",
           "parse_size", "read_manifest", "render_dir", "surface_z", "vehicle_colors"]
