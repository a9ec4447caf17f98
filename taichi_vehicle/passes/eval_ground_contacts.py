"""Pass 3: penalty and Coulomb friction force of the ground (paper, equation (10))."""

import taichi as ti


@ti.func
def contact_force(u, H, grad, S, mu, c, reg):
    """Force on a point with H < 0, velocity ``u``, ground gradient ``grad``.

    depth = -H/|grad H|, n = grad H/|grad H|;
    F = S depth n - mu S depth Ut/|Ut| (zero friction where Ut = 0), with
    options: normal damping -c (u.n) n (the normal force never pulls), and a
    regularised friction Ut/sqrt(|Ut|^2 + reg^2) instead of Ut/|Ut| when reg > 0.
    """
    inv_g = 1.0 / grad.norm()
    n = grad * inv_g
    depth = -H * inv_g
    un = u.dot(n)
    fn = ti.max(S * depth - c * un, 0.0)
    ut = u - un * n
    ut2 = ut.dot(ut)
    f = fn * n
    if ut2 + reg * reg > 0.0:
        f -= (mu * S * depth / ti.sqrt(ut2 + reg * reg)) * ut
    return f
