"""Safe parsing of ground expressions H(x, y, z; params) and exact gradients.

A ground expression is a string such as ``"z - A*cos(k*x)"``. It is parsed by a small
parser of its own over Python's tokens (never ``eval``; the grammar is that of Python's
arithmetic: numbers, names, ``+ - * / **``, signs, parentheses and calls), checked
against a whitelist of names, numbers, operators and math functions, converted to a
SymPy expression, differentiated symbolically, reduced by common-subexpression
elimination and printed as Taichi (``ti.func``) and NumPy source code. Anything outside
the grammar is diagnosed with Python's :mod:`ast`, so the error names the construct
(``Attribute``, ``Subscript``, ``Lambda``, ...).

Limits
------
Each is checked by :func:`parse_ground` and refused with a :class:`GroundExpressionError`
(a ``ValueError``; the scene layer turns it into a ``SceneError``) that names the limit
or the offending token, its column and the expression:

``MAX_CHARS`` = 50,000
    characters of text (a 1,000-term sum ``0.001*sin(1*x) + ...`` is ~21,000).
``MAX_NODES`` = 10,000
    nodes of the parsed tree: each number, name, sign, power, call and each chain
    ``a + b - c ...`` or ``a * b / c ...`` counts one (a 1,000-term sum of
    ``c*sin(k*x)`` is ~6,000).
``MAX_DEPTH`` = 32
    levels of nesting: parentheses, function arguments and power exponents inside one
    another. A chain ``a + b - c + ...`` or ``a * b / c * ...`` is one level however
    long, and signs (``--x``) add none, so sums and products of many terms are fine.
``MAX_EXPONENT`` = 64
    the largest magnitude of a constant exponent (a number, ``pi``, ``e`` or an
    expression of them): ``x**64`` is allowed, ``x**65``, ``2**2**2**2**2`` (an exponent
    of 65536) and ``9**9**9`` are not. A non-constant exponent (``x**y``) is not bounded.
``MAX_EXPONENT_PRODUCT`` = 4096
    the product of the constant exponents (those above 1 in magnitude) of powers nested
    in one another's base: ``(x**64)**64`` is allowed, ``((x**64)**64)**2`` is not
    (SymPy would expand ``((2*x)**64)**64**...`` into huge integers).

Constant subexpressions (no x, y, z or parameter in them) are evaluated in float64
before SymPy sees anything: each must be a finite real number, so ``1e400`` (infinite
as a float), ``1/0``, ``10.0**400``, ``exp(1000)``, ``log(0)``, ``sqrt(-1)`` and
``acos(2)`` are refused naming the subexpression. While the SymPy form is built, node by
node, an exact coefficient beyond float64 (``(1e200*x)**2`` written with integers) is
refused at once, so SymPy never computes an integer beyond ~64 * 1100 bits (``9**9**9``
is refused in microseconds). Then the SymPy form of H and of its gradient
must be finite and real: no ``zoo`` (``z - 1/(x-x)``: SymPy simplifies ``x - x`` to 0),
``oo``, ``nan`` or ``I`` (``sqrt(-x**2)`` is ``I*Abs(x)``), and no coefficient beyond
float64 (``1e300*x*1e300``); and H must depend on z (``H = "x"``, ``"0"`` or
``"z - z + x"`` are refused: the ground is the surface H(x, y, z) = 0 with H < 0 below it).
These SymPy checks run in :func:`parse_ground` unless the generated module of the
expression is already in the cache (it was checked when it was written; a warm start then
never imports SymPy), or on first use of :attr:`GroundExpr.H`.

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

import ast
import difflib
import functools
import hashlib
import io
import keyword
import math
import tokenize
from dataclasses import dataclass, field

COORDS = ("x", "y", "z")
CONSTANTS = ("pi", "e")
FUNCTIONS = {  # name: number of arguments
    "sin": 1, "cos": 1, "tan": 1, "asin": 1, "acos": 1, "atan": 1, "atan2": 2,
    "sinh": 1, "cosh": 1, "tanh": 1, "exp": 1, "log": 1, "sqrt": 1, "abs": 1,
}
_BINOPS = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/", ast.Pow: "**"}

MAX_CHARS = 50_000
MAX_NODES = 10_000
MAX_DEPTH = 32
MAX_EXPONENT = 64
MAX_EXPONENT_PRODUCT = 4096
STMT_TERMS = 8
STMT_DEPTH = 24
STMT_CHARS = 300
FAST_TRIG_MAX_CALLS = 64

_CONST_VALUES = {"pi": math.pi, "e": math.e}
_MATH = {
    "sin": math.sin, "cos": math.cos, "tan": math.tan, "asin": math.asin, "acos": math.acos,
    "atan": math.atan, "atan2": math.atan2, "sinh": math.sinh, "cosh": math.cosh,
    "tanh": math.tanh, "exp": math.exp, "log": math.log, "sqrt": math.sqrt, "abs": abs,
}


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


# --------------------------------------------------------------------------------------
# Messages
# --------------------------------------------------------------------------------------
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


# --------------------------------------------------------------------------------------
# Parsing
# --------------------------------------------------------------------------------------
class _N:
    """A node of the parsed tree. ``kind``: num (``a`` the value), name (``a`` the name),
    neg, pow (kids base, exponent), call (``a`` the function), add (``a`` the operators,
    '+' or '-', one per kid, the first '+'), mul (``a``: '*' or '/' per kid, the first '*').
    ``start:end`` is the node's text, parentheses around it included."""

    __slots__ = ("kind", "a", "kids", "start", "end")

    def __init__(self, kind, a, kids, start, end):
        self.kind, self.a, self.kids, self.start, self.end = kind, a, kids, start, end


