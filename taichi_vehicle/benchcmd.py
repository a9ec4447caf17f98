"""``taichi-vehicle bench``: runs ``tools/bench.py`` of the source checkout (which imports
its parts, ``tools/bench_*.py``, from its own folder).

The benchmark and the NumPy reference live in ``tools/`` (next to the package, not
inside it), so this command works from a source checkout or an editable install.
``add_arguments`` must never fail -- the CLI builds every subcommand's parser on each
call -- so a missing ``tools/bench.py`` only makes ``bench`` itself report an error.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
from pathlib import Path

import taichi_vehicle

TOOLS = Path(taichi_vehicle.__file__).resolve().parent.parent / "tools"
_MODULE = "taichi_vehicle_tools_bench"


def _load_bench():
    """tools/bench.py as a module (cached), or None if the checkout has no tools/."""
    if _MODULE in sys.modules:
        return sys.modules[_MODULE]
    path = TOOLS / "bench.py"
    if not path.is_file():
        return None
    spec = importlib.util.spec_from_file_location(_MODULE, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[_MODULE] = mod
    try:
        spec.loader.exec_module(mod)
    except Exception:
        del sys.modules[_MODULE]
        raise
    return mod


def add_arguments(p: argparse.ArgumentParser) -> None:
    try:
        bench = _load_bench()
    except Exception as exc:  # keep the other subcommands working
        p.set_defaults(_bench_error=f"cannot load {TOOLS / 'bench.py'}: {exc!r}")
        return
    if bench is None:
        p.set_defaults(_bench_error=f"{TOOLS / 'bench.py'} not found: `taichi-vehicle bench` needs "
                                    "a source checkout (tools/ next to the package)")
        return
    bench.add_arguments(p)


def main(args) -> int:
    err = getattr(args, "_bench_error", None)
    if err:
        print(f"taichi-vehicle bench: {err}", file=sys.stderr)
        return 2
    return int(_load_bench().main(args) or 0)
