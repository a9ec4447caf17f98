"""Pass 4c (``run.integrator = "implicit_friction"``, ``"implicit_spokes_friction"``): the
rims' Coulomb friction solved per wheel at the velocity level (lane form).

The explicit friction ``-mu N Ut/|Ut|`` of equation (10) flips sign every step once a rim
point rolls without slipping: its impulse mu N dt overshoots zero slip by about
mu N dt / m_eff, an error proportional to dt (at dt = 2e-3 a few per cent of the paper
car's speed on plain ground, 12 % on the cosine wave). Here each wheel's contacts are one
contact (the normal-force-weighted mean of its rim points' offsets and normals); with every
other force of the step applied, the contact point would move with ``ut`` along the ground.
The friction impulse j is the one that brings that to zero, ``K j = -ut`` in the tangent
plane (K: the point's velocity change per unit impulse), if ``|j| <= mu N dt``; else the
point slips and ``j = -mu N dt ut/|ut|``: full Coulomb friction opposing the predicted slip.
A rolling wheel then sticks exactly, a parked car holds (at dt <= 1e-3 with the paper's
damped spokes; at 2e-3 a braked car oscillates, docs/ACCURACY.md), a sliding one slides.

The caller gives the velocity changes ``d1``, ``d2`` of the contact point per unit impulse
along two tangents (for a free wheel M^-1; for a wheel held by implicit dashpots their
theta-method response, passes/implicit_spokes.py) and applies ``a1 t1 + a2 t2``.
"""

import taichi as ti

from ..lanes import bc, cross, dot, matTvec, matvec, row, select_rows, vec3
from .implicit_spokes import apply6, rot_z, rot_zT


@ti.func
def contact_frame(n_sum, r_sum, fn_sum):
    """The wheel's one contact from the sums over its rim points in contact of fn n
    (``n_sum``) and fn r (``r_sum``, r the offset from the wheel's centre) and of fn
    (``fn_sum``): (unit normal, offset of the contact point, tangent t1, tangent t2, in
    contact). Lanes with no contact get an arbitrary orthonormal frame."""
    has = fn_sum > 0.0
    zero = fn_sum * 0.0
    nn = dot(n_sum, n_sum)
    n = select_rows(has & (nn > 0.0), n_sum * bc(1.0 / ti.sqrt(ti.select(nn > 0.0, nn, 1.0))),
                    vec3(zero, zero, zero + 1.0))
    rc = r_sum * bc(1.0 / ti.select(has, fn_sum, 1.0))
    # a tangent: n x e with e the axis x, or y where n is close to x
    near_x = ti.abs(row(n, 0)) > 0.9
    e = select_rows(near_x, vec3(zero, zero + 1.0, zero), vec3(zero + 1.0, zero, zero))
    t1 = cross(n, e)
    t1 = t1 * bc(1.0 / ti.sqrt(dot(t1, t1)))
    t2 = cross(n, t1)
    return n, rc, t1, t2, has


@ti.func
def stick_or_slip(ut, t1, t2, d1, d2, limit, has):
    """Coefficients (a1, a2) of the friction impulse a1 t1 + a2 t2: the one that stops the
    predicted tangential velocity ``ut`` (``d1``, ``d2``: the contact point's velocity change
    per unit impulse along t1, t2) if its size is at most ``limit`` (mu N dt), else the
    impulse of size ``limit`` opposing ``ut``; zero in lanes without contact (``has``)."""
    k11, k12, k21, k22 = dot(t1, d1), dot(t1, d2), dot(t2, d1), dot(t2, d2)
    b1, b2 = -dot(t1, ut), -dot(t2, ut)
    det = k11 * k22 - k12 * k21
    ok = has & (det > 0.0)
    inv_det = 1.0 / ti.select(ok, det, 1.0)
    a1 = (k22 * b1 - k12 * b2) * inv_det
    a2 = (k11 * b2 - k21 * b1) * inv_det
    slip2 = b1 * b1 + b2 * b2
    slips = a1 * a1 + a2 * a2 > limit * limit
    scale = limit / ti.sqrt(ti.select(slip2 > 0.0, slip2, 1.0))
    a1 = ti.select(slips, ti.select(slip2 > 0.0, b1 * scale, 0.0), a1)
    a2 = ti.select(slips, ti.select(slip2 > 0.0, b2 * scale, 0.0), a2)
    return ti.select(ok, a1, 0.0), ti.select(ok, a2, 0.0)


@ti.func
def off_axle(v, axis, locked):
    """``v`` less its component along the unit ``axis`` in lanes where ``locked``."""
    return v - axis * bc(ti.select(locked, dot(axis, v), 0.0))


