"""phase.png: a sweep's chosen metric over its varied keys.

Two varied keys on a grid: a heat map (first key along x, second along y), with the
boundary between crossed and not crossed drawn as a contour when the crossing metric
exists and diverged vehicles marked; more than two: the same over the first two keys,
averaged over the others. One key: a line plot. Samples: a scatter plot.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from ..io import atomic_path
from ..analysis.plots import agg_pyplot


def _numeric(col: np.ndarray):
    """(positions, tick labels or None) of a column of values."""
    if col.dtype != object:
        return col.astype(float), None
    labels = list(dict.fromkeys(col.tolist()))
    pos = {v: i for i, v in enumerate(labels)}
    return np.array([pos[v] for v in col.tolist()], dtype=float), labels


def _axis(ax, which: str, spec, labels):
    if labels is not None:
        getattr(ax, f"set_{which}ticks")(range(len(labels)))
        getattr(ax, f"set_{which}ticklabels")(labels)
    elif spec.kind == "log":
        getattr(ax, f"set_{which}scale")("log")
    getattr(ax, f"set_{which}label")(spec.key.name)


def _cross_label(cols: dict) -> str:
    cx = np.unique(np.asarray(cols["cross_x"])[np.isfinite(cols["cross_x"])])
    return f"x >= {cx[0]:.4g}" if len(cx) == 1 else "x >= cross_x"


def phase_plot(path, plan, cols: dict, metric: str) -> None:
    """Draw ``metric`` of the assembled results ``cols`` of ``plan`` into ``path``."""
    plt = agg_pyplot()
    spec = plan.spec
    vary = spec.vary
    z = np.asarray(cols[metric], dtype=float)
    crossed = np.asarray(cols["crossed"], dtype=float) if "crossed" in cols else None
    diverged = np.asarray(cols["diverged"]) == 1
    z = np.where(diverged, np.nan, z)
    fig, ax = plt.subplots(figsize=(7.2, 5.6) if len(vary) > 1 else (7, 4.2), dpi=120)
    title = f"{Path(plan.scene.source).stem}: {metric}"
    shape = plan.points.shape
    if len(vary) == 1:
        x, labels = _numeric(cols[vary[0].key.name])
        o = np.argsort(x, kind="stable")
        ax.plot(x[o], z[o], "-", lw=1.2, color="C0", label=metric)
        ax.plot(x[o], z[o], ".", ms=4, color="C0")
        if crossed is not None and (crossed == 1).any():
            c = (crossed == 1) & ~diverged
            ax.plot(x[c], z[c], "o", mfc="none", color="C1", label=f"crossed ({_cross_label(cols)})")
        if diverged.any():
            ax.plot(x[diverged], np.zeros(diverged.sum()), "x", color="red", label="diverged")
        _axis(ax, "x", vary[0], labels)
        ax.set_ylabel(metric)
        ax.grid(alpha=0.3)
        if len(ax.get_legend_handles_labels()[0]) > 1:
            ax.legend(fontsize=8)
    elif shape is not None:
        ax_vals = [v.grid_values() for v in vary]
        Z = z.reshape(shape)
        C = None if crossed is None else crossed.reshape(shape)
        D = diverged.reshape(shape)
        if len(vary) > 2:
            rest = tuple(range(2, len(vary)))
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)     # all-NaN slices
                Z = np.nanmean(Z, axis=rest)
            C = None if C is None else C.mean(axis=rest)
            D = D.any(axis=rest)
            title += f" (mean over {', '.join(v.key.name for v in vary[2:])})"
        xs, xl = _numeric(ax_vals[0])
        ys, yl = _numeric(ax_vals[1])
        mesh = ax.pcolormesh(xs, ys, np.ma.masked_invalid(Z.T), shading="nearest", cmap="viridis")
        fig.colorbar(mesh, ax=ax, label=metric)
        if C is not None and len(xs) > 1 and len(ys) > 1 and np.nanmin(C) < 0.5 < np.nanmax(C):
            ax.contour(xs, ys, C.T, levels=[0.5], colors="white", linewidths=1.8)
            ax.plot([], [], color="white", lw=1.8,
                    label=f"boundary of crossed (body reached {_cross_label(cols)})")
        if D.any():
            gx, gy = np.meshgrid(xs, ys, indexing="ij")
            ax.plot(gx[D], gy[D], "x", color="red", ms=4, label="diverged")
        if len(ax.get_legend_handles_labels()[0]):
            leg = ax.legend(fontsize=8, loc="lower right", framealpha=0.6)
            leg.get_frame().set_facecolor("0.5")
        _axis(ax, "x", vary[0], xl)
        _axis(ax, "y", vary[1], yl)
    else:
        xs, xl = _numeric(cols[vary[0].key.name])
        ys, yl = _numeric(cols[vary[1].key.name])
        sc = ax.scatter(xs, ys, c=z, s=12, cmap="viridis")
        fig.colorbar(sc, ax=ax, label=metric)
        if crossed is not None:
            c = crossed == 1
            ax.scatter(xs[c], ys[c], s=30, facecolors="none", edgecolors="white", linewidths=0.6,
                       label="crossed")
        if diverged.any():
            ax.plot(xs[diverged], ys[diverged], "x", color="red", ms=4, label="diverged")
        if len(ax.get_legend_handles_labels()[0]):
            ax.legend(fontsize=8, loc="upper right")
        _axis(ax, "x", vary[0], xl)
        _axis(ax, "y", vary[1], yl)
        if len(vary) > 2:
            title += f" (projected over {', '.join(v.key.name for v in vary[2:])})"
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    with atomic_path(path, ".png") as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
