"""Figures made with matplotlib (Agg backend, no display needed)."""

from __future__ import annotations

import numpy as np


def _plt():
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


def speed_plot(path, speed: np.ndarray, title: str = "", vehicles=None, frame_interval: float | None = None):
    """Speed of the body's centre of mass against frame, like the paper's figures 2-5.

    ``speed`` is (F, B); at most 8 vehicles are drawn unless ``vehicles`` names them.
    """
    from .io import atomic_path

    F, B = speed.shape
    idx = choose_vehicles(B) if vehicles is None else np.asarray(vehicles)
    fig = _figure(figsize=(7, 4), dpi=110)
    ax = fig.subplots()
    for i in idx:
        ax.plot(np.arange(F), speed[:, i], lw=1, label=f"vehicle {i}" if len(idx) > 1 else None)
    ax.set_xlabel("frame" + (f" ({frame_interval:g} s each)" if frame_interval else ""))
    ax.set_ylabel("speed of body centre of mass (m/s)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    if len(idx) > 1:
        ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    with atomic_path(path, ".png") as tmp:
        fig.savefig(tmp, format="png")
