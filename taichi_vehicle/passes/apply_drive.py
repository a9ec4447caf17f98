"""Pass 4: the drive torque on each wheel, and its reaction on the body."""

import taichi as ti


@ti.func
def drive_torque(torque, mode, axle_world):
    """(torque on the wheel, torque on the body) for one wheel.

    mode 0 ('axle'): ``torque`` about the wheel's axle, the opposite on the body.
    mode 1 ('external_world_y'): about world +y on the wheel only, as the
    original scripts did (an external torque, no reaction).
    """
    axis = axle_world
    reaction = 1.0
    if mode == 1:
        axis = ti.Vector([0.0, 1.0, 0.0])
        reaction = 0.0
    tw = torque * axis
    return tw, -reaction * tw
