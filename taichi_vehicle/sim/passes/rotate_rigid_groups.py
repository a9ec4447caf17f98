"""Pass 1: rotate each rigid group by Rodrigues' formula (paper, section 4.1).

Lane form (see :mod:`taichi_vehicle.sim.lanes`): R is a (9, L) lane 3x3 matrix, omega a
(3, L) lane 3-vector.
"""

import taichi as ti

from ..lanes import bc, col, cross, dot, fast_cos, fast_sin, from_cols


@ti.func
def rodrigues(v, k, c, s):
    """Rotate ``v`` about unit axis ``k`` by the angle with cosine ``c`` and sine ``s``:
    v cos + (k x v) sin + k (k . v)(1 - cos)."""
    return v * bc(c) + cross(k, v) * bc(s) + k * bc(dot(k, v) * (1.0 - c))


@ti.func
def rotate_group(R, omega, dt, fast: ti.template()):
    """``Rodrigues(omega dt) @ R``: every offset ``R r0`` turned by omega dt.

    The orientation is kept as the matrix R mapping body-frame offsets to world
    offsets; rotating its three columns rotates every offset. Where omega = 0 the
    axis is 0 and the formula returns R unchanged."""
    th = ti.sqrt(dot(omega, omega)) * dt
    k = omega * bc(dt / ti.select(th > 0.0, th, 1.0))
    c = ti.cos(th)
    s = ti.sin(th)
    if ti.static(fast):
        c = fast_cos(th)
        s = fast_sin(th)
    return from_cols(rodrigues(col(R, 0), k, c, s), rodrigues(col(R, 1), k, c, s),
                     rodrigues(col(R, 2), k, c, s))


@ti.func
def orthonormalize(R):
    """Remove round-off drift from a rotation matrix (Gram-Schmidt on its columns)."""
    c0 = col(R, 0)
    c0 = c0 * bc(1.0 / ti.sqrt(dot(c0, c0)))
    c1 = col(R, 1)
    c1 = c1 - c0 * bc(dot(c0, c1))
    c1 = c1 * bc(1.0 / ti.sqrt(dot(c1, c1)))
    return from_cols(c0, c1, cross(c0, c1))
