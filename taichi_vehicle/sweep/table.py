"""The results table on disk: ``results.csv`` (the standard library's :mod:`csv`) and
``results.parquet`` (pyarrow, when installed).

CSV: a header row of column names, then one row per vehicle, in the ``excel`` dialect
(comma separated, ``\\r\\n`` line ends, a field with a comma or a quote quoted). Integer
columns are written as whole numbers, float columns with :func:`repr` (the shortest text
that reads back as the same float, so ``float(text)`` restores every bit; ``nan`` and
``inf`` included), anything else with :func:`str`. :func:`read_csv` reads the table back
as int64, float64 or string columns.

Parquet: the same columns, with ``crossed`` and ``diverged`` as booleans and string
columns as strings.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from ..io import atomic_path
from .metrics import BOOL_METRICS


def cell_texts(c: np.ndarray) -> list[str]:
    """The CSV text of every value of column ``c``."""
    if c.dtype == object or c.dtype.kind in "US":
        return [str(v) for v in c.tolist()]
    if c.dtype.kind in "iub":
        return [str(int(v)) for v in c.tolist()]
    return [repr(float(v)) for v in c.tolist()]


def write_csv(path: Path, cols: dict, block: int = 65536) -> None:
    """One row per vehicle, written atomically and in blocks of rows, so that a
    million-row table needs no more than one block of strings."""
    names = list(cols)
    n = len(next(iter(cols.values())))
    with atomic_path(path, ".csv") as tmp:
        with open(tmp, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(names)
            for s in range(0, n, block):
                w.writerows(zip(*(cell_texts(np.asarray(cols[k][s:s + block])) for k in names)))


def _column(vals: list[str]) -> np.ndarray:
    try:
        return np.array([int(v) for v in vals], dtype=np.int64)
    except ValueError:
        pass
    try:
        return np.array([float(v) for v in vals], dtype=np.float64)
    except ValueError:
        return np.array(vals, dtype=object)


def read_csv(path) -> dict:
    """results.csv back as columns: int64 where every value is a whole number written
    as one, else float64 where every value is a float, else strings (object)."""
    with open(path, newline="") as fh:
        reader = csv.reader(fh)
        names = next(reader)
        body = list(reader)
    return {k: _column([r[j] for r in body]) for j, k in enumerate(names)}


def write_parquet(path: Path, cols: dict) -> bool:
    """results.parquet, atomically; False (nothing written) without pyarrow."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return False
    arrays = {}
    for k, c in cols.items():
        if k in BOOL_METRICS:
            arrays[k] = pa.array(c.astype(bool))
        elif c.dtype == object:
            arrays[k] = pa.array([str(v) for v in c.tolist()])
        else:
            arrays[k] = pa.array(c)
    with atomic_path(path, ".parquet") as tmp:
        pq.write_table(pa.table(arrays), tmp)
    return True


def read_parquet(path) -> dict:
    """results.parquet back as NumPy columns (bool, int64, float64, or strings as object);
    needs pyarrow."""
    import pyarrow.parquet as pq

    t = pq.read_table(path)
    out = {}
    for name, col in zip(t.column_names, t.columns):
        a = col.to_numpy(zero_copy_only=False)
        out[name] = a.astype(object) if a.dtype.kind in "OUS" else a
    return out
