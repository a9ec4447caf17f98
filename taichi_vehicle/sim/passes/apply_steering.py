"""Pass 1b: steering (lane form). The steering angle follows ``steer * max_steer_angle`` at
most ``steer_rate`` fast; a steered wheel's two axle points and its axle turn about the
body's z axis through the wheel's centre (its kingpin) by the wheel's angle, the same for
both front wheels or, with Ackermann geometry, more for the inner one. The springs and
the ground do the rest."""

import taichi as ti

from ..lanes import row, vec3


@ti.func
def update_steer_angle(angle, command, max_angle, rate, dt):
    """The angle moved towards ``command * max_angle`` by at most ``rate * dt``."""
    step = rate * dt
    return angle + ti.min(ti.max(command * max_angle - angle, -step), step)


@ti.func
def wheel_angle(delta, y, wheelbase, ackermann, steered):
    """Angle of a wheel at lateral offset ``y`` (body frame, + left) for the steering angle
    ``delta`` (+ left): ``delta`` itself, or with Ackermann geometry the angle whose axle
    line passes through the turn centre on the rear axle line,
    tan(angle) = wheelbase tan(delta) / (wheelbase - y tan(delta)); times the wheel's steer
    gain ``steered`` (1: the front wheels of the paper's car; negative: rear steer); 0 where
    the gain is 0."""
    td = ti.tan(delta)
    ack = ti.atan2(wheelbase * td, wheelbase - y * td)
    return ti.select(steered != 0.0, steered * ti.select(ackermann > 0.5, ack, delta), 0.0)


@ti.func
def turn_about_z(a, k, c, s):
    """Body-frame point ``a`` turned about the z axis through ``k`` by the angle with cosine
    ``c`` and sine ``s``."""
    dx, dy = row(a, 0) - row(k, 0), row(a, 1) - row(k, 1)
    return vec3(row(k, 0) + c * dx - s * dy, row(k, 1) + s * dx + c * dy, row(a, 2))


@ti.func
def turn_about(a, k, c, s):
    """Vector ``a`` turned about the unit axis ``k`` by the angle with cosine ``c`` and sine
    ``s`` (Rodrigues: a c + (k x a) s + k (k . a)(1 - c); lane form)."""
    ka = row(k, 0) * row(a, 0) + row(k, 1) * row(a, 1) + row(k, 2) * row(a, 2)
    kx = vec3(row(k, 1) * row(a, 2) - row(k, 2) * row(a, 1), row(k, 2) * row(a, 0) - row(k, 0) * row(a, 2),
              row(k, 0) * row(a, 1) - row(k, 1) * row(a, 0))
    return vec3(row(a, 0) * c + row(kx, 0) * s + row(k, 0) * ka * (1.0 - c),
                row(a, 1) * c + row(kx, 1) * s + row(k, 1) * ka * (1.0 - c),
                row(a, 2) * c + row(kx, 2) * s + row(k, 2) * ka * (1.0 - c))
