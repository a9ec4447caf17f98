"""Printing of a ground's SymPy form as Taichi (:func:`taichi_source`) and NumPy
(:func:`numpy_function`) source: common-subexpression elimination and the chain-splitting
printer.

Generated code: each statement holds at most ``STMT_TERMS`` = 8 operands of a chain,
nests at most ``STMT_DEPTH`` = 24 deep and a subexpression longer than ``STMT_CHARS`` =
300 characters becomes a temporary of its own, so lines stay far below the 9,999
characters at which Taichi's frontend re-wraps (and then mis-indexes, the ``IndexError``
that a 150-term sum gave) and Taichi's recursive AST transformer stays shallow. A
1,000-term sum ``0.001*sin(1*x) + ... + 1.0*sin(1000*x)`` (``MAX_NODES`` allows ~1,600
such terms) compiles and runs. Measured on the 2-core development CPU with empty caches:
~3.5 s of SymPy checks in :func:`parse_ground`, ~5.5 s to differentiate, CSE and print
it, and ~27 s (float64) or ~32 s (float32) for Taichi/LLVM to compile the simulator
kernel and take 10 steps, against ~2.4 s for a one-term ground; later starts load the
module and the kernel from the caches. In float32, ``fast_trig`` (polynomial sin/cos)
applies only up to ``FAST_TRIG_MAX_CALLS`` = 64 sin/cos calls in the gradient function:
inlining 2,000 of them made the same compile take more than 10 minutes.
"""

from __future__ import annotations

import math

from .errors import GroundExpressionError, _short, _text
from .parse import GroundExpr
from .rules import _NP_FUNCS, _TI_FUNCS, COORDS, HEIGHTMAP, _sympy
from .symbolic import _unique, hoist_parameters

STMT_TERMS = 8
STMT_DEPTH = 24
STMT_CHARS = 300
FAST_TRIG_MAX_CALLS = 64


class _Printer:
    """Prints SymPy expressions as Taichi (``backend='ti'``) or NumPy source, in
    statements of bounded size: a chain of more than ``STMT_TERMS`` operands is summed
    (multiplied) in groups, and an operand nesting deeper than ``STMT_DEPTH`` or longer
    than ``STMT_CHARS`` characters is first assigned to a temporary ``{prefix}{i}``
    (appended to ``lines``)."""

    def __init__(self, names: dict, backend: str, prefix: str, indent: str):
        self.names, self.backend, self.prefix, self.indent = names, backend, prefix, indent
        self.funcs = _TI_FUNCS if backend == "ti" else _NP_FUNCS
        self.sqrt = "ti.sqrt" if backend == "ti" else "np.sqrt"
        self.lines: list[str] = []
        self.n = 0

    def __call__(self, expr) -> str:
        return self._p(expr)[0]

    def _temp(self, text: str) -> tuple[str, int]:
        name = f"{self.prefix}{self.n}"
        self.n += 1
        self.lines.append(f"{self.indent}{name} = {text}")
        return name, 1

    def _kid(self, expr) -> tuple[str, int]:
        s, d = self._p(expr)
        return self._temp(s) if d > STMT_DEPTH or len(s) > STMT_CHARS else (s, d)

    def _chain(self, parts: list, op: str) -> tuple[str, int]:
        """``a op b op ...`` (no parentheses around it) of printed operands, grouped into
        temporaries of ``STMT_TERMS`` operands when longer."""
        while len(parts) > STMT_TERMS:
            parts = [self._temp(self._chain(parts[i:i + STMT_TERMS], op)[0])
                     for i in range(0, len(parts), STMT_TERMS)]
        return f" {op} ".join(s for s, _ in parts), len(parts) - 1 + max(d for _, d in parts)

    def _p(self, expr) -> tuple[str, int]:
        sp = _sympy()[0]
        if expr.is_Symbol:
            return self.names[expr.name], 2
        if expr is sp.pi:
            return repr(float(sp.pi)), 2
        if expr is sp.E:
            return repr(float(sp.E)), 2
        if expr.is_Integer or expr.is_Float or expr.is_Rational:
            try:
                v = float(expr)
            except OverflowError:
                v = math.inf
            if not math.isfinite(v):
                raise GroundExpressionError(f"cannot print the number {_text(expr, 40)}: "
                                            "beyond float64")
            return f"({v!r})", 2
        if expr.is_Add:
            s, d = self._chain([self._kid(a) for a in expr.args], "+")
            return "(" + s + ")", d
        if expr.is_Mul:
            num, den = [], []
            for a in expr.args:
                if a.is_Pow and a.exp.is_Number and a.exp < 0:
                    den.append(sp.Pow(a.base, -a.exp))
                elif a.is_Rational and not a.is_Integer:
                    num.append(sp.Integer(a.p))
                    den.append(sp.Integer(a.q))
                else:
                    num.append(a)
            top, dt = self._chain([self._kid(a) for a in num], "*") if num else ("(1.0)", 2)
            if not den:
                return "(" + top + ")", dt
            bottom, db = self._chain([self._kid(a) for a in den], "*")
            return "(" + top + " / (" + bottom + "))", 1 + max(dt, db)
        if expr.is_Pow:
            b, ex = expr.args
            if ex == sp.Rational(1, 2):
                s, d = self._kid(b)
                return f"{self.sqrt}({s})", d + 1
            if ex == sp.Rational(-1, 2):
                s, d = self._kid(b)
                return f"((1.0) / {self.sqrt}({s}))", d + 2
            if ex.is_Integer and 0 < abs(int(ex)) <= 4:
                s, d = self._kid(b)
                k = abs(int(ex))
                if k > 1 and len(s) > STMT_CHARS // 4:
                    s, d = self._temp(s)
                prod = " * ".join([s] * k)
                if int(ex) > 0:
                    return "(" + prod + ")", d + k - 1
                return "((1.0) / (" + prod + "))", d + k
            (s, d), (t, e) = self._kid(b), self._kid(ex)
            return f"({s} ** {t})", 1 + max(d, e)
        if expr.is_Function:
            name = type(expr).__name__
            if name not in self.funcs:
                raise GroundExpressionError(f"cannot print function {name}")
            args = [self._kid(a) for a in expr.args]
            return (f"{self.funcs[name]}(" + ", ".join(s for s, _ in args) + ")",
                    2 + max(d for _, d in args))
        raise GroundExpressionError(f"cannot print {_text(expr)}")


