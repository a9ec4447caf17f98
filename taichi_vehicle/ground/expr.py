"""Safe parsing of ground expressions H(x, y, z; params) and exact gradients.

A ground expression is a string such as ``"z - A*cos(k*x)"``. It is parsed with
Python's :mod:`ast` (never ``eval``), checked against a whitelist of names,
numbers, operators and math functions, converted to a SymPy expression,
differentiated symbolically, reduced by common-subexpression elimination and
printed as Taichi (``ti.func``) and NumPy source code.
"""

from __future__ import annotations

import ast
import difflib
import functools
import hashlib
from dataclasses import dataclass, field

COORDS = ("x", "y", "z")
CONSTANTS = ("pi", "e")
FUNCTIONS = {  # name: number of arguments
    "sin": 1, "cos": 1, "tan": 1, "asin": 1, "acos": 1, "atan": 1, "atan2": 2,
    "sinh": 1, "cosh": 1, "tanh": 1, "exp": 1, "log": 1, "sqrt": 1, "abs": 1,
}
_BINOPS = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/", ast.Pow: "**"}


@functools.lru_cache(maxsize=None)
def _sympy():
    """SymPy and the whitelisted names in it (imported only when a ground's symbolic form
    is needed: its import costs ~0.3 s of every start otherwise)."""
    import sympy
    funcs = {"sin": sympy.sin, "cos": sympy.cos, "tan": sympy.tan, "asin": sympy.asin,
             "acos": sympy.acos, "atan": sympy.atan, "atan2": sympy.atan2, "sinh": sympy.sinh,
             "cosh": sympy.cosh, "tanh": sympy.tanh, "exp": sympy.exp, "log": sympy.log,
             "sqrt": sympy.sqrt, "abs": sympy.Abs}
    return sympy, funcs, {"pi": sympy.pi, "e": sympy.E}


class GroundExpressionError(ValueError):
    """A ground expression that is malformed or uses something not allowed."""


@dataclass(frozen=True)
class GroundExpr:
    """A parsed and checked ground expression.

    ``param_names`` fixes the order of the per-vehicle parameter vector ``p``. The
    symbolic form (``H``, its gradient ``grad`` and ``symbols``, SymPy objects) is built
    on first use.
    """

    source: str
    param_names: tuple[str, ...]
    where: str = field(default="ground.H", compare=False, repr=False)
    _cache: dict = field(default_factory=dict, compare=False, repr=False)

    @property
    def key(self) -> str:
        """A hash naming the compiled code: the expression's syntax tree (spacing and
        redundant parentheses do not matter) and the parameter order."""
        tree = ast.dump(ast.parse(self.source, mode="eval"), annotate_fields=False)
        text = f"{tree}|{','.join(self.param_names)}"
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def _symbolic(self) -> dict:
        if not self._cache:
            sp, funcs, consts = _sympy()
            syms = {n: sp.Symbol(n, real=True) for n in COORDS + self.param_names}
            H = sp.sympify(_to_sympy(ast.parse(self.source, mode="eval").body, syms, funcs, consts))
            used = {s.name for s in H.free_symbols}
            unused = [n for n in self.param_names if n not in used]
            if unused:      # e.g. "z + 0*A": used in the text, gone from the expression
                raise GroundExpressionError(
                    f"{self.where}: parameter(s) {', '.join(unused)} given but not used in "
                    f"H = \"{self.source}\"")
            self._cache.update(H=H, grad=tuple(sp.diff(H, syms[c]) for c in COORDS), symbols=syms)
        return self._cache

    @property
    def H(self):
        return self._symbolic()["H"]

    @property
    def grad(self):
        return self._symbolic()["grad"]

    @property
    def symbols(self) -> dict:
        return self._symbolic()["symbols"]


def _fail(source: str, node: ast.AST | None, what: str, where: str,
          extra: str = "") -> GroundExpressionError:
    seg = ast.get_source_segment(source, node) if node is not None else None
    col = getattr(node, "col_offset", None)
    token = f" '{seg}'" if seg else ""
    at = f" at column {col + 1}" if col is not None else ""
    return GroundExpressionError(f"{where}: {what}{token}{at} in H = \"{source}\"{extra}")


