"""Top-down RGB frames of an env batch, drawn with matplotlib's Agg canvas (no pyplot, no
global state): the ground of the first vehicle shaded by height, each drawn vehicle's body
outline (through its wheel centres) and wheels (dark: in contact, light: in the air) and its target, if the task has
one."""

from __future__ import annotations

import numpy as np

COLORS = ("#d62728", "#1f77b4", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#17becf")


def ground_height_grid(scene, params, X, Y, iterations: int = 8):
    """Heights h(X, Y) of the ground H(x, y, h) = 0 with parameters ``params`` (P,), by
    Newton along z (NaN where it fails)."""
    from taichi_vehicle.sim.heights import heights_at       # (Taichi only when drawn)
    return heights_at(scene.ground_expr, X, Y, 0.0, np.asarray(params, dtype=float)[None, None, :], iterations)


class TopDownRenderer:
    def __init__(self, size=(480, 480), dpi: int = 100):
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        self.size = (int(size[0]), int(size[1]))
        W, H = self.size
        self.fig = Figure(figsize=(W / dpi, H / dpi), dpi=dpi, facecolor="white")
        self.canvas = FigureCanvasAgg(self.fig)
        self.ax = self.fig.add_axes((0, 0, 1, 1))

    def render(self, env) -> np.ndarray:
        from matplotlib.patches import Circle, Polygon

        raw = env._raw
        n = min(env.num_envs, max(1, env.render_vehicles))
        pos = raw["position"][:n]
        R = raw["R"][:n]
        ok = np.isfinite(pos).all(axis=1) & np.isfinite(R).all(axis=(1, 2))
        ts = env._ts
        targets = None
        if "target_x" in ts:
            targets = np.stack([ts["target_x"][:n], ts["target_y"][:n]], axis=1)
        elif "x_goal" in ts:
            targets = np.stack([ts["x_goal"][:n], pos[:, 1]], axis=1)
        pts = [pos[ok, :2]] + ([targets[ok]] if targets is not None else [])
        pts = np.concatenate(pts) if ok.any() else np.zeros((1, 2))
        lo, hi = pts.min(axis=0) - 4.0, pts.max(axis=0) + 4.0
        c, half = (lo + hi) / 2, (hi - lo).max() / 2
        W, H = self.size
        aspect = W / H
        xlim = (c[0] - half * max(aspect, 1), c[0] + half * max(aspect, 1))
        ylim = (c[1] - half / min(aspect, 1), c[1] + half / min(aspect, 1))

        ax = self.ax
        ax.cla()
        ax.set_axis_off()
        gx = np.linspace(*xlim, 96)
        gy = np.linspace(*ylim, 96)
        X, Y = np.meshgrid(gx, gy)
        Z = ground_height_grid(env.scene, env.sim.batch.ground_params[0], X, Y)
        if np.isfinite(Z).any():
            zlo, zhi = np.nanmin(Z), np.nanmax(Z)
            pad = 0.25 * max(zhi - zlo, 1e-3)
            ax.imshow(np.nan_to_num(Z, nan=zlo), origin="lower", extent=(*xlim, *ylim), cmap="gist_earth",
                      vmin=zlo - pad, vmax=zhi + pad, aspect="auto", interpolation="bilinear", alpha=0.6)
        b = env.sim.batch
        Wn = b.n_wheels
        st = env.sim.body_state()
        wc = st["x"][:n, :Wn, :2]                   # wheel centres, world, seen from above
        hosts = b.hosts()
        ex_w = st["R"][:n][:, Wn + hosts][..., :2, 0]  # each wheel's body's x axis (its rolling direction)
        r = np.linalg.norm(b.rim_offset[:n, :, 0], axis=-1)        # (n, W) wheel radii
        front = b.kingpin[:n, hosts == 0, 0].max(axis=1) if (hosts == 0).any() else np.zeros(n)
        spin_contact = raw["wheel_contact"][:n]
        for i in np.flatnonzero(ok):
            col = COLORS[i % len(COLORS)]
            ex = R[i, :2, 0]                           # the main body's x axis, seen from above
            for j in range(b.n_bodies):                # a body: the polygon through its wheel centres
                mine = np.flatnonzero(hosts == j)
                if len(mine) >= 2:
                    c2 = wc[i, mine]
                    ring = np.argsort(np.arctan2(*(c2 - c2.mean(axis=0)).T[::-1]))
                    ax.add_patch(Polygon(c2[ring], closed=True, fill=False, edgecolor=col, linewidth=1.6))
            ax.plot(*zip(pos[i, :2], pos[i, :2] + front[i] * ex), color=col, linewidth=1.2)
            for w in range(Wn):
                cw, e = wc[i, w], ex_w[i, w]
                tone = "#202020" if spin_contact[i, w] else "#b0b0b0"
                ax.plot(*zip(cw - r[i, w] * e, cw + r[i, w] * e), color=tone, linewidth=2.5,
                        solid_capstyle="butt")
            if targets is not None and "x_goal" in ts:
                ax.axvline(targets[i, 0], color=col, linestyle="--", linewidth=1.0)
            elif targets is not None:
                ax.add_patch(Circle(targets[i], getattr(env.task, "RADIUS", 0.5), fill=False,
                                    edgecolor=col, linestyle="--", linewidth=1.0))
                ax.plot(*targets[i], marker="x", color=col, markersize=7)
        ax.set_xlim(*xlim)
        ax.set_ylim(*ylim)
        ax.text(0.01, 0.99, f"{env.task.name}  t = {env.sim.time:.2f} s  ({n} of {env.num_envs} shown)",
                transform=ax.transAxes, va="top", ha="left", fontsize=8,
                bbox=dict(facecolor="white", alpha=0.7, edgecolor="none"))
        self.canvas.draw()
        img = np.asarray(self.canvas.buffer_rgba())[..., :3]
        return np.ascontiguousarray(img[:H, :W])

    def close(self):
        self.fig.clear()