class _Tok:
    __slots__ = ("kind", "text", "start", "end")

    def __init__(self, kind, text, start, end):
        self.kind, self.text, self.start, self.end = kind, text, start, end


class _Unexpected(Exception):
    """A token outside the grammar: diagnosed by :func:`_diagnose` with Python's ast."""

    def __init__(self, tok: _Tok):
        super().__init__(tok.text)
        self.tok = tok


_KINDS = {tokenize.NUMBER: "num", tokenize.NAME: "name", tokenize.OP: "op"}


def _tokens(src: str) -> list[_Tok] | None:
    """The tokens of ``src`` (None where Python's tokenizer gives up)."""
    starts = [0]
    for i, ch in enumerate(src):
        if ch == "\n":
            starts.append(i + 1)
    out = []
    try:
        for t in tokenize.generate_tokens(io.StringIO(src).readline):
            if t.type in (tokenize.NL, tokenize.COMMENT):
                continue
            if t.type == tokenize.ENDMARKER:
                break
            kind = _KINDS.get(t.type, "other")
            if kind == "name" and keyword.iskeyword(t.string):
                kind = "other"
            s = starts[min(t.start[0], len(starts)) - 1] + t.start[1]
            e = starts[min(t.end[0], len(starts)) - 1] + t.end[1]
            out.append(_Tok(kind, t.string, s, e))
    except (tokenize.TokenError, SyntaxError):
        return None
    while out and out[-1].kind == "other" and not out[-1].text.strip():   # final NEWLINE
        out.pop()
    return out


