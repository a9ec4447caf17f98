"""Pass 2: spring and dashpot tension (paper, equation (1))."""

import taichi as ti


@ti.func
def spring_force(xa, ua, xb, ub, S, D, L0):
    """Force on point a from the spring joining it to point b.

    T = S (|d| - L0) + D d/dt|d| with d = xb - xa and d/dt|d| = n . (ub - ua);
    the force on a is T n (n = d/|d|), the force on b is its opposite.
    """
    d = xb - xa
    length = d.norm()
    n = d / length
    T = S * (length - L0) + D * n.dot(ub - ua)
    return T * n
