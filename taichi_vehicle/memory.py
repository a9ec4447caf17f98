"""Memory needed by a batch, estimated before anything is allocated.

Measured on the development machine (cosine ground, 20 rim points, B = 65,536, peak RSS
growth from building the batch to the compiled simulator): 19.9 kB per vehicle in
float64, 16.3 kB in float32, most of it the builder's float64 NumPy arrays (rest
lengths, rim offsets and their temporaries), which grow with the rim points. The
estimate, ``B (1000 n_rim + 2000)`` bytes, is a little above that.

Heightmap terrains cost per grid node: the heights (8 bytes), the interpolation's node
data ``[h, hx, hy, hxy]`` (32) and the Simulator's field of it (32 in float64; 16 in
float32, plus a 16-byte float32 copy while it is loaded). Measured as the peak RSS growth
(``VmHWM`` after resetting it through ``/proc/self/clear_refs``) of ``Simulator(scene)``,
no kernel compiled: a 2000 x 2000 float64 ``.npy`` map, 74.4 bytes per node in float64 and
74.2 in float32 (181 and 128 before the loading was made lean); ``rough_terrain`` with 64
seeds (601 x 201 nodes each), 77 and 75. :data:`TERRAIN_BYTES_PER_NODE` is that, rounded
up. A sweep's reload builds the next chunk's terrains while the previous chunk's are
still held: another 47.5 (float64) and 60 (float32) bytes per node on top (112 and 94
before), so :data:`SWEEP_TERRAIN_BYTES_PER_NODE` is 136 (75 + 60, rounded up).
"""

from __future__ import annotations

import os

from .errors import MemoryLimitError




#: peak bytes per terrain grid node, from reading or generating it to the Simulator's field
TERRAIN_BYTES_PER_NODE = 80
#: the same within a sweep, where a reload holds the old chunk's terrains and the new ones
SWEEP_TERRAIN_BYTES_PER_NODE = 136


def estimate_bytes(n_vehicles: int, n_rim: int) -> int:
    return int(n_vehicles) * (1000 * int(n_rim) + 2000)


def terrain_bytes(n_nodes: int, per_node: int = TERRAIN_BYTES_PER_NODE) -> int:
    """Peak bytes of loading terrains of ``n_nodes`` grid nodes in all."""
    return int(n_nodes) * int(per_node)


def format_bytes(n: float) -> str:
    """``1.5 GiB``, ``12.3 MiB`` or ``800 KiB``."""
    for unit, size in (("GiB", 2**30), ("MiB", 2**20)):
        if n >= size:
            return f"{n / size:.1f} {unit}"
    return f"{n / 1024:.0f} KiB"


def available_bytes() -> int | None:
    """MemAvailable from /proc/meminfo (Linux), else None (then nothing is checked)."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def check_batch_memory(n_vehicles: int, n_rim: int, where: str = "", terrain_nodes: int = 0,
                       n_terrains: int = 0, hint: str | None = None) -> None:
    """Raise :class:`MemoryLimitError` if a batch would need more than the memory
    available now: its vehicles and, when ``terrain_nodes`` > 0, its ``n_terrains``
    heightmap terrains of ``terrain_nodes`` grid nodes in all (``hint``: what to change)."""
    vehicles = estimate_bytes(n_vehicles, n_rim)
    terrains = terrain_bytes(terrain_nodes)
    need, have = vehicles + terrains, available_bytes()
    if have is None or need <= have:
        return
    if terrain_nodes:
        raise MemoryLimitError(
            f"{where}{n_vehicles:,} vehicles with {n_rim} rim points and {n_terrains:,} terrain(s) "
            f"of {terrain_nodes:,} grid nodes in all need about {format_bytes(need)} (vehicles "
            f"{format_bytes(vehicles)}, terrains {format_bytes(terrains)} at {TERRAIN_BYTES_PER_NODE} "
            f"bytes per node), but {format_bytes(have)} of memory is available; "
            + (hint or "use fewer or smaller terrains, or fewer vehicles"))
    fits = max(1, int(have // max(1, estimate_bytes(1, n_rim))))
    raise MemoryLimitError(
        f"{where}{n_vehicles:,} vehicles with {n_rim} rim points need about "
        f"{need / 2**30:.1f} GiB, but {have / 2**30:.1f} GiB of memory is available; "
        f"use at most about {fits:,} vehicles (a sweep runs larger batches in chunks)")
