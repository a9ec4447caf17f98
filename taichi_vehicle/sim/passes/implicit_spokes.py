"""Pass 5a (``run.integrator = "implicit_spokes"``): the spoke dashpots implicit, the four
wheels and the body solved together (lane form).

The constant matrices come from :mod:`taichi_vehicle.model.spoke_matrices` (per vehicle and wheel,
for the run's dt, in each wheel's axle frame: the body frame turned by the wheel's steering
angle about z). Per step, with every force computed explicitly first (f_w, f_b):

1. per wheel, in its axle frame: y_w = A^-1 h f_w; the body's right-hand side gets
   -T_w^T P h f_w and its matrix T_w^T G T_w (:func:`wheel_part`);
2. the body: S dq_b = h f_b - sum ..., S = M_b + sum T_w^T G T_w, by an unrolled Cholesky
   solve (:func:`solve6`);
3. per wheel: dq_w = y_w - Q T_w dq_b, and the correction wrench W_w = M_w dq_w / h - f_w
   (the implicit part of its spoke forces), turned back to the world (:func:`wheel_correction`).

The wheel integrates f_w + W_w; the body gets the exact opposite of W_w about its own centre
(:func:`~taichi_vehicle.sim.passes.implicit_spokes.body_reaction`), so momentum and angular
momentum are conserved to round-off whatever the matrices. T_w moves a body twist (v, w) in the
body frame about its centre to the wheel centre c_w in the axle frame: (R^T (v + w x c_w),
R^T w), R = Rz(steering angle); its transpose moves a wrench (F, T) back: (R F, R T + c_w x R F).

Matrices are lists of 36 lane expressions built at compile time (row-major); an entry that
is the Python number 0 is skipped, so the sparse transforms cost only their non-zeros.
"""

import taichi as ti

from ..lanes import cross, row, vec3

# compile-time helpers build lane expressions; each intermediate goes into a variable
# (what an assignment in a Taichi function does), else a subexpression used many times would be
# flattened again at each use and the unrolled solve would blow up
_var = ti.lang.impl.expr_init


def tri(i, j):
    """Index of entry (i, j) (either order) in the packed lower triangle."""
    if i < j:
        i, j = j, i
    return i * (i + 1) // 2 + j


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




def _rows(M, n):
    return [_var(row(M, i)) for i in range(n)]


def _mul(A, B, n=6):
    """A B for n x n lists of entries (0 entries skipped)."""
    out = []
    for i in range(n):
        for j in range(n):
            s = 0
            for k in range(n):
                a, b = A[n * i + k], B[n * k + j]
                if isinstance(a, (int, float)) and a == 0 or isinstance(b, (int, float)) and b == 0:
                    continue
                t = a * b if not (isinstance(a, (int, float)) and a == 1) else b
                s = t if isinstance(s, (int, float)) and s == 0 else s + t
            out.append(_var(s) if not isinstance(s, (int, float)) else s)
    return out


def _mv(A, v, n=6):
    out = []
    for i in range(n):
        s = 0
        for k in range(n):
            if isinstance(A[n * i + k], (int, float)) and A[n * i + k] == 0:
                continue
            t = A[n * i + k] * v[k]
            s = t if isinstance(s, (int, float)) and s == 0 else s + t
        out.append(_var(s) if not isinstance(s, (int, float)) else s)
    return out


def _lanes(entries, like):
    """The entries as lane expressions (a Python number becomes ``like * 0 + number``)."""
    return [e if not isinstance(e, (int, float)) else like * 0.0 + e for e in entries]


def _transpose(A, n=6):
    return [A[n * j + i] for i in range(n) for j in range(n)]


def _T(c, s, cw):
    """T (6x6): body twist about the centre, body frame -> twist at cw in the axle frame."""
    Rt = [c, s, 0, -s, c, 0, 0, 0, 1]                 # Rz^T
    cx = [0, -cw[2], cw[1], cw[2], 0, -cw[0], -cw[1], cw[0], 0]   # [cw]x
    # R^T (v + w x cw) = R^T v - R^T [cw]x w
    Rcx = _mul(Rt, cx, 3)
    T = [0] * 36
    for i in range(3):
        for j in range(3):
            T[6 * i + j] = Rt[3 * i + j]
            e = Rcx[3 * i + j]
            T[6 * i + 3 + j] = -e if not (isinstance(e, (int, float)) and e == 0) else 0
            T[6 * (3 + i) + 3 + j] = Rt[3 * i + j]
    return T


