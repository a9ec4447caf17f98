"""Per-frame records of a run: time, body centre of mass, velocity, wheel spin, points."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Records:
    """Frames recorded so far; frame 0 is the state the run started from.

    Arrays (``as_arrays``): ``t (F,)``, ``body_com (F, B, 3)``, ``body_vel (F, B, 3)``,
    ``wheel_spin (F, B, W)`` (angular speed of each wheel about its axle, rad/s),
    ``body_R (F, B, 3, 3)`` (orientation, body frame -> world), ``body_omega (F, B, 3)``
    (angular velocity, world), ``wheel_normal_force (F, B, W)`` (ground normal force on
    each wheel's rim points at the frame's last step, N; a wheel is in contact where it is
    > 0), for a vehicle of N > 1 bodies the other bodies' poses ``link_com (F, B, N - 1, 3)``
    and ``link_R (F, B, N - 1, 3, 3)``, and, when recorded, ``points (F, B, n_points, 3)``. Frames of a diverged vehicle
    after its divergence are NaN.
    """

    dt_frame: float
    t0: float
    parts: dict = field(default_factory=dict)
    physics_s: float = 0.0   # wall time spent stepping

    @classmethod
    def start(cls, sim, points: bool) -> "Records":
        rec = cls(dt_frame=sim.steps_per_frame * sim.dt, t0=sim.time)
        st = sim.body_state()
        W, N = sim.batch.n_wheels, sim.batch.n_bodies    # the body's group; the bodies
        R = st["R"][:, W]
        axis = np.einsum("bwij,bwj->bwi", st["R"][:, W + sim.batch.hosts()], sim.batch.axle_axis)
        spin = np.einsum("bwi,bwi->bw", st["omega"][:, :W], axis)
        rec.parts = {"body_com": [st["x"][None, :, W]], "body_vel": [st["v"][None, :, W]],
                     "wheel_spin": [spin[None]], "body_R": [R[None]],
                     "body_omega": [st["omega"][None, :, W]],
                     "wheel_normal_force": [st["wheel_normal_force"][None]]}
        if N > 1:
            rec.parts["link_com"] = [st["x"][None, :, W + 1:]]
            rec.parts["link_R"] = [st["R"][None, :, W + 1:]]
        if points:
            rec.parts["points"] = [sim.points()[None]]
        return rec

    def append(self, sim, new: dict, points: bool) -> None:
        for k, v in new.items():
            self.parts[k].append(v)
        if points:
            self.parts["points"].append(sim.points()[None])

    @property
    def n_frames(self) -> int:
        return sum(len(p) for p in self.parts["body_com"])

    def as_arrays(self) -> dict:
        out = {k: np.concatenate(v) for k, v in self.parts.items()}
        out["t"] = self.t0 + self.dt_frame * np.arange(self.n_frames)
        return out

    def speed(self) -> np.ndarray:
        """(F, B) speed of the body's centre of mass."""
        return np.linalg.norm(np.concatenate(self.parts["body_vel"]), axis=-1)
