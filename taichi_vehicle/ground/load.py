"""The entry point of ground expressions: :func:`parse_ground` checks the syntax, the limits
and, unless the expression's generated module is in the disk cache already (it was checked
when it was written), the SymPy form of H and its gradient; the cache is asked here, above
the parser and the compiler, so neither depends on the other."""

from __future__ import annotations

from .compile import is_cached
from .errors import _Problem
from .parse import GroundExpr, check_source
from .symbolic import _symbolic_form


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
    src, param_names = check_source(source, param_names, where)
    g = GroundExpr(src, param_names, where)
    if symbolic or symbolic is None and not is_cached(g):
        try:
            _symbolic_form(src, param_names)
        except _Problem as p:
            raise p.error(where, src) from None
    return g
