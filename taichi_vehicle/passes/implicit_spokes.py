"""Pass 5a (``run.integrator = "implicit_spokes"``): the spoke dashpots between each wheel and
the body, implicit for the wheel (lane form).

For wheel w, spoke k joins rim point a_k (offset r_k from the wheel's centre, world frame) to
axle point b_k on the body; n_k is the unit vector from a_k to b_k. Its dashpot puts
lambda_k n_k on a_k (and the opposite on b_k) with lambda_k = D n_k . (u_b - u_a). With the
wheel's generalised velocity q = (v, omega), u_a = v + omega x r_k, so n_k . u_a = j_k . q with
j_k = (n_k, r_k x n_k), and the generalised dashpot force on the wheel has the Jacobian -C,
C = D sum_k j_k j_k^T (6x6, symmetric positive semi-definite). The body's velocity is held as
given for the wheel's solve. All forces are computed explicitly first (the explicit dashpot
included): F = (F_w, T_w). Backward Euler in the dashpots, linearised (exact: they are linear
in q at fixed geometry):

    (M + dt C) dq = dt F,      M = diag(m I3, I_world),

i.e. M dq = dt (F + Fc). Gravity accelerates the wheel and the body alike and changes no
spoke's length rate, so the solve is done in the freely falling frame: F there excludes the
wheel's weight (a free fall stays exact), while the wheel still integrates its full force. So
M dq = dt (F - F_gravity + Fc) with the correction Fc = -C dq = sum_k mu_k j_k, mu_k = -D j_k . dq:
a sum of central spoke forces mu_k n_k on the rim points. The wheel integrates F + Fc as
usual (v += (F_w + Fc_v) dt/m, L += (T_w + Fc_w) dt: v += dq_v + g dt, L += I_world dq_w),
and the body gets the opposite of every mu_k n_k at its axle point b_k. Since the pair acts
along the line a_k b_k, their moment about any point cancels, so the body's correction is a
force -Fc_v and, about the body's centre x_b, the torque -Fc_w - (x_w - x_b) x Fc_v: linear
and angular momentum are conserved exactly (to round-off) whatever dq is.

The 6x6 solve is an unrolled Cholesky factorisation per lane; the symmetric matrices are
kept as their 21 lower-triangle entries, row by row (index ``tri(i, j)``, i >= j).
"""

import taichi as ti

from ..lanes import cross, dot, row, vec3

# The compile-time helpers below build lane expressions in Python; each intermediate is put
# into a variable (what an assignment in a Taichi function does), else a subexpression used
# many times would be flattened again at each use and the unrolled solve would blow up.
_var = ti.lang.impl.expr_init

_PAIRS = tuple((i, j) for i in range(6) for j in range(i + 1))


def tri(i, j):
    """Index of entry (i, j) (either order) in the packed lower triangle."""
    if i < j:
        i, j = j, i
    return i * (i + 1) // 2 + j


@ti.func
def spoke_row(pa, p, rr):
    """The Jacobian row j = (n, r x n) of the spoke from rim point ``p`` (offset ``rr`` from
    the wheel's centre) to axle point ``pa``, as a (6, L) lane vector."""
    d = pa - p
    n = d * ti.Matrix.rows([1.0 / ti.sqrt(dot(d, d))] * 3)
    t = cross(rr, n)
    return ti.Matrix.rows([row(n, 0), row(n, 1), row(n, 2), row(t, 0), row(t, 1), row(t, 2)])


@ti.func
def outer_packed(j):
    """j j^T as its 21 packed lower-triangle entries, (21, L)."""
    return ti.Matrix.rows([row(j, a) * row(j, b) for a, b in ti.static(_PAIRS)])


