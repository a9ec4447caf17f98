"""Floating-point operations of one vehicle-step of the fused kernel (docs/PERFORMANCE.md,
*Floating-point operations per vehicle-step*), and the operations of a ground's generated code.
"""

from __future__ import annotations


def ground_ops(expr) -> tuple[int, int]:
    """Operations of the generated ground code: (H alone, H and gradient), after CSE."""
    import sympy as sp

    def count(exprs):
        subs, red = sp.cse(list(exprs))
        return int(sum(sp.count_ops(e) for _, e in subs) + sum(sp.count_ops(e) for e in red))
    return count([expr.H]), count([expr.H, *expr.grad])


def ground_calls(expr) -> tuple[int, int]:
    """Function calls (cos, sin, exp, sqrt, ...) in the same code: (H alone, H and gradient)."""
    import sympy as sp

    def count(exprs):
        subs, red = sp.cse(list(exprs))
        allx = [e for _, e in subs] + list(red)
        n = 0
        for e in allx:
            n += sum(1 for a in sp.preorder_traversal(e) if isinstance(a, sp.Function)
                     or (isinstance(a, sp.Pow) and a.exp in (sp.Rational(1, 2), sp.Rational(-1, 2))))
        return n
    return count([expr.H]), count([expr.H, *expr.grad])


def flop_count(n_rim: int, ground: tuple[int, int], contacts_per_step: float,
               calls: tuple[int, int] = (1, 2)) -> dict:
    """Floating-point operations of one vehicle-step of the fused kernel, counted by hand
    from sim/kernel.py / sim/passes/*.py (docs/PERFORMANCE.md shows the derivation).

    Convention: +, -, *, /, sqrt, max, sin, cos count 1 each; comparisons 0. ``ground``:
    (ops of H, ops of H and its gradient) from :func:`ground_ops`; ``contacts_per_step``:
    points (rim and body) with H < 0 per vehicle-step."""
    h, hg = ground
    spring = 3 + 5 + 1 + 3 + 3 + 5 + 4 + 3                  # d, |d|^2, sqrt, n, du, n.du, T, T n = 27
    rim = (15 + 3 + 12                                        # R r0, X = x + R r0, U = u + w x r
           + 2 * spring                                       # two spokes
           + h                                                # H(X) (branch test)
           + 6 + 3 + 12 + 6)                                  # f0+f1+fg, F +=, T += r x f, axle ends -=
    contact = hg + 47                                         # H and grad, normal, depth, friction
    body_point = 15 + 3 + 12 + h + 3 + 12                     # a = Rb a0, X, U, H, F +=, T += a x f
    rotate = 3 + 6 + 3 + 2 + 3 * 31                           # w dt, |.|, k, cos+sin, 3 Rodrigues columns
    integrate = 19 + 45                                       # U, X, L; Omega = R I0^-1 R^T L
    wheel = (rotate + 30 + 6 + 24                             # rotate, axle ends: offsets, X, U
             + 2 + 15 + 3 + 3 + 3                             # gravity, axle axis, drive, reaction, T +=
             + integrate + 27 + 6 + 5)                        # integrate, reaction on the body, |U|^2
    body = rotate + 2 + integrate + 5
    parts = {"rim_point": rim, "body_point": body_point, "wheel_group": wheel, "body_group": body,
             "contact_point_extra": contact}
    base = 4 * n_rim * rim + 8 * body_point + 4 * wheel + body
    npts, c = 4 * n_rim + 8, contacts_per_step
    # the slow ones among them (each tens of cycles, not pipelined like +, *)
    slow = {"div": 4 * n_rim * 6 + 5 * (3 + 1) + c * 2,          # n = d/|d|; k = w/th, gravity; 1/|g|, friction
            "sqrt": 4 * n_rim * 2 + 5 + c * 2,                     # |d|; theta; |g|, |U_t|
            "ground_calls": npts * calls[0] + c * calls[1],        # cos in H(X), cos+sin in the gradient
            "sin_cos_rotation": 5 * 2}
    return {"per_part": parts, "n_rim": n_rim, "ground_ops": {"H": h, "H_and_grad": hg},
            "no_contact": base, "contacts_per_step": c, "slow_ops_per_vehicle_step": slow,
            "per_vehicle_step": base + c * contact}

