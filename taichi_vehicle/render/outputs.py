"""What a render writes into a run folder, and removing exactly that before the next one.

A render writes ``DIR/frames/frame_00000.png ...`` and ``DIR/movie.<mp4|gif>`` and keeps a
manifest, ``DIR/render.json``, listing them (the number of frames, the video's name) with the
settings used. The manifest is rewritten before every frame is written, so that even a render
that crashed half way lists everything it may have left. :func:`clear_render` removes what the
manifest lists (and this module's temporary files of those names), then the manifest, then
``frames/`` if that is left empty: never another file, so a user's own file in ``frames/`` or
beside it stays.

A folder rendered before manifests were kept: its frames are ``frame_00000.png``,
``frame_00001.png``, ... numbered from 0 without gaps, and exactly that run of names is
removed (nothing else: not ``frame_12.png``, nor a movie, which the old renderer's
name alone would not tell from a user's).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

from .video import FORMATS, save_text, video_partial

MANIFEST = "render.json"
FRAMES_DIR = "frames"
FRAME_PATTERN = "frame_{:05d}.png"
WRITER = "taichi-vehicle render"
_FRAME_TMP = re.compile(r"^\.frame_(\d{5,})\.png\.\d+\.tmp$")


def frame_name(i: int) -> str:
    return FRAME_PATTERN.format(int(i))


def read_manifest(out_dir) -> dict | None:
    """The manifest of the last render into ``out_dir``, or None (none, or not ours)."""
    path = Path(out_dir) / MANIFEST
    try:
        m = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(m, dict) or m.get("written_by") != WRITER:
        return None
    return m


def write_manifest(out_dir, manifest: dict) -> None:
    save_text(Path(out_dir) / MANIFEST, json.dumps({"written_by": WRITER, **manifest}, indent=1) + "\n")


def _unlink(path: Path, removed: list) -> None:
    try:
        if path.is_file() or path.is_symlink():
            path.unlink()
            removed.append(path)
    except FileNotFoundError:
        pass


def clear_render(out_dir) -> list[Path]:
    """Remove the frames, video and manifest of an earlier render into ``out_dir`` (only
    those); returns the paths removed. Nothing happens where nothing was rendered."""
    out = Path(out_dir)
    removed: list[Path] = []
    m = read_manifest(out)
    frames = out / FRAMES_DIR
    if m is not None:
        n = m.get("frames")
        if not isinstance(n, int) or n < 0 or m.get("frame_pattern") != FRAME_PATTERN:
            n = 0                       # a manifest of another layout: do not guess
        for i in range(n):
            _unlink(frames / frame_name(i), removed)
        if frames.is_dir() and n:       # temporary files of those frames (a crashed write)
            for p in frames.iterdir():
                hit = _FRAME_TMP.match(p.name)
                if hit and int(hit.group(1)) < n:
                    _unlink(p, removed)
        video = m.get("video")
        if isinstance(video, str) and video in {f"movie.{k}" for k in FORMATS}:
            _unlink(out / video, removed)
            _unlink(video_partial(out / video), removed)
        _unlink(out / MANIFEST, removed)
    elif frames.is_dir():               # rendered before manifests: frame_00000.png, 00001, ...
        i = 0
        while (frames / frame_name(i)).is_file():
            _unlink(frames / frame_name(i), removed)
            i += 1
    if removed and frames.is_dir():
        try:
            frames.rmdir()              # only when empty: a user's file keeps it
        except OSError:
            pass
    return removed
