"""The simulator's observation with one field-copy launch instead of ten.

``Simulator.observe`` reads the state with ``State.to_numpy``, one Taichi ``to_numpy``
launch per field (ten). On a loaded 2-core machine a launch costs ~0.3-0.6 ms, so at
B = 1 the observation took ~4 ms against ~0.7 ms for the 20 physics steps of a control
step. :class:`StateReader` copies the same fields into one float64 array in a single
launch (the mirror of ``Lanes.put_many``'s copy kernel) and unpacks them with the batch's
own ``Lanes.unpack``; :func:`observe` then runs the simulator's
:func:`taichi_vehicle.observe.observe` unchanged on that state, so the observation is the
same function of the same numbers (only the fields it reads are copied).

It relies on the lane fields' shape (``(n_packs, *trail)`` vectors of L lanes, as
``Lanes.field`` makes them). The env checks once, after compiling, that the state read
this way equals ``State.to_numpy()`` exactly, and falls back to ``Simulator.observe``
if it does not (or if anything here fails). A ``State.to_numpy`` in one launch in
``fields.py`` would make this module unnecessary.
"""

import numpy as np
import taichi as ti

# the fields observe() reads (State.to_numpy() also has L, diverged_step, max_penetration)
FIELDS = ("x", "v", "omega", "status", "wheel_normal_force", "steer_angle", "R")
INT_FIELDS = ("status",)


@ti.kernel
def _get_all(fields: ti.template(), offsets: ti.template(), L: ti.template(), flat: ti.types.ndarray()):
    """flat[offsets[k] + (linear index of I) * L + l] = fields[k][I][l] for every field."""
    for k in ti.static(range(len(fields))):
        f = ti.static(fields[k])
        for I in ti.grouped(f):
            lin = 0
            for d in ti.static(range(len(f.shape))):
                lin = lin * f.shape[d] + I[d]
            for j in ti.static(range(L)):
                flat[offsets[k] + lin * L + j] = ti.cast(f[I][j], ti.f64)


class StateReader:
    """``read()`` -> the entries of ``State.to_numpy()`` that the observation uses
    (``FIELDS``), in one launch."""

    def __init__(self, sim):
        st = sim.state
        self.lanes = st.lanes
        self.fields = tuple(getattr(st, k) for k in FIELDS)
        self.L = int(self.lanes.L)
        self.shapes, offsets, off = [], [], 0
        for f in self.fields:
            shape = tuple(f.shape) + (self.L,)
            if int(f.n) != self.L or tuple(f.shape)[0] != self.lanes.n_packs:
                raise ValueError("unexpected lane field layout")
            self.shapes.append(shape)
            offsets.append(off)
            off += int(np.prod(shape))
        self.offsets = tuple(offsets)
        self.size = off

    def read(self) -> dict:
        flat = np.empty(self.size, dtype=np.float64)
        _get_all(self.fields, self.offsets, self.L, flat)
        out = {}
        for name, shape, off in zip(FIELDS, self.shapes, self.offsets):
            a = self.lanes.unpack(flat[off:off + int(np.prod(shape))].reshape(shape))
            out[name] = a.astype(np.int32) if name in INT_FIELDS else a
        out["R"] = out["R"].reshape(-1, 5, 3, 3)
        return out


class _View:
    """What :func:`taichi_vehicle.observe.observe` reads of a simulator: ``state``
    (``to_numpy``), ``batch`` and ``time``."""

    def __init__(self, sim, state: dict):
        self.batch, self.time, self._state = sim.batch, sim.time, state
        self.state = self

    def to_numpy(self) -> dict:
        return self._state


def observe(sim, reader: StateReader) -> dict:
    from taichi_vehicle.observe import observe as sim_observe

    return sim_observe(_View(sim, reader.read()))


def matches(sim, reader: StateReader) -> bool:
    """Whether :func:`observe` equals ``Simulator.observe()`` here, bit for bit (dtype aside)."""
    a, b = observe(sim, reader), sim.observe()
    return set(a) == set(b) and all(
        np.array_equal(np.asarray(a[k], dtype=np.float64), np.asarray(b[k], dtype=np.float64), equal_nan=True)
        for k in b)
