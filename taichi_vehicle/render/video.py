"""Frames to PNG files and to a video, streamed (no frame is kept in memory for mp4).

mp4: imageio's ffmpeg plugin (``imageio-ffmpeg``, whose wheel brings an ffmpeg binary),
H.264 in yuv420p, which every player reads. gif: imageio's Pillow plugin (the frames are
held until the end, so keep gifs small). The video is written beside its final name and
renamed on :meth:`VideoWriter.close`, so a crashed render leaves no half file behind.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

FORMATS = ("mp4", "gif")


class VideoWriter:
    def __init__(self, path, fps: float, kind: str = "mp4"):
        if kind not in FORMATS:
            raise ValueError(f"video {kind!r}: must be one of {', '.join(FORMATS)}")
        try:
            import imageio.v2 as iio
        except ImportError as exc:
            raise RuntimeError("videos need imageio and imageio-ffmpeg: "
                               "pip install 'taichi-vehicle[video]'") from exc
        self.path = Path(path)
        self.kind = kind
        self.fps = float(fps)
        self.tmp = self.path.with_name(f".{self.path.stem}.partial{self.path.suffix}")
        self.n_frames = 0
        self.size = None
        if kind == "mp4":
            # macro_block_size=2: yuv420p needs even sizes; others are padded, not rescaled
            self.writer = iio.get_writer(self.tmp, format="FFMPEG", mode="I", fps=self.fps,
                                         codec="libx264", quality=7, pixelformat="yuv420p",
                                         macro_block_size=2, ffmpeg_log_level="error",
                                         output_params=["-preset", "veryfast"])
        else:
            self.writer = iio.get_writer(self.tmp, mode="I", duration=1000.0 / self.fps, loop=0)

    def append(self, img: np.ndarray) -> None:
        if self.size is None:
            self.size = img.shape[1], img.shape[0]
        self.writer.append_data(np.ascontiguousarray(img))
        self.n_frames += 1

    def close(self) -> Path | None:
        """Finish the file; its path, or None (and no file) when no frame was written."""
        self.writer.close()
        if self.n_frames == 0:
            if self.tmp.exists():
                self.tmp.unlink()
            return None
        os.replace(self.tmp, self.path)
        return self.path


def save_png(path, img: np.ndarray) -> None:
    """Write ``img`` (H, W, 3) uint8 as a PNG (via a temporary file, renamed)."""
    from PIL import Image

    from ..io import atomic_path

    with atomic_path(path, ".png") as tmp:
        Image.fromarray(img).save(tmp, format="PNG", compress_level=1)
        os.chmod(tmp, 0o644)          # mkstemp's 0600 would hide the frames from other users


def count_frames(path) -> tuple[int, tuple[int, int]]:
    """(number of frames, (width, height)) of a video file, read back with imageio."""
    import imageio.v3 as iio

    n, size = 0, None
    for frame in iio.imiter(path):
        n += 1
        size = frame.shape[1], frame.shape[0]
    return n, size
