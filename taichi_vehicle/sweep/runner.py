"""Running a sweep: planning the chunks, per-vehicle metrics, resumable output, executors.

The expanded points are split into *groups* of equal non-per-vehicle values (e.g.
``vehicle.rim_points``, ``run.dt``: each group has its own :class:`Scene`) and every
group into *chunks* of at most ``chunk`` vehicles. A chunk runs as one batch of one
:class:`Simulator`; one Simulator is compiled per (ground expression, rim points,
batch size) and reloaded for every further chunk (a short chunk is padded with
copies of its last point, the padding dropped afterwards).

Metrics are running reductions over the per-frame body records of slices of
``SLICE_FRAMES`` frames, so memory per vehicle is that of its state, whatever the
duration. Frames are always advanced in launches of exactly ``SLICE_FRAMES`` frames
(the last one shorter), whatever the chunk size or executor: the simulator
re-orthonormalises orientations after each launch, so this keeps every vehicle's
arithmetic, and its results, independent of how the sweep was chunked or where
it ran, and equal to ``taichi-vehicle run`` (which also launches 25 frames at a time).
"""

from __future__ import annotations

import json
import logging
import os
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..io import _json_default, atomic_path, save_json, save_npz
from ..scene import Scene, validate
from .spec import Points, SweepError, SweepSpec, scene_raw, scene_with

SLICE_FRAMES = 25
FORMAT = "taichi-vehicle-sweep/1"

# name -> description; the crossing metrics only when there is a crossing threshold
METRICS = {
    "final_x": "x of the body's centre of mass at the end (last finite frame if diverged), m",
    "final_y": "y of the body's centre of mass at the end, m",
    "final_z": "z of the body's centre of mass at the end, m",
    "distance_x": "final_x minus the starting x, m",
    "max_x": "largest x the body's centre of mass reached, m",
    "max_speed": "largest speed of the body's centre of mass over the recorded frames, m/s",
    "final_speed": "speed of the body's centre of mass at the end, m/s",
    "cross_x": "the x threshold of the crossing metrics, m",
    "crossed": "1 if the body's centre of mass reached x >= cross_x, else 0",
    "cross_time": "time at which it first did (linear between frames), s; nan if never",
    "diverged": "1 if the vehicle diverged (then frozen), else 0",
    "diverged_step": "step at which it diverged, -1 if it did not",
}
CROSS_METRICS = ("cross_x", "crossed", "cross_time")
INT_METRICS = ("crossed", "diverged", "diverged_step")


def metric_names(has_cross: bool) -> list[str]:
    return [m for m in METRICS if has_cross or m not in CROSS_METRICS]


# --------------------------------------------------------------------------- plan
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
        import hashlib
        return hashlib.sha256(json.dumps(self.identity(), sort_keys=True).encode()).hexdigest()[:16]

    def vehicle_steps(self, chunk: Chunk) -> int:
        sc = self.groups[chunk.group].scene
        return len(chunk.rows) * sc.n_frames * sc.steps_per_frame

    def per_vehicle(self, chunk: Chunk) -> dict:
        """The per-vehicle arrays of a chunk's points, by scene key (no padding)."""
        sc = self.groups[chunk.group].scene
        n = len(chunk.rows)
        out: dict = {}
        for name, info in self.infos.items():
            if not info.per_vehicle:
                continue
            col = np.asarray(self.points.columns[name][chunk.rows], dtype=float)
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
    plan.cross_x = _cross_x(plan)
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


def _cross_x(plan: Plan) -> np.ndarray | None:
    """The crossing threshold of every point, or None when there is none."""
    cx = plan.spec.cross_x
    N = plan.points.n
    if cx == "none":
        return None
    if cx != "auto":
        return np.full(N, float(cx))
    out = np.full(N, np.nan)
    any_cos = False
    for gi, g in enumerate(plan.groups):
        if g.scene["ground.kind"] != "cosine":
            continue
        any_cos = True
        vals = plan.per_vehicle(Chunk(-1, gi, g.rows, len(g.rows)))
        k = np.abs(vals.get("ground.params.k", np.full(len(g.rows), g.scene["ground.params.k"])))
        x0 = vals["initial.position"][:, 0] if "initial.position" in vals else np.full(
            len(g.rows), g.scene["initial.position"][0])
        with np.errstate(divide="ignore", invalid="ignore"):
            period = 2 * np.pi / k
            n = np.floor(x0 / period + 1e-12) + 1          # next crest strictly ahead
            out[g.rows] = np.where(k > 0, n * period, np.nan)
    return out if any_cos else None


