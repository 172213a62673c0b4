"""Figures of single runs in the paper's layout (Figs. 4/5, 7, 9), in the house style (mpajax/_style.py)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from . import _style as st

if TYPE_CHECKING:
    from pathlib import Path

    from numpy.typing import ArrayLike

__all__ = ["plot_timeseries", "timeseries_windows"]


def timeseries_windows(t_end: float, span: float = 3.0) -> list[tuple[float, float]]:
    """The paper's panels for a run reaching ``t_end`` s: 0-3 s (Fig. 4) and 67-70 s (Figs. 5, 7) when the run
    reaches 70 s, else its last ``span`` s."""
    first = (0.0, min(span, t_end))
    if t_end >= st.PAPER_WINDOWS["fig5"][1]:
        return [first, st.PAPER_WINDOWS["fig5"]]
    return [first, (t_end - span, t_end)] if t_end > 2 * span else [first]


def plot_timeseries(t: ArrayLike, theta: ArrayLike, phi: ArrayLike, p1: ArrayLike, p2: ArrayLike, path: str | Path, *,
                    title: str = "", span: float = 3.0, windows: list[tuple[float, float]] | None = None) -> None:
    """Pressures (Eq. 7) and angle over each window (default: ``timeseries_windows``), and the phase
    difference over the whole run, wrapped into [0, 2 pi) and broken at each wrap."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t, theta, phi, p1, p2 = (np.asarray(a, dtype=float) for a in (t, theta, phi, p1, p2))
    ok = np.isfinite(theta)
    t, theta, phi, p1, p2 = t[ok], theta[ok], phi[ok], p1[ok], p2[ok]
    t_end = float(t[-1]) if t.size else 0.0
    windows = timeseries_windows(t_end, span) if windows is None else windows
    fig = plt.figure(figsize=(11, 7.5), constrained_layout=True)
    gs = fig.add_gridspec(3, len(windows))
    for j, (a, b) in enumerate(windows):
        sel = (t >= a) & (t <= b)
        tag = f"{a:.0f}-{b:.0f} s"
        ax = fig.add_subplot(gs[0, j])
        ax.plot(t[sel], p1[sel] / 1e6, label="$P_1'$ (MPA1)", color=st.CHANNEL_COLORS[1])
        ax.plot(t[sel], p2[sel] / 1e6, label="$P_2'$ (MPA2)", color=st.CHANNEL_COLORS[2], ls="--")
        ax.set(xlabel=st.LABELS["t"], ylabel=st.LABELS["pressure"], xlim=(a, b))
        ax.set_title(f"(a) input pressures, {tag}", fontsize=10)
        if j == 0:
            ax.legend(loc="best", fontsize=8)
        st.style_axes(ax)
        ax = fig.add_subplot(gs[1, j])
        ax.plot(t[sel], theta[sel], color="k")
        ax.set(xlabel=st.LABELS["t"], ylabel=st.LABELS["theta"], xlim=(a, b))
        ax.set_title(f"(b) pendulum angle, {tag}", fontsize=10)
        st.style_axes(ax)
    ax = fig.add_subplot(gs[2, :])
    ax.plot(*st.broken_phase(t, phi), lw=0.8, color="#6a3d9a")
    st.phase_axis(ax, label=st.LABELS["phi_wrapped"])
    ax.set(xlabel=st.LABELS["t"], xlim=(0, max(t_end, 1e-9)))
    ax.set_title("phase difference over the whole run (not in the paper's figure)", fontsize=10)
    st.style_axes(ax)
    if title:
        fig.suptitle(title)
    fig.savefig(path, dpi=st.DPI)
    plt.close(fig)
