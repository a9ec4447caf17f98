"""Pass 2: spring and dashpot tension (paper, equation (1)), in lane form."""

import taichi as ti

from ..lanes import bc, dot


@ti.func
def spring_force(xa, ua, xb, ub, S, D, L0):
    """Force on point a from the spring joining it to point b.

    T = S (|d| - L0) + D d/dt|d| with d = xb - xa and d/dt|d| = n . (ub - ua);
    the force on a is T n (n = d/|d|), the force on b is its opposite."""
    d = xb - xa
    inv_len = 1.0 / ti.sqrt(dot(d, d))
    T = S * (dot(d, d) * inv_len - L0) + D * dot(d, ub - ua) * inv_len
    return d * bc(T * inv_len)
