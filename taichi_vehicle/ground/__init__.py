"""Implicit grounds H(x, y, z) = 0: safe parsing, exact gradients, generated kernels."""

from .bundled import BUNDLED
from .compile import ground_module
from .expr import (GroundExpr, GroundExpressionError, dual_function, numpy_function, parse_ground,
                   taichi_source)

__all__ = ["BUNDLED", "GroundExpr", "GroundExpressionError", "dual_function", "ground_module",
           "numpy_function", "parse_ground", "taichi_source"]
