"""Pass 4: drive torque on each wheel, and its reaction on the body (lane form)."""

import taichi as ti

from ..lanes import bc, select_rows, vec3


@ti.func
def drive_torque(torque, mode, axle_world):
    """(torque on the wheel, torque on the body) of an extra wheel torque, per lane.

    mode 0 ('axle'): ``torque`` about the wheel's axle, the opposite on the body.
    mode 1 ('external_world_y'): about world +y on the wheel only, as the original
    scripts did (an external torque, no reaction)."""
    zero = torque * 0.0
    world_y = vec3(zero, zero + 1.0, zero)
    external = mode == 1
    tw = select_rows(external, world_y, axle_world) * bc(torque)
    return tw, tw * bc(ti.select(external, zero, zero - 1.0))


@ti.func
def motor_torque(throttle, max_torque, driven, w_rel, max_speed):
    """Axle torque of the motor on one wheel: ``throttle * max_torque`` on a driven wheel,
    none where the wheel already spins (relative to the body) at ``max_speed`` or faster in
    the torque's direction (``max_speed`` = 0: no limit)."""
    tau = throttle * max_torque * driven
    over = (max_speed > 0.0) & (tau * w_rel > 0.0) & (ti.abs(w_rel) >= max_speed)
    return ti.select(over, 0.0, tau)