class _Parser:
    """Recursive descent over the tokens, with Python's precedences: sum (``+ -``), product
    (``* /``), signs, power (``**``, right-associative, binding tighter than a sign on its
    left: ``-x**2`` is ``-(x**2)``), atoms. Chains are loops (one n-ary node); recursion
    happens only into parentheses, arguments and exponents, at most ``MAX_DEPTH`` deep."""

    def __init__(self, src: str, toks: list[_Tok], names: set, allowed: list):
        self.src, self.toks, self.names, self.allowed = src, toks, names, allowed
        self.i = self.count = self.level = 0
        self.end = _Tok("end", "", len(src), len(src))

    def peek(self) -> _Tok:
        return self.toks[self.i] if self.i < len(self.toks) else self.end

    def is_op(self, *ops) -> bool:
        t = self.peek()
        return t.kind == "op" and t.text in ops

    def node(self, kind, a, kids, start, end) -> _N:
        self.count += 1
        if self.count > MAX_NODES:
            raise _Problem(f"too long: more than MAX_NODES = {MAX_NODES} nodes (numbers, names, "
                           f"signs, powers, calls and chains of + - or * /), reached at", start, end)
        return _N(kind, a, kids, start, end)

    def enter(self, tok: _Tok):
        self.level += 1
        if self.level > MAX_DEPTH:
            raise _Problem(f"nested too deeply: more than MAX_DEPTH = {MAX_DEPTH} levels of "
                           "parentheses, function arguments and exponents inside one another, at",
                           tok.start, tok.end)

    def parse(self) -> _N:
        tree = self.chain(self.product, ("+", "-"), "add")
        if self.peek() is not self.end:
            raise _Unexpected(self.peek())
        return tree

    def chain(self, operand, ops, kind) -> _N:
        first = operand()
        if not self.is_op(*ops):
            return first
        signs, kids = ["+" if kind == "add" else "*"], [first]
        while self.is_op(*ops):
            signs.append(self.peek().text)
            self.i += 1
            kids.append(operand())
        return self.node(kind, signs, kids, first.start, kids[-1].end)

    def product(self) -> _N:
        return self.chain(self.unary, ("*", "/"), "mul")

    def unary(self) -> _N:
        first = self.peek()
        signs = minus = 0
        while self.is_op("+", "-"):
            minus += self.peek().text == "-"
            signs += 1
            self.i += 1
        operand = self.power()
        if minus % 2:
            return self.node("neg", None, [operand], first.start, operand.end)
        if signs:
            operand.start = first.start
        return operand

    def power(self) -> _N:
        base = self.atom()
        if not self.is_op("**"):
            return base
        tok = self.peek()
        self.i += 1
        self.enter(tok)
        exponent = self.unary()
        self.level -= 1
        return self.node("pow", None, [base, exponent], base.start, exponent.end)

    def atom(self) -> _N:
        t = self.peek()
        if t.kind == "num":
            self.i += 1
            return self.node("num", _number(t), [], t.start, t.end)
        if t.kind == "name":
            self.i += 1
            if self.is_op("("):
                return self.call(t)
            if t.text not in self.names and t.text not in CONSTANTS:
                hint = difflib.get_close_matches(t.text, self.allowed + list(FUNCTIONS), n=1)
                more = f" (did you mean '{hint[0]}'?)" if hint else ""
                raise _Problem("unknown name", t.start, t.end,
                               f"{more}; allowed names: {', '.join(self.allowed)} and parameters "
                               "in [ground.params]")
            return self.node("name", t.text, [], t.start, t.end)
        if t.kind == "op" and t.text == "(":
            self.i += 1
            self.enter(t)
            inner = self.chain(self.product, ("+", "-"), "add")
            if not self.is_op(")"):
                raise _Unexpected(self.peek())
            inner.start, inner.end = t.start, self.peek().end
            self.i += 1
            self.level -= 1
            return inner
        raise _Unexpected(t)

    def call(self, name: _Tok) -> _N:
        if name.text not in FUNCTIONS:
            raise _Problem(f"call of a function not in the whitelist ({', '.join(sorted(FUNCTIONS))}):",
                           name.start, name.end)
        self.enter(self.peek())
        self.i += 1
        args = []
        while not self.is_op(")"):
            args.append(self.chain(self.product, ("+", "-"), "add"))
            if self.is_op(","):
                self.i += 1
            elif not self.is_op(")"):
                raise _Unexpected(self.peek())
        end = self.peek().end
        self.i += 1
        self.level -= 1
        n = FUNCTIONS[name.text]
        if len(args) != n:
            raise _Problem(f"{name.text} takes {n} argument(s):", name.start, end)
        return self.node("call", name.text, args, name.start, end)


def _number(t: _Tok):
    try:
        v = ast.literal_eval(t.text)
    except (ValueError, SyntaxError):          # e.g. more than 4300 digits
        raise _Problem("number too long:", t.start, t.end) from None
    if isinstance(v, complex):
        raise _Problem("only real numbers are allowed, not", t.start, t.end)
    try:
        f = float(v)
    except OverflowError:
        f = math.inf
    if not math.isfinite(f):
        raise _Problem("number is not finite in float64 (beyond +-1.8e308, it is inf):",
                       t.start, t.end)
    return v


