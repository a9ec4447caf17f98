"""Compatibility: the names ``taichi_vehicle.ground.expr`` had before it was split.

The parsing, symbolic, printing and dual-number code lives in :mod:`.rules` (whitelist and
limits), :mod:`.errors`, :mod:`.grammar` (token parser), :mod:`.parse` (:func:`parse_ground`,
:class:`GroundExpr`), :mod:`.symbolic` (SymPy form, gradient, :func:`hoist_parameters`),
:mod:`.codegen` (:func:`taichi_source`, :func:`numpy_function`) and :mod:`.dual`
(:func:`dual_function`). Import from those (or from :mod:`taichi_vehicle.ground`).
"""

from .codegen import (FAST_TRIG_MAX_CALLS, STMT_CHARS, STMT_DEPTH, STMT_TERMS, statement_lines,
                      numpy_function, taichi_source)
from .dual import dual_function
from .errors import GroundExpressionError
from .load import parse_ground
from .parse import GroundExpr
from .rules import (CONSTANTS, COORDS, FUNCTIONS, MAX_CHARS, MAX_DEPTH, MAX_EXPONENT,
                    MAX_EXPONENT_PRODUCT, MAX_NODES)
from .symbolic import hoist_parameters

__all__ = ["CONSTANTS", "COORDS", "FAST_TRIG_MAX_CALLS", "FUNCTIONS", "GroundExpr",
           "GroundExpressionError", "MAX_CHARS", "MAX_DEPTH", "MAX_EXPONENT",
           "MAX_EXPONENT_PRODUCT", "MAX_NODES", "STMT_CHARS", "STMT_DEPTH", "STMT_TERMS", "statement_lines",
           "dual_function", "hoist_parameters", "numpy_function", "parse_ground", "taichi_source"]