def statement_lines(g: GroundExpr, backend: str, with_grad: bool, indent: str, exprs=None,
          q_names=None) -> list[str]:
    sp = _sympy()[0]
    names = {c: c for c in COORDS}
    names.update(zip(HEIGHTMAP, ("hm", "hmx", "hmy")))
    for i, n in enumerate(g.param_names):
        names[n] = f"p[{i}]" if backend == "ti" else f"p[..., {i}]"
    for i, n in enumerate(q_names or []):
        names[n] = f"qr_{i}"
    if exprs is None:
        exprs = [g.H, *g.grad] if with_grad else [g.H]
    subs, reduced = sp.cse(exprs, symbols=sp.numbered_symbols("t_"))
    pr = _Printer(names, backend, "u_", indent)
    for sym, e in subs:
        text = pr(e)
        names[sym.name] = sym.name
        pr.lines.append(f"{indent}{sym.name} = {text}")
    outs = [pr(e) for e in reduced]
    if backend == "ti":
        # Make every result a real expression even when it is a constant.
        outs = [f"{o} + 0.0 * x" for o in outs]
    return pr.lines + [f"{indent}return " + ", ".join(outs)]


def taichi_source(g: GroundExpr, fast_trig: bool = False) -> str:
    """Source of a module of lane-form ``ti.func`` s (see :mod:`taichi_vehicle.sim.lanes`):
    ``ground_prep(p) -> q``, the parameter-only subexpressions, computed once per
    vehicle from the (P, L) parameter rows ``p``; ``ground_H(x, y, z, q)`` and
    ``ground_H_grad(x, y, z, q) -> (H, Hx, Hy, Hz)`` for L-vectors x, y, z.

    ``fast_trig`` prints sin/cos of point coordinates as polynomials (for float32,
    where they are ~1e-7 accurate, vectorise, and are several times cheaper), unless
    the gradient function holds more than ``FAST_TRIG_MAX_CALLS`` of them: each is
    inlined as ~25 operations, and a 1,000-term sum of sines took Taichi/LLVM more than
    10 minutes to compile that way."""
    sp = _sympy()[0]
    q_exprs, H, grad = hoist_parameters(g)
    q_names = [f"q_{i}" for i in range(len(q_exprs))]
    p_names = {n: f"pr_{i}" for i, n in enumerate(g.param_names)}
    pp = _Printer(p_names, "ti", "v_", "    ")
    prep = [pp(e) for e in q_exprs] or ["0.0 * pr_0"]
    rows = [f"{e} + 0.0 * pr_0" for e in prep]
    prep_ret = f"    return ti.Matrix.rows([{', '.join(rows)}])"
    if len(prep_ret) > 2000:            # Taichi re-wraps lines of 9,999 characters and more
        prep_ret = "\n".join(["    return ti.Matrix.rows([", *[f"        {r}," for r in rows], "    ])"])
    q_rows = [f"    qr_{i} = row(q, {i})" for i in range(len(q_exprs))]
    point_h = q_rows + statement_lines(g, "ti", False, "    ", [H], q_names)
    point_hg = q_rows + statement_lines(g, "ti", True, "    ", [H, *grad], q_names)
    n_trig = sum(ln.count("ti.sin(") + ln.count("ti.cos(") for ln in point_hg)
    if fast_trig and n_trig <= FAST_TRIG_MAX_CALLS:
        fix = lambda lines: [ln.replace("ti.cos(", "fast_cos(").replace("ti.sin(", "fast_sin(")  # noqa: E731
                             for ln in lines]
        point_h, point_hg = fix(point_h), fix(point_hg)
    n_p = max(1, len(g.param_names))
    # no transcendental function in H or its gradient: cheap enough to evaluate everywhere
    cheap = not any(isinstance(f, sp.Function) and type(f).__name__ not in ("Abs", "sign")
                    for f in _unique(H, *grad))
    out = [
        f'"""Generated from H = {_short(g.source, 300)!r}; parameters {list(g.param_names)}'
        f'{"; fast trig" if fast_trig else ""}. Do not edit."""',
        "import taichi as ti", "",
        "from taichi_vehicle.sim.lanes import fast_cos, fast_sin, row", "",
        f"CHEAP_GRADIENT = {cheap}", "", "",
        "@ti.func", "def _sign(v):", "    return ti.select(v > 0, v * 0.0 + 1.0, ti.select(v < 0, v * 0.0 - 1.0, v * 0.0))", "", "",
        "@ti.func", "def _atan(v):", "    return ti.atan2(v, v * 0.0 + 1.0)", "", "",
        "@ti.func", "def _sinh(v):", "    return 0.5 * (ti.exp(v) - ti.exp(-v))", "", "",
        "@ti.func", "def _cosh(v):", "    return 0.5 * (ti.exp(v) + ti.exp(-v))", "", "",
        "@ti.func", "def ground_prep(p):", '    """Parameter-only subexpressions q of the parameter rows p."""',
        *[f"    pr_{i} = row(p, {i})" for i in range(n_p)],
        *pp.lines,
        prep_ret, "", "",
        f"USES_HEIGHTMAP = {g.uses_heightmap}", "", "",
        "@ti.func", "def ground_H(x, y, z, q, hm):",
        '    """H(x, y, z); hm: the terrain height heightmap(x, y) (unused without one)."""',
        *point_h, "", "",
        "@ti.func", "def ground_H_grad(x, y, z, q, hm, hmx, hmy):",
        '    """H and its exact gradient (dH/dx, dH/dy, dH/dz); hm, hmx, hmy: the terrain '
        'height and its gradient at (x, y)."""',
        *point_hg, "",
    ]
    return "\n".join(out)