def _diagnose(src: str, tok: _Tok | None, names: set, allowed: list) -> _Problem:
    """Why Python's grammar or the whitelist refuses ``src`` (the parser stopped at ``tok``)."""
    try:
        tree = ast.parse(src, mode="eval")
    except SyntaxError as exc:
        return _Problem(f"syntax error at column {exc.offset}: {exc.msg}")
    except (RecursionError, MemoryError, ValueError):
        tree = None
    stack = [tree.body] if tree is not None else []
    off = _offsets(src)
    while stack:                                # the whitelist, node by node, in text order
        node = stack.pop()
        span = (off(node.lineno, node.col_offset), off(node.end_lineno, node.end_col_offset))
        kids = []
        if isinstance(node, ast.Constant):
            if isinstance(node.value, bool) or not isinstance(node.value, (int, float)):
                return _Problem("only numbers are allowed as constants, not", *span)
        elif isinstance(node, ast.Name):
            if node.id not in names and node.id not in CONSTANTS:
                return _Problem("unknown name", *span)
        elif isinstance(node, ast.BinOp) and type(node.op) in _BINOPS:
            kids = [node.left, node.right]
        elif isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
            kids = [node.operand]
        elif isinstance(node, ast.Call):
            f = node.func
            if not isinstance(f, ast.Name) or f.id not in FUNCTIONS:
                return _Problem(f"call of a function not in the whitelist ({', '.join(sorted(FUNCTIONS))}):",
                                off(f.lineno, f.col_offset), off(f.end_lineno, f.end_col_offset))
            if node.keywords:
                return _Problem("keyword arguments are not allowed:", *span)
            kids = list(node.args)
        else:
            return _Problem(f"{type(node).__name__} is not allowed:", *span)
        stack.extend(reversed(kids))
    if tok is None:
        return _Problem("cannot be read (Python's tokenizer fails on it)")
    if tok.kind == "end":
        return _Problem("unexpected end of the expression")
    return _Problem("unexpected", tok.start, tok.end)


def _offsets(src: str):
    starts = [0] + [i + 1 for i, ch in enumerate(src) if ch == "\n"]
    raw = src.encode()

    def off(line, col):             # ast's columns are UTF-8 byte offsets within the line
        s = starts[line - 1]
        b = len(src[:s].encode())
        return len(raw[b:b + col].decode(errors="ignore")) + s
    return off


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


# --------------------------------------------------------------------------------------
# The parsed expression and its symbolic form
# --------------------------------------------------------------------------------------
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
    def tree(self) -> _N:
        """The parsed tree (chains of + - and * / as one n-ary node each)."""
        try:
            return _parse(self.source, self.param_names)
        except _Problem as p:
            raise p.error(self.where, self.source) from None

    @property
    def key(self) -> str:
        """A hash naming the compiled code: the expression's syntax tree (spacing and
        redundant parentheses do not matter) and the parameter order."""
        text = f"{_canonical(self.tree)}|{','.join(self.param_names)}"
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def _symbolic(self) -> dict:
        if not self._cache:
            try:
                form = _symbolic_form(self.source, self.param_names)
            except _Problem as p:
                raise p.error(self.where, self.source) from None
            used = {s.name for s in form["H"].free_symbols}
            unused = [n for n in self.param_names if n not in used]
            if unused:      # e.g. "z + 0*A": used in the text, gone from the expression
                raise GroundExpressionError(
                    f"{self.where}: parameter(s) {', '.join(unused)} given but not used in "
                    f"H = \"{_short(self.source, 160)}\"")
            self._cache.update(form)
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


