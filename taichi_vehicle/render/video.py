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


def video_partial(path) -> Path:
    """Where the video ``path`` is written until it is complete (``.movie.partial.mp4``: the
    extension tells ffmpeg the container)."""
    path = Path(path)
    return path.with_name(f".{path.stem}.partial{path.suffix}")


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
        self.tmp = video_partial(self.path)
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


PNG_COMPRESS_LEVEL = 1      # zlib level: 1 is ~2x faster than Pillow's default 6, ~35 % larger


def partial_name(path) -> Path:
    """The temporary name a file of this module is written under before it is renamed:
    ``.NAME.<pid>.tmp`` beside it (hidden, and recognisably this module's)."""
    path = Path(path)
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


def _replace_into(path, write) -> None:
    """``write(tmp)`` a temporary file beside ``path``, then rename it onto ``path``.

    The temporary file is created with a plain ``open`` (not ``mkstemp``, whose files are
    0600), so the file gets the permissions of any new file: ``0o666 & ~umask``."""
    path = Path(path)
    tmp = partial_name(path)
    tmp.unlink(missing_ok=True)         # a stale one would keep its mode
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def save_png(path, img: np.ndarray, compress_level: int = PNG_COMPRESS_LEVEL) -> None:
    """Write ``img`` (H, W, 3) uint8 as a PNG (via a temporary file, renamed)."""
    from PIL import Image

    def write(tmp):
        with open(tmp, "wb") as f:
            Image.fromarray(img).save(f, format="PNG", compress_level=compress_level)

    _replace_into(path, write)


def save_text(path, text: str) -> None:
    """Write a small text file (via a temporary file, renamed)."""
    _replace_into(path, lambda tmp: Path(tmp).write_text(text))


def count_frames(path) -> tuple[int, tuple[int, int]]:
    """(number of frames, (width, height)) of a video file, read back with imageio."""
    import imageio.v3 as iio

    n, size = 0, None
    for frame in iio.imiter(path):
        n += 1
        size = frame.shape[1], frame.shape[0]
    return n, size
