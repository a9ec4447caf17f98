"""The NumPy reference over several processes: the batch split into chunks, one
:class:`~taichi_vehicle.reference.numpy_step.NumpyReference` per worker process (the
benchmark's multi-process baseline, tools/bench.py)."""

from __future__ import annotations

import multiprocessing as mp
import resource
import time
import traceback

import numpy as np

from .numpy_step import NumpyReference, slice_batch

__all__ = ["ChunkedReference", "run_chunked", "peak_rss_bytes"]


def peak_rss_bytes() -> int:
    """Peak resident memory of this process (VmHWM; ``ru_maxrss`` where /proc is missing).
    A forked worker's figure includes the pages it shares with its parent."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def _worker(conn, scene, batch, dtype, kwargs):
    try:
        ref = NumpyReference(scene, batch, dtype=dtype, **kwargs)
        conn.send(("ready", None))
        while True:
            cmd, arg = conn.recv()
            if cmd == "step":
                t = time.perf_counter()
                ref.step(arg)
                conn.send(("ok", time.perf_counter() - t))
            elif cmd == "state":
                conn.send(("ok", ref.body_state()))
            elif cmd == "set_state":
                ref.set_state(*arg)
                conn.send(("ok", None))
            elif cmd == "contacts":
                conn.send(("ok", (ref.rim_contacts, ref.body_contacts, ref.wheel_contacts,
                                  ref.vehicle_contacts, ref.contact_steps)))
            elif cmd == "rss":
                conn.send(("ok", peak_rss_bytes()))
            elif cmd == "nbytes":
                conn.send(("ok", ref.state_nbytes()))
            elif cmd == "close":
                conn.send(("ok", None))
                break
    except Exception as exc:  # report, do not hang the parent
        conn.send(("error", f"{exc!r}\n{traceback.format_exc()}"))
    finally:
        conn.close()


class ChunkedReference:
    """The batch split into ``processes`` contiguous chunks, each stepped by a
    :class:`NumpyReference` in its own process. ``step(n)`` returns the wall time
    from sending the command to the last chunk's reply."""

    def __init__(self, scene, batch, dtype=np.float64, processes: int = 2,
                 start_method: str | None = None, **kwargs):
        start_method = start_method or ("fork" if "fork" in mp.get_all_start_methods() else "spawn")
        ctx = mp.get_context(start_method)
        self.B = batch.n_vehicles
        self.chunks = [c for c in np.array_split(np.arange(self.B), max(1, processes)) if len(c)]
        self.conns, self.procs = [], []
        for c in self.chunks:
            parent, child = ctx.Pipe()
            p = ctx.Process(target=_worker, args=(child, scene, slice_batch(batch, c), dtype, kwargs),
                            daemon=True)
            p.start()
            child.close()
            self.conns.append(parent)
            self.procs.append(p)
        for c in self.conns:
            self._reply(c)

    @staticmethod
    def _reply(conn):
        tag, value = conn.recv()
        if tag == "error":
            raise RuntimeError(f"NumPy reference worker failed: {value}")
        return value

    def _all(self, cmd, args=None):
        for c, a in zip(self.conns, args or [None] * len(self.conns)):
            c.send((cmd, a))
        return [self._reply(c) for c in self.conns]

    def step(self, n_steps: int) -> float:
        t = time.perf_counter()
        self._all("step", [int(n_steps)] * len(self.conns))
        return time.perf_counter() - t

    def body_state(self) -> dict:
        parts = self._all("state")
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}

    def set_state(self, x, v, L, R):
        self._all("set_state", [(x[c], v[c], L[c], R[c]) for c in self.chunks])

    def contact_counts(self):
        return [sum(t) for t in zip(*self._all("contacts"))]

    def peak_rss_bytes(self) -> list[int]:
        return self._all("rss")

    def state_nbytes(self) -> int:
        return int(sum(self._all("nbytes")))

    def close(self):
        if not self.procs:
            return
        try:
            self._all("close")
        except (EOFError, BrokenPipeError, OSError):
            pass
        for p in self.procs:
            p.join(timeout=10)
            if p.is_alive():
                p.terminate()
                p.join()
        self.procs, self.conns = [], []

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass


def run_chunked(scene, batch, n_steps: int, processes: int = 2, dtype=np.float64,
                start_method: str | None = None, **kwargs) -> dict:
    """Step ``batch`` ``n_steps`` steps split over ``processes`` processes; return the
    final ``body_state()`` plus ``wall_s`` (the stepping's wall time, start-up excluded)."""
    with ChunkedReference(scene, batch, dtype, processes, start_method, **kwargs) as ref:
        wall = ref.step(n_steps)
        out = ref.body_state()
    out["wall_s"] = wall
    return out