def parse_ground(source: str, param_names, where: str = "ground.H",
                 symbolic: bool | None = None) -> GroundExpr:
    """Parse and check ``source``; return a :class:`GroundExpr`.

    ``param_names`` are the names the expression may use besides x, y, z, pi, e
    and the whitelisted functions. Raises :class:`GroundExpressionError` naming
    the offending token or the limit (see the module's docstring) on anything else.

    ``symbolic``: also check the SymPy form of H and its gradient (finite, real, depends
    on z): True always, False never (then the first use of ``.H`` does), None (default)
    unless the expression's generated module is already cached (checked when written).
    """
    if not isinstance(source, str):
        raise GroundExpressionError(f"{where}: must be a string expression of x, y, z, "
                                    f"not {type(source).__name__}")
    if not source.strip():
        raise GroundExpressionError(f"{where}: empty expression: H must be an expression of "
                                    "x, y, z such as \"z - 0.1*sin(x)\" (leave ground.H out to "
                                    "use ground.kind)")
    param_names = tuple(param_names)
    for name in param_names:
        if not name.isidentifier() or name in COORDS or name in CONSTANTS or name in FUNCTIONS:
            raise GroundExpressionError(f"{where}: parameter name '{name}' is not allowed")
    src = source.strip()
    try:
        _parse(src, param_names)
    except _Problem as p:
        raise p.error(where, src) from None
    g = GroundExpr(src, param_names, where)
    if symbolic or symbolic is None and not _is_cached(g):
        try:
            _symbolic_form(src, param_names)
        except _Problem as p:
            raise p.error(where, src) from None
    return g


def _is_cached(g: GroundExpr) -> bool:
    from .compile import is_cached     # compile imports this module
    return is_cached(g)


_SYMBOLIC: dict = {}


