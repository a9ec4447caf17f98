"""Pass 5: semi-implicit Euler update of each rigid group (paper, section 4.3), lane form."""

import taichi as ti

from ..lanes import bc, matTvec, matvec


@ti.func
def integrate_group(x, v, L, F, tau, inv_mass, dt):
    """U += F/M dt; X += U dt (with the new U); L += tau dt."""
    v_new = v + F * bc(inv_mass * dt)
    return x + v_new * dt, v_new, L + tau * dt


@ti.func
def angular_velocity(R, inv_inertia_body, L):
    """Omega = I^-1 L with the current pose's inertia: R I0^-1 R^T L."""
    return matvec(R, matvec(inv_inertia_body, matTvec(R, L)))
