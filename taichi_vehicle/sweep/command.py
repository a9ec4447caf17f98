"""``taichi-vehicle sweep SCENE --vary KEY=SPEC ...``: a parameter sweep as batches of vehicles.

See docs/SWEEPS.md. Exit codes: 0 done, 2 bad scene / spec / output folder,
130 interrupted (the finished chunks are kept: run the same command again).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from ..cli.common import add_common, prepare
from ..errors import suggest
from .metrics import default_cross_x_text
from .plan import estimate_text, make_plan
from .runner import run_sweep
from .spec import SAMPLERS, SweepError, resolve_spec, split_vary
from .sweepdir import stored_identity


def add_arguments(p) -> None:
    p.add_argument("scene", help="scene file or bundled scene name (e.g. cosine_sweep)")
    p.add_argument("--vary", action="append", default=[], metavar="KEY=SPEC",
                   help="vary a scene value: lo:hi:n, log:lo:hi:n or a,b,c (repeatable: a grid); "
                        "replaces the scene's [sweep] vary table")
    p.add_argument("--samples", type=int, default=None, metavar="N",
                   help="draw N samples of the ranges instead of a grid")
    p.add_argument("--seed", type=int, default=None, help="seed of the samples (default 0)")
    p.add_argument("--sampler", choices=SAMPLERS, default=None,
                   help="random (default) or lhs (Latin hypercube), with --samples")
    p.add_argument("--out", default=None, help="output folder (default: runs/sweep_<scene name>)")
    p.add_argument("--chunk", type=int, default=None, metavar="N",
                   help="at most N vehicles simulated at once (default 1024, or the folder's)")
    p.add_argument("--cross-x", dest="cross_x", default=None, metavar="X",
                   help="x threshold of the crossing metrics: a number, auto (a cosine ground's "
                        "first crest ahead of the start) or none")
    p.add_argument("--metric", default=None, help="metric drawn in phase.png (default distance_x)")
    p.add_argument("--executor", choices=("local", "dask"), default="local",
                   help="run the chunks here, or as tasks on a dask.distributed cluster")
    p.add_argument("--scheduler", default=None, metavar="ADDR",
                   help="dask scheduler address, e.g. tcp://10.0.0.5:8786 (default: a LocalCluster)")
    p.add_argument("--workers", type=int, default=None,
                   help="LocalCluster worker processes (default: CPU cores)")
    p.add_argument("--dry-run", action="store_true", help="print the plan and memory estimate only")
    p.add_argument("--quiet", action="store_true",
                   help="no progress (the plan and the final line are still printed)")
    add_common(p)


def main(args) -> int:
    t0 = time.perf_counter()
    vary = [split_vary(v) for v in args.vary]          # syntax errors before anything else
    if args.executor != "dask" and (args.scheduler or args.workers):
        raise SweepError("--scheduler and --workers need --executor dask")
    if args.workers is not None and args.workers < 1:
        raise SweepError(f"--workers {args.workers}: must be >= 1")
    scene = prepare(args)
    out = Path(args.out or Path("runs") / f"sweep_{Path(scene.source).stem}")
    spec = resolve_spec(scene, vary or None, args.samples, args.seed, args.sampler, args.chunk,
                        args.cross_x, args.metric)
    old = stored_identity(out)
    if old is not None and not spec.chunk_given and isinstance(old.get("chunk"), int):
        spec.chunk = old["chunk"]                      # resuming: keep the folder's chunking
    plan = make_plan(scene, spec, arch=args.arch)
    if spec.metric not in plan.metrics:
        raise SweepError(f"--metric {spec.metric}: unknown{suggest(spec.metric, plan.metrics)}; "
                         f"metrics: {', '.join(plan.metrics)}")
    stem = Path(scene.source).stem
    steps = sum(plan.vehicle_steps(c) for c in plan.chunks)
    print(f"{stem}: sweep of {', '.join(f'{v.key.name} = {v.text}' for v in spec.vary)} "
          f"({spec.mode}{'' if spec.samples is None else f', {spec.samples} samples, seed {spec.seed}'})",
          file=sys.stderr)
    print(f"{estimate_text(plan)}; {steps:.3g} vehicle-steps; crossing threshold: "
          f"{default_cross_x_text(plan)}; output: {out}", file=sys.stderr)
    if args.dry_run:
        return 0
    try:
        summary = run_sweep(plan, out, args.executor, args.scheduler, args.workers, args.quiet,
                            spec.metric)
    except KeyboardInterrupt:
        done = len(list((out / "chunks").glob("chunk_*.npz")))
        print(f"\ninterrupted: {done} of {len(plan.chunks)} chunks saved in {out}; run the same "
              f"command again to finish", file=sys.stderr)
        return 130
    run = summary["this_run"]
    tot = summary["totals"]
    cnt = summary["counts"]
    crossed = "" if cnt["crossed"] is None else f", {cnt['crossed']} crossed"
    resumed = "" if run["chunks"] == len(plan.chunks) else \
        f" ({run['chunks']} of {len(plan.chunks)} chunks run now, the rest were done)"
    print(f"{stem}: {plan.points.n} vehicles{resumed}; {run['vehicle_steps']:.3g} vehicle-steps in "
          f"{run['wall_s']:.1f} s wall ({run['vehicle_steps_per_wall_s'] / 1e6:.2f} M vehicle-steps/s, "
          f"compile {run['compile_s']:.1f} s; physics alone {tot['vehicle_steps_per_s'] / 1e6:.2f} M/s); "
          f"{cnt['diverged']} diverged{crossed}; outputs in {out} "
          f"({', '.join(summary['outputs'])}); total {time.perf_counter() - t0:.1f} s",
          file=sys.stderr)
    return 0
