"""The time-integration schemes (``run.integrator``), as data: what each changes in the fused
kernel (compile-time switches of :class:`~taichi_vehicle.sim.kernel.StepKernel`). Measured
accuracy and cost of each: docs/ACCURACY.md (``python tools/accuracy.py``).

- ``semi_implicit_euler``: the paper's scheme (section 4.3), the default, kept for
  reproduction: rotate every group by its angular velocity, evaluate the forces, then
  U += F/M dt, X += U dt, L += tau dt.
- ``split_euler``: the same cost; the rotation is split into two halves around the force
  evaluation (half with the old angular velocity before, half with the new one after, as the
  translation moves with the new velocity). The paper's scheme rotates a whole step ahead of
  the translation, an O(dt) error that dominates on spinning wheels. (A friction capped at the
  force that stops a slip within the step was tried as well and dropped: it let a parked car
  creep at a speed proportional to dt, 0.18 m in 5 s at dt = 1e-3; docs/ACCURACY.md.)
- ``implicit_spokes``: ``split_euler`` with the spoke dashpots between the wheels and the body
  implicit (backward Euler), the four wheels and the body solved together with constant
  matrices precomputed for the run's dt (model/spoke_matrices.py, sim/passes/implicit_spokes.py,
  sim/coupled.py): stable beyond the explicit dashpot bound on damped scenes.
- ``implicit_friction``: ``split_euler`` with the rims' Coulomb friction solved per wheel at the
  velocity level (passes/solve_friction.py): the tangential impulse that brings the wheel's
  contact point to rest at the end of the step, given every other force on the wheel in it,
  if the friction cone allows it, else mu N opposing the predicted slip. The explicit
  ``-mu N sign(slip)`` chatters about zero slip with an amplitude ~ mu N dt / m, the error that
  dominated the paper scenes at large dt.
- ``implicit_spokes_friction``: both, the friction solved after the coupled spoke solve with
  the wheel's response through its implicit dashpots (the body held for the step), and the
  dashpots by the theta method with theta = 0.6 (``spoke_theta``; spoke_matrices.py) instead of
  backward Euler (theta = 1, implicit_spokes), whose first-order error dominated the driven
  upward slope at large dt (2.9 % against 1.5 % at dt = 2e-3; theta = 0.5 rings on the downward
  slope, docs/ACCURACY.md).
"""

import math

_EXPLICIT = {"implicit_spokes": False, "spoke_theta": 1.0}
INTEGRATORS: dict[str, dict] = {
    "semi_implicit_euler": {"split_rotation": False, **_EXPLICIT, "implicit_friction": False},
    "split_euler": {"split_rotation": True, **_EXPLICIT, "implicit_friction": False},
    "implicit_spokes": {"split_rotation": True, "implicit_spokes": True, "spoke_theta": 1.0,
                        "implicit_friction": False},
    "implicit_friction": {"split_rotation": True, **_EXPLICIT, "implicit_friction": True},
    "implicit_spokes_friction": {"split_rotation": True, "implicit_spokes": True, "spoke_theta": 0.6,
                                 "implicit_friction": True},
}
DEFAULT_INTEGRATOR = "semi_implicit_euler"

#: The recommended scheme and time step, by whether the spokes are damped: from
#: ``python tools/accuracy.py`` (docs/accuracy.json, ``recommended_by_class``; the rule and
#: the errors behind it in docs/ACCURACY.md). ``--fast`` and ``recommended()`` use them.
RECOMMENDED = {
    "undamped": {"integrator": "implicit_friction", "dt": 2e-3},
    "damped": {"integrator": "implicit_spokes_friction", "dt": 1e-3},
}


def stiff_dashpots(scene, dt: float) -> bool:
    """Whether the scene's spoke dashpots are stiff at time step ``dt``: dt D N / m_w >= 0.5
    (N = 2 rim_points spokes per wheel, m_w the wheel's mass), where the explicit scheme nears
    its bound (measured: D = 20, 40 spokes, m_w = 0.1 kg diverges above dt = 3.5e-4, where
    the ratio is 2.8). The paper's slopes (D = 20) are stiff at 1e-4 already; the environments'
    light D = 0.3 are not at the undamped class's 2e-3 (0.24)."""
    n = 2 * scene["vehicle.rim_points"]
    return dt * _damping_per_mass(scene) * n >= 0.5


def _damping_per_mass(scene) -> float:
    """The largest D / m_w of the vehicle's wheels (a vehicle file's own spokes and masses)."""
    spec = scene.vehicle
    if spec is None:
        return scene["vehicle.spring_damping"] / scene["vehicle.wheel_mass"]
    return max(scene[f"vehicle.wheel.{i}.spring_damping"] / scene[f"vehicle.wheel.{i}.mass"]
               for i in range(spec.n_wheels))


#: the schemes that take tilted steering axes (kingpin, caster angles): the coupled spoke
#: solve turns wheels about z (implicit_spokes and implicit_spokes_friction do not)
TILT_SCHEMES = tuple(k for k, v in INTEGRATORS.items() if not v["implicit_spokes"])


def joint_dt_limit(scene) -> float:
    """The longest time step the scene's joints take (inf: none): each joint's explicit spring
    k and dashpot c between bodies of reduced mass m need dt < 2 sqrt(m / k) and dt < 2 m / c;
    half of the smaller bound."""
    spec = scene.vehicle
    if spec is None or not spec.joints:
        return math.inf
    mass = [scene["vehicle.body_mass"]] + [scene[f"vehicle.body.{j}.mass"] for j in range(1, spec.n_bodies)]
    out = math.inf
    for k, j in enumerate(spec.joints):
        a, b = j["bodies"]
        m = mass[a] * mass[b] / (mass[a] + mass[b])
        kk, c = scene[f"vehicle.joint.{k}.stiffness"], scene[f"vehicle.joint.{k}.damping"]
        out = min(out, 0.5 * 2.0 * math.sqrt(m / kk), 0.5 * 2.0 * m / c if c > 0 else math.inf)
    return out


def recommended(scene) -> dict:
    """``{"integrator", "dt", "class"}`` recommended for ``scene``: "damped" where its spoke
    dashpots are stiff at the undamped class's step (:func:`stiff_dashpots`), else
    "undamped"; the step shortened to half the joints' bound where a vehicle's joints need it
    (:func:`joint_dt_limit`) and so that ``run.frame_interval`` stays a whole number of steps.
    A damped vehicle with tilted steering axes, which the coupled spoke schemes do not take,
    gets implicit_friction at a step where its dashpots are not stiff (class "tilted")."""
    cls = "damped" if stiff_dashpots(scene, RECOMMENDED["undamped"]["dt"]) else "undamped"
    rec = dict(RECOMMENDED[cls])
    spec = scene.vehicle
    if spec is not None and spec.tilted_steering and rec["integrator"] not in TILT_SCHEMES:
        n_spokes = 2 * scene["vehicle.rim_points"]
        cls, rec = "tilted", {"integrator": "implicit_friction",
                              "dt": min(RECOMMENDED["undamped"]["dt"], 0.4 / (_damping_per_mass(scene) * n_spokes))}
    rec["dt"] = min(rec["dt"], joint_dt_limit(scene))
    fi = scene["run.frame_interval"]
    n = max(1, math.ceil(fi / rec["dt"] - 1e-9))
    return {"integrator": rec["integrator"], "dt": fi / n, "class": cls}
