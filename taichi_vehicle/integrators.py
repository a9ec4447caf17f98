"""The time-integration schemes (``run.integrator``), as data: what each changes in the fused
kernel (compile-time switches of :class:`~taichi_vehicle.step_kernel.StepKernel`). Measured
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
  matrices precomputed for the run's dt (spoke_matrices.py, passes/implicit_spokes.py,
  step_coupled.py): stable beyond the explicit dashpot bound on damped scenes.
"""

INTEGRATORS: dict[str, dict[str, bool]] = {
    "semi_implicit_euler": {"split_rotation": False, "implicit_spokes": False},
    "split_euler": {"split_rotation": True, "implicit_spokes": False},
    "implicit_spokes": {"split_rotation": True, "implicit_spokes": True},
}
DEFAULT_INTEGRATOR = "semi_implicit_euler"

#: The recommended scheme and time step, by whether the spokes are damped: from
#: ``python tools/accuracy.py`` (docs/accuracy.json, ``recommended_by_class``; the rule and
#: the errors behind it in docs/ACCURACY.md). ``--fast`` and ``recommended()`` use them.
RECOMMENDED = {
    "undamped": {"integrator": "split_euler", "dt": 2.5e-4},
    "damped": {"integrator": "semi_implicit_euler", "dt": 5e-5},
}


def stiff_dashpots(scene, dt: float) -> bool:
    """Whether the scene's spoke dashpots are stiff at time step ``dt``: dt D N / m_w >= 0.5
    (N = 2 rim_points spokes per wheel, m_w the wheel's mass), where the explicit scheme nears
    its bound (measured: D = 20, 40 spokes, m_w = 0.1 kg diverges above dt = 3.5e-4, where
    the ratio is 2.8). The paper's slopes (D = 20) are stiff at 1e-4 already; the environments'
    light D = 0.3 are not even at 1e-3 (0.12)."""
    n = 2 * scene["vehicle.rim_points"]
    return dt * scene["vehicle.spring_damping"] * n / scene["vehicle.wheel_mass"] >= 0.5


def recommended(scene) -> dict:
    """``{"integrator", "dt", "class"}`` recommended for ``scene``: "damped" where its spoke
    dashpots are stiff at the undamped class's step (:func:`stiff_dashpots`), else
    "undamped"; the step shortened if needed so that ``run.frame_interval`` stays a whole
    number of steps."""
    import math

    cls = "damped" if stiff_dashpots(scene, RECOMMENDED["undamped"]["dt"]) else "undamped"
    rec = RECOMMENDED[cls]
    fi = scene["run.frame_interval"]
    n = max(1, math.ceil(fi / rec["dt"] - 1e-9))
    return {"integrator": rec["integrator"], "dt": fi / n, "class": cls}
