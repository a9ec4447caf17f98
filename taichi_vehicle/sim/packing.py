"""Vehicles in SIMD lanes: the packing of a batch into lane fields, and its transfers.

A lane field of "trailing" shape T is a Taichi field of ``(capacity, *T)`` L-vectors: vehicle
b of a batch is lane ``b % L`` of pack ``p0 + b // L`` (a short last pack is padded with copies
of the last vehicle). A batch's packs are the range ``[p0, p0 + n_packs)`` of fields that may
be larger (``capacity`` packs) and shared with other batches of the same kind (sim/pool.py):
every transfer here reads and writes that range only, in one kernel launch for many fields.
That layout is private: :class:`Lanes` hands out and takes ``(n_vehicles, *T)`` NumPy arrays.
"""

import numpy as np
import taichi as ti

_NP = {ti.f32: np.float32, ti.f64: np.float64, ti.i32: np.int32, ti.i64: np.int64}


@ti.func
def _entry(f: ti.template(), pk, e):
    """Index of f at pack pk and trailing entry e (row-major over f's trailing shape)."""
    trail = ti.static(f.shape[1:])
    if ti.static(len(trail) == 0):
        return ti.Vector([pk])
    elif ti.static(len(trail) == 1):
        return ti.Vector([pk, e])
    elif ti.static(len(trail) == 2):
        return ti.Vector([pk, e // trail[1], e % trail[1]])
    else:
        return ti.Vector([pk, e // (trail[1] * trail[2]), (e // trail[2]) % trail[1], e % trail[2]])


@ti.kernel
def _put_range(fields: ti.template(), sizes: ti.template(), L: ti.template(), p0: ti.i32, n: ti.i32,
               flat: ti.types.ndarray()):
    """fields[k][p0 + p, e][l] = flat[o_k + (p * sizes[k] + e) * L + l], p < n, the fields one
    after another in flat (o_k = n L (sizes[0] + ... + sizes[k - 1]))."""
    for k in ti.static(range(len(fields))):
        f = ti.static(fields[k])
        o = ti.static(sum(sizes[:k])) * n * L
        for p, e in ti.ndrange(n, sizes[k]):
            I = _entry(f, p0 + p, e)
            for j in ti.static(range(L)):
                f[I][j] = ti.cast(flat[o + (p * sizes[k] + e) * L + j], f.dtype)


@ti.kernel
def _get_range(fields: ti.template(), sizes: ti.template(), L: ti.template(), p0: ti.i32, n: ti.i32,
               flat: ti.types.ndarray()):
    """The inverse of :func:`_put_range`, as float64."""
    for k in ti.static(range(len(fields))):
        f = ti.static(fields[k])
        o = ti.static(sum(sizes[:k])) * n * L
        for p, e in ti.ndrange(n, sizes[k]):
            I = _entry(f, p0 + p, e)
            for j in ti.static(range(L)):
                flat[o + (p * sizes[k] + e) * L + j] = ti.cast(f[I][j], ti.f64)


@ti.kernel
def _put_rows(fields: ti.template(), sizes: ti.template(), L: ti.template(), p0: ti.i32,
              rows: ti.types.ndarray(), flat: ti.types.ndarray()):
    """Vehicle rows[i] of every field k <- flat[o_k + i * sizes[k] + e], e over the field's
    trailing entries (row-major), o_k = n (sizes[0] + ... + sizes[k - 1]) for n rows."""
    for k in ti.static(range(len(fields))):
        f = ti.static(fields[k])
        o = ti.static(sum(sizes[:k])) * rows.shape[0]
        for i, e in ti.ndrange(rows.shape[0], sizes[k]):
            b = rows[i]
            I = _entry(f, p0 + b // L, e)
            lane = b % L
            for j in ti.static(range(L)):
                if j == lane:
                    f[I][j] = ti.cast(flat[o + i * sizes[k] + e], f.dtype)


def _size(f) -> int:
    return int(np.prod(f.trail)) if f.trail else 1


#: fields per transfer launch
GROUP = 24


def _groups(fields) -> list:
    fields = tuple(fields)
    return [fields[i:i + GROUP] for i in range(0, len(fields), GROUP)]


class Lanes:
    """Packing of B vehicles into ``n_packs`` packs of L lanes, packs ``[p0, p0 + n_packs)``
    of fields of ``capacity`` packs (default: exactly ``n_packs``, from ``p0 = 0``).

    ``lease``: set by the pool that lent the range (sim/pool.py); every transfer first makes
    sure this batch's data is the one in the fields (:meth:`acquire`)."""

    def __init__(self, n_vehicles: int, lanes: int, p0: int = 0, capacity: int | None = None):
        self.n_vehicles, self.L = int(n_vehicles), int(lanes)
        self.n_packs = -(-self.n_vehicles // self.L)
        self.p0 = int(p0)
        self.capacity = self.n_packs if capacity is None else int(capacity)
        if self.p0 < 0 or self.p0 + self.n_packs > self.capacity:
            raise ValueError(f"Lanes: packs {self.p0}..{self.p0 + self.n_packs - 1} outside a capacity "
                             f"of {self.capacity}")
        self.lease = None

    def at(self, p0: int, capacity: int) -> "Lanes":
        """The same batch at packs ``[p0, p0 + n_packs)`` of fields of ``capacity`` packs."""
        return Lanes(self.n_vehicles, self.L, p0, capacity)

    def acquire(self) -> None:
        """Make this batch's data the one in its packs (a pool may have lent them to another
        batch meanwhile, see sim/pool.py)."""
        if self.lease is not None:
            self.lease.acquire()

    def field(self, dtype, trail=()):
        """A lane field of ``capacity`` packs holding ``(n_vehicles, *trail)`` values here."""
        f = ti.Vector.field(self.L, dtype, shape=(self.capacity, *trail))
        f.trail = tuple(trail)
        return f

    def pack(self, f, arr) -> np.ndarray:
        """``(n_vehicles, *trail)`` values (or a broadcastable array) in lane field f's
        layout, ``(n_packs, *trail, L)``."""
        B, L = self.n_vehicles, self.L
        a = np.broadcast_to(np.asarray(arr), (B, *f.trail))
        pad = self.n_packs * L - B
        if pad:
            a = np.concatenate([a, np.repeat(a[-1:], pad, axis=0)])
        return np.moveaxis(a.reshape(self.n_packs, L, *f.trail), 1, -1)

    def unpack(self, a: np.ndarray, lead: int = 0) -> np.ndarray:
        """``(*lead, n_packs, *trail, L)`` lane-packed values -> ``(*lead, n_vehicles, *trail)``."""
        a = np.moveaxis(a, -1, lead + 1)                   # (*lead, n_packs, L, *trail)
        shape = a.shape[:lead] + (self.n_packs * self.L,) + a.shape[lead + 2:]
        return a.reshape(shape)[(slice(None),) * lead + (slice(0, self.n_vehicles),)]

    # ---------------------------------------------------------------- raw (packed) transfers
    def get_raw(self, fields) -> np.ndarray:
        """Every one of ``fields`` over this batch's packs, packed layout, as one float64
        array (exact for the float and i32 fields, and for i64 below 2^53); one launch per
        :data:`GROUP` fields (Taichi unrolls the loop over them)."""
        parts = []
        for group in _groups(fields):
            sizes = tuple(_size(f) for f in group)
            flat = np.empty(sum(sizes) * self.n_packs * self.L, dtype=np.float64)
            _get_range(group, sizes, self.L, self.p0, self.n_packs, flat)
            parts.append(flat)
        return np.concatenate(parts)

    def put_raw(self, fields, flat: np.ndarray) -> None:
        """The inverse of :meth:`get_raw`."""
        flat, o = np.ascontiguousarray(flat, np.float64), 0
        for group in _groups(fields):
            sizes = tuple(_size(f) for f in group)
            n = sum(sizes) * self.n_packs * self.L
            _put_range(group, sizes, self.L, self.p0, self.n_packs, flat[o:o + n])
            o += n

    # ---------------------------------------------------------------- (B, *trail) transfers
    def put_many(self, pairs) -> None:
        """Copy ``(field, values)`` pairs, values ``(n_vehicles, *trail)`` (or broadcastable),
        into this batch's packs in one launch (Taichi compiles a copy kernel per field for
        ``from_numpy``: 26 of them cost ~0.4 s at every start). Values travel as float64,
        exact for the i32 fields too."""
        self.acquire()
        fields = [f for f, _ in pairs]
        self.put_raw(fields, np.concatenate([np.asarray(self.pack(f, a), dtype=np.float64).ravel()
                                             for f, a in pairs]))

    def put(self, f, arr) -> None:
        """:meth:`put_many` of one field."""
        self.put_many([(f, arr)])

    def put_rows(self, pairs, rows) -> None:
        """Set only the vehicles ``rows`` (n,) of several fields, in one launch: each pair is
        ``(field, values)`` with values of shape ``(n, *trail)`` (or broadcastable)."""
        rows = np.ascontiguousarray(rows, dtype=np.int32)
        if rows.size == 0:
            return
        self.acquire()
        fields = tuple(f for f, _ in pairs)
        sizes = tuple(_size(f) for f in fields)
        flat = np.concatenate([np.broadcast_to(np.asarray(a, dtype=np.float64), (rows.size, *f.trail)).ravel()
                               for f, a in pairs])
        _put_rows(fields, sizes, self.L, self.p0, rows, flat)

    def get_many(self, fields) -> list:
        """The values of several lane fields, each ``(n_vehicles, *trail)``, in one launch
        (as the fields' NumPy dtype; exact)."""
        self.acquire()
        flat = self.get_raw(fields)
        out, o = [], 0
        for f in fields:
            shape = (self.n_packs, *f.trail, self.L)
            n = int(np.prod(shape))
            a = self.unpack(flat[o:o + n].reshape(shape))
            out.append(a.astype(_NP[f.dtype]) if f.dtype in _NP else a)
            o += n
        return out

    def get(self, f) -> np.ndarray:
        """Values of lane field f as ``(n_vehicles, *trail)``."""
        return self.get_many([f])[0]