def default_cross_x_text(plan: Plan) -> str:
    if plan.cross_x is None:
        return "none (no crossing metrics)"
    u = np.unique(plan.cross_x[np.isfinite(plan.cross_x)])
    how = "given" if plan.spec.cross_x not in ("auto", "none") else "first crest ahead of the start"
    return (f"{u[0]:.6g} m ({how})" if len(u) == 1 else
            f"{len(u)} values from {u.min():.6g} to {u.max():.6g} m ({how})")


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


# --------------------------------------------------------------------------- one chunk
class SimCache:
    """Compiled Simulators by (compile key, batch size), reloaded for each chunk."""

    def __init__(self, most: int = 4):
        self.sims: OrderedDict = OrderedDict()
        self.most = most

    def get(self, scene: Scene, batch: int, per_vehicle: dict):
        """A Simulator loaded with ``per_vehicle``; and the compile time (0 if reused)."""
        from ..simulator import Simulator

        key = (compile_key(scene), batch)
        sim = self.sims.get(key)
        if sim is not None:
            self.sims.move_to_end(key)
            sim.reload(per_vehicle=per_vehicle, scene=scene)
            return sim, 0.0
        t = time.perf_counter()
        sim = Simulator(scene, n_vehicles=batch, per_vehicle=per_vehicle)
        sim.compile()
        self.sims[key] = sim
        while len(self.sims) > self.most:
            self.sims.popitem(last=False)
        return sim, time.perf_counter() - t


def _pad(per_vehicle: dict, n: int, batch: int) -> dict:
    if batch == n:
        return per_vehicle
    return {k: np.concatenate([v, np.repeat(v[-1:], batch - n, axis=0)]) for k, v in per_vehicle.items()}


class Reducer:
    """Running per-vehicle metrics over frames of body records."""

    def __init__(self, x0: np.ndarray, v0: np.ndarray, cross_x: np.ndarray | None, frame_dt: float):
        self.x0 = x0.astype(np.float64)
        self.last = self.x0.copy()
        s0 = np.linalg.norm(v0.astype(np.float64), axis=-1)
        self.max_speed = s0.copy()
        self.final_speed = s0.copy()
        self.max_x = self.x0[:, 0].copy()
        self.prev_x = self.x0[:, 0].copy()
        self.cross = None if cross_x is None else np.asarray(cross_x, dtype=np.float64)
        self.cross_t = None if cross_x is None else np.where(self.x0[:, 0] >= self.cross, 0.0, np.nan)
        self.frame_dt = frame_dt
        self.frame = 0

    def update(self, com: np.ndarray, vel: np.ndarray) -> None:
        k = com.shape[0]
        if k == 0:
            return
        com = com.astype(np.float64)
        speed = np.linalg.norm(vel.astype(np.float64), axis=-1)     # (k, B)
        x = com[..., 0]
        finite = np.isfinite(x)
        has = finite.any(axis=0)
        last = k - 1 - np.argmax(finite[::-1], axis=0)
        cols = np.flatnonzero(has)
        self.last[cols] = com[last[cols], cols]
        self.final_speed[cols] = speed[last[cols], cols]
        self.max_x = np.fmax(self.max_x, np.where(finite, x, -np.inf).max(axis=0))
        ok = finite & np.isfinite(speed)                              # frozen vehicles: NaN rows
        self.max_speed = np.fmax(self.max_speed, np.where(ok, speed, -np.inf).max(axis=0))
        if self.cross is not None:
            xs = np.concatenate([self.prev_x[None], x])             # (k+1, B)
            with np.errstate(invalid="ignore"):
                hit = xs[1:] >= self.cross
            new = hit.any(axis=0) & np.isnan(self.cross_t)
            if new.any():
                j = np.flatnonzero(new)
                f = np.argmax(hit[:, j], axis=0)
                xa, xb = xs[f, j], xs[f + 1, j]
                with np.errstate(invalid="ignore", divide="ignore"):
                    frac = np.clip((self.cross[j] - xa) / (xb - xa), 0.0, 1.0)
                frac = np.where(np.isfinite(frac), frac, 1.0)
                self.cross_t[j] = (self.frame + f + frac) * self.frame_dt
            self.prev_x = x[-1].copy()
        self.frame += k

    def result(self, status: np.ndarray, diverged_step: np.ndarray) -> dict:
        out = {"final_x": self.last[:, 0], "final_y": self.last[:, 1], "final_z": self.last[:, 2],
               "distance_x": self.last[:, 0] - self.x0[:, 0], "max_x": self.max_x,
               "max_speed": self.max_speed, "final_speed": self.final_speed}
        if self.cross is not None:
            out["cross_x"] = self.cross
            out["crossed"] = np.isfinite(self.cross_t).astype(np.int64)
            out["cross_time"] = self.cross_t
        out["diverged"] = (np.asarray(status) != 0).astype(np.int64)
        out["diverged_step"] = np.where(out["diverged"] == 1, np.asarray(diverged_step), -1).astype(np.int64)
        return out


