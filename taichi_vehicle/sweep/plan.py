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

from ..config.scene import Scene
from ..errors import MemoryLimitError, TerrainError
from ..io import json_default
from .. import memory
from ..memory import SWEEP_TERRAIN_BYTES_PER_NODE, format_bytes
from ..model.build import resolve_values
from ..terrain import file_shape, grid_shape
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
    """What a compiled Simulator is fixed to (see ``Simulator.reload``): vehicles of another
    topology (wheel count) run as another batch."""
    return (scene["ground.H"], tuple(scene.values["ground"]["params"]), scene["vehicle.rim_points"],
            scene["run.precision"], scene["run.integrator"], scene.n_wheels, scene.n_contacts, scene.topology)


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
    layouts: dict = field(default=None, repr=False)    # group -> terrain layout (estimate)
    chunk_note: str | None = None                      # why the chunk size was reduced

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
            self._id = json.loads(json.dumps(ident, default=json_default))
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
                if d.ndim == 0:             # a scalar torque applies to every wheel
                    d = np.full(sc.n_wheels, float(d))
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
    plan = Plan(scene, spec, points, infos, groups, _cut(groups, spec.chunk), None, arch)
    plan.cross_x = cross_thresholds(plan)
    fit_memory(plan)
    chunks = plan.chunks
    # the builder's own check of the per-vehicle values (shapes, ranges), on the first
    # chunk of every group, before anything runs (the specs' ranges were checked already)
    first = {}
    for c in chunks:
        first.setdefault(c.group, c)
    for c in first.values():
        try:
            resolve_values(groups[c.group].scene, len(c.rows), plan.per_vehicle(c))
        except ValueError as exc:
            raise SweepError(f"sweep values: {exc}") from None
    return plan


def _cut(groups: list, chunk: int) -> list:
    """The chunks of at most ``chunk`` points of every group, in order; one batch size per
    compiled kernel: the largest chunk it will run."""
    batch: dict = {}
    for g in groups:
        batch[g.compile_key] = max(batch.get(g.compile_key, 0), min(chunk, len(g.rows)))
    chunks = []
    for gi, g in enumerate(groups):
        for s in range(0, len(g.rows), chunk):
            chunks.append(Chunk(len(chunks), gi, g.rows[s:s + chunk], batch[g.compile_key]))
    return chunks


# --------------------------------------------------------------------------- estimate
def _state_bytes(sc: Scene) -> float:
    """Bytes per vehicle of the Taichi model and state, the builder's NumPy batch and the
    metric reductions."""
    f = 4 if sc["run.precision"] == "f32" else 8
    n = sc["vehicle.rim_points"]
    P = max(1, len(sc.values["ground"]["params"]))
    model = (20 * n + 108 + P) * f
    state = (105 + 3 * (4 * n + 8)) * f + 8
    numpy_batch = (20 * n + 200 + P) * 8          # builder's float64 arrays
    return model + state + numpy_batch + 12 * 8   # + the metric reductions


def _batch_bytes(sc: Scene, B: int) -> float:
    """A batch of B vehicles: their state and the simulator's record buffer (<= 64 MiB)
    with one slice's NumPy copies of it."""
    f = 4 if sc["run.precision"] == "f32" else 8
    records = min(4096 * B * 80, 64 * 2**20) / B * (f / 8) * 2 + SLICE_FRAMES * 10 * 8 * 3
    return B * (_state_bytes(sc) + records)


def _terrain_layout(plan: Plan, gi: int) -> dict | None:
    """How a group's chunks load terrains (None: its ground has none): ``codes`` (one
    int per row of the group: which distinct terrain, for procedural ones; None for
    files, all of which every chunk loads), ``nodes`` (grid nodes per distinct terrain)
    and ``fixed`` (nodes every chunk loads: the files)."""

    g = plan.groups[gi]
    sc = g.scene
    if not sc.ground_expr.uses_heightmap:
        return None
    gv = sc.values["ground"]
    try:
        if gv["file"] is not None:
            fixed = sum(nx * ny for nx, ny in (file_shape(f) for f in gv["file"]))
            return {"codes": None, "nodes": 0, "fixed": fixed,
                    "text": f"{len(gv['file'])} heightmap file(s) of {fixed:,} nodes"}
        nx, ny = grid_shape(gv["size"], gv["resolution"], None, "ground")
    except TerrainError as exc:
        raise SweepError(f"{sc.source}: ground: {exc}") from None
    names = ["ground.seed"] + [f"ground.terrain_params.{k}" for k, v in gv["terrain_params"].items()
                               if isinstance(v, (int, float)) and not isinstance(v, bool)]
    cols = [np.asarray(plan.points.columns[k][g.rows], dtype=float) for k, i in plan.infos.items()
            if i.per_vehicle and i.base in names]
    if cols:
        codes = np.unique(np.stack(cols, axis=1), axis=0, return_inverse=True)[1].ravel()
    else:
        codes = np.zeros(len(g.rows), dtype=np.int64)
    return {"codes": codes.astype(np.int64), "nodes": nx * ny, "fixed": 0,
            "text": f"{gv['terrain']} terrains of {nx} x {ny} nodes"}


