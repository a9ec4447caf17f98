"""Planning a sweep: groups, chunks, the sweep's identity and the memory estimate.

The expanded points are split into *groups* of equal non-per-vehicle values (e.g.
``vehicle.rim_points``, ``run.dt``: each group has its own :class:`Scene`) and every
group into *chunks* of at most ``chunk`` vehicles. A chunk runs as one batch of one
Simulator; one Simulator is compiled per (ground expression, rim points, batch size)
and reloaded for every further chunk (a short chunk is padded with copies of its last
point, the padding dropped afterwards; see :mod:`.executors`).

Frames are always advanced in launches of exactly ``SLICE_FRAMES`` frames (the last one
shorter), whatever the chunk size or executor: the simulator re-orthonormalises
orientations after each launch, so this keeps every vehicle's arithmetic, and its
results, independent of how the sweep was chunked or where it ran, and equal to
``taichi-vehicle run`` (which also launches 25 frames at a time).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field

import numpy as np

from ..io import _json_default
from ..scene import Scene
from .metrics import cross_thresholds, metric_names
from .spec import Points, SweepError, SweepSpec, scene_raw, scene_with

SLICE_FRAMES = 25
FORMAT = "taichi-vehicle-sweep/1"     # of sweep.json (the identity)


@dataclass
class Group:
    fixed: dict            # non-per-vehicle overrides of this group
    scene: Scene
    rows: np.ndarray

    @property
    def compile_key(self) -> tuple:
        return compile_key(self.scene)


def compile_key(scene: Scene) -> tuple:
    """What a compiled Simulator is fixed to (see ``Simulator.reload``)."""
    return (scene["ground.H"], tuple(scene.values["ground"]["params"]), scene["vehicle.rim_points"],
            scene["run.precision"])


@dataclass
class Chunk:
    index: int
    group: int
    rows: np.ndarray       # global row indices of its points
    batch: int             # batch size of the Simulator running it (>= len(rows))


@dataclass
class Plan:
    scene: Scene
    spec: SweepSpec
    points: Points
    infos: dict            # key name -> spec.KeyInfo
    groups: list
    chunks: list
    cross_x: np.ndarray | None
    arch: str = "cpu"
    _id: dict = field(default=None, repr=False)

    @property
    def has_cross(self) -> bool:
        return self.cross_x is not None

    @property
    def metrics(self) -> list[str]:
        return metric_names(self.has_cross)

    def identity(self) -> dict:
        """Everything the results depend on, as written to ``sweep.json``."""
        if self._id is None:
            ident = {"format": FORMAT, "scene": scene_raw(self.scene), "arch": self.arch,
                     "n_points": self.points.n, "points_sha256": self.points.sha256(),
                     "slice_frames": SLICE_FRAMES}
            ident.update(self.spec.identity())
            self._id = json.loads(json.dumps(ident, default=_json_default))
        return self._id

    @property
    def sweep_id(self) -> str:
        return hashlib.sha256(json.dumps(self.identity(), sort_keys=True).encode()).hexdigest()[:16]

    def vehicle_steps(self, chunk: Chunk) -> int:
        sc = self.groups[chunk.group].scene
        return len(chunk.rows) * sc.n_frames * sc.steps_per_frame

    def per_vehicle(self, chunk: Chunk) -> dict:
        """The per-vehicle arrays of a chunk's points, by scene key (no padding)."""
        return self.values(chunk.group, chunk.rows)

    def values(self, group: int, rows: np.ndarray) -> dict:
        """The per-vehicle arrays of points ``rows`` of group ``group``, by scene key."""
        sc = self.groups[group].scene
        n = len(rows)
        out: dict = {}
        for name, info in self.infos.items():
            if not info.per_vehicle:
                continue
            col = np.asarray(self.points.columns[name][rows], dtype=float)
            if info.component is None:
                out[info.base] = col
                continue
            if info.base not in out:
                d = np.asarray(sc[info.base], dtype=float)
                if d.ndim == 0:             # a scalar torque applies to all 4 wheels
                    d = np.full(4, float(d))
                out[info.base] = np.broadcast_to(d, (n,) + d.shape).copy()
            out[info.base][:, info.component] = col
        return out

    def payload(self, chunk: Chunk) -> dict:
        """Everything a worker needs to run ``chunk`` (plain, picklable data)."""
        sc = self.groups[chunk.group].scene
        return {"scene": scene_raw(sc), "source": sc.source, "arch": self.arch,
                "fp": sc["run.precision"][1:], "batch": chunk.batch, "index": chunk.index,
                "rows": chunk.rows, "per_vehicle": self.per_vehicle(chunk),
                "cross_x": None if self.cross_x is None else self.cross_x[chunk.rows]}