def run_chunk(cache: SimCache, scene: Scene, n: int, batch: int, per_vehicle: dict, cross_x,
              progress=None) -> dict:
    """Simulate one chunk of n <= batch points; return its metrics (n values each),
    ``physics_s``, ``compile_s`` and ``vehicle_steps``. ``progress(fraction)`` is
    called after every slice with the fraction of the chunk's frames just done."""
    sim, compile_s = cache.get(scene, batch, _pad(per_vehicle, n, batch))
    st = sim.body_state()
    n_frames = scene.n_frames
    cx = None if cross_x is None else np.concatenate(
        [np.asarray(cross_x, float), np.full(batch - n, np.nan)])
    red = Reducer(st["x"][:, 4], st["v"][:, 4], cx, sim.steps_per_frame * sim.dt)
    t = time.perf_counter()
    done = 0
    while done < n_frames:
        k = min(SLICE_FRAMES, n_frames - done)
        rec = sim.advance(k)
        red.update(rec["body_com"], rec["body_vel"])
        done += k
        if progress is not None:
            progress(k / n_frames)
    st = sim.body_state()
    physics_s = time.perf_counter() - t
    res = red.result(st["status"], st["diverged_step"])
    res = {k: v[:n] for k, v in res.items()}
    res.update(physics_s=physics_s, compile_s=compile_s,
               vehicle_steps=n * n_frames * sim.steps_per_frame)
    return res


# --------------------------------------------------------------------------- dask task
_WORKER = {"runtime": None, "cache": None}
_WORKER_LOCK = threading.Lock()


def _ensure_runtime(arch: str, fp: str) -> SimCache:
    """ti.init once per worker process (again only if arch or precision change)."""
    if _WORKER["runtime"] != (arch, fp):
        from ..runtime import init
        init(arch=arch, fp=fp)
        _WORKER["runtime"] = (arch, fp)
        _WORKER["cache"] = SimCache()
    return _WORKER["cache"]


def dask_task(payload: dict) -> dict:
    """Run one chunk in a worker process (module level, so Dask pickles it by name)."""
    with _WORKER_LOCK:          # one Taichi runtime per process: one chunk at a time
        cache = _ensure_runtime(payload["arch"], payload["fp"])
        scene = validate(payload["scene"], payload["source"])
        res = run_chunk(cache, scene, len(payload["rows"]), payload["batch"], payload["per_vehicle"],
                        payload["cross_x"])
        res["index"] = payload["index"]
        res["worker_pid"] = os.getpid()
        return res


# --------------------------------------------------------------------------- output folder
def _flatten(d, prefix=""):
    out = {}
    if isinstance(d, dict):
        for k, v in d.items():
            out.update(_flatten(v, f"{prefix}{k}."))
    elif isinstance(d, list) and d and all(isinstance(v, dict) for v in d):
        for i, v in enumerate(d):
            out.update(_flatten(v, f"{prefix}{i}."))
    else:
        out[prefix[:-1]] = d
    return out


