"""What the commands share: their common options (precision, backend, threads, overrides),
loading the scene with them and starting Taichi (``prepare``)."""

from __future__ import annotations

import argparse
import sys

from ..config.scene import SCENES_DIR


def positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"{v}: must be 1 or more")
    return v


def bundled_scenes() -> list[str]:
    return sorted(p.stem for p in SCENES_DIR.glob("*.toml"))


def add_common(p: argparse.ArgumentParser) -> None:
    """Options shared by the commands that simulate."""
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scene value, e.g. --set ground.friction=0.9 (repeatable)")
    p.add_argument("--arch", choices=("cpu", "cuda", "vulkan"), default="cpu",
                   help="Taichi backend (cuda without a GPU falls back to the CPU, and says so; "
                        "vulkan: float32 only)")
    p.add_argument("--threads", type=positive_int, default=None, metavar="N",
                   help="CPU threads Taichi may use (default: one per core)")
    p.add_argument("--fp", choices=("32", "64"), default=None,
                   help="float precision (default: the scene's run.precision)")
    p.add_argument("--fast", action="store_true",
                   help="use the recommended integration scheme and time step for the scene "
                        "(run.integrator, run.dt; docs/ACCURACY.md) instead of the scene's; "
                        "--set still wins")
    p.add_argument("--fast-math", action="store_true",
                   help="let LLVM reorder floating-point arithmetic: ~30%% faster for one vehicle, "
                        "slower for batches, and results then differ in round-off between batch "
                        "sizes (default: IEEE arithmetic, bit-identical at every lane width)")


def fast_math_enabled() -> bool:
    import taichi as ti
    return bool(ti.lang.impl.current_cfg().fast_math)


def prepare(args, extra_overrides=None):
    """Load the scene with overrides, initialise Taichi; return the scene."""
    from .. import load_scene
    from ..sim.runtime import init

    overrides = list(args.overrides or [])
    if getattr(args, "vehicles", None) is not None:
        overrides.append(f"run.vehicles={args.vehicles}")
    if args.fp is not None:
        overrides.append(f'run.precision="f{args.fp}"')
    overrides += extra_overrides or []
    scene = load_scene(args.scene, overrides)
    if getattr(args, "fast", False):
        from ..config.integrators import recommended
        rec = recommended(scene)
        fast = [f'run.integrator="{rec["integrator"]}"', f"run.dt={rec['dt']!r}"]
        scene = load_scene(args.scene, fast + overrides)        # the user's --set wins
        print(f"--fast: run.integrator = {scene['run.integrator']}, run.dt = {scene['run.dt']:g} "
              f"({rec['class']} spokes; docs/ACCURACY.md)", file=sys.stderr)
    for w in scene.warnings:
        print(f"warning: {w}", file=sys.stderr)
    init(arch=args.arch, fp=scene["run.precision"][1:], threads=getattr(args, "threads", None),
         fast_math=bool(getattr(args, "fast_math", False)))
    return scene
