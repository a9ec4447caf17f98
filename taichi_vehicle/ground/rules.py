"""What a ground expression may use and how big it may be: the whitelisted coordinates,
constants and functions (with their float, SymPy, Taichi and NumPy forms) and the limits
that :func:`~taichi_vehicle.ground.load.parse_ground` checks (documented in
:mod:`taichi_vehicle.ground.parse`).

SymPy is imported only by :func:`_sympy`, on the first need of a symbolic form.
"""

from __future__ import annotations

import functools
import math

COORDS = ("x", "y", "z")
CONSTANTS = ("pi", "e")
FUNCTIONS = {  # name: number of arguments
    "sin": 1, "cos": 1, "tan": 1, "asin": 1, "acos": 1, "atan": 1, "atan2": 2,
    "sinh": 1, "cosh": 1, "tanh": 1, "exp": 1, "log": 1, "sqrt": 1, "abs": 1,
    "heightmap": 2,
}
#: ``heightmap(x, y)``: the scene's terrain height at (x, y) (C1 bicubic, taichi_vehicle.terrain);
#: only with exactly the arguments x, y. In the symbolic form it is the symbol ``HEIGHTMAP[0]``,
#: its partial derivatives the symbols ``HEIGHTMAP[1]`` and ``HEIGHTMAP[2]``.
HEIGHTMAP = ("_hm", "_hm_x", "_hm_y")

MAX_CHARS = 50_000
MAX_NODES = 10_000
MAX_DEPTH = 32
MAX_EXPONENT = 64
MAX_EXPONENT_PRODUCT = 4096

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


# The code forms of the SymPy functions (a function without one is refused by the checks)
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