def _sym3_inverse(A):
    """Inverse of a symmetric 3x3 lane matrix (list of 9 L-vectors, row-major), by its
    adjugate; compile-time helper on lists of lane expressions."""
    a, b, c, d, e, f = A[0], A[1], A[2], A[4], A[5], A[8]
    c00 = d * f - e * e
    c01 = c * e - b * f
    c02 = b * e - c * d
    c11 = a * f - c * c
    c12 = b * c - a * e
    c22 = a * d - b * b
    c00, c01, c02, c11, c12, c22 = (_var(x) for x in (c00, c01, c02, c11, c12, c22))
    inv = _var(1.0 / (a * c00 + b * c01 + c * c02))
    return [c00 * inv, c01 * inv, c02 * inv, c01 * inv, c11 * inv, c12 * inv, c02 * inv, c12 * inv, c22 * inv]


def _cholesky_solve(K, b):
    """x with K x = b for the packed SPD 6x6 lane matrix ``K`` (list of 21 L-vectors) and
    the lane 6-vector ``b`` (list of 6): unrolled at compile time."""
    n = 6
    Lm = {}
    for i in range(n):
        for j in range(i + 1):
            s = K[tri(i, j)]
            for k in range(j):
                s = s - Lm[i, k] * Lm[j, k]
            if i == j:
                Lm[i, i] = _var(ti.sqrt(s))
            else:
                Lm[i, j] = _var(s / Lm[j, j])
    y = []
    for i in range(n):
        s = b[i]
        for k in range(i):
            s = s - Lm[i, k] * y[k]
        y.append(_var(s / Lm[i, i]))
    x = [None] * n
    for i in reversed(range(n)):
        s = y[i]
        for k in range(i + 1, n):
            s = s - Lm[k, i] * x[k]
        x[i] = _var(s / Lm[i, i])
    return x


@ti.func
def implicit_spoke_correction(Cj, D, mass, Rw, inv_I0, F, T, dt):
    """The correction (Fc, Tc) to wheel force ``F`` and torque ``T`` that makes its spoke
    dashpots implicit: ``Cj`` = sum_k j_k j_k^T (packed, (21, L)), ``D`` the dashpot constant,
    ``mass`` the wheel's mass, ``Rw`` its orientation and ``inv_I0`` its body-frame inverse
    inertia (lane 3x3). Solves (M + dt D Cj) dq = dt (F, T) and returns -D Cj dq split into a
    force and a torque (about the wheel's centre)."""
    # (called in static scope: a compile-time helper building lane expressions)
    return ti.static(_correction(Cj, D, mass, Rw, inv_I0, F, T, dt))


def _correction(Cj, D, mass, Rw, inv_I0, F, T, dt):
    I0 = [_var(e) for e in _sym3_inverse([_var(row(inv_I0, i)) for i in range(9)])]
    R = [_var(row(Rw, i)) for i in range(9)]
    # I_world = R I0 R^T
    RI = [_var(sum(R[3 * i + k] * I0[3 * k + j] for k in range(3))) for i in range(3) for j in range(3)]
    Iw = [_var(sum(RI[3 * i + k] * R[3 * j + k] for k in range(3))) for i in range(3) for j in range(3)]
    c = [_var(row(Cj, e) * D) for e in range(21)]
    hc = [ce * dt for ce in c]
    K = []
    for i, j in _PAIRS:
        e = hc[tri(i, j)]
        if i < 3 and j < 3:
            if i == j:
                e = e + mass
        elif i >= 3 and j >= 3:
            e = e + Iw[3 * (i - 3) + (j - 3)]
        K.append(_var(e))
    f = [row(F, 0), row(F, 1), row(F, 2), row(T, 0), row(T, 1), row(T, 2)]
    dq = _cholesky_solve(K, [_var(fe * dt) for fe in f])
    fc = [_var(-sum(c[tri(i, k)] * dq[k] for k in range(6))) for i in range(6)]
    return vec3(fc[0], fc[1], fc[2]), vec3(fc[3], fc[4], fc[5])


@ti.func
def body_reaction(Fc, Tc, xw, xb):
    """Force and torque (about the body's centre ``xb``) on the body, the opposite of the
    central spoke forces whose resultant on the wheel (centre ``xw``) is (Fc, Tc)."""
    return -Fc, -Tc - cross(xw - xb, Fc)