def describe_difference(old: dict, new: dict, most: int = 6) -> str:
    a, b = _flatten(old), _flatten(new)
    diffs = []
    for k in sorted(set(a) | set(b), key=lambda k: (k not in ("format",), k)):
        if a.get(k, "<absent>") != b.get(k, "<absent>"):
            name = k.replace("vary.", "vary #")
            diffs.append(f"{name}: {a.get(k, '<absent>')!r} there, {b.get(k, '<absent>')!r} now")
    more = f" and {len(diffs) - most} more" if len(diffs) > most else ""
    return "; ".join(diffs[:most]) + more


def stored_identity(out: Path) -> dict | None:
    p = Path(out) / "sweep.json"
    if not p.exists():
        return None
    try:
        return json.loads(p.read_text())
    except (OSError, ValueError) as exc:
        raise SweepError(f"{p}: unreadable ({exc}); this folder is not usable, "
                         f"choose another --out") from None


class SweepDir:
    """The output folder: ``sweep.json`` (identity), ``chunks/``, then the results."""

    def __init__(self, path, plan: Plan):
        self.path = Path(path)
        self.plan = plan

    def chunk_path(self, i: int) -> Path:
        return self.path / "chunks" / f"chunk_{i:05d}.npz"

    def open(self) -> list[int]:
        """Check the folder (refusing a different sweep), write ``sweep.json`` if new;
        return the indices of the chunks still to run."""
        p = self.path
        if p.exists() and not p.is_dir():
            raise SweepError(f"--out {p}: exists and is not a folder")
        ident = self.plan.identity()
        old = stored_identity(p)
        if old is not None:
            if old.get("format") != FORMAT:
                raise SweepError(f"--out {p}: holds something else (sweep.json format "
                                 f"{old.get('format')!r}); choose another --out")
            if old != ident:
                raise SweepError(f"--out {p} holds a different sweep, refusing to touch it "
                                 f"({describe_difference(old, ident)}); run with the same scene, "
                                 f"--set, --vary and --chunk to resume it, or choose another --out")
        else:
            found = [n for n in ("results.csv", "results.parquet", "summary.json", "phase.png", "chunks")
                     if (p / n).exists()]
            if found:
                raise SweepError(f"--out {p}: holds {', '.join(found)} but no sweep.json, so it is not "
                                 f"a sweep this tool can resume; refusing to overwrite it, choose "
                                 f"another --out")
            save_json(p / "sweep.json", ident)
        (p / "chunks").mkdir(parents=True, exist_ok=True)
        return [c.index for c in self.plan.chunks if self.load_chunk(c.index) is None]

    def load_chunk(self, i: int) -> dict | None:
        path = self.chunk_path(i)
        if not path.exists():
            return None
        try:
            with np.load(path, allow_pickle=False) as z:
                d = {k: z[k] for k in z.files}
        except Exception:  # noqa: BLE001 - a damaged file is simply run again
            return None
        if str(d.get("sweep_id", "")) != self.plan.sweep_id or not np.array_equal(
                d.get("rows"), self.plan.chunks[i].rows):
            return None
        return d

    def save_chunk(self, i: int, res: dict) -> None:
        arrays = {k: np.asarray(res[k]) for k in self.plan.metrics}
        save_npz(self.chunk_path(i), rows=self.plan.chunks[i].rows, sweep_id=np.str_(self.plan.sweep_id),
                 physics_s=np.float64(res["physics_s"]), compile_s=np.float64(res["compile_s"]),
                 vehicle_steps=np.int64(res["vehicle_steps"]), **arrays)

    # ------------------------------------------------------------------ results
    def assemble(self) -> tuple[dict, dict]:
        """All rows (columns by name) and the totals of the chunk files."""
        plan = self.plan
        N = plan.points.n
        cols = {"index": np.arange(N)}
        for k in plan.points.keys:
            cols[k] = plan.points.columns[k]
        for m in plan.metrics:
            cols[m] = np.zeros(N, dtype=np.int64 if m in INT_METRICS else np.float64)
        tot = {"physics_s": 0.0, "compile_s": 0.0, "vehicle_steps": 0}
        for c in plan.chunks:
            d = self.load_chunk(c.index)
            if d is None:
                raise SweepError(f"{self.chunk_path(c.index)}: missing or damaged; run the sweep again")
            for m in plan.metrics:
                cols[m][c.rows] = d[m]
            for k in tot:
                tot[k] += d[k].item()
        return cols, tot


