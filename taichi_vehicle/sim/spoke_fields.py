"""Fields of the coupled implicit spoke dashpots (``run.integrator = "implicit_spokes"``):
the constant matrices of :func:`taichi_vehicle.model.spoke_matrices.coupled_matrices` per vehicle
(in lanes) and a per-step scratch of each wheel's explicit forces.

Fields:
  A_inv, P, G, Q: (B, W, 36) per wheel, row-major 6x6, for the current dt and the scheme's theta
  M_b: (B, N, 36) each body's mass matrix diag(m I, I_body) (body frame)
  I_w: (B, W, 9) each wheel's body-frame inertia tensor (its axle-frame one: spin-invariant)
  aux: (B, W, 24) scratch within a step: a wheel's explicit force, torque (world), y = A^-1 h f
    its rotated orientation, its ground normal force and the cos and sin of its steering angle
  contact: (B, W, 7) scratch within a step (implicit friction): a wheel's sums over its rim
    points in contact of fn n and fn r (passes/solve_friction.py) and its brake's axle torque
"""

import numpy as np
import taichi as ti

from .fields import Bound, Lanes
from ..model.spoke_matrices import coupled_matrices


@ti.data_oriented
class SpokeFields(Bound):
    def __init__(self, batch, dt: float, dtype, lanes: Lanes, theta: float = 1.0, load: bool = True):
        self.lanes = lanes
        self.theta = float(theta)
        F, W = lanes.field, batch.n_wheels
        self.A_inv, self.P, self.G, self.Q = (F(dtype, (W, 36)) for _ in range(4))
        self.M_b = F(dtype, (batch.n_bodies, 36))
        self.I_w = F(dtype, (W, 9))
        self.aux = F(dtype, (W, 24))
        self.contact = F(dtype, (W, 7))
        if load:
            self.load(batch, dt)

    def pairs(self, batch, dt: float) -> list:
        m = coupled_matrices(batch, dt, self.theta)
        B, W = batch.n_vehicles, batch.n_wheels
        return [(self.A_inv, m["A_inv"].reshape(B, W, 36)), (self.P, m["P"].reshape(B, W, 36)),
                (self.G, m["G"].reshape(B, W, 36)), (self.Q, m["Q"].reshape(B, W, 36)),
                (self.M_b, m["M_b"].reshape(B, batch.n_bodies, 36)),
                (self.I_w, np.asarray(batch.group_inertia)[:, :W].reshape(B, W, 9))]

    def load(self, batch, dt: float) -> None:
        self.lanes.put_many(self.pairs(batch, dt))

    def load_rows(self, batch, dt: float, rows) -> None:
        self.lanes.put_rows(self.pairs(batch, dt), rows)
