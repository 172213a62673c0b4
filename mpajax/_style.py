"""The house style of every mpajax figure: label names, colours per mode / motion / stability kind,
axis conventions with units, and the paper's time windows.

One place, so a colour or a label means the same in every figure (time series, maps, stability,
boundaries, Lyapunov, continuation, rig replays, ``mpajax plot``). Plain data and small helpers over
matplotlib axes; importing it does not import matplotlib or jax.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["MODE_COLORS", "MOTION_COLORS", "REGION_COLORS", "AMP_REGION_COLORS", "STABILITY_COLORS", "CHANNEL_COLORS",
           "LABELS", "UNITS",
           "PAPER_WINDOWS", "category_cmap", "color_of", "omega_axis", "sigma_axis", "phase_axis",
           "plain_numbers", "broken_phase", "mode_legend", "style_axes", "panel_title", "pi_fraction", "run_title"]

# -- categorical colours -------------------------------------------------------------------------------
# The paper's regions (``region``: I..IIIb from phi_mean, as in Fig. 6a). The mode rule's label of each region
# (mpajax._modes.MODE_OF_REGION: in-phase for I, ...) shares its colour, so a mode map reads against a region
# map at a glance. The names diverged and stopped mean the same in the mode and motion labels and get the same
# colour; no other colour is used by two labellings that mean different things, so green, say, is only ever
# "bounded".
REGION_COLORS = {
    "diverged": "0.30",      # dark grey (and hatched on the maps)
    "I": "#d62728",          # red: phi near 0
    "II": "#9467bd",         # purple: phi near pi/2
    "IIIa": "#8c564b",       # brown: phi near pi, steady speeds
    "IIIb": "#e377c2",       # pink: phi near pi, alternating
    "other": "#dbdb8d",      # phi near 3 pi/2 (no region of the paper)
}
MODE_COLORS = {
    "diverged": REGION_COLORS["diverged"],
    "stopped": "0.86",       # light grey: the Eq. 9 equilibrium, pendulum at rest
    "irregular": "#bcbd22",  # olive
    "in-phase": REGION_COLORS["I"],
    "quadrature": REGION_COLORS["II"],
    "anti-phase": REGION_COLORS["IIIa"],
    "anti-phase-alternating": REGION_COLORS["IIIb"],
}
MOTION_COLORS = {
    "diverged": MODE_COLORS["diverged"],
    "stopped": MODE_COLORS["stopped"],
    "locked": "#1f77b4",     # blue
    "drifting": "#ff7f0e",   # orange
    "multi-peak": "#17becf",  # cyan
    "bounded": "#2ca02c",    # green
}
# The amplitude regions of Fig. 6b (``amp_region``: i-iv along decreasing sigma) get their own colours.
AMP_REGION_COLORS = {"diverged": MODE_COLORS["diverged"], "i": "#66c2a5", "ii": "#fc8d62", "iii": "#8da0cb",
                     "iv": "#e78ac3", "none": "#f0f0f0"}
# Stability of phi = 0 (and of continued orbits): blues stable, reds unstable, dark for equilibria.
STABILITY_COLORS = {
    "stable equilibrium": "#2166ac",
    "unstable equilibrium": "#b2182b",
    "stable orbit": "#92c5de",
    "unstable orbit": "#f4a582",
}
# Per actuator / oscillator (Figs. 4-9 draw MPA1 and MPA2 as two curves).
CHANNEL_COLORS = {1: "#1f77b4", 2: "#d62728"}
# Continuous maps: phases on a cyclic colormap, amplitudes sequential, signed rates diverging.
PHASE_CMAP, AMPLITUDE_CMAP, RATE_CMAP = "twilight", "viridis", "RdBu_r"

# -- names and units -----------------------------------------------------------------------------------
UNITS = {"omega": "π rad/s", "sigma": "rad s⁻¹ N⁻¹", "phi0": "rad", "t": "s", "theta": "rad", "theta_dot": "rad/s",
         "phi1": "rad", "phi2": "rad", "phi": "rad", "p1": "MPa", "p2": "MPa", "f1": "N", "f2": "N",
         "phi_mean": "rad", "phi_mean_raw": "rad", "phi_bar": "rad", "phi_R": "1", "amplitude": "rad", "swing": "rad",
         "posture": "rad", "speed1": "rad/s", "speed2": "rad/s", "alternation": "1", "speed_cv": "1",
         "eq9_residual": "rad/s", "peak_spread": "1", "n_peaks": "1", "t_end": "s", "rate": "1/s", "lle": "1/s"}
LABELS = {
    "omega": "ω (π rad/s)",
    "sigma": "σ (rad s⁻¹ N⁻¹)",
    "phi0": "φ₀ (rad)",
    "t": "time t (s)",
    "theta": "pendulum angle θ (rad)",
    "theta_dot": "angular velocity θ' (rad/s)",
    "pressure": "input pressure (MPa)",
    "p1": "input pressure P₁ (MPa)",
    "p2": "input pressure P₂ (MPa)",
    "f1": "tension f₁ (N)",
    "f2": "tension f₂ (N)",
    "phi": "phase difference φ = φ₁ − φ₂ (rad)",
    "phi_wrapped": "φ = φ₁ − φ₂ mod 2π (rad)",
    "phi1": "phase φ₁ (rad)",
    "phi2": "phase φ₂ (rad)",
    "speed": "oscillator angular velocity φ'ᵢ (rad/s)",
    "phi_mean": "φ̄ plain mean over the window (rad)",
    "phi_mean_raw": "φ̄ plain mean without the pin rule (rad)",
    "phi_bar": "φ̄ circular mean over the window (rad)",
    "phi_R": "resultant length R of φ",
    "amplitude": "amplitude (rad)",
    "swing": "swing (max − min)/2 of θ (rad)",
    "posture": "mean θ (rad)",
    "speed1": "mean speed φ'₁ (rad/s)",
    "speed2": "mean speed φ'₂ (rad/s)",
    "alternation": "alternation (fraction of the window)",
    "speed_cv": "speed std / mean",
    "eq9_residual": "Eq. 9 residual (rad/s)",
    "peak_spread": "θ peak spread (fraction of the swing)",
    "n_peaks": "θ peaks in the window",
    "t_end": "time reached (s)",
    "rate": "transverse growth rate (1/s)",
    "lle": "largest Lyapunov exponent (1/s)",
    "mode": "mode",
    "motion": "motion of φ",
    "region": "the paper's region (Fig. 6a)",
    "amp_region": "amplitude region (Fig. 6b)",
}
PHASE_KEYS = frozenset({"phi_mean", "phi_mean_raw", "phi_bar"})

# The paper's windows: Fig. 4 0-3 s, Figs. 5/7/8 67-70 s, Fig. 9 0-100 s, Figs. 13-16 60-70 s.
PAPER_WINDOWS = {"fig4": (0.0, 3.0), "fig5": (67.0, 70.0), "fig7": (67.0, 70.0), "fig8": (67.0, 70.0),
                 "fig9": (0.0, 100.0), "rig": (60.0, 70.0)}

DPI = 120


def color_of(name: str) -> str:
    """The colour of a mode, motion, region, amplitude-region or stability label. A name in several tables
    (diverged, stopped) has the same colour in each."""
    for table in (MODE_COLORS, MOTION_COLORS, REGION_COLORS, AMP_REGION_COLORS, STABILITY_COLORS):
        if name in table:
            return table[name]
    known = sorted({*MODE_COLORS, *MOTION_COLORS, *REGION_COLORS, *AMP_REGION_COLORS, *STABILITY_COLORS})
    raise KeyError(f"no house colour for label {name!r}: known {', '.join(known)}")


def category_cmap(names):
    """(cmap, norm) drawing integer codes 0..len(names)-1 in the house colours of ``names``."""
    from matplotlib.colors import BoundaryNorm, ListedColormap

    names = [str(n) for n in names]
    return ListedColormap([color_of(n) for n in names]), BoundaryNorm(np.arange(len(names) + 1) - 0.5, len(names))


def mode_legend(ax, names, values=None, *, outside: bool = True, fontsize: float = 7, **kw):
    """A patch legend of categorical labels; with ``values`` (codes), each label's share of the cells."""
    from matplotlib.patches import Patch

    names = [str(n) for n in names]
    labels = names if values is None else [f"{n} {100 * np.mean(np.asarray(values) == c):.1f} %"
                                           for c, n in enumerate(names)]
    where = {"loc": "upper left", "bbox_to_anchor": (1.01, 1.0), "borderaxespad": 0} if outside else {}
    return ax.legend([Patch(color=color_of(n)) for n in names], labels, fontsize=fontsize, **(where | kw))