def _symbolic_form(src: str, param_names: tuple) -> dict:
    """``{H, grad, symbols}`` of a parsed expression, checked (memoised: the scene is
    validated, then compiled, with the same expression); raises :class:`_Problem`."""
    hit = _SYMBOLIC.get((src, param_names))
    if hit is not None:
        return hit
    sp = _sympy()[0]
    tree = _parse(src, param_names)
    syms = {n: sp.Symbol(n, real=True) for n in COORDS + param_names}
    H = _to_sympy(tree, syms)
    bad = _defect(H)
    if bad:
        raise _locate(tree, syms, bad, lambda e: _defect(e))
    grad = tuple(_diff(H, syms[c]) for c in COORDS)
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
    """Source of a module of lane-form ``ti.func`` s (see :mod:`taichi_vehicle.lanes`):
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
    point_h = q_rows + _body(g, "ti", False, "    ", [H], q_names)
    point_hg = q_rows + _body(g, "ti", True, "    ", [H, *grad], q_names)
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
        "from taichi_vehicle.lanes import fast_cos, fast_sin, row", "",
        f"CHEAP_GRADIENT = {cheap}", "", "",
        "@ti.func", "def _sign(v):", "    return ti.select(v > 0, v * 0.0 + 1.0, ti.select(v < 0, v * 0.0 - 1.0, v * 0.0))", "", "",
        "@ti.func", "def _atan(v):", "    return ti.atan2(v, v * 0.0 + 1.0)", "", "",
        "@ti.func", "def _sinh(v):", "    return 0.5 * (ti.exp(v) - ti.exp(-v))", "", "",
        "@ti.func", "def _cosh(v):", "    return 0.5 * (ti.exp(v) + ti.exp(-v))", "", "",
        "@ti.func", "def ground_prep(p):", '    """Parameter-only subexpressions q of the parameter rows p."""',
        *[f"    pr_{i} = row(p, {i})" for i in range(n_p)],
        *pp.lines,
        prep_ret, "", "",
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


# --------------------------------------------------------------------------------------
# Forward differentiation of the parsed tree (no SymPy)
# --------------------------------------------------------------------------------------
def dual_function(g: GroundExpr):
    """``f(x, y, z, p) -> (H, Hx, Hy, Hz)``, float64 arrays of the broadcast shape of x, y,
    z and ``p[..., 0]`` (``p`` is (..., P) in the order of ``g.param_names``): the values of
    :func:`numpy_function` (the gradient exactly) by forward differentiation (dual numbers)
    of the parsed tree, without SymPy. Chains are evaluated left to right, as Python's
    left-nested operators would, so recursion is bounded by ``MAX_DEPTH`` whatever the
    expression's length (a walk of Python's ast of a 1,000-term sum overflows the stack)."""
    import numpy as np

    tree, names = g.tree, tuple(g.param_names)

    def f(x, y, z, p):
        x, y, z = (np.asarray(c, dtype=float) for c in (x, y, z))
        p = np.asarray(p, dtype=float)
        shape = np.broadcast_shapes(x.shape, y.shape, z.shape, p.shape[:-1])
        one = np.ones(shape)
        env = {"x": (x, [one, None, None]), "y": (y, [None, one, None]),
               "z": (z, [None, None, one]), "pi": (np.pi, [None] * 3), "e": (np.e, [None] * 3)}
        for i, n in enumerate(names):
            env[n] = (p[..., i], [None] * 3)
        with np.errstate(all="ignore"):
            v, d = _dual(tree, env, _dual_funcs())
        zero = np.zeros(shape)
        return tuple(np.broadcast_to(np.asarray(c if c is not None else zero, dtype=float), shape)
                     for c in (v, *d))
    return f


@functools.lru_cache(maxsize=None)
def _dual_funcs() -> dict:
    import numpy as np
    return {
        "sin": (np.sin, np.cos),
        "cos": (np.cos, lambda u: -np.sin(u)),
        "tan": (np.tan, lambda u: 1.0 + np.tan(u) ** 2),
        "asin": (np.arcsin, lambda u: 1.0 / np.sqrt(1.0 - u * u)),
        "acos": (np.arccos, lambda u: -1.0 / np.sqrt(1.0 - u * u)),
        "atan": (np.arctan, lambda u: 1.0 / (1.0 + u * u)),
        "sinh": (np.sinh, np.cosh),
        "cosh": (np.cosh, np.sinh),
        "tanh": (np.tanh, lambda u: 1.0 - np.tanh(u) ** 2),
        "exp": (np.exp, np.exp),
        "log": (np.log, lambda u: 1.0 / u),
        "sqrt": (np.sqrt, lambda u: 0.5 / np.sqrt(u)),
        "abs": (np.abs, np.sign),
        "power": np.power, "arctan2": np.arctan2, "log_": np.log,
    }


def _scale(d, c):
    return None if d is None else d * c


def _add(a, b):
    return b if a is None else a if b is None else a + b


def _sub(a, b):
    return _scale(b, -1.0) if a is None else a if b is None else a - b


def _dual(n: _N, env: dict, fn: dict):
    """(value, [dH/dx, dH/dy, dH/dz]) of a node; None is a zero derivative."""
    k = n.kind
    if k == "num":
        return float(n.a), [None] * 3
    if k == "name":
        return env[n.a]
    if k == "neg":
        v, d = _dual(n.kids[0], env, fn)
        return -v, [_scale(c, -1.0) for c in d]
    if k in ("add", "mul"):
        a, da = _dual(n.kids[0], env, fn)
        for op, kid in zip(n.a[1:], n.kids[1:]):
            b, db = _dual(kid, env, fn)
            if op == "+":
                a, da = a + b, [_add(p, q) for p, q in zip(da, db)]
            elif op == "-":
                a, da = a - b, [_sub(p, q) for p, q in zip(da, db)]
            elif op == "*":
                a, da = a * b, [_add(_scale(p, b), _scale(q, a)) for p, q in zip(da, db)]
            else:
                v = a / b
                a, da = v, [_sub(_scale(p, 1.0 / b), _scale(q, v / b)) for p, q in zip(da, db)]
        return a, da
    if k == "pow":
        (a, da), (b, db) = (_dual(c, env, fn) for c in n.kids)
        power = fn["power"]
        v = power(a, b)
        if all(q is None for q in db):          # constant exponent: b a^(b-1) a'
            return v, [_scale(p, b * power(a, b - 1.0)) for p in da]
        return v, [_add(_scale(p, b * power(a, b - 1.0)), _scale(q, v * fn["log_"](a)))
                   for p, q in zip(da, db)]
    args = [_dual(c, env, fn) for c in n.kids]
    if n.a == "atan2":
        (a, da), (b, db) = args
        r2 = a * a + b * b
        return fn["arctan2"](a, b), [_sub(_scale(p, b / r2), _scale(q, a / r2)) for p, q in zip(da, db)]
    f, df = fn[n.a]
    (u, du), = args
    if all(c is None for c in du):
        return f(u), du
    s = df(u)
    return f(u), [_scale(c, s) for c in du]
