"""Errors of ground expressions: :class:`GroundExpressionError` and the located problem
(:class:`_Problem`) that the parser and the checks raise, with its message helpers."""

from __future__ import annotations

import math


from ..errors import GroundExpressionError  # noqa: F401 (raised by the ground's checks)


def _short(text: str, n: int) -> str:
    return text if len(text) <= n else f"{text[:n - 20]}... ({len(text)} characters)"


def _text(e, n: int = 60) -> str:
    """A SymPy object as (short) text; Python refuses to print integers of more than
    4300 digits, which nested powers can make."""
    if getattr(e, "is_Rational", False) and max(abs(e.p), e.q).bit_length() > 1000:
        return f"~10**{round((abs(e.p).bit_length() - e.q.bit_length()) * math.log10(2))}"
    try:
        return _short(str(e), n)
    except ValueError:
        return "(an expression with a number too long to print)"


class _Problem(Exception):
    """What is wrong and where (character offsets into the stripped source); turned into
    a :class:`GroundExpressionError` by :meth:`error`, which knows the scene key."""

    def __init__(self, what: str, start: int | None = None, end: int | None = None,
                 extra: str = ""):
        super().__init__(what)
        self.what, self.start, self.end, self.extra = what, start, end, extra

    def error(self, where: str, src: str) -> GroundExpressionError:
        at = token = ""
        if self.start is not None:
            seg = src[self.start:self.end] if self.end is not None else ""
            token = f" '{_short(seg, 80)}'" if seg else ""
            line = src.count("\n", 0, self.start) + 1
            col = self.start - (src.rfind("\n", 0, self.start) + 1) + 1
            at = f" at line {line}, column {col}" if "\n" in src else f" at column {col}"
        return GroundExpressionError(
            f"{where}: {self.what}{token}{at} in H = \"{_short(src, 160)}\"{self.extra}")
