"""Pass 1: rotate each rigid group by Rodrigues' formula (paper, section 4.1)."""

import taichi as ti


@ti.func
def rodrigues(v, k, c, s):
    """Rotate vector ``v`` about unit axis ``k`` by the angle with cosine ``c``, sine ``s``."""
    return v * c + k.cross(v) * s + k * (k.dot(v) * (1.0 - c))


@ti.func
def rotate_group(R, omega, dt):
    """Return ``Rodrigues(omega*dt) @ R``: the offsets ``R @ r0`` turned by omega*dt.

    The group's orientation is kept as the matrix ``R`` mapping body-frame offsets
    to world offsets; rotating its three columns is rotating every offset.
    """
    w = omega * dt
    th = w.norm()
    out = R
    if th > 0.0:
        k = w / th
        c = ti.cos(th)
        s = ti.sin(th)
        for j in ti.static(range(3)):
            col = rodrigues(ti.Vector([R[0, j], R[1, j], R[2, j]]), k, c, s)
            for i in ti.static(range(3)):
                out[i, j] = col[i]
    return out


@ti.func
def orthonormalize(R):
    """Remove round-off drift from a rotation matrix (Gram-Schmidt on its columns)."""
    c0 = ti.Vector([R[0, 0], R[1, 0], R[2, 0]]).normalized()
    c1 = ti.Vector([R[0, 1], R[1, 1], R[2, 1]])
    c1 = (c1 - c0 * c0.dot(c1)).normalized()
    c2 = c0.cross(c1)
    return ti.Matrix.cols([c0, c1, c2])