def _distinct_per_chunk(codes: np.ndarray, chunk: int) -> np.ndarray:
    """The number of distinct codes in each run of ``chunk`` consecutive rows."""
    m = int(codes.max()) + 1
    cid = np.arange(codes.size) // chunk
    pairs = np.unique(cid * m + codes)
    return np.bincount(pairs // m, minlength=-(-codes.size // chunk))


def _chunk_bytes(plan: Plan, chunks: list, layouts: dict) -> tuple:
    """(bytes of the largest chunk, its terrains, its terrain bytes) for a chunking."""

    size = {}
    for gi in {c.group for c in chunks}:
        n = max(1, max(len(c.rows) for c in chunks if c.group == gi))
        lay = layouts.get(gi)
        if lay is not None and lay["codes"] is not None:
            size[gi] = iter(_distinct_per_chunk(lay["codes"], n).tolist())
    worst = (0.0, 0, 0.0)
    for c in chunks:
        lay = layouts.get(c.group)
        t = 0 if lay is None else (next(size[c.group]) if c.group in size else 0)
        nodes = 0 if lay is None else t * lay["nodes"] + lay["fixed"]
        tb = float(nodes) * SWEEP_TERRAIN_BYTES_PER_NODE
        b = _batch_bytes(plan.groups[c.group].scene, c.batch) + tb
        if b > worst[0]:
            worst = (b, t if lay is None or lay["codes"] is not None else len(
                plan.groups[c.group].scene.values["ground"]["file"]), tb)
    return worst


def fit_memory(plan: Plan) -> None:
    """Check that the largest chunk fits in the memory available (its vehicles, record
    buffer and terrains: :func:`estimate`). If it does not and the chunk size was not
    given, the largest chunk size that fits is chosen (``plan.spec.chunk`` and
    ``plan.chunks`` change; ``plan.chunk_note`` says so); otherwise, or if not even one
    vehicle per chunk fits, MemoryLimitError with both figures."""

    layouts = {gi: _terrain_layout(plan, gi) for gi in range(len(plan.groups))}
    plan.layouts = layouts
    have = memory.available_bytes()
    if have is None:
        return
    need, n_terr, terr = _chunk_bytes(plan, plan.chunks, layouts)
    if need <= have:
        return
    fits = lambda c: _chunk_bytes(plan, _cut(plan.groups, c), layouts)[0] <= have  # noqa: E731
    lo, hi = 0, plan.spec.chunk          # fits(lo) (0: none yet), not fits(hi)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (mid, hi) if fits(mid) else (lo, mid)
    what = (f"{format_bytes(need)} for the largest chunk of {plan.spec.chunk:,} vehicles"
            + (f" ({n_terr:,} terrain(s): {format_bytes(terr)})" if terr else ""))
    if lo < 1 or plan.spec.chunk_given:
        hint = (f"use --chunk {lo} or less" if lo >= 1 else
                "not even one vehicle per chunk fits: use smaller terrains (a coarser "
                "ground.resolution) or free memory")
        raise MemoryLimitError(f"sweep: {what} is needed, but {format_bytes(have)} of memory "
                               f"is available; {hint}")
    plan.chunk_note = (f"chunk size {plan.spec.chunk:,} -> {lo:,}: {what} would not fit in the "
                       f"{format_bytes(have)} available")
    plan.spec.chunk = lo
    plan.chunks = _cut(plan.groups, lo)


def estimate(plan: Plan) -> dict:
    """Memory of one chunk and of the assembled results (bytes, approximate): the largest
    chunk's vehicles, record buffer and terrains (its distinct terrains' grid nodes times
    :data:`taichi_vehicle.memory.SWEEP_TERRAIN_BYTES_PER_NODE`)."""
    out = {"chunks": len(plan.chunks), "batch": max(c.batch for c in plan.chunks)}
    layouts = plan.layouts
    if layouts is None:
        layouts = plan.layouts = {gi: _terrain_layout(plan, gi) for gi in range(len(plan.groups))}
    out["per_vehicle_state_bytes"] = max(_state_bytes(g.scene) for g in plan.groups)
    out["chunk_bytes"], out["chunk_terrains"], out["chunk_terrain_bytes"] = _chunk_bytes(
        plan, plan.chunks, layouts)
    out["results_bytes"] = plan.points.n * 8 * (len(plan.metrics) + len(plan.infos) + 1)
    return out


def estimate_text(plan: Plan) -> str:
    mib = format_bytes

    e = estimate(plan)
    terr = (f", of it ~{mib(e['chunk_terrain_bytes'])} for its {e['chunk_terrains']:,} terrain(s)"
            if e["chunk_terrain_bytes"] else "")
    note = plan.chunk_note
    return (f"{plan.points.n} vehicles in {e['chunks']} chunk(s) of at most {e['batch']}; memory: "
            f"~{e['per_vehicle_state_bytes'] / 1024:.1f} KiB of state per vehicle, "
            f"~{mib(e['chunk_bytes'])} per chunk being simulated (record buffers included{terr}), "
            f"~{mib(e['results_bytes'])} for the assembled results" + (f" ({note})" if note else ""))