def numpy_function(g: GroundExpr, terrain=None):
    """A NumPy function ``f(x, y, z, p) -> (H, Hx, Hy, Hz)``; ``p`` is (..., P). A ground
    calling ``heightmap(x, y)`` needs ``terrain``, a :class:`taichi_vehicle.terrain.TerrainSet`:
    then ``p`` has one more column, the terrain index (see :attr:`TerrainSet.index_column`)."""
    import numpy as np

    lines = ["def ground_H_grad(x, y, z, p, hm, hmx, hmy):", *statement_lines(g, "np", True, "    ")]
    ns = {"np": np}
    code = compile("\n".join(lines), f"<ground {g.key}>", "exec")
    exec(code, ns)  # the code is printed from a whitelisted SymPy tree, not user text
    fn = ns["ground_H_grad"]
    uses = g.uses_heightmap
    if uses and terrain is None:
        raise GroundExpressionError(f"{g.where}: H calls heightmap(x, y) but no terrain was given")
    P = len(g.param_names)

    def wrapped(x, y, z, p):
        x, y, z = (np.asarray(v, dtype=float) for v in (x, y, z))
        p = np.asarray(p, dtype=float)
        shape = np.broadcast_shapes(x.shape, y.shape, z.shape)
        hm = (terrain.evaluate(p[..., P], x, y) if uses else (0.0, 0.0, 0.0))
        return tuple(np.broadcast_to(np.asarray(v, dtype=float) + 0.0 * x, shape)
                     for v in fn(x, y, z, p, *hm))

    if uses and g.pure_heightmap:       # the surface is z = h(x, y): what a mesh needs
        wrapped.height = lambda x, y, p: terrain.evaluate(np.asarray(p, dtype=float)[..., P], x, y)[0]
    return wrapped