def wheel_part_py(Ainv, P, G, c, s, cw, f):
    """y = A^-1 f, the body's right-hand-side term -T^T P f and matrix term T^T G T (``f``:
    h times the wheel's wrench in its axle frame, 6 entries)."""
    T = _T(c, s, cw)
    Tt = _transpose(T)
    y = _mv(Ainv, f)
    rhs = _mv(Tt, _mv(P, f))
    K = _mul(Tt, _mul(G, T))
    return y, [-e for e in rhs], K, T


@ti.func
def wheel_part(Ainv, P, G, c, s, cw, f):
    """(y, rhs, K) of :func:`wheel_part_py` as lane matrices (6, L), (6, L), (36, L)."""
    y, r, K = ti.static(_wheel_part(Ainv, P, G, c, s, cw, f))
    return (ti.Matrix.rows([y[i] for i in ti.static(range(6))]), ti.Matrix.rows([r[i] for i in ti.static(range(6))]),
            ti.Matrix.rows([K[i] for i in ti.static(range(36))]))


def _wheel_part(Ainv, P, G, c, s, cw, f):
    y, rhs, K, _T_ = wheel_part_py(_rows(Ainv, 36), _rows(P, 36), _rows(G, 36), c, s,
                                   [_var(row(cw, i)) for i in range(3)], _rows(f, 6))
    like = row(f, 0)
    return _lanes(y, like), _lanes(rhs, like), _lanes(K, like)


@ti.func
def solve6(S, b):
    """x with S x = b, S (36, L) symmetric positive definite, b (6, L): unrolled Cholesky."""
    x = ti.static(_solve6(S, b))
    return ti.Matrix.rows([x[0], x[1], x[2], x[3], x[4], x[5]])


def _solve6(S, b):
    Sr = _rows(S, 36)
    K = [Sr[6 * i + j] for i in range(6) for j in range(i + 1)]
    assert len(K) == 21 and tri(5, 5) == 20
    return _cholesky_solve(K, _rows(b, 6))


@ti.func
def wheel_correction(Q, c, s, cw, y, dqb):
    """dq_w = y - Q T dq_b for the wheel (axle frame)."""
    x = ti.static(_wheel_correction(Q, c, s, cw, y, dqb))
    return ti.Matrix.rows([x[0], x[1], x[2], x[3], x[4], x[5]])


def _wheel_correction(Q, c, s, cw, y, dqb):
    T = _T(c, s, [_var(row(cw, i)) for i in range(3)])
    t = _mv(T, _rows(dqb, 6))
    q = _mv(_rows(Q, 36), t)
    yr = _rows(y, 6)
    return [_var(yr[i] - q[i]) for i in range(6)]     # (q[i] is never a bare number: Q is dense)


@ti.func
def apply6(M, g):
    """M g for a row-major 6x6 lane matrix ``M`` (36, L) and a lane 6-vector ``g`` (6, L)."""
    x = ti.static(_mv(_rows(M, 36), _rows(g, 6)))
    return ti.Matrix.rows([x[0], x[1], x[2], x[3], x[4], x[5]])


@ti.func
def rot_z(c, s, v):
    """Rz v for the lane 3-vector v (Rz = [[c, -s, 0], [s, c, 0], [0, 0, 1]])."""
    return vec3(c * row(v, 0) - s * row(v, 1), s * row(v, 0) + c * row(v, 1), row(v, 2))


@ti.func
def rot_zT(c, s, v):
    return vec3(c * row(v, 0) + s * row(v, 1), -s * row(v, 0) + c * row(v, 1), row(v, 2))


@ti.func
def body_reaction(Fc, Tc, xw, xb):
    """Force and torque (about the body's centre ``xb``) on the body, the opposite of the
    central spoke forces whose resultant on the wheel (centre ``xw``) is (Fc, Tc)."""
    return -Fc, -Tc - cross(xw - xb, Fc)

