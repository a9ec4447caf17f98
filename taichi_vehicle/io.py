"""Output files and folders.

- Files are written atomically: to a temporary file in the same folder, then renamed,
  with the mode an ordinary ``open`` would give (0666 less the umask), not mkstemp's 0600.
- :func:`check_output_dir` is called before any stepping, so a bad ``--out`` (an existing
  file, a folder that cannot be written) fails at once, not after the simulation.
- A run folder keeps a manifest (``.taichi-vehicle-manifest.json``) of the files this
  project wrote there; a rerun removes exactly those (and temporary files left by a killed
  write), never anything else.
- :func:`write_or_rescue` saves results to a fresh temporary folder when writing to the
  chosen one fails half-way (disk full, permissions changed), and says where.
"""

from __future__ import annotations

import contextlib
import json
import os

import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

from .errors import OutputError

MANIFEST = ".taichi-vehicle-manifest.json"
_TMP_PREFIX = ".tv-tmp."          # temporary files: .tv-tmp.<name>.<random><suffix>




def _umask_mode() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


@contextlib.contextmanager
def atomic_path(path: str | Path, suffix: str = ""):
    """Yield a temporary path beside ``path``; rename it onto ``path`` on success."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f"{_TMP_PREFIX}{path.name}.",
                               suffix=suffix or path.suffix)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, _umask_mode())
        os.replace(tmp, path)
        _note_written(path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def save_npz(path, **arrays) -> None:
    with atomic_path(path, ".npz") as tmp:
        np.savez_compressed(tmp, **arrays)


def save_json(path, obj) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(obj, indent=2, default=json_default) + "\n")


def json_default(o):
    """JSON for NumPy arrays and scalars, and tuples."""
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    if isinstance(o, tuple):
        return list(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


# ---------------------------------------------------------------- output folders
_MANAGED: dict[Path, set] = {}      # run folder -> names written there (relative paths)


def check_output_dir(out: str | Path) -> Path:
    """Create ``out`` if needed and check that files can be written in it; raise
    :class:`OutputError` naming the problem (before anything is computed)."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out}: exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=out, prefix=_TMP_PREFIX + "probe.")
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise OutputError(f"--out {out}: cannot write there ({exc.strerror or exc})") from None
    return out


def start_run_dir(out: str | Path) -> list[str]:
    """Begin a run in ``out``: remove the files a previous run of this project wrote there
    (from its manifest) and temporary files of killed writes; return what was removed.
    From now on files written with :func:`atomic_path` below ``out`` are listed in its
    manifest."""
    out = check_output_dir(out).resolve()
    removed = []
    old = _read_manifest(out)
    for name in old:
        p = out / name
        if p.is_file() and p.resolve().is_relative_to(out):
            p.unlink()
            removed.append(name)
    for p in list(out.rglob(f"{_TMP_PREFIX}*")):
        if p.is_file():
            p.unlink()
            removed.append(str(p.relative_to(out)))
    for d in sorted({(out / n).parent for n in old}, key=lambda q: len(q.parts), reverse=True):
        if d != out and d.is_dir() and d.resolve().is_relative_to(out) and not any(d.iterdir()):
            d.rmdir()                               # folders this project made, now empty
    _MANAGED[out] = set()
    _write_manifest(out)
    return removed


def _read_manifest(out: Path) -> list[str]:
    try:
        names = json.loads((out / MANIFEST).read_text())["files"]
    except (OSError, ValueError, KeyError, TypeError):
        return []
    return [n for n in names if isinstance(n, str) and not os.path.isabs(n) and ".." not in Path(n).parts]


def _write_manifest(out: Path) -> None:
    tmp = out / f"{_TMP_PREFIX}{MANIFEST}"
    tmp.write_text(json.dumps({"written_by": "taichi-vehicle", "files": sorted(_MANAGED[out])}, indent=1))
    os.chmod(tmp, _umask_mode())
    os.replace(tmp, out / MANIFEST)


def _note_written(path: Path) -> None:
    path = path.resolve()
    for out, names in _MANAGED.items():
        if path.is_relative_to(out) and path.name != MANIFEST:
            rel = str(path.relative_to(out))
            if rel not in names:
                names.add(rel)
                _write_manifest(out)
            return


def note_written(path: str | Path) -> None:
    """List a file written by other means (e.g. a video encoder) in its run folder's manifest."""
    _note_written(Path(path))


def write_or_rescue(out: Path, write, what: str = "results") -> Path:
    """``write(folder)``; if that fails with an OS error, ``write`` again into a fresh
    temporary folder and say where on stderr. Returns the folder written."""
    try:
        write(out)
        return out
    except OSError as exc:
        rescue = Path(tempfile.mkdtemp(prefix="taichi-vehicle-rescue-"))
        print(f"error: writing {what} to {out} failed ({exc.strerror or exc}); "
              f"saving them to {rescue} instead", file=sys.stderr)
        _MANAGED[rescue.resolve()] = set()
        write(rescue)
        print(f"{what} saved in {rescue}", file=sys.stderr)
        return rescue


def disk_free_bytes(path: str | Path) -> int:
    return shutil.disk_usage(Path(path)).free



