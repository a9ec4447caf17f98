"""A sweep's output folder and resuming: ``sweep.json`` (the sweep's identity, see
``Plan.identity``), one ``chunks/chunk_NNNNN.npz`` per finished chunk, and the assembly
of all chunks into the result columns.

A folder holding another sweep (a different identity), or results without a
``sweep.json``, is refused and left untouched.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..io import save_json, save_npz
from .metrics import INT_METRICS
from .plan import FORMAT, Plan
from .spec import SweepError

RESULT_FILES = ("results.csv", "results.parquet", "summary.json", "phase.png", "chunks")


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
            found = [n for n in RESULT_FILES if (p / n).exists()]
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