# -- axes ----------------------------------------------------------------------------------------------

def omega_axis(ax, which: str = "y") -> None:
    """omega in units of pi (the data passed as omega / pi), labelled 'ω (π rad/s)'."""
    getattr(ax, f"set_{which}label")(LABELS["omega"])


def sigma_axis(ax, which: str = "x") -> None:
    getattr(ax, f"set_{which}label")(LABELS["sigma"])


def phase_axis(ax, which: str = "y", label: str | None = None, lim=(0.0, 2 * math.pi)) -> None:
    """A [0, 2 pi) phase axis with ticks at multiples of pi/2 written as fractions of π."""
    ticks = np.linspace(0, 2 * math.pi, 5)
    names = ["0", "π/2", "π", "3π/2", "2π"]
    getattr(ax, f"set_{which}lim")(*lim)
    getattr(ax, f"set_{which}ticks")(ticks, names)
    if label is not None:
        getattr(ax, f"set_{which}label")(label)


def plain_numbers(ax) -> None:
    """No offset or scientific notation on either axis: a constant reads as a constant (a near-constant
    signal's axis then shows its real values, e.g. 0.12299 MPa, not 1e-11 + 1.22994764e-2)."""
    from matplotlib.ticker import ScalarFormatter

    for axis in (ax.xaxis, ax.yaxis):
        if isinstance(axis.get_major_formatter(), ScalarFormatter):
            fmt = ScalarFormatter(useOffset=False)
            fmt.set_scientific(False)
            axis.set_major_formatter(fmt)
    # A flat line would get a 1e-13-wide autoscaled range; give it a visible one around its value.
    lo, hi = ax.get_ylim()
    mid = 0.5 * (lo + hi)
    if hi - lo < max(1e-6 * abs(mid), 1e-9):
        pad = max(0.05 * abs(mid), 1e-3)
        ax.set_ylim(mid - pad, mid + pad)


