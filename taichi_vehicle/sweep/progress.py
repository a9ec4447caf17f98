"""Progress of a long loop on stderr: a tqdm bar on a terminal, plain lines elsewhere.

On a terminal (``file.isatty()``) :class:`Progress` draws a tqdm bar. Anywhere else (CI
logs, a pipe, a notebook) a bar would either be dropped or fill the log with carriage
returns, so it prints plain lines instead, at a modest rate: one when it starts, then at
most one every ``interval`` seconds, one when the total is reached and, if anything changed
since, one when closed::

    cosine_sweep: 0% 0/4096 veh, elapsed 00:00; 0/4 chunks
    cosine_sweep: 24% 1000/4096 veh, 49.8 veh/s, elapsed 00:20, ETA 01:02; 0/4 chunks
    cosine_sweep: 100% 4096/4096 veh, 48.7 veh/s, elapsed 01:24, ETA 00:00; 4/4 chunks, 3.87 M vehicle-steps/s

``quiet=True`` prints nothing at all. Usage::

    p = Progress(total=n_frames, unit="frame", desc="cosine_wave", quiet=args.quiet)
    for ...:
        p.update(k)
    p.close()            # or: with Progress(...) as p: ...

:class:`SweepProgress` is the sweep's: vehicles, with the chunks done and the
vehicle-steps per second after every line.
"""

from __future__ import annotations

import sys
import time

INTERVAL_S = 10.0


def _hms(s: float) -> str:
    s = int(max(s, 0.0))
    h, rem = divmod(s, 3600)
    m, s = divmod(rem, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m:02d}:{s:02d}"


def _count(x: float) -> str:
    return str(int(x + 1e-9)) if x == x else "?"


def _rate(r: float) -> str:
    return f"{r:.0f}" if r >= 100 else f"{r:.3g}"


class Progress:
    """Progress towards ``total`` (in ``unit``s): ``update(n)`` adds n (a float is fine),
    ``set_postfix(text)`` sets a text shown after the counts, ``close()`` ends it.

    ``file`` (default: ``sys.stderr`` when created) gets the output; ``tty`` (default:
    ``file.isatty()``) chooses the tqdm bar over plain lines; ``interval`` is the least
    time between two plain lines, in s; further keywords go to ``tqdm`` (e.g. ``bar_format``).
    """

    def __init__(self, total: float, unit: str = "it", desc: str | None = None, quiet: bool = False, *,
                 initial: float = 0, postfix: str = "", interval: float = INTERVAL_S, file=None,
                 tty: bool | None = None, **tqdm_kwargs):
        self.total = total
        self.unit = unit
        self.desc = desc
        self.quiet = quiet
        self.interval = interval
        self.file = sys.stderr if file is None else file
        self.initial = initial
        self.n = initial
        self.postfix = postfix
        self.closed = False
        self.t0 = time.monotonic()
        self.bar = None
        self._printed = None              # what the last plain line showed
        self._done_printed = False
        self._last = self.t0
        if quiet:
            return
        if tty is None:
            try:
                tty = bool(self.file.isatty())
            except (AttributeError, ValueError):
                tty = False
        if tty:
            from tqdm import tqdm
            self.bar = tqdm(total=total, initial=initial, unit=unit, desc=desc, file=self.file,
                            dynamic_ncols=True, **tqdm_kwargs)
            if postfix:
                self.bar.set_postfix_str(postfix)
        else:
            self._line()

    @property
    def plain(self) -> bool:
        """True when it prints plain lines (neither quiet nor a tqdm bar)."""
        return not self.quiet and self.bar is None

    def update(self, n: float = 1) -> None:
        if self.closed:
            return
        self.n += n
        if self.bar is not None:
            self.bar.update(n)
        elif self.plain:
            now = time.monotonic()
            done = bool(self.total) and self.n >= self.total
            if (done and not self._done_printed) or now - self._last >= self.interval:
                self._line(now)
                self._done_printed = done

    def set_postfix(self, text: str) -> None:
        self.postfix = text
        if self.bar is not None:
            self.bar.set_postfix_str(text)

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        if self.bar is not None:
            self.bar.close()
        elif self.plain and self._printed != self._state():
            self._line()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ plain lines
    def _state(self) -> tuple:
        return _count(self.n), self.postfix

    def text(self, now: float | None = None) -> str:
        """The plain line for the progress so far."""
        now = time.monotonic() if now is None else now
        dt = now - self.t0
        parts = []
        if self.total:
            parts.append(f"{100.0 * min(self.n / self.total, 1.0):.0f}% "
                         f"{_count(self.n)}/{_count(self.total)} {self.unit}")
        else:
            parts.append(f"{_count(self.n)} {self.unit}")
        rate = (self.n - self.initial) / dt if dt > 0 else 0.0     # in this run
        if rate > 0:
            parts.append(f"{_rate(rate)} {self.unit}/s")
        parts.append(f"elapsed {_hms(dt)}")
        if rate > 0 and self.total:
            parts.append(f"ETA {_hms(max(self.total - self.n, 0) / rate)}")
        line = ", ".join(parts)
        if self.desc:
            line = f"{self.desc}: {line}"
        if self.postfix:
            line += f"; {self.postfix}"
        return line

    def _line(self, now: float | None = None) -> None:
        now = time.monotonic() if now is None else now
        print(self.text(now), file=self.file, flush=True)
        self._last = now
        self._printed = self._state()


class SweepProgress:
    """A sweep's progress, in vehicles: ``vehicles(n)`` while a chunk runs (fractions
    allowed), ``chunk_done(result)`` when one is finished (its vehicles then count as
    done exactly), ``close()``."""

    BAR_FORMAT = ("{desc}: {percentage:3.0f}%|{bar}| {n:.0f}/{total_fmt} veh "
                  "[{elapsed}<{remaining}, {rate_fmt}{postfix}]")

    def __init__(self, total: int, initial: int = 0, quiet: bool = False, desc: str = "sweep",
                 chunks: int | None = None, chunks_done: int = 0, **kwargs):
        self.chunks = chunks
        self.chunks_done = chunks_done
        self.exact = initial              # vehicles of the finished chunks
        self.steps = 0
        self.t0 = time.perf_counter()
        self.p = Progress(total, "veh", desc, quiet, initial=initial, postfix=self._chunks_text(),
                          smoothing=0.1, bar_format=self.BAR_FORMAT, **kwargs)

    def _chunks_text(self) -> str:
        return "" if self.chunks is None else f"{self.chunks_done}/{self.chunks} chunks"

    def vehicles(self, n: float) -> None:
        # only chunk_done completes the total (its line then shows every chunk done)
        n = min(n, self.p.total - 0.5 - self.p.n)
        if n > 0:
            self.p.update(n)

    def chunk_done(self, res: dict) -> None:
        self.chunks_done += 1
        self.exact += len(res["diverged"])
        self.steps += int(res["vehicle_steps"])
        dt = time.perf_counter() - self.t0
        rate = f"{self.steps / max(dt, 1e-9) / 1e6:.2f} M vehicle-steps/s"
        self.p.set_postfix(", ".join(t for t in (self._chunks_text(), rate) if t))
        self.p.update(self.exact - self.p.n)

    def close(self) -> None:
        self.p.close()
