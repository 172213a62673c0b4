"""Figures of single runs in the paper's layout (Figs. 4/5, 7, 9), in the house style (mpajax/_style.py)."""

from __future__ import annotations

import numpy as np

from . import _style as st

__all__ = ["plot_timeseries", "timeseries_windows", "PRESSURE_LABELS"]

PRESSURE_LABELS = {1: "P₁′ (MPA1)", 2: "P₂′ (MPA2)"}


def timeseries_windows(t_end: float, span: float = 3.0) -> list[tuple[float, float]]:
    """The paper's panels for a run reaching ``t_end`` s: 0-3 s (Fig. 4) and 67-70 s (Figs. 5, 7) when the run
    reaches 70 s, else its last ``span`` s."""
    first = (0.0, min(span, t_end))
    if t_end >= st.PAPER_WINDOWS["fig5"][1]:
        return [first, st.PAPER_WINDOWS["fig5"]]
    return [first, (t_end - span, t_end)] if t_end > 2 * span else [first]


def plot_timeseries(t, theta, phi, p1, p2, path=None, *, title: str = "", span: float = 3.0,
                    windows: list[tuple[float, float]] | None = None, dpi: float | None = None):
    """Pressures (Eq. 7) and angle over each window (default: ``timeseries_windows``), and the phase
    difference over the whole run on a [0, 2 pi) axis (``_style.phase_band``: its curve, or for a long run
    its range and circular mean per second). Saved to ``path`` (if given) at ``dpi``; returns the Figure,
    drawn without pyplot (no backend is selected)."""
    t, theta, phi, p1, p2 = (np.asarray(a, dtype=float) for a in (t, theta, phi, p1, p2))
    ok = np.isfinite(theta)
    t, theta, phi, p1, p2 = t[ok], theta[ok], phi[ok], p1[ok], p2[ok]
    t_end = float(t[-1]) if t.size else 0.0
    windows = timeseries_windows(t_end, span) if windows is None else windows
    fig = st.figure((11, 7.8))
    gs = fig.add_gridspec(3, len(windows))
    for j, (a, b) in enumerate(windows):
        sel = (t >= a) & (t <= b)
        tag = f"{a:.0f}-{b:.0f} s"
        ax = fig.add_subplot(gs[0, j])
        ax.plot(t[sel], p1[sel] / 1e6, label=PRESSURE_LABELS[1], color=st.CHANNEL_COLORS[1])
        ax.plot(t[sel], p2[sel] / 1e6, label=PRESSURE_LABELS[2], color=st.CHANNEL_COLORS[2], ls="--")
        ax.set(xlabel=st.LABELS["t"], ylabel=st.LABELS["pressure"], xlim=(a, b))
        ax.set_title(f"(a) input pressures, {tag}", fontsize=10)
        st.style_axes(ax)
        if j == 0:  # one legend, outside the panels: it never covers a curve
            fig.legend(*ax.get_legend_handles_labels(), loc="outside right upper", fontsize=9)
        ax = fig.add_subplot(gs[1, j])
        ax.plot(t[sel], theta[sel], color="k")
        ax.set(xlabel=st.LABELS["t"], ylabel=st.LABELS["theta"], xlim=(a, b))
        ax.set_title(f"(b) pendulum angle, {tag}", fontsize=10)
        st.style_axes(ax)
    ax = fig.add_subplot(gs[2, :])
    how = st.phase_band(ax, t, phi, color="#6a3d9a")
    st.phase_axis(ax, label=st.LABELS["phi_wrapped"])
    ax.set(xlabel=st.LABELS["t"], xlim=(0, max(t_end, 1e-9)))
    ax.set_title(st.phase_title(how, "(not in the paper's figure)"), fontsize=10)
    st.style_axes(ax)
    if title:
        fig.suptitle(title)
    return st.save(fig, path, dpi)
