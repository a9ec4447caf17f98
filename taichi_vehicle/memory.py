"""Memory needed by a batch, estimated before anything is allocated.

Measured on the development machine (cosine ground, 20 rim points, B = 65,536, peak RSS
growth from building the batch to the compiled simulator): 19.9 kB per vehicle in
float64, 16.3 kB in float32, most of it the builder's float64 NumPy arrays (rest
lengths, rim offsets and their temporaries), which grow with the rim points. The
estimate, ``B (1000 n_rim + 2000)`` bytes, is a little above that.
"""

from __future__ import annotations

import os


class MemoryLimitError(ValueError):
    """A batch that would not fit in the memory available; the message gives both."""


def estimate_bytes(n_vehicles: int, n_rim: int) -> int:
    return int(n_vehicles) * (1000 * int(n_rim) + 2000)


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


def check_batch_memory(n_vehicles: int, n_rim: int, where: str = "") -> None:
    """Raise :class:`MemoryLimitError` if a batch would need more than the memory
    available now."""
    need, have = estimate_bytes(n_vehicles, n_rim), available_bytes()
    if have is not None and need > have:
        fits = max(1, int(have // max(1, estimate_bytes(1, n_rim))))
        raise MemoryLimitError(
            f"{where}{n_vehicles:,} vehicles with {n_rim} rim points need about "
            f"{need / 2**30:.1f} GiB, but {have / 2**30:.1f} GiB of memory is available; "
            f"use at most about {fits:,} vehicles (a sweep runs larger batches in chunks)")