def make_plan(scene: Scene, spec: SweepSpec, arch: str = "cpu") -> Plan:
    """Expand the points, group them by non-per-vehicle values, cut the chunks."""
    infos = {v.key.name: v.key for v in spec.vary}
    points = spec.expand()
    N = points.n
    fixed = [k for k, i in infos.items() if not i.per_vehicle]
    if fixed:
        codes = np.zeros(N, dtype=np.int64)
        for k in fixed:
            u, inv = np.unique(points.columns[k], return_inverse=True)
            codes = codes * len(u) + inv.ravel()
        _, first, inv = np.unique(codes, return_index=True, return_inverse=True)
        order = np.argsort(first)                       # groups in order of first appearance
        rank = np.empty_like(order)
        rank[order] = np.arange(len(order))
        gid = rank[inv.ravel()]
        groups = []
        for g in range(len(order)):
            rows = np.flatnonzero(gid == g)
            r0 = rows[0]
            over = {}
            for k in fixed:
                v = points.columns[k][r0]
                v = v.item() if hasattr(v, "item") else v
                if infos[k].spec.kind == "int":
                    v = int(v)
                over[infos[k].base] = v
            try:
                gs = scene_with(scene, over)
            except ValueError as exc:
                raise SweepError(f"sweep point {', '.join(f'{k} = {v!r}' for k, v in over.items())}: "
                                 f"{exc}") from None
            groups.append(Group(over, gs, rows))
    else:
        groups = [Group({}, scene, np.arange(N))]
    # one batch size per compiled kernel: the largest chunk it will run
    batch: dict = {}
    for g in groups:
        batch[g.compile_key] = max(batch.get(g.compile_key, 0), min(spec.chunk, len(g.rows)))
    chunks = []
    for gi, g in enumerate(groups):
        for s in range(0, len(g.rows), spec.chunk):
            chunks.append(Chunk(len(chunks), gi, g.rows[s:s + spec.chunk], batch[g.compile_key]))
    plan = Plan(scene, spec, points, infos, groups, chunks, None, arch)
    plan.cross_x = cross_thresholds(plan)
    # the builder's own check of the per-vehicle values (shapes, ranges), on the first
    # chunk of every group, before anything runs (the specs' ranges were checked already)
    from ..builder import resolve_values
    first = {}
    for c in chunks:
        first.setdefault(c.group, c)
    for c in first.values():
        try:
            resolve_values(groups[c.group].scene, len(c.rows), plan.per_vehicle(c))
        except ValueError as exc:
            raise SweepError(f"sweep values: {exc}") from None
    return plan


# --------------------------------------------------------------------------- estimate
def estimate(plan: Plan) -> dict:
    """Memory of one chunk and of the assembled results (bytes, approximate)."""
    out = {"chunks": len(plan.chunks), "batch": max(c.batch for c in plan.chunks)}
    worst = 0
    per_vehicle_state = 0
    for gi, g in enumerate(plan.groups):
        sc = g.scene
        B = max(c.batch for c in plan.chunks if c.group == gi)
        f = 4 if sc["run.precision"] == "f32" else 8
        n = sc["vehicle.rim_points"]
        P = max(1, len(sc.values["ground"]["params"]))
        model = (20 * n + 108 + P) * f
        state = (105 + 3 * (4 * n + 8)) * f + 8
        numpy_batch = (20 * n + 200 + P) * 8          # builder's float64 arrays
        state_b = model + state + numpy_batch + 12 * 8  # + the metric reductions
        # the simulator's record buffer (<= 64 MiB) and one slice's NumPy copies of it
        records = min(4096 * B * 80, 64 * 2**20) / B * (f / 8) * 2 + SLICE_FRAMES * 10 * 8 * 3
        per_vehicle_state = max(per_vehicle_state, state_b)
        worst = max(worst, B * (state_b + records))
    out["per_vehicle_state_bytes"] = per_vehicle_state
    out["chunk_bytes"] = worst
    out["results_bytes"] = plan.points.n * 8 * (len(plan.metrics) + len(plan.infos) + 1)
    return out


def estimate_text(plan: Plan) -> str:
    e = estimate(plan)
    mib = lambda b: f"{b / 2**20:.1f} MiB"  # noqa: E731
    return (f"{plan.points.n} vehicles in {e['chunks']} chunk(s) of at most {e['batch']}; memory: "
            f"~{e['per_vehicle_state_bytes'] / 1024:.1f} KiB of state per vehicle, "
            f"~{mib(e['chunk_bytes'])} per chunk being simulated (record buffers included), "
            f"~{mib(e['results_bytes'])} for the assembled results")
