"""The command line: taichi-vehicle run, sweep and render (also python -m taichi_vehicle)."""

from __future__ import annotations

import argparse
import importlib
import sys

from ..errors import BackendError, GroundExpressionError, MemoryLimitError, OutputError, SceneError
from .common import bundled_scenes

DESCRIPTION = ("Simulate many spring-and-rigid-body vehicles on implicit grounds, in Taichi "
               "kernels on the CPU. With no command, 'run' is meant: taichi-vehicle SCENE runs "
               "a scene. 'taichi-vehicle COMMAND --help' describes each command.")

# subcommand -> module providing add_arguments(parser) and main(args) -> int
COMMANDS = {
    "run": ("taichi_vehicle.cli.run", "run a scene and write trajectory.npz, summary.json, speed.png, path.png"),
    "sweep": ("taichi_vehicle.sweep.command", "run a parameter sweep as one batch of vehicles"),
    "render": ("taichi_vehicle.render.command", "render a finished run into PNG frames and a video"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="taichi-vehicle", description=DESCRIPTION)
    sub = parser.add_subparsers(dest="command")
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text[0].upper() + help_text[1:] + ".",
                           epilog=("bundled scenes: " + ", ".join(bundled_scenes())) if name in ("run", "sweep") else None)
        try:
            mod = importlib.import_module(module)
        except ImportError as exc:
            p.set_defaults(_missing=f"{name}: not available ({exc})")
            continue
        mod.add_arguments(p)
        p.set_defaults(_main=mod.main)
    return parser


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    if not argv or argv[0] not in COMMANDS and argv[0] not in ("-h", "--help"):
        argv = ["run", *argv]          # `taichi-vehicle [SCENE]` is `taichi-vehicle run [SCENE]`
    args = parser.parse_args(argv)
    if getattr(args, "_missing", None):
        print(f"taichi-vehicle {args._missing}", file=sys.stderr)
        return 2
    try:
        return int(args._main(args) or 0)
    except (SceneError, GroundExpressionError, OutputError, MemoryLimitError, BackendError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