def write_csv(path: Path, cols: dict, block: int = 65536) -> None:
    """One row per vehicle; floats as ``repr`` (exact round trip), written in blocks of
    rows so that a million-row table needs no more than one block of strings."""
    import csv

    names = list(cols)

    def text(c):
        if c.dtype == object or c.dtype.kind in "US":
            return [str(v) for v in c.tolist()]
        if c.dtype.kind in "iub":
            return [str(int(v)) for v in c.tolist()]
        return [repr(float(v)) for v in c.tolist()]

    n = len(next(iter(cols.values())))
    with atomic_path(path, ".csv") as tmp:
        with open(tmp, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(names)
            for s in range(0, n, block):
                w.writerows(zip(*(text(cols[k][s:s + block]) for k in names)))


def write_parquet(path: Path, cols: dict) -> bool:
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return False
    arrays = {}
    for k, c in cols.items():
        if k in ("crossed", "diverged"):
            arrays[k] = pa.array(c.astype(bool))
        elif c.dtype == object:
            arrays[k] = pa.array([str(v) for v in c.tolist()])
        else:
            arrays[k] = pa.array(c)
    with atomic_path(path, ".parquet") as tmp:
        pq.write_table(pa.table(arrays), tmp)
    return True


def read_csv(path) -> dict:
    """results.csv back as columns (floats, ints, or strings)."""
    import csv

    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    names, body = rows[0], rows[1:]
    out = {}
    for j, k in enumerate(names):
        vals = [r[j] for r in body]
        try:
            out[k] = np.array([int(v) for v in vals], dtype=np.int64)
        except ValueError:
            try:
                out[k] = np.array([float(v) for v in vals])
            except ValueError:
                out[k] = np.array(vals, dtype=object)
    return out


# --------------------------------------------------------------------------- executors
class Progress:
    """tqdm bar in vehicles, with vehicle-steps/s as postfix."""

    def __init__(self, total: int, initial: int = 0, quiet: bool = False, desc: str = "sweep"):
        import sys

        from tqdm import tqdm
        self.bar = tqdm(total=total, initial=initial, unit="veh", desc=desc, file=sys.stderr,
                        disable=quiet or None, dynamic_ncols=True, smoothing=0.1,
                        bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.0f}/{total_fmt} veh "
                                   "[{elapsed}<{remaining}, {rate_fmt}{postfix}]")
        self.t0 = time.perf_counter()
        self.steps = 0

    def vehicles(self, n: float) -> None:
        self.bar.update(n)

    def chunk_done(self, res: dict) -> None:
        self.steps += int(res["vehicle_steps"])
        dt = time.perf_counter() - self.t0
        self.bar.set_postfix_str(f"{self.steps / max(dt, 1e-9) / 1e6:.2f} M vehicle-steps/s")

    def close(self) -> None:
        self.bar.close()


def run_local(plan: Plan, sdir: SweepDir, missing: list[int], progress: Progress | None = None) -> dict:
    """Run the missing chunks here, one after another (Taichi already initialised)."""
    cache = SimCache()
    stats = {"chunks": 0, "vehicle_steps": 0, "physics_s": 0.0, "compile_s": 0.0}
    for i in missing:
        c = plan.chunks[i]
        g = plan.groups[c.group]
        n = len(c.rows)
        cb = None if progress is None else (lambda frac, n=n: progress.vehicles(n * frac))
        res = run_chunk(cache, g.scene, n, c.batch, plan.per_vehicle(c),
                        None if plan.cross_x is None else plan.cross_x[c.rows], cb)
        sdir.save_chunk(i, res)
        _tally(stats, res)
        if progress is not None:
            progress.chunk_done(res)
    return stats


def _tally(stats: dict, res: dict) -> None:
    stats["chunks"] += 1
    for k in ("vehicle_steps", "physics_s", "compile_s"):
        stats[k] += res[k]


