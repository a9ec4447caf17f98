"""The per-vehicle metrics of a sweep: their names, the running reduction over frames
(:class:`Reducer`) and the crossing threshold of every point (:func:`cross_thresholds`).

Metrics are running reductions over the per-frame body records, so memory per vehicle
is that of its state, whatever the duration (no trajectory is kept).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:                                     # pragma: no cover
    from .plan import Plan

# name -> description; the crossing metrics only when there is a crossing threshold
METRICS = {
    "final_x": "x of the body's centre of mass at the end (last finite frame if diverged), m",
    "final_y": "y of the body's centre of mass at the end, m",
    "final_z": "z of the body's centre of mass at the end, m",
    "distance_x": "final_x minus the starting x, m",
    "max_x": "largest x the body's centre of mass reached, m",
    "max_speed": "largest speed of the body's centre of mass over the recorded frames, m/s",
    "final_speed": "speed of the body's centre of mass at the end, m/s",
    "cross_x": "the x threshold of the crossing metrics, m",
    "crossed": "1 if the body's centre of mass reached x >= cross_x, else 0",
    "cross_time": "time at which it first did (linear between frames), s; nan if never",
    "diverged": "1 if the vehicle diverged (then frozen), else 0",
    "diverged_step": "step at which it diverged, -1 if it did not",
}
CROSS_METRICS = ("cross_x", "crossed", "cross_time")
INT_METRICS = ("crossed", "diverged", "diverged_step")
BOOL_METRICS = ("crossed", "diverged")              # booleans in results.parquet


def metric_names(has_cross: bool) -> list[str]:
    return [m for m in METRICS if has_cross or m not in CROSS_METRICS]


class Reducer:
    """Running per-vehicle metrics over frames of body records."""

    def __init__(self, x0: np.ndarray, v0: np.ndarray, cross_x: np.ndarray | None, frame_dt: float):
        self.x0 = x0.astype(np.float64)
        self.last = self.x0.copy()
        s0 = np.linalg.norm(v0.astype(np.float64), axis=-1)
        self.max_speed = s0.copy()
        self.final_speed = s0.copy()
        self.max_x = self.x0[:, 0].copy()
        self.prev_x = self.x0[:, 0].copy()
        self.cross = None if cross_x is None else np.asarray(cross_x, dtype=np.float64)
        self.cross_t = None if cross_x is None else np.where(self.x0[:, 0] >= self.cross, 0.0, np.nan)
        self.frame_dt = frame_dt
        self.frame = 0

    def update(self, com: np.ndarray, vel: np.ndarray) -> None:
        k = com.shape[0]
        if k == 0:
            return
        com = com.astype(np.float64)
        speed = np.linalg.norm(vel.astype(np.float64), axis=-1)     # (k, B)
        x = com[..., 0]
        finite = np.isfinite(x)
        has = finite.any(axis=0)
        last = k - 1 - np.argmax(finite[::-1], axis=0)
        cols = np.flatnonzero(has)
        self.last[cols] = com[last[cols], cols]
        self.final_speed[cols] = speed[last[cols], cols]
        self.max_x = np.fmax(self.max_x, np.where(finite, x, -np.inf).max(axis=0))
        ok = finite & np.isfinite(speed)                              # frozen vehicles: NaN rows
        self.max_speed = np.fmax(self.max_speed, np.where(ok, speed, -np.inf).max(axis=0))
        if self.cross is not None:
            xs = np.concatenate([self.prev_x[None], x])             # (k+1, B)
            with np.errstate(invalid="ignore"):
                hit = xs[1:] >= self.cross
            new = hit.any(axis=0) & np.isnan(self.cross_t)
            if new.any():
                j = np.flatnonzero(new)
                f = np.argmax(hit[:, j], axis=0)
                xa, xb = xs[f, j], xs[f + 1, j]
                with np.errstate(invalid="ignore", divide="ignore"):
                    frac = np.clip((self.cross[j] - xa) / (xb - xa), 0.0, 1.0)
                frac = np.where(np.isfinite(frac), frac, 1.0)
                self.cross_t[j] = (self.frame + f + frac) * self.frame_dt
            self.prev_x = x[-1].copy()
        self.frame += k

    def result(self, status: np.ndarray, diverged_step: np.ndarray) -> dict:
        out = {"final_x": self.last[:, 0], "final_y": self.last[:, 1], "final_z": self.last[:, 2],
               "distance_x": self.last[:, 0] - self.x0[:, 0], "max_x": self.max_x,
               "max_speed": self.max_speed, "final_speed": self.final_speed}
        if self.cross is not None:
            out["cross_x"] = self.cross
            out["crossed"] = np.isfinite(self.cross_t).astype(np.int64)
            out["cross_time"] = self.cross_t
        out["diverged"] = (np.asarray(status) != 0).astype(np.int64)
        out["diverged_step"] = np.where(out["diverged"] == 1, np.asarray(diverged_step), -1).astype(np.int64)
        return out


# --------------------------------------------------------------------------- crossing threshold
def cross_thresholds(plan: Plan) -> np.ndarray | None:
    """The crossing threshold of every point, or None when there is none.

    ``--cross-x auto`` on a cosine ground ``H = z - A cos(k x)``: the first crest strictly
    ahead of the start, ``2 pi n / |k|``, per vehicle (k and the start may be varied)."""
    cx = plan.spec.cross_x
    N = plan.points.n
    if cx == "none":
        return None
    if cx != "auto":
        return np.full(N, float(cx))
    out = np.full(N, np.nan)
    any_cos = False
    for gi, g in enumerate(plan.groups):
        if g.scene["ground.kind"] != "cosine":
            continue
        any_cos = True
        vals = plan.values(gi, g.rows)
        k = np.abs(vals.get("ground.params.k", np.full(len(g.rows), g.scene["ground.params.k"])))
        x0 = vals["initial.position"][:, 0] if "initial.position" in vals else np.full(
            len(g.rows), g.scene["initial.position"][0])
        with np.errstate(divide="ignore", invalid="ignore"):
            period = 2 * np.pi / k
            n = np.floor(x0 / period + 1e-12) + 1          # next crest strictly ahead
            out[g.rows] = np.where(k > 0, n * period, np.nan)
    return out if any_cos else None


def default_cross_x_text(plan: Plan) -> str:
    """The crossing threshold in words (the plan's text and summary.json)."""
    if plan.cross_x is None:
        return "none (no crossing metrics)"
    u = np.unique(plan.cross_x[np.isfinite(plan.cross_x)])
    how = "given" if plan.spec.cross_x not in ("auto", "none") else "first crest ahead of the start"
    return (f"{u[0]:.6g} m ({how})" if len(u) == 1 else
            f"{len(u)} values from {u.min():.6g} to {u.max():.6g} m ({how})")
