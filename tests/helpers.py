"""NumPy diagnostics for tests: totals of momentum, angular momentum and energy, the energy over
time, a bicubic test polynomial, the acceleration up a slope; a cache of compiled simulators;
the least-squares circle through a path."""

import numpy as np


def circle_fit(P):
    """Centre and radius of the least-squares circle through points P (n, 2)."""
    A = np.c_[2 * P, np.ones(len(P))]
    cx, cy, c = np.linalg.lstsq(A, (P ** 2).sum(1), rcond=None)[0]
    return np.array([cx, cy]), float(np.sqrt(c + cx * cx + cy * cy))


def totals(sim):
    """(P (B,3), Ltot (B,3)) total momentum and angular momentum about the origin."""
    st = sim.body_state()
    M = sim.batch.group_mass[..., None]
    P = (M * st["v"]).sum(1)
    L = (st["L"] + M * np.cross(st["x"], st["v"])).sum(1)
    return P, L


def energy(sim, gravity=True):
    """(B,) kinetic + spring (+ gravity) energy; ground penetration energy for H = z only."""
    st = sim.body_state()
    b = sim.batch
    M = b.group_mass
    kin = 0.5 * (M * (st["v"] ** 2).sum(-1)).sum(1) + 0.5 * (st["omega"] * st["L"]).sum(-1).sum(1)
    X = sim.points()
    sp = b.springs()
    d = np.linalg.norm(X[:, sp[:, 0]] - X[:, sp[:, 1]], axis=-1)
    rest = b.spring_rest.reshape(b.n_vehicles, -1)
    S = np.repeat(b.spring_stiffness, 2 * b.n_rim, axis=1)       # each spring's: its wheel's S
    e_spring = 0.5 * (S * (d - rest) ** 2).sum(1)
    pot = (M * st["x"][..., 2]).sum(1) * b.gravity if gravity else 0.0
    return kin + e_spring + pot


def energy_history(sim, steps: int, chunks: int = 20) -> np.ndarray:
    """Kinetic + spring energy (no gravity term) at the start and after each of ``chunks``
    runs of ``steps`` steps."""
    e = [energy(sim, gravity=False)[0]]
    for _ in range(chunks):
        sim.step(steps)
        e.append(energy(sim, gravity=False)[0])
    return np.array(e)


def bicubic_polynomial(rng):
    """A random sum of x^a y^b (a, b <= 3) and its gradient: (f, grad)."""
    c = rng.normal(size=(4, 4))

    def f(x, y):
        return sum(c[a, b] * x**a * y**b for a in range(4) for b in range(4))

    def grad(x, y):
        gx = sum(a * c[a, b] * x**(a - 1) * y**b for a in range(1, 4) for b in range(4))
        gy = sum(b * c[a, b] * x**a * y**(b - 1) for a in range(4) for b in range(1, 4))
        return gx, gy
    return f, grad


def uphill_acceleration(arrays, angle_deg: float = 30.0) -> float:
    """Vehicle 0's mean acceleration along an upward slope of ``angle_deg`` (rising towards +x)
    from its displacement over the run: 2 (s_T - s_0 - v_0 T) / T^2 (records of ``as_arrays()``)."""
    th = np.radians(angle_deg)
    d = np.array([np.cos(th), 0.0, np.sin(th)])
    T = arrays["t"][-1] - arrays["t"][0]
    s = arrays["body_com"][:, 0] @ d
    return float(2 * (s[-1] - s[0] - (arrays["body_vel"][0, 0] @ d) * T) / T**2)


class SimCache:
    """Simulators of one compiled kind (ground expression, rim points, integrator, batch size,
    lanes), reused and reloaded with the next scene: ``Simulator.reload`` gives the same
    results as a fresh one, bit for bit (tools/accuracy.py relies on it), and compiling the
    fused kernel is most of a test module's time. ``clear()`` when the module's Taichi goes."""

    def __init__(self):
        self._sims = {}

    def get(self, sc, n_vehicles=1, per_vehicle=None, lanes=None):
        import taichi_vehicle as tv

        key = (sc["ground.H"], sc["vehicle.rim_points"], sc["run.integrator"], n_vehicles, lanes)
        sim = self._sims.get(key)
        if sim is not None:
            try:
                sim.reload(per_vehicle=per_vehicle, scene=sc)
                return sim
            except tv.SceneError:
                pass
        sim = self._sims[key] = tv.Simulator(sc, n_vehicles=n_vehicles, per_vehicle=per_vehicle, lanes=lanes)
        return sim

    def clear(self):
        self._sims.clear()
