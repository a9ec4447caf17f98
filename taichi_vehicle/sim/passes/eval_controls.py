"""Pass 0: the control commands at the current time, from each vehicle's piecewise-linear
schedules (lane form)."""

import taichi as ti

from ..lanes import row


@ti.func
def schedule_value(T, V, t):
    """Value at time ``t`` (L-vector) of the schedule with knot times ``T`` and values ``V``
    ((K, L) lane matrices): linear between knots, held before the first and after the last;
    a knot repeated at the same time is a jump."""
    val = row(V, 0)
    for k in ti.static(range(1, T.n)):
        t0, t1 = row(T, k - 1), row(T, k)
        v0, v1 = row(V, k - 1), row(V, k)
        span = t1 - t0
        frac = ti.select(span > 0.0, ti.min(ti.max((t - t0) / ti.select(span > 0.0, span, 1.0), 0.0), 1.0), 1.0)
        val = ti.select(t > t0, v0 + (v1 - v0) * frac, val)
    return val
