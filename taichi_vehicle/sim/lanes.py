"""Vehicles in SIMD lanes: the value types and small vector algebra the passes use.

The kernels step a *pack* of L vehicles per thread. A per-vehicle scalar is an
L-vector (one lane per vehicle); a 3-vector is a (3, L) matrix (rows x, y, z); a
3x3 matrix is a (9, L) matrix (row-major rows). Every operation is element-wise
across lanes, so LLVM emits SIMD instructions, and branches become selects.
With L = 1 the same code steps one vehicle per thread.
"""

import taichi as ti


@ti.func
def row(M: ti.template(), i: ti.template()):
    """Row i of a lane matrix, as an L-vector."""
    return ti.Vector([M[i, j] for j in ti.static(range(M.m))])


@ti.func
def vec3(x, y, z):
    return ti.Matrix.rows([x, y, z])


@ti.func
def bc(s):
    """Broadcast an L-vector to a (3, L) lane 3-vector."""
    return ti.Matrix.rows([s, s, s])


@ti.func
def zero3(s):
    """A zero lane 3-vector shaped like the L-vector ``s``."""
    z = s * 0.0
    return ti.Matrix.rows([z, z, z])


@ti.func
def dot(a, b):
    t = a * b
    return ti.Vector([t[0, j] + t[1, j] + t[2, j] for j in ti.static(range(a.m))])


@ti.func
def cross(a, b):
    ax, ay, az = row(a, 0), row(a, 1), row(a, 2)
    bx, by, bz = row(b, 0), row(b, 1), row(b, 2)
    return vec3(ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx)


@ti.func
def matvec(R, r):
    """R r for (9, L) R and (3, L) r."""
    x, y, z = row(r, 0), row(r, 1), row(r, 2)
    return vec3(row(R, 0) * x + row(R, 1) * y + row(R, 2) * z,
                row(R, 3) * x + row(R, 4) * y + row(R, 5) * z,
                row(R, 6) * x + row(R, 7) * y + row(R, 8) * z)


@ti.func
def matTvec(R, r):
    """R^T r."""
    x, y, z = row(r, 0), row(r, 1), row(r, 2)
    return vec3(row(R, 0) * x + row(R, 3) * y + row(R, 6) * z,
                row(R, 1) * x + row(R, 4) * y + row(R, 7) * z,
                row(R, 2) * x + row(R, 5) * y + row(R, 8) * z)


@ti.func
def col(R, k: ti.template()):
    """Column k of a lane 3x3 matrix."""
    return vec3(row(R, k), row(R, 3 + k), row(R, 6 + k))


@ti.func
def from_cols(c0, c1, c2):
    return ti.Matrix.rows([row(c0, 0), row(c1, 0), row(c2, 0),
                           row(c0, 1), row(c1, 1), row(c2, 1),
                           row(c0, 2), row(c1, 2), row(c2, 2)])


@ti.func
def select_rows(mask, A, B):
    """Lane-wise choice between two lane matrices of the same shape."""
    return ti.Matrix.rows([ti.select(mask, row(A, i), row(B, i)) for i in ti.static(range(A.n))])


@ti.func
def load_rows(f: ti.template(), I: ti.template(), n: ti.template()):
    """Rows f[I + (0,)] ... f[I + (n-1,)] of a lane field, as an (n, L) matrix."""
    return ti.Matrix.rows([f[I + (i,)] for i in ti.static(range(n))])


@ti.func
def store_rows(f: ti.template(), I: ti.template(), M):
    for i in ti.static(range(M.n)):
        f[I + (i,)] = row(M, i)


@ti.func
def store_cols(f: ti.template(), I: ti.template(), c0: ti.template(), M):
    """f[I + (c0,)] ... f[I + (c0 + n - 1,)] <- the n rows of M."""
    for i in ti.static(range(M.n)):
        f[I + (c0 + i,)] = row(M, i)


@ti.func
def fast_cos(v):
    """cos by reduction to [-pi, pi] and a polynomial (vectorisable; ~1e-7 absolute)."""
    z = v - 6.283185307179586 * ti.floor(v * 0.15915494309189535 + 0.5)
    z2 = z * z
    return 1.0 + z2 * (-0.5 + z2 * (0.041666666666666664 + z2 * (
        -0.001388888888888889 + z2 * (2.48015873015873e-05 + z2 * (
            -2.755731922398589e-07 + z2 * (2.08767569878681e-09 + z2 * (
                -1.1470745597729725e-11 + z2 * (4.779477332387385e-14
                                                - z2 * 1.5619206968586225e-16))))))))


@ti.func
def fast_sin(v):
    """sin by reduction to [-pi, pi] and a polynomial (vectorisable; ~1e-7 absolute)."""
    z = v - 6.283185307179586 * ti.floor(v * 0.15915494309189535 + 0.5)
    z2 = z * z
    return z * (1.0 + z2 * (-0.16666666666666666 + z2 * (0.008333333333333333 + z2 * (
        -0.0001984126984126984 + z2 * (2.7557319223985893e-06 + z2 * (
            -2.505210838544172e-08 + z2 * (1.6059043836821613e-10 + z2 * (
                -7.647163731819816e-13 + z2 * (2.8114572543455206e-15
                                               - z2 * 8.22063524662433e-18)))))))))
