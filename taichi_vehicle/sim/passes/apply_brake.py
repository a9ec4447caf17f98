"""Pass 4b: brakes (lane form).

A sticking brake: the torque about the axle that would bring the wheel's spin relative
to the body to zero within this step (given the other torques on the wheel in it),
bounded by ``brake * max_brake_torque``. Below that bound the wheel holds relative to the
body (a parked car does not creep); beyond it the brake slips with its full torque
opposing the relative spin, like Coulomb friction. A plain ``-T sign(spin)`` chatters
around zero relative spin instead and lets the car creep."""

import taichi as ti


@ti.func
def brake_torque(needed, drive, limit):
    """The brake's share of the axle torque: what stops the relative spin (``needed``)
    less the drive torque, within [-limit, limit]."""
    return ti.min(ti.max(needed - drive, -limit), limit)


@ti.func
def stopping_torque(w_rel, dw_other, k_eff, dt):
    """Axle torque that makes the relative spin ``w_rel`` zero after a step of ``dt`` in
    which the other torques change it by ``dw_other``; ``k_eff`` = 1 / (a.Iw^-1 a + a.Ib^-1 a),
    the inertia of the relative spin."""
    return -k_eff * (w_rel + dw_other) / dt
