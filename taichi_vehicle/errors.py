"""Every exception the package raises on purpose, in one place (the bottom layer: it imports
nothing of the package). Each message names what is wrong and where: the file, the scene
key, the argument.

- :class:`SceneError`: a scene or vehicle file, override or per-vehicle value that is invalid;
  :class:`SweepError` (a sweep specification or folder) is one.
- :class:`GroundExpressionError`: a ground expression that is malformed or not allowed.
- :class:`TerrainError`: a heightmap file, array, generator parameters or grid;
  :class:`TerrainMemoryError` (a terrain too large for the memory available) is one and a
  :class:`MemoryLimitError` too.
- :class:`MemoryLimitError`: a batch, its terrains or its records would not fit in memory
  (the message gives both figures).
- :class:`BackendError`: a backend, precision or thread count that cannot be used.
- :class:`OutputError`: an output folder or file that cannot be written.
- :class:`GGUIUnavailable`: GGUI cannot open a window here (no Vulkan driver).

:func:`suggest` gives the "did you mean" hint of every strict schema.
"""

import difflib


class SceneError(ValueError):
    """A scene file or override that is invalid; the message names file and key."""


class SweepError(SceneError):
    """A sweep specification, option or output folder that cannot be used."""


class GroundExpressionError(ValueError):
    """A ground expression that is malformed or uses something not allowed."""


class MemoryLimitError(ValueError):
    """A batch that would not fit in the memory available; the message gives both."""


class TerrainError(ValueError):
    """A bad terrain: file, array, parameters or grid (the message names which)."""


class TerrainMemoryError(TerrainError, MemoryLimitError):
    """A terrain that would not fit in the memory available (the message gives both)."""


class BackendError(ValueError):
    """A backend, precision or thread count that cannot be used; the message says why."""


class OutputError(OSError):
    """An output folder or file that cannot be written; the message names it."""


class GGUIUnavailable(RuntimeError):
    """GGUI cannot open a window here (usually: no Vulkan driver)."""


def suggest(name: str, options) -> str:
    """`` (did you mean 'x'?)`` for the option closest to a misspelt ``name``, else ``""``:
    the one hint every strict schema of the package gives."""
    hint = difflib.get_close_matches(str(name), [str(o) for o in options], n=1, cutoff=0.5)
    return f" (did you mean '{hint[0]}'?)" if hint else ""