def parse_ground(source: str, param_names, where: str = "ground.H") -> GroundExpr:
    """Parse and check ``source``; return a :class:`GroundExpr`.

    ``param_names`` are the names the expression may use besides x, y, z, pi, e
    and the whitelisted functions. Raises :class:`GroundExpressionError` naming
    the offending token on anything else.
    """
    if not isinstance(source, str) or not source.strip():
        raise GroundExpressionError(f"{where}: must be a non-empty string expression of x, y, z")
    param_names = tuple(param_names)
    for name in param_names:
        if not name.isidentifier() or name in COORDS or name in CONSTANTS or name in FUNCTIONS:
            raise GroundExpressionError(f"{where}: parameter name '{name}' is not allowed")
    try:
        tree = ast.parse(source.strip(), mode="eval")
    except SyntaxError as exc:
        raise GroundExpressionError(
            f"{where}: syntax error at column {exc.offset}: {exc.msg} in H = \"{source}\"") from None
    src = source.strip()
    names = set(COORDS) | set(param_names)
    allowed = sorted(names | set(CONSTANTS))
    used = set()

    def check(node):
        if isinstance(node, ast.Constant):
            if isinstance(node.value, bool) or not isinstance(node.value, (int, float)):
                raise _fail(src, node, "only numbers are allowed as constants, not", where)
        elif isinstance(node, ast.Name):
            if node.id not in names and node.id not in CONSTANTS:
                hint = difflib.get_close_matches(node.id, allowed + list(FUNCTIONS), n=1)
                more = f" (did you mean '{hint[0]}'?)" if hint else ""
                raise _fail(src, node, "unknown name", where,
                            f"{more}; allowed names: {', '.join(allowed)} and parameters in [ground.params]")
            used.add(node.id)
        elif isinstance(node, ast.BinOp) and type(node.op) in _BINOPS:
            check(node.left)
            check(node.right)
        elif isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
            check(node.operand)
        elif isinstance(node, ast.Call):
            if not isinstance(node.func, ast.Name) or node.func.id not in FUNCTIONS:
                raise _fail(src, node.func, "call of a function not in the whitelist "
                            f"({', '.join(sorted(FUNCTIONS))}):", where)
            if node.keywords:
                raise _fail(src, node, "keyword arguments are not allowed:", where)
            nargs = FUNCTIONS[node.func.id]
            if len(node.args) != nargs:
                raise _fail(src, node, f"{node.func.id} takes {nargs} argument(s):", where)
            for a in node.args:
                check(a)
        else:
            raise _fail(src, node, f"{type(node).__name__} is not allowed:", where)

    check(tree.body)
    unused = [n for n in param_names if n not in used]
    if unused:
        raise GroundExpressionError(
            f"{where}: parameter(s) {', '.join(unused)} given but not used in H = \"{source}\"")
    return GroundExpr(src, param_names, where)


def _to_sympy(node, syms, funcs, consts):
    """The SymPy form of a checked expression tree."""
    sp = _sympy()[0]
    conv = lambda n: _to_sympy(n, syms, funcs, consts)  # noqa: E731
    if isinstance(node, ast.Constant):
        return sp.Integer(node.value) if isinstance(node.value, int) else sp.Float(node.value)
    if isinstance(node, ast.Name):
        return syms[node.id] if node.id in syms else consts[node.id]
    if isinstance(node, ast.BinOp):
        a, b = conv(node.left), conv(node.right)
        op = type(node.op)
        if op is ast.Add:
            return a + b
        if op is ast.Sub:
            return a - b
        if op is ast.Mult:
            return a * b
        if op is ast.Div:
            return a / b
        return a ** b
    if isinstance(node, ast.UnaryOp):
        v = conv(node.operand)
        return -v if isinstance(node.op, ast.USub) else v
    return funcs[node.func.id](*[conv(a) for a in node.args])


