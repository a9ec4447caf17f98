"""Figures made with matplotlib (Agg backend, no display needed)."""

from __future__ import annotations

from ..io import atomic_path

import numpy as np


def agg_pyplot():
    """matplotlib.pyplot on the Agg backend (imported on first use)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _figure(**kwargs):
    """A figure on the Agg canvas without pyplot (whose import costs ~0.2 s more and
    keeps global state); close with nothing: it is freed with its last reference."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(**kwargs)
    FigureCanvasAgg(fig)
    return fig


def choose_vehicles(n: int, most: int = 8) -> np.ndarray:
    """Indices of at most ``most`` vehicles spread over a batch of ``n``."""
    return np.unique(np.linspace(0, n - 1, min(n, most)).round().astype(int))


def speed_plot(path, speed: np.ndarray, t: np.ndarray, title: str = "", vehicles=None,
               diverged_t: np.ndarray | None = None):
    """Speed of the body's centre of mass against time (s), like the paper's figures 2-5.

    ``speed`` is (F, B), ``t`` (F,); at most 8 vehicles are drawn unless ``vehicles`` names
    them. ``diverged_t`` (B,): time at which each vehicle diverged (NaN if it did not),
    marked with a cross on the time axis and listed in the legend."""

    F, B = speed.shape
    idx = choose_vehicles(B) if vehicles is None else np.asarray(vehicles)
    fig = _figure(figsize=(7, 4), dpi=110)
    ax = fig.subplots()
    for i in idx:
        div = diverged_t is not None and np.isfinite(diverged_t[i])
        label = f"vehicle {i}" if len(idx) > 1 else None
        if div:
            label = f"{label or 'vehicle'} (diverged at {diverged_t[i]:.3g} s)"
        (line,) = ax.plot(t, speed[:, i], lw=1, label=label)
        if div:
            ax.plot([diverged_t[i]], [0.0], "x", color=line.get_color(), ms=9, mew=2, clip_on=False)
            ax.axvline(diverged_t[i], color=line.get_color(), lw=0.8, ls=":")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("speed of body centre of mass (m/s)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[1]:
        ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    with atomic_path(path, ".png") as tmp:
        fig.savefig(tmp, format="png")
    return fig


def path_plot(path, com: np.ndarray, title: str = "", vehicles=None):
    """Top-down path (x against y, equal axes) of the body's centre of mass, ``com``
    (F, B, 3); at most 8 vehicles unless ``vehicles`` names them; the start marked."""

    F, B, _ = com.shape
    idx = choose_vehicles(B) if vehicles is None else np.asarray(vehicles)
    fig = _figure(figsize=(6, 6), dpi=110)
    ax = fig.subplots()
    for i in idx:
        (line,) = ax.plot(com[:, i, 0], com[:, i, 1], lw=1, label=f"vehicle {i}" if len(idx) > 1 else None)
        ax.plot(com[:1, i, 0], com[:1, i, 1], "o", color=line.get_color(), ms=4)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title + " (path from above; o: start)")
    ax.grid(alpha=0.3)
    if len(idx) > 1:
        ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    with atomic_path(path, ".png") as tmp:
        fig.savefig(tmp, format="png")
