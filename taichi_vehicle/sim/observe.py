"""Observations of a batch, batch axis first, for control and learning.

:func:`observe` reads the state once and derives the body's pose (position, rotation
matrix, quaternion w-x-y-z), its linear and angular velocity in the world and body frames,
the wheels' spin relative to the body, their contact flag and normal force, and the
steering angle. :func:`ground_heights` samples the ground's height h(x, y) (H(x, y, h) = 0;
:func:`taichi_vehicle.sim.heights.heights_at`) on a grid fixed to each vehicle's heading.
"""

from __future__ import annotations

import numpy as np

from .heights import heights_at


def quaternion(R: np.ndarray) -> np.ndarray:
    """(..., 4) unit quaternions (w, x, y, z), w >= 0, of rotation matrices (..., 3, 3)."""
    R = np.asarray(R, dtype=float)
    w = np.sqrt(np.maximum(0.0, 1.0 + R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2])) / 2
    x = np.sqrt(np.maximum(0.0, 1.0 + R[..., 0, 0] - R[..., 1, 1] - R[..., 2, 2])) / 2
    y = np.sqrt(np.maximum(0.0, 1.0 - R[..., 0, 0] + R[..., 1, 1] - R[..., 2, 2])) / 2
    z = np.sqrt(np.maximum(0.0, 1.0 - R[..., 0, 0] - R[..., 1, 1] + R[..., 2, 2])) / 2
    x = np.copysign(x, R[..., 2, 1] - R[..., 1, 2])
    y = np.copysign(y, R[..., 0, 2] - R[..., 2, 0])
    z = np.copysign(z, R[..., 1, 0] - R[..., 0, 1])
    q = np.stack([w, x, y, z], axis=-1)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def wheel_angles(batch, steer: np.ndarray) -> np.ndarray:
    """(B, W) steering angle of each wheel (as the kernel's apply_steering computes it)."""
    d = steer[:, None]
    td = np.tan(d)
    y = batch.wheel_lateral
    L = batch.wheelbase[:, None]
    ack = np.arctan2(L * td, L - y * td)
    ang = np.where(batch.ackermann[:, None] > 0.5, ack, d)
    return np.where(batch.wheel_steered != 0.0, batch.wheel_steered * ang, 0.0)


def observe(sim) -> dict:
    """The observation dict of every vehicle (see the module docstring); keys and shapes:
    ``position (B, 3)``, ``R (B, 3, 3)`` body frame -> world, ``quat (B, 4)``,
    ``velocity``, ``angular_velocity`` (B, 3) world, ``velocity_body``,
    ``angular_velocity_body`` (B, 3), ``wheel_spin (B, W)`` about each axle relative to the
    body, rad/s, ``wheel_contact (B, W)`` bool, ``wheel_normal_force (B, W)`` N (W wheels),
    ``steer_angle (B,)`` rad, ``status (B,)`` 0 ok 1 diverged, ``time`` s."""
    st = sim.state.to_numpy()
    b = sim.batch
    g = b.body                                   # the body's group (after the wheels)
    R = st["R"][:, g]
    v, w = st["v"][:, g], st["omega"][:, g]
    ang = wheel_angles(b, st["steer_angle"])
    c, s = np.cos(ang), np.sin(ang)
    a = b.axle_axis
    axis_body = np.stack([c * a[..., 0] - s * a[..., 1], s * a[..., 0] + c * a[..., 1], a[..., 2]], axis=-1)
    axis = np.einsum("bij,bwj->bwi", R, axis_body)
    spin = np.einsum("bwi,bwi->bw", st["omega"][:, :g] - w[:, None, :], axis)
    fn = st["wheel_normal_force"]
    return {
        "position": st["x"][:, g], "R": R, "quat": quaternion(R),
        "velocity": v, "angular_velocity": w,
        "velocity_body": np.einsum("bji,bj->bi", R, v),
        "angular_velocity_body": np.einsum("bji,bj->bi", R, w),
        "wheel_spin": spin, "wheel_contact": fn > 0.0, "wheel_normal_force": fn,
        "steer_angle": st["steer_angle"], "status": st["status"], "time": sim.time,
    }


def heading(R: np.ndarray) -> np.ndarray:
    """(B,) yaw angle of the body's x axis, radians."""
    return np.arctan2(R[:, 1, 0], R[:, 0, 0])


def ground_heights(sim, xy_offsets, position=None, R=None, iterations: int = 8) -> np.ndarray:
    """(B, n) ground height h at the points ``position + Rz(heading) [dx, dy]`` for the n
    offsets ``xy_offsets`` (n, 2) in metres (x forward, y left of each vehicle's heading);
    NaN where Newton's method on H(x, y, z) = 0 along z does not converge."""
    if position is None or R is None:
        obs = observe(sim)
        position, R = obs["position"], obs["R"]
    off = np.asarray(xy_offsets, dtype=float).reshape(-1, 2)
    yaw = heading(R)
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    X = position[:, None, 0] + c * off[None, :, 0] - s * off[None, :, 1]
    Y = position[:, None, 1] + s * off[None, :, 0] + c * off[None, :, 1]
    return heights_at(sim.scene.ground_expr, X, Y, np.broadcast_to(position[:, None, 2], X.shape),
                      sim.batch.ground_params[:, None, :], iterations, sim.batch.terrain)