@ti.func
def free_response(t, rc, inv_m, R, inv_I, axis, locked):
    """Velocity change of a free rigid wheel's point at offset ``rc`` per unit impulse along
    ``t`` applied there (mass 1/``inv_m``, orientation ``R``, body-frame inverse inertia
    ``inv_I``); where ``locked`` (a braked wheel) the impulse's torque about the ``axis``
    goes through the brake to the body (held for the step)."""
    dw = matvec(R, matvec(inv_I, matTvec(R, off_axle(cross(rc, t), axis, locked))))
    return t * bc(inv_m) + cross(dw, rc)


@ti.func
def free_wheel_friction(n_sum, r_sum, fn_sum, mu, dt, vw, Lw, Fw, Tw, inv_m, Rw, inv_I, axis, locked):
    """Friction force on a wheel whose spokes are explicit (and its torque about the
    centre): velocity ``vw``, angular momentum ``Lw``, every other force ``Fw`` and torque
    ``Tw`` of the step, orientation ``Rw`` (its angular velocity at the end of the step is
    Rw I^-1 Rw^T L, as the integration computes it). ``locked``: lanes whose brake is on, which then holds the wheel's spin about its ``axis``
    against the friction's torque (the brake's stopping torque, computed after, takes it to
    the body)."""
    n, rc, t1, t2, has = contact_frame(n_sum, r_sum, fn_sum)
    vs = vw + Fw * bc(inv_m * dt)
    ws = matvec(Rw, matvec(inv_I, matTvec(Rw, Lw + Tw * dt)))
    us = vs + cross(ws, rc)
    ut = us - n * bc(dot(n, us))
    d1 = free_response(t1, rc, inv_m, Rw, inv_I, axis, locked)
    d2 = free_response(t2, rc, inv_m, Rw, inv_I, axis, locked)
    a1, a2 = stick_or_slip(ut, t1, t2, d1, d2, mu * fn_sum * dt, has)
    f = (t1 * bc(a1) + t2 * bc(a2)) * (1.0 / dt)
    return f, cross(rc, f)


@ti.func
def _held_response(t, rc, Ainv, Rb, c, sn, axis, locked):
    """A wheel held by its implicit dashpots (the body fixed for the step): the change of
    its twist (axle frame, 6) and of its contact point's velocity (world) per unit impulse
    along ``t`` at ``rc``: dq = (M_w + theta h C11)^-1 (t, rc x t) in the axle frame (where
    ``locked``, a braked wheel, without the torque about its ``axis``: the brake takes it)."""
    fa = rot_zT(c, sn, matTvec(Rb, t))
    ta = rot_zT(c, sn, matTvec(Rb, off_axle(cross(rc, t), axis, locked)))
    dq = apply6(Ainv, ti.Matrix.rows([row(fa, 0), row(fa, 1), row(fa, 2), row(ta, 0), row(ta, 1), row(ta, 2)]))
    dv = matvec(Rb, rot_z(c, sn, vec3(row(dq, 0), row(dq, 1), row(dq, 2))))
    dw = matvec(Rb, rot_z(c, sn, vec3(row(dq, 3), row(dq, 4), row(dq, 5))))
    return dq, dv + cross(dw, rc)


@ti.func
def held_wheel_friction(n_sum, r_sum, fn_sum, mu, h, vw, ww, dqw, Ainv, mw, Iw, Rb, c, sn, axis, locked):
    """Friction on a wheel after the coupled spoke solve (``dqw``: its twist change in the
    axle frame; ``vw``, ``ww``: its velocity and angular velocity before the step): the
    wheel's extra force and torque (world, about its centre) and the part of them the body
    takes back (extra minus the friction itself: through the spokes, and where ``locked``
    through the brake the friction's torque about the wheel's ``axis``)."""
    n, rc, t1, t2, has = contact_frame(n_sum, r_sum, fn_sum)
    vs = vw + matvec(Rb, rot_z(c, sn, vec3(row(dqw, 0), row(dqw, 1), row(dqw, 2))))
    ws = ww + matvec(Rb, rot_z(c, sn, vec3(row(dqw, 3), row(dqw, 4), row(dqw, 5))))
    us = vs + cross(ws, rc)
    ut = us - n * bc(dot(n, us))
    q1, d1 = _held_response(t1, rc, Ainv, Rb, c, sn, axis, locked)
    q2, d2 = _held_response(t2, rc, Ainv, Rb, c, sn, axis, locked)
    a1, a2 = stick_or_slip(ut, t1, t2, d1, d2, mu * fn_sum * h, has)
    dq = ti.Matrix.rows([row(q1, i) * a1 + row(q2, i) * a2 for i in ti.static(range(6))])
    inv_h = 1.0 / h
    Fx = matvec(Rb, rot_z(c, sn, vec3(row(dq, 0), row(dq, 1), row(dq, 2)))) * bc(mw * inv_h)
    Tx = matvec(Rb, rot_z(c, sn, matvec(Iw, vec3(row(dq, 3), row(dq, 4), row(dq, 5))))) * bc(inv_h)
    f = (t1 * bc(a1) + t2 * bc(a2)) * bc(inv_h)
    return Fx, Tx, Fx - f, Tx - cross(rc, f)