# --------------------------------------------------------------------------------------
# Code printing
# --------------------------------------------------------------------------------------
_TI_FUNCS = {
    "sin": "ti.sin", "cos": "ti.cos", "tan": "ti.tan", "asin": "ti.asin", "acos": "ti.acos",
    "atan": "_atan", "atan2": "ti.atan2", "sinh": "_sinh", "cosh": "_cosh", "tanh": "ti.tanh",
    "exp": "ti.exp", "log": "ti.log", "Abs": "ti.abs", "sign": "_sign",
}
_NP_FUNCS = {
    "sin": "np.sin", "cos": "np.cos", "tan": "np.tan", "asin": "np.arcsin", "acos": "np.arccos",
    "atan": "np.arctan", "atan2": "np.arctan2", "sinh": "np.sinh", "cosh": "np.cosh",
    "tanh": "np.tanh", "exp": "np.exp", "log": "np.log", "Abs": "np.abs", "sign": "np.sign",
}


def _print(expr, names: dict, backend: str) -> str:
    """Print a SymPy expression as Taichi (``backend='ti'``) or NumPy source."""
    sp = _sympy()[0]
    funcs = _TI_FUNCS if backend == "ti" else _NP_FUNCS
    sqrt = "ti.sqrt" if backend == "ti" else "np.sqrt"
    p = lambda e: _print(e, names, backend)  # noqa: E731
    if expr.is_Symbol:
        return names[expr.name]
    if expr is sp.pi:
        return repr(float(sp.pi))
    if expr is sp.E:
        return repr(float(sp.E))
    if expr.is_Integer or expr.is_Float or expr.is_Rational:
        return f"({float(expr)!r})"
    if expr.is_Add:
        return "(" + " + ".join(p(a) for a in expr.args) + ")"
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
        top = " * ".join(p(a) for a in num) if num else "(1.0)"
        if not den:
            return "(" + top + ")"
        return "(" + top + " / (" + " * ".join(p(a) for a in den) + "))"
    if expr.is_Pow:
        b, ex = expr.args
        if ex == sp.Rational(1, 2):
            return f"{sqrt}({p(b)})"
        if ex == sp.Rational(-1, 2):
            return f"((1.0) / {sqrt}({p(b)}))"
        if ex.is_Integer and 0 < int(ex) <= 4:
            return "(" + " * ".join([p(b)] * int(ex)) + ")"
        if ex.is_Integer and -4 <= int(ex) < 0:
            return "((1.0) / (" + " * ".join([p(b)] * -int(ex)) + "))"
        return f"({p(b)} ** {p(ex)})"
    if expr.is_Function:
        name = type(expr).__name__
        if name not in funcs:
            raise GroundExpressionError(f"cannot print function {name}")
        return f"{funcs[name]}(" + ", ".join(p(a) for a in expr.args) + ")"
    raise GroundExpressionError(f"cannot print {expr!r}")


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


def _body(g: GroundExpr, backend: str, with_grad: bool, indent: str, exprs=None,
          q_names=None) -> list[str]:
    sp = _sympy()[0]
    names = {c: c for c in COORDS}
    for i, n in enumerate(g.param_names):
        names[n] = f"p[{i}]" if backend == "ti" else f"p[..., {i}]"
    for i, n in enumerate(q_names or []):
        names[n] = f"qr_{i}"
    if exprs is None:
        exprs = [g.H, *g.grad] if with_grad else [g.H]
    subs, reduced = sp.cse(exprs, symbols=sp.numbered_symbols("t_"))
    lines = []
    for sym, e in subs:
        names[sym.name] = sym.name
        lines.append(f"{indent}{sym.name} = {_print(e, names, backend)}")
    outs = [_print(e, names, backend) for e in reduced]
    if backend == "ti":
        # Make every result a real expression even when it is a constant.
        outs = [f"{o} + 0.0 * x" for o in outs]
    lines.append(f"{indent}return " + ", ".join(outs))
    return lines