def run_dask(plan: Plan, sdir: SweepDir, missing: list[int], progress: Progress | None = None,
             scheduler: str | None = None, workers: int | None = None) -> dict:
    """Run the missing chunks as tasks on a dask.distributed cluster; the results come
    back to this process, which writes each chunk file as soon as it arrives (so the
    workers need no shared file system)."""
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError as exc:
        raise SweepError(f"--executor dask needs dask.distributed ({exc}); install it with "
                         f"pip install 'taichi-vehicle[dask]'") from None
    stats = {"chunks": 0, "vehicle_steps": 0, "physics_s": 0.0, "compile_s": 0.0, "workers": None}
    if not missing:
        return stats
    cluster = None
    if scheduler:
        try:
            client = Client(scheduler, timeout=30)
        except (OSError, TimeoutError) as exc:
            raise SweepError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
    else:
        n = workers or min(os.cpu_count() or 1, len(missing))
        cluster = LocalCluster(n_workers=max(1, n), threads_per_worker=1, processes=True,
                               dashboard_address=None, silence_logs=logging.ERROR)
        client = Client(cluster)
    try:
        stats["workers"] = len(client.scheduler_info().get("workers", {}))
        futures = {client.submit(dask_task, plan.payload(plan.chunks[i]), pure=False): i for i in missing}
        for fut in as_completed(futures):
            i = futures[fut]
            res = fut.result()
            sdir.save_chunk(i, res)
            _tally(stats, res)
            if progress is not None:
                progress.vehicles(len(plan.chunks[i].rows))
                progress.chunk_done(res)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return stats


def run_sweep(plan: Plan, out, executor: str = "local", scheduler: str | None = None,
              workers: int | None = None, quiet: bool = True, metric: str | None = None) -> dict:
    """Run (or resume) ``plan`` into folder ``out`` and write the results; return the summary.

    The local executor needs Taichi initialised (``taichi_vehicle.init``) with the
    scene's precision."""
    t0 = time.perf_counter()
    sdir = SweepDir(out, plan)
    missing = sdir.open()
    done = plan.points.n - sum(len(plan.chunks[i].rows) for i in missing)
    progress = Progress(plan.points.n, done, quiet, desc=Path(plan.scene.source).stem)
    try:
        if executor == "local":
            stats = run_local(plan, sdir, missing, progress)
        elif executor == "dask":
            stats = run_dask(plan, sdir, missing, progress, scheduler, workers)
        else:
            raise SweepError(f"--executor {executor!r}: must be local or dask")
    finally:
        progress.close()
    stats["wall_s"] = time.perf_counter() - t0
    stats["executor"] = executor
    return finish(plan, sdir, stats, metric)


def finish(plan: Plan, sdir: SweepDir, stats: dict, metric: str | None = None) -> dict:
    """Assemble results.csv/.parquet, phase.png and summary.json from the chunk files."""
    from .plots import phase_plot

    cols, tot = sdir.assemble()
    out = sdir.path
    write_csv(out / "results.csv", cols)
    parquet = write_parquet(out / "results.parquet", cols)
    metric = metric or plan.spec.metric
    phase_plot(out / "phase.png", plan, cols, metric)
    crossed = int(cols["crossed"].sum()) if plan.has_cross else None
    summary = {
        "scene": plan.scene.to_dict(), "scene_file": plan.scene.source,
        "spec": plan.spec.to_dict(), "n_vehicles": plan.points.n, "grid_shape": plan.points.shape,
        "chunks": len(plan.chunks), "chunk": plan.spec.chunk,
        "groups": [{"values": g.fixed, "vehicles": len(g.rows)} for g in plan.groups],
        "cross_x": default_cross_x_text(plan), "metrics": {m: METRICS[m] for m in plan.metrics},
        "counts": {"diverged": int(cols["diverged"].sum()), "crossed": crossed},
        "totals": {**tot, "vehicle_steps_per_s": tot["vehicle_steps"] / max(tot["physics_s"], 1e-12),
                   "note": "summed over every chunk file (all runs, all workers)"},
        "this_run": {**stats, "vehicle_steps_per_wall_s":
                     stats.get("vehicle_steps", 0) / max(stats.get("wall_s", 0.0), 1e-12)},
        "outputs": ["results.csv"] + (["results.parquet"] if parquet else []) + ["phase.png", "summary.json"],
        "identity": plan.identity(),
    }
    save_json(out / "summary.json", summary)
    return summary


__all__ = ["METRICS", "Plan", "Reducer", "SimCache", "SweepDir", "dask_task", "estimate_text",
           "make_plan", "read_csv", "run_chunk", "run_dask", "run_local", "run_sweep"]
