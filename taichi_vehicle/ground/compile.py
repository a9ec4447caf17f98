"""Turn a :class:`GroundExpr` into an importable module of Taichi functions.

Taichi compiles kernels from their Python source, so generated code must live in
a real file: it is written once per expression under the cache folder
``$TAICHI_VEHICLE_CACHE`` (default ``~/.cache/taichi_vehicle``), named by the hash of
the expression and of the code generator's source, so that a file found there is
imported as it is (without SymPy) and a changed generator writes new files.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import os
import sys
import tempfile
from pathlib import Path

from . import codegen, errors, grammar, parse, rules, symbolic, syntax
from .codegen import taichi_source
from .parse import GroundExpr

# Every module whose code determines the generated source (the whitelist and limits, the
# messages, the parser and its checks, the SymPy form and the printer): a change in any of
# them names new modules. A module they import from this package belongs here too.
GENERATOR_MODULES = (rules, errors, grammar, syntax, parse, symbolic, codegen)


@functools.lru_cache(maxsize=None)
def _generator_hash() -> str:
    h = hashlib.sha256()
    for m in GENERATOR_MODULES:
        h.update(hashlib.sha256(Path(m.__file__).read_bytes()).digest())
    return h.hexdigest()[:8]


def cache_root() -> Path:
    """The folder of the generated modules (not created)."""
    root = os.environ.get("TAICHI_VEHICLE_CACHE") or Path.home() / ".cache" / "taichi_vehicle"
    return Path(root) / "grounds"


def cache_dir() -> Path:
    path = cache_root()
    path.mkdir(parents=True, exist_ok=True)
    return path


def module_name(g: GroundExpr, fast_trig: bool = False) -> str:
    """The module's name: the expression's key and the generator's hash (a change in any
    of :data:`GENERATOR_MODULES` names new modules, so a cached one is never stale)."""
    return f"taichi_vehicle_ground_{g.key}_{_generator_hash()}{'_fast' if fast_trig else ''}"


def is_cached(g: GroundExpr) -> bool:
    """Whether a module of ``g`` was written by this generator: it passed every check of
    :func:`~taichi_vehicle.ground.load.parse_ground`, the symbolic ones included."""
    try:
        root = cache_root()
        return any((root / f"{module_name(g, fast)}.py").is_file() for fast in (False, True))
    except OSError:
        return False


def ground_module(g: GroundExpr, fast_trig: bool = False):
    """Import (writing first if needed) the module holding ``ground_prep``, ``ground_H``
    and ``ground_H_grad`` (see :func:`taichi_source`)."""
    name = module_name(g, fast_trig)
    if name in sys.modules:
        return sys.modules[name]
    path = cache_dir() / f"{name}.py"
    if not path.exists():
        src = taichi_source(g, fast_trig)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
        with os.fdopen(fd, "w") as fh:
            fh.write(src)
        os.replace(tmp, path)
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod
