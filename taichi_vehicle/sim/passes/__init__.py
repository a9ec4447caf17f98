"""The passes of one substep, each a ``ti.func`` inlined into the fused kernel.

In the order :mod:`taichi_vehicle.sim.simulator` calls them:
``rotate_rigid_groups`` -> ``eval_springs`` -> ``eval_ground_contacts`` ->
``apply_drive`` -> ``integrate``.
"""
