"""Forward differentiation of the parsed tree (no SymPy): :func:`dual_function`."""

from __future__ import annotations

import functools

from .errors import GroundExpressionError
from .grammar import _N
from .parse import GroundExpr


def dual_function(g: GroundExpr, terrain=None):
    """``f(x, y, z, p) -> (H, Hx, Hy, Hz)``, float64 arrays of the broadcast shape of x, y,
    z and ``p[..., 0]`` (``p`` is (..., P) in the order of ``g.param_names``): the values of
    :func:`numpy_function` (the gradient exactly) by forward differentiation (dual numbers)
    of the parsed tree, without SymPy. ``heightmap(x, y)`` needs ``terrain`` (a
    :class:`taichi_vehicle.terrain.TerrainSet`; ``p`` then ends with the terrain index). Chains are evaluated left to right, as Python's
    left-nested operators would, so recursion is bounded by ``MAX_DEPTH`` whatever the
    expression's length (a walk of Python's ast of a 1,000-term sum overflows the stack)."""
    import numpy as np

    tree, names = g.tree, tuple(g.param_names)
    uses = g.uses_heightmap
    if uses and terrain is None:
        raise GroundExpressionError(f"{g.where}: H calls heightmap(x, y) but no terrain was given")

    def f(x, y, z, p):
        x, y, z = (np.asarray(c, dtype=float) for c in (x, y, z))
        p = np.asarray(p, dtype=float)
        shape = np.broadcast_shapes(x.shape, y.shape, z.shape, p.shape[:-1])
        one = np.ones(shape)
        env = {"x": (x, [one, None, None]), "y": (y, [None, one, None]),
               "z": (z, [None, None, one]), "pi": (np.pi, [None] * 3), "e": (np.e, [None] * 3)}
        for i, n in enumerate(names):
            env[n] = (p[..., i], [None] * 3)
        if uses:
            h, hx, hy = terrain.evaluate(p[..., len(names)], x, y)
            env["heightmap"] = (h, [hx, hy, None])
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
    if n.a == "heightmap":          # its arguments are x and y (checked by the parser)
        return env["heightmap"]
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
