"""The syntax of a ground expression: its checked tree (:func:`_parse`: the grammar's tree with
the limits and constant folding of :mod:`~taichi_vehicle.ground.parse`'s rules) and its
canonical text (spacing and redundant parentheses removed), which names compiled code."""

from __future__ import annotations

import functools
import math

from .errors import _Problem
from .grammar import _N, _diagnose, _Parser, _tokens, _Unexpected
from .rules import CONSTANTS, COORDS, MAX_CHARS, MAX_EXPONENT, MAX_EXPONENT_PRODUCT, _CONST_VALUES, _MATH


@functools.lru_cache(maxsize=256)
def _parse(src: str, param_names: tuple) -> _N:
    """The checked tree of ``src`` (already stripped); raises :class:`_Problem`."""
    if len(src) > MAX_CHARS:
        raise _Problem(f"too long: {len(src)} characters, more than MAX_CHARS = {MAX_CHARS}")
    names = set(COORDS) | set(param_names)
    allowed = sorted(names | set(CONSTANTS))
    toks = _tokens(src)
    if toks is None:
        raise _diagnose(src, None, names, allowed)
    try:
        tree = _Parser(src, toks, names, allowed).parse()
    except _Unexpected as exc:
        raise _diagnose(src, exc.tok, names, allowed) from None
    used: set = set()
    _fold(tree, 1.0, used)
    unused = [n for n in param_names if n not in used]
    if unused:
        raise _Problem(f"parameter(s) {', '.join(unused)} given but not used")
    if "z" not in used:
        raise _Problem("H does not depend on z: the ground is the surface H(x, y, z) = 0 "
                       "(H < 0 below it), e.g. H = \"z - sin(x)\" for z = sin(x)")
    return tree


def _fold(n: _N, power: float, used: set):
    """The float64 value of a constant node (None where it depends on x, y, z or a
    parameter), after checking exponents against the limits; collects the names used.
    ``power`` is the product of the constant exponents of the powers ``n`` is in the base of."""
    k = n.kind
    if k == "num":
        return float(n.a)
    if k == "name":
        used.add(n.a)
        return _CONST_VALUES.get(n.a)
    if k == "pow":
        base, ex = n.kids
        ev = _fold(ex, 1.0, used)
        if ev is not None and abs(ev) > MAX_EXPONENT:
            raise _Problem(f"exponent {ev:.6g} larger than MAX_EXPONENT = {MAX_EXPONENT} in "
                           "magnitude:", n.start, n.end)
        power *= max(1.0, abs(ev)) if ev is not None else 1.0
        if power > MAX_EXPONENT_PRODUCT:
            raise _Problem(f"nested powers with exponents multiplying to {power:.6g}, more than "
                           f"MAX_EXPONENT_PRODUCT = {MAX_EXPONENT_PRODUCT}:", n.start, n.end)
        bv = _fold(base, power, used)
        if bv is None or ev is None:
            return None
        return _value(lambda: bv ** ev, n)
    vals = [_fold(c, power, used) for c in n.kids]
    if any(v is None for v in vals):
        if k in ("add", "mul") and vals[0] is not None and vals[1] is not None:
            m = next(i for i, v in enumerate(vals) if v is None)     # a constant prefix is a
            head = _N(k, n.a[:m], n.kids[:m], n.start, n.kids[m - 1].end)   # subexpression
            _fold(head, power, set())
        return None
    if k == "neg":
        return -vals[0]
    if k == "call":
        return _value(lambda: _MATH[n.a](*vals), n)
    if k == "add":
        return _value(lambda: math.fsum(v if s == "+" else -v for s, v in zip(n.a, vals)), n)

    def product():
        r = vals[0]
        for op, v in zip(n.a[1:], vals[1:]):
            r = r * v if op == "*" else r / v
        return r
    return _value(product, n)


def _value(fn, n: _N) -> float:
    try:
        v = fn()
    except ZeroDivisionError:
        raise _Problem("division by zero in the constant", n.start, n.end) from None
    except OverflowError:
        v = math.inf
    except ValueError:
        raise _Problem("the constant is undefined (math domain error):", n.start, n.end) from None
    if isinstance(v, complex):
        raise _Problem("the constant is not a real number:", n.start, n.end)
    if math.isnan(v):
        raise _Problem("the constant is undefined (not a number):", n.start, n.end)
    if not math.isfinite(v):
        raise _Problem("the constant overflows float64 (beyond +-1.8e308):", n.start, n.end)
    return v


def _canonical(n: _N) -> str:
    """The tree as text, without spacing or parentheses (what :attr:`GroundExpr.key` hashes)."""
    if n.kind == "num":
        return f"{type(n.a).__name__[0]}{n.a!r}"
    if n.kind == "name":
        return n.a
    head = n.a if n.kind == "call" else n.kind + ("".join(n.a) if n.a else "")
    return f"{head}(" + ",".join(_canonical(c) for c in n.kids) + ")"
