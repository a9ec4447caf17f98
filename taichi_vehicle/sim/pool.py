"""One compile per kind: pools of fields, and the kernel compiled over them, shared by Simulators.

Taichi compiles a kernel for the very fields it reads: a Simulator with fields of its own
compiles again, and fields sized by the batch put the batch size into the compile key (the
offline cache's too). A :class:`Pool` holds the fields of one *kind* of batch, everything the
compiled kernel depends on (the precision, the lane width, the :class:`KernelSpec`, the
ground, the shapes of the control schedules, ground parameters and points; see
``Simulator._kind``), for a *capacity* of packs (:func:`capacity_class`: room for at least
:data:`MIN_VEHICLES` vehicles, then powers of two), and the :class:`~taichi_vehicle.sim.kernel.StepKernel` compiled over
them. A Simulator leases packs ``[p0, p0 + n_packs)`` and launches the pool's kernel over them
(the kernel takes the range as arguments): the second Simulator of a kind compiles nothing, and
every batch size of one capacity class gives the same compile key, so a new process finds it
in Taichi's offline cache.

Where a pool has no free range left for a new batch, the batch shares packs with another: a
lease's values are in the fields while it is *resident*; before a batch touches its packs
(:meth:`Lease.acquire`, called by every transfer and launch), each other lease resident there
is saved to host memory and the batch's own saved values put back, exactly (one launch each
way). Batches that alternate in the same packs pay that copy at each switch.

Heightmap grounds get a private pool of exactly their packs (the terrain's node table is the
batch's own). The pools live with Taichi's runtime: a new ``ti.init`` drops them with the fields.
"""

from __future__ import annotations

import taichi as ti

from .packing import Lanes

#: the smallest capacity of a shared pool, in vehicles (64 packs of 8 lanes, 512 of 1)
MIN_VEHICLES = 512


def capacity_class(n_packs: int, lanes: int) -> int:
    """The capacity, in packs of ``lanes`` vehicles, of the pool for a batch of ``n_packs``
    packs: room for :data:`MIN_VEHICLES` vehicles, doubled until the batch fits."""
    cap = max(1, -(-MIN_VEHICLES // int(lanes)))
    while cap < n_packs:
        cap *= 2
    return cap


class Lease:
    """Packs ``[p0, p0 + n_packs)`` of a pool, lent to one batch."""

    def __init__(self, pool: "Pool", p0: int, n_packs: int):
        self.pool, self.p0, self.n_packs = pool, int(p0), int(n_packs)
        self.resident = False
        self.saved = None              # the batch's values while another lease holds its packs

    def overlaps(self, other: "Lease") -> bool:
        return self.p0 < other.p0 + other.n_packs and other.p0 < self.p0 + self.n_packs

    def acquire(self) -> None:
        """Make this batch's values the ones in its packs."""
        if not self.resident:
            self.pool.make_resident(self)


class Pool:
    """The fields of one kind of batch for ``lanes.capacity`` packs, and their kernel.

    ``parts``: the :class:`~taichi_vehicle.sim.fields.Bound` objects holding the per-vehicle
    lane fields (Model, State, Control, the coupled spokes' fields), which each batch sees
    through ``bound(its lanes)``; ``kernel``: the StepKernel over them; ``frames``: the frame
    records' length (launch size)."""

    def __init__(self, lanes: Lanes, parts: dict, kernel, frames: int, terrain=None):
        self.lanes, self.parts, self.kernel, self.frames = lanes, parts, kernel, int(frames)
        self.terrain = terrain
        self.fields = [f for p in parts.values() if p is not None for f in p.lane_fields()]
        self.leases: list[Lease] = []
        self.swaps = 0                 # leases saved to host memory so far

    @property
    def capacity(self) -> int:
        return self.lanes.capacity

    def lease(self, n_packs: int) -> Lease:
        """Lend ``n_packs`` packs: the first free range, else packs shared from 0."""
        if n_packs > self.capacity:
            raise ValueError(f"a batch of {n_packs} packs in a pool of {self.capacity}")
        p0, taken = 0, sorted(self.leases, key=lambda a: a.p0)
        for a in taken:
            if a.p0 - p0 >= n_packs:
                break
            p0 = max(p0, a.p0 + a.n_packs)
        if p0 + n_packs > self.capacity:
            p0 = 0                     # no free range: share, saving and restoring at switches
        lease = Lease(self, p0, n_packs)
        self.leases.append(lease)
        return lease

    def release(self, lease: Lease) -> None:
        """The batch is gone: its packs are free again."""
        if lease in self.leases:
            self.leases.remove(lease)
        lease.saved, lease.resident = None, False

    def _range(self, lease: Lease) -> Lanes:
        return Lanes(lease.n_packs * self.lanes.L, self.lanes.L, lease.p0, self.capacity)

    def make_resident(self, lease: Lease) -> None:
        """Save every other resident lease in ``lease``'s packs, then put its values back."""
        for other in self.leases:
            if other is not lease and other.resident and other.overlaps(lease):
                other.saved = self._range(other).get_raw(self.fields)
                other.resident = False
                self.swaps += 1
        if lease.saved is not None:
            self._range(lease).put_raw(self.fields, lease.saved)
            lease.saved = None
        lease.resident = True


def registry() -> dict:
    """The shared pools of this Taichi runtime, by (kind, capacity)."""
    rt = ti.lang.impl.get_runtime()
    pools = getattr(rt, "_taichi_vehicle_pools", None)
    if pools is None:
        pools = rt._taichi_vehicle_pools = {}
    return pools


def pool_for(kind, n_packs: int, lanes: int, make, shared: bool = True) -> Pool:
    """The pool of ``kind`` for a batch of ``n_packs`` packs of ``lanes``, made by
    ``make(capacity)`` if this runtime has none yet; ``shared=False``: a private pool of
    exactly ``n_packs``."""
    if not shared:
        return make(n_packs)
    cap = capacity_class(n_packs, lanes)
    pools = registry()
    pool = pools.get((kind, cap))
    if pool is None:
        pool = pools[(kind, cap)] = make(cap)
    return pool
