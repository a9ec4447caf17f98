"""Safe parsing of ground expressions H(x, y, z; params): :func:`parse_ground`.

A ground expression is a string such as ``"z - A*cos(k*x)"``. It is parsed by a small
parser of its own over Python's tokens (never ``eval``; the grammar is that of Python's
arithmetic: numbers, names, ``+ - * / **``, signs, parentheses and calls), checked
against a whitelist of names, numbers, operators and math functions, converted to a
SymPy expression, differentiated symbolically, reduced by common-subexpression
elimination and printed as Taichi (``ti.func``) and NumPy source code. Anything outside
the grammar is diagnosed with Python's :mod:`ast`, so the error names the construct
(``Attribute``, ``Subscript``, ``Lambda``, ...).

The steps live in modules of their own: the whitelist and the limits in
:mod:`~taichi_vehicle.ground.rules`, the token parser in :mod:`~taichi_vehicle.ground.grammar`,
the checked tree, its constant folding and :class:`GroundExpr` here, the SymPy form and its
checks in :mod:`~taichi_vehicle.ground.symbolic`, the printing of Taichi and NumPy source in
:mod:`~taichi_vehicle.ground.codegen` and forward differentiation without SymPy in
:mod:`~taichi_vehicle.ground.dual`.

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
``acos(2)`` are refused naming the subexpression, and H must depend on z (``H = "x"`` or
``"0"`` are refused). Then the SymPy form of H and of its gradient is checked (finite,
real, depending on z: see :mod:`~taichi_vehicle.ground.symbolic`), in :func:`parse_ground`
unless the generated module of the expression is already in the cache, or on first use
of :attr:`GroundExpr.H`.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

from .errors import GroundExpressionError, _Problem, _short
from .grammar import _N
from .rules import CONSTANTS, COORDS, FUNCTIONS
from .symbolic import _symbolic_form
from .syntax import _canonical, _parse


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

    @property
    def uses_heightmap(self) -> bool:
        """Whether H calls ``heightmap(x, y)`` (the scene's terrain)."""
        return "heightmap(" in _canonical(self.tree)

    @property
    def pure_heightmap(self) -> bool:
        """Whether H is exactly ``z - heightmap(x, y)``: then H > 0 wherever z is above the
        terrain's highest point, which the kernel uses to skip the interpolation there."""
        return _canonical(self.tree) == _canonical(_parse("z - heightmap(x, y)", ()))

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


def check_source(source: str, param_names, where: str = "ground.H") -> tuple[str, tuple]:
    """The stripped source and the parameter names of an expression whose syntax and limits
    are checked; raises :class:`GroundExpressionError` naming the offending token or limit."""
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
    return src, param_names
