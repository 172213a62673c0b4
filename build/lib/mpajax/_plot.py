"""Figures of single runs (paper Figs. 4/5/7/9 style)."""

from __future__ import annotations

import numpy as np

__all__ = ["plot_timeseries"]


def plot_timeseries(t, theta, phi, p1, p2, path, *, title: str = "", span: float = 3.0):
    """Pressures and angle over the first and last ``span`` s, and the phase difference over the run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t, theta, phi, p1, p2 = (np.asarray(a, dtype=float) for a in (t, theta, phi, p1, p2))
    ok = np.isfinite(theta)
    t, theta, phi, p1, p2 = t[ok], theta[ok], phi[ok], p1[ok], p2[ok]
    t_end = float(t[-1]) if t.size else 0.0
    windows = [(0.0, min(span, t_end))]
    if t_end > 2 * span:
        windows.append((t_end - span, t_end))
    fig = plt.figure(figsize=(11, 7.5), constrained_layout=True)
    gs = fig.add_gridspec(3, len(windows))
    for j, (a, b) in enumerate(windows):
        sel = (t >= a) & (t <= b)
        ax = fig.add_subplot(gs[0, j])
        ax.plot(t[sel], p1[sel] / 1e6, label="$P_1'$ (MPA1)", color="tab:blue")
        ax.plot(t[sel], p2[sel] / 1e6, label="$P_2'$ (MPA2)", color="tab:red", ls="--")
        ax.set(xlabel="time t [s]", ylabel="input pressure [MPa]", title=f"{a:.0f}-{b:.0f} s")
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(alpha=0.3)
        ax = fig.add_subplot(gs[1, j])
        ax.plot(t[sel], theta[sel], color="k")
        ax.set(xlabel="time t [s]", ylabel=r"pendulum angle $\theta$ [rad]")
        ax.grid(alpha=0.3)
    ax = fig.add_subplot(gs[2, :])
    ax.plot(t, np.mod(phi, 2 * np.pi), ".", ms=1.5, color="tab:purple")
    ax.set(xlabel="time t [s]", ylabel=r"phase difference $\phi_1-\phi_2$ mod $2\pi$ [rad]",
           ylim=(0, 2 * np.pi), yticks=np.linspace(0, 2 * np.pi, 5),
           yticklabels=["0", r"$\pi/2$", r"$\pi$", r"$3\pi/2$", r"$2\pi$"])
    ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.savefig(path, dpi=120)
    plt.close(fig)
