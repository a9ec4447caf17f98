"""Pass 3a: the terrain height h(x, y) and its gradient, C1 bicubic Hermite interpolation of a
heightmap (lane form): the arithmetic of :func:`taichi_vehicle.terrain.heightmap.evaluate`.

Each lane reads the grid of its own vehicle's terrain (``TerrainField.grid_i``/``grid_f``,
loaded once per launch), finds its cell, gathers the four corners' [h, hx, hy, hxy] (one
4-vector load each, per lane) and sums the Hermite patch. Off the grid the coordinate is
clamped: the edge's height, constant outward, no gradient along the clamped axis.
"""

import taichi as ti

from ..lanes import row


@ti.func
def _basis(t):
    t2 = t * t
    t3 = t2 * t
    return (2.0 * t3 - 3.0 * t2 + 1.0, t3 - 2.0 * t2 + t, 6.0 * t2 - 6.0 * t, 3.0 * t2 - 4.0 * t + 1.0,
            -2.0 * t3 + 3.0 * t2, t3 - t2, 6.0 * t - 6.0 * t2, 3.0 * t2 - 2.0 * t)


@ti.func
def sample_heightmap(nodes: ti.template(), L: ti.template(), gi, gf, x, y, need):
    """(h, dh/dx, dh/dy) at L-vectors x, y; ``gi`` the lanes' (3, L) i32 grid rows
    [offset, nx, ny], ``gf`` their (7, L) [x0, y0, 1/dx, 1/dy, dx, dy, hmax]. Only lanes where
    ``need`` is true read the grid (the others get h = 0: the caller masks them); the
    per-lane loads are most of the cost, the arithmetic is done for all lanes at once."""
    off, nx, ny = row(gi, 0), row(gi, 1), row(gi, 2)
    x0, y0, idx, idy, dx, dy = row(gf, 0), row(gf, 1), row(gf, 2), row(gf, 3), row(gf, 4), row(gf, 5)
    u = (x - x0) * idx
    v = (y - y0) * idy
    nxm = ti.cast(nx - 1, float)
    nym = ti.cast(ny - 1, float)
    uc = ti.min(ti.max(u, 0.0), nxm)
    vc = ti.min(ti.max(v, 0.0), nym)
    i = ti.min(ti.cast(ti.floor(uc), ti.i32), nx - 2)
    j = ti.min(ti.cast(ti.floor(vc), ti.i32), ny - 2)
    t = uc - ti.cast(i, float)
    s = vc - ti.cast(j, float)
    base = off + i * ny + j
    p0, q0, dp0, dq0, p1, q1, dp1, dq1 = _basis(t)
    P0, Q0, dP0, dQ0, P1, Q1, dP1, dQ1 = _basis(s)
    h = x * 0.0
    ht = x * 0.0
    hs = x * 0.0
    for a in ti.static(range(2)):
        pa, qa, dpa, dqa = (p0, q0, dp0, dq0) if ti.static(a == 0) else (p1, q1, dp1, dq1)
        for b in ti.static(range(2)):
            pb, qb, dpb, dqb = (P0, Q0, dP0, dQ0) if ti.static(b == 0) else (P1, Q1, dP1, dQ1)
            k = base + (a * ny + b)
            f, fx, fy, fxy = x * 0.0, x * 0.0, x * 0.0, x * 0.0
            for lane in ti.static(range(L)):
                if need[lane]:
                    nd = nodes[k[lane]]
                    f[lane], fx[lane], fy[lane], fxy[lane] = nd[0], nd[1], nd[2], nd[3]
            fx, fy, fxy = fx * dx, fy * dy, fxy * dx * dy
            h += f * pa * pb + fx * qa * pb + fy * pa * qb + fxy * qa * qb
            ht += f * dpa * pb + fx * dqa * pb + fy * dpa * qb + fxy * dqa * qb
            hs += f * pa * dpb + fx * qa * dpb + fy * pa * dqb + fxy * qa * dqb
    hx = ti.select((u >= 0.0) & (u <= nxm), ht * idx, 0.0)
    hy = ti.select((v >= 0.0) & (v <= nym), hs * idy, 0.0)
    return h, hx, hy


@ti.func
def tile_bound(tiles: ti.template(), L: ti.template(), gi, gf, x, y, need):
    """The upper bound of the height over the tile of 8 x 8 cells holding (x, y) (clamped to
    the grid, like the interpolation), for the lanes where ``need`` is true (others: +inf)."""
    nx, ny = row(gi, 1), row(gi, 2)
    toff, ntx, nty = row(gi, 3), row(gi, 4), row(gi, 5)
    u = (x - row(gf, 0)) * row(gf, 2)
    v = (y - row(gf, 1)) * row(gf, 3)
    uc = ti.min(ti.max(u, 0.0), ti.cast(nx - 1, float))
    vc = ti.min(ti.max(v, 0.0), ti.cast(ny - 1, float))
    a = ti.min(ti.cast(ti.floor(uc * 0.125), ti.i32), ntx - 1)
    b = ti.min(ti.cast(ti.floor(vc * 0.125), ti.i32), nty - 1)
    k = toff + a * nty + b
    out = x * 0.0
    for lane in ti.static(range(L)):          # (every lane: the index is valid, clamped)
        out[lane] = tiles[k[lane]]
    return ti.select(need, out, ti.math.inf)