def style_axes(ax, *, grid: bool = True) -> None:
    """The house look of one axes: light grid, plain numbers."""
    if grid:
        ax.grid(alpha=0.3)
    plain_numbers(ax)


def panel_title(ax, text: str, fontsize: float = 10) -> None:
    ax.set_title(text, fontsize=fontsize)


def broken_phase(t, phi, period: float = 2 * math.pi, pin: float = 1e-3):
    """(t, phi wrapped) with NaN inserted at every wrap, so a wrapping phase draws as broken lines instead of a
    vertical stroke (or an aliased cloud of dots) at each wrap. Wrapped into [-pin, period - pin): a phase
    pinned at 0 (rounding noise either side) draws as one line at 0, not as a dashed line and dots at 2 pi."""
    t = np.asarray(t, dtype=float)
    w = np.mod(np.asarray(phi, dtype=float) + pin, period) - pin
    if w.size < 2:
        return t, w
    jump = np.nonzero(np.abs(np.diff(w)) > period / 2)[0] + 1
    return np.insert(t, jump, np.nan), np.insert(w, jump, np.nan)


def pi_fraction(x: float, digits: int = 3) -> str:
    """x rad as a multiple of π: 'π/2', '0.2π', '−3π/4', '0'."""
    from fractions import Fraction

    q = float(x) / math.pi
    if not math.isfinite(q):
        return "?"
    if abs(q) < 1e-12:
        return "0"
    f = Fraction(q).limit_denominator(8)
    if abs(float(f) - q) < 1e-9:
        num, den = f.numerator, f.denominator
        sign = "−" if num < 0 else ""
        core = "π" if abs(num) == 1 else f"{abs(num)}π"
        return sign + core + ("" if den == 1 else f"/{den}")
    return f"{q:.{digits}g}π".replace("-", "−")


def run_title(controller, *, name: str = "", extra: str = "") -> str:
    """'ω = 0.2π rad/s, σ = −0.075, φ₀ = π/2, A = 0.08 MPa' for a Controller (prefixed by ``name``)."""
    c = controller
    text = (f"ω = {float(c.omega) / math.pi:.3g}π rad/s, σ = {float(c.sigma):g}".replace("-", "−")
            + f", φ₀ = {pi_fraction(float(c.phi0))}, A = {float(c.A) / 1e6:.3g} MPa")
    return ": ".join(s for s in (name, text + (f" {extra}" if extra else "")) if s)
