"""Pass 3: penalty and Coulomb friction force of the ground (paper, equation (10)), lane form."""

import taichi as ti

from ..lanes import bc, dot, vec3


@ti.func
def contact_force(u, H, gx, gy, gz, S, mu, c, reg):
    """Force on a point with H < 0, velocity ``u`` and ground gradient (gx, gy, gz);
    returns (force, normal force fn, depth).

    depth = -H/|grad H|, n = grad H/|grad H|;
    fn = max(S depth - c (u.n), 0) (with normal damping c; the normal force never pulls),
    F = fn n - mu fn Ut/|Ut| (zero friction where Ut = 0): friction is mu times the
    normal force after its clamp, so it vanishes where the normal force does; with the
    option of a regularised friction Ut/sqrt(|Ut|^2 + reg^2) instead of Ut/|Ut| when
    reg > 0. Lanes not in contact must be masked out by the caller."""
    inv_g = 1.0 / ti.sqrt(gx * gx + gy * gy + gz * gz)
    n = vec3(gx * inv_g, gy * inv_g, gz * inv_g)
    depth = -H * inv_g
    un = dot(u, n)
    fn = ti.max(S * depth - c * un, 0.0)
    ut = u - n * bc(un)
    w = dot(ut, ut) + reg * reg
    fric = ti.select(w > 0.0, mu * fn / ti.sqrt(ti.select(w > 0.0, w, 1.0)), 0.0)
    return n * bc(fn) - ut * bc(fric), fn, depth
