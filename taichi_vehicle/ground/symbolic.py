"""The SymPy form of a parsed ground expression, its checks, its gradient, and the hoisting
of parameter-only subexpressions.

While the SymPy form is built, node by node, an exact coefficient beyond float64
(``(1e200*x)**2`` written with integers) is refused at once, so SymPy never computes an
integer beyond ~64 * 1100 bits (``9**9**9`` is refused in microseconds). Then the SymPy
form of H and of its gradient must be finite and real: no ``zoo`` (``z - 1/(x-x)``: SymPy
simplifies ``x - x`` to 0), ``oo``, ``nan`` or ``I`` (``sqrt(-x**2)`` is ``I*Abs(x)``), and
no coefficient beyond float64 (``1e300*x*1e300``); and H must depend on z (``"z - z + x"``
is refused: the ground is the surface H(x, y, z) = 0 with H < 0 below it).
These SymPy checks run in :func:`parse_ground` unless the generated module of the
expression is already in the cache (it was checked when it was written; a warm start then
never imports SymPy), or on first use of :attr:`GroundExpr.H`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import math

from .errors import _Problem, _text
from .grammar import _N
from .syntax import _parse
from .rules import _TI_FUNCS, COORDS, HEIGHTMAP, _sympy

if TYPE_CHECKING:                  # GroundExpr (parse.py) builds its SymPy form with this module
    from .parse import GroundExpr


_SYMBOLIC: dict = {}


def _symbolic_form(src: str, param_names: tuple) -> dict:
    """``{H, grad, symbols}`` of a parsed expression, checked (memoised: the scene is
    validated, then compiled, with the same expression); raises :class:`_Problem`."""
    hit = _SYMBOLIC.get((src, param_names))
    if hit is not None:
        return hit
    sp = _sympy()[0]
    tree = _parse(src, param_names)
    syms = {n: sp.Symbol(n, real=True) for n in COORDS + param_names + HEIGHTMAP}
    H = _to_sympy(tree, syms)
    bad = _defect(H)
    if bad:
        raise _locate(tree, syms, bad, lambda e: _defect(e))
    grad = tuple(_diff(H, syms[c]) for c in COORDS)
    hm = syms[HEIGHTMAP[0]]
    if hm in H.free_symbols:        # chain rule: d/dx H(x, y, z, h(x, y)) = H_x + H_h h_x
        dh = _diff(H, hm)
        grad = (grad[0] + dh * syms[HEIGHTMAP[1]], grad[1] + dh * syms[HEIGHTMAP[2]], grad[2])
    for c, d in zip(COORDS, grad):
        bad = _defect(d)
        if bad:
            raise _locate(tree, syms, f"its gradient dH/d{c} contains {bad}",
                          lambda e, s=syms[c]: _defect(_diff(e, s)), "from")
    if syms["z"] not in H.free_symbols or grad[2] == 0:
        raise _Problem(f"H does not depend on z (SymPy simplifies it to {_text(H, 80)}): the "
                       "ground is the surface H(x, y, z) = 0 (H < 0 below it), e.g. "
                       "H = \"z - sin(x)\" for z = sin(x)")
    form = {"H": H, "grad": grad, "symbols": syms}
    if len(_SYMBOLIC) >= 32:
        _SYMBOLIC.pop(next(iter(_SYMBOLIC)))
    _SYMBOLIC[(src, param_names)] = form
    return form


def _diff(e, s):
    sp = _sympy()[0]
    if e.is_Add:            # term by term: ~2x faster than Add.diff for long sums
        return sp.Add(*[a.diff(s) for a in e.args])
    return e.diff(s)


def _to_sympy(n: _N, syms: dict, memo: dict | None = None):
    """The SymPy form of a checked tree (``memo``: id(node) -> form of every node)."""
    sp, funcs, consts = _sympy()
    k = n.kind
    if k == "num":
        e = sp.Integer(n.a) if isinstance(n.a, int) else sp.Float(n.a)
    elif k == "name":
        e = syms[n.a] if n.a in syms else consts[n.a]
    else:
        kids = [_to_sympy(c, syms, memo) for c in n.kids]
        if k == "neg":
            e = -kids[0]
        elif k == "add":
            e = sp.Add(*[v if s == "+" else -v for s, v in zip(n.a, kids)])
        elif k == "mul":
            if all(op == "*" for op in n.a):
                e = sp.Mul(*kids)
            else:
                e = sp.Mul(*[v if op == "*" else sp.Pow(v, -1) for op, v in zip(n.a, kids)])
        elif k == "pow":
            e = sp.Pow(*kids)
        elif n.a == "heightmap":
            e = syms[HEIGHTMAP[0]]
        else:
            e = funcs[n.a](*kids)
        _check_coefficients(e, n)
    if memo is not None:
        memo[id(n)] = e
    return e


_MAX_BITS = 1100        # float64 ends at 2**1024


def _check_coefficients(e, n: _N):
    """Refuse an exact coefficient SymPy made beyond float64's range (``(c*x)**64`` is
    ``c**64 * x**64``): checked node by node, so no integer grows past ~64 * 1100 bits."""
    args = (e,) if e.is_Number else e.args if e.is_Mul or e.is_Add or e.is_Pow else ()
    for a in args:
        if a.is_Rational and max(abs(a.p), a.q).bit_length() > _MAX_BITS:
            raise _Problem(f"the number {_text(a)}, beyond float64 (+-1.8e308), in", n.start, n.end,
                           " (SymPy's exact form of it has this coefficient)")


def _unique(*exprs):
    """Each distinct node of the SymPy expressions once (they share subtrees, which a
    tree walk would visit again and again)."""
    seen, stack = set(), list(exprs)
    while stack:
        e = stack.pop()
        if id(e) in seen:
            continue
        seen.add(id(e))
        yield e
        stack.extend(e.args)


def _defect(e) -> str | None:
    """Why the SymPy expression ``e`` cannot be printed as finite real float code."""
    sp = _sympy()[0]
    S = sp.S
    for a in _unique(e):
        if a is S.ComplexInfinity:
            return "a division by zero (SymPy's zoo, complex infinity)"
        if a is S.NaN:
            return "an undefined value (SymPy's nan, e.g. 0/0 or 0*oo)"
        if a is S.Infinity or a is S.NegativeInfinity:
            return "an infinity (SymPy's oo)"
        if a is S.ImaginaryUnit:
            return "an imaginary number (SymPy's I): it is not real"
        if a.is_Number:
            try:
                ok = math.isfinite(float(a))
            except (OverflowError, TypeError, ValueError):
                ok = False
            if not ok:
                return f"the number {_text(a, 40)}, beyond float64 (+-1.8e308)"
        elif a.is_Function and type(a).__name__ not in _TI_FUNCS:
            return f"the function {type(a).__name__}, which has no code form"
    return None


def _locate(tree: _N, syms: dict, what: str, bad, how: str = "in") -> _Problem:
    """The smallest subexpression of ``tree`` whose SymPy form is ``bad``."""
    memo: dict = {}
    _to_sympy(tree, syms, memo)
    stack, order = [tree], []
    while stack:                         # post-order: kids before parents
        n = stack.pop()
        order.append(n)
        stack.extend(n.kids)
    for n in reversed(order):
        e = memo[id(n)]
        if bad(e):
            if how == "from":
                return _Problem(f"{what}, from", n.start, n.end)
            return _Problem(f"{what} in", n.start, n.end,
                            f" (SymPy simplifies it to {_text(e)})")
    return _Problem(what)


def hoist_parameters(g: GroundExpr):
    """Split H and its gradient into parameter-only subexpressions q_i (computed once per
    vehicle, e.g. tan(angle*pi/180)) and point expressions of x, y, z and q.

    Returns ``(q_exprs, H, grad)`` with the q's as SymPy expressions of the parameters."""
    sp = _sympy()[0]
    params = {g.symbols[n] for n in g.param_names}
    qs: dict = {}

    def walk(e):
        if e.is_Atom:
            return e
        if e.free_symbols and e.free_symbols <= params:
            if e not in qs:
                qs[e] = sp.Symbol(f"q_{len(qs)}", real=True)
            return qs[e]
        return e.func(*[walk(a) for a in e.args])

    H = walk(g.H)
    grad = tuple(walk(d) for d in g.grad)
    # bare parameters used directly also go through q, so the point code only sees q
    for n in g.param_names:
        sym = g.symbols[n]
        if any(sym in e.free_symbols for e in (H, *grad)):
            q = qs.setdefault(sym, sp.Symbol(f"q_{len(qs)}", real=True))
            H, grad = H.subs(sym, q), tuple(d.subs(sym, q) for d in grad)
    return list(qs), H, grad