def taichi_source(g: GroundExpr, fast_trig: bool = False) -> str:
    """Source of a module of lane-form ``ti.func`` s (see :mod:`taichi_vehicle.lanes`):
    ``ground_prep(p) -> q``, the parameter-only subexpressions, computed once per
    vehicle from the (P, L) parameter rows ``p``; ``ground_H(x, y, z, q)`` and
    ``ground_H_grad(x, y, z, q) -> (H, Hx, Hy, Hz)`` for L-vectors x, y, z.

    ``fast_trig`` prints sin/cos of point coordinates as polynomials (for float32,
    where they are ~1e-7 accurate, vectorise, and are several times cheaper)."""
    sp = _sympy()[0]
    q_exprs, H, grad = hoist_parameters(g)
    q_names = [f"q_{i}" for i in range(len(q_exprs))]
    p_names = {n: f"pr_{i}" for i, n in enumerate(g.param_names)}
    prep = [_print(e, p_names, "ti") for e in q_exprs] or ["0.0 * pr_0"]
    q_rows = [f"    qr_{i} = row(q, {i})" for i in range(len(q_exprs))]
    point_h = q_rows + _body(g, "ti", False, "    ", [H], q_names)
    point_hg = q_rows + _body(g, "ti", True, "    ", [H, *grad], q_names)
    if fast_trig:
        fix = lambda lines: [ln.replace("ti.cos(", "fast_cos(").replace("ti.sin(", "fast_sin(")  # noqa: E731
                             for ln in lines]
        point_h, point_hg = fix(point_h), fix(point_hg)
    n_p = max(1, len(g.param_names))
    # no transcendental function in H or its gradient: cheap enough to evaluate everywhere
    cheap = not any(isinstance(f, sp.Function) and type(f).__name__ not in ("Abs", "sign")
                    for e in (H, *grad) for f in sp.preorder_traversal(e))
    out = [
        f'"""Generated from H = {g.source!r}; parameters {list(g.param_names)}'
        f'{"; fast trig" if fast_trig else ""}. Do not edit."""',
        "import taichi as ti", "",
        "from taichi_vehicle.lanes import fast_cos, fast_sin, row", "",
        f"CHEAP_GRADIENT = {cheap}", "", "",
        "@ti.func", "def _sign(v):", "    return ti.select(v > 0, v * 0.0 + 1.0, ti.select(v < 0, v * 0.0 - 1.0, v * 0.0))", "", "",
        "@ti.func", "def _atan(v):", "    return ti.atan2(v, v * 0.0 + 1.0)", "", "",
        "@ti.func", "def _sinh(v):", "    return 0.5 * (ti.exp(v) - ti.exp(-v))", "", "",
        "@ti.func", "def _cosh(v):", "    return 0.5 * (ti.exp(v) + ti.exp(-v))", "", "",
        "@ti.func", "def ground_prep(p):", '    """Parameter-only subexpressions q of the parameter rows p."""',
        *[f"    pr_{i} = row(p, {i})" for i in range(n_p)],
        f"    return ti.Matrix.rows([{', '.join(f'{e} + 0.0 * pr_0' for e in prep)}])", "", "",
        "@ti.func", "def ground_H(x, y, z, q):", '    """H(x, y, z)."""',
        *point_h, "", "",
        "@ti.func", "def ground_H_grad(x, y, z, q):",
        '    """H and its exact gradient (dH/dx, dH/dy, dH/dz)."""',
        *point_hg, "",
    ]
    return "\n".join(out)


def numpy_function(g: GroundExpr):
    """A NumPy function ``f(x, y, z, p) -> (H, Hx, Hy, Hz)``; ``p`` is (..., P)."""
    import numpy as np

    lines = ["def ground_H_grad(x, y, z, p):", *_body(g, "np", True, "    ")]
    ns = {"np": np}
    code = compile("\n".join(lines), f"<ground {g.key}>", "exec")
    exec(code, ns)  # the code is printed from a whitelisted SymPy tree, not user text
    fn = ns["ground_H_grad"]

    def wrapped(x, y, z, p):
        x, y, z = (np.asarray(v, dtype=float) for v in (x, y, z))
        p = np.asarray(p, dtype=float)
        shape = np.broadcast_shapes(x.shape, y.shape, z.shape)
        return tuple(np.broadcast_to(np.asarray(v, dtype=float) + 0.0 * x, shape) for v in fn(x, y, z, p))

    return wrapped
