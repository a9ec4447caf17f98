"""Implicit grounds H(x, y, z) = 0: safe parsing, exact gradients, generated kernels."""

from .bundled import BUNDLED
from .codegen import numpy_function, taichi_source
from .compile import ground_module
from .dual import dual_function
from .errors import GroundExpressionError
from .load import parse_ground
from .parse import GroundExpr

__all__ = ["BUNDLED", "GroundExpr", "GroundExpressionError", "dual_function", "ground_module",
           "numpy_function", "parse_ground", "taichi_source"]
