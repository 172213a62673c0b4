"""The house style of every mpajax figure: label names, colours per mode / motion / stability kind,
axis conventions with units, and the paper's time windows.

One place, so a colour or a label means the same in every figure (time series, maps, stability,
boundaries, Lyapunov, continuation, rig replays, ``mpajax plot``). Plain data and small helpers over
matplotlib axes; importing it does not import matplotlib or jax. Figures are made by ``figure`` (a
``matplotlib.figure.Figure``, not pyplot), so drawing one never selects or needs a backend.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["MODE_COLORS", "MOTION_COLORS", "REGION_COLORS", "AMP_REGION_COLORS", "STABILITY_COLORS", "CHANNEL_COLORS",
           "LABELS", "UNITS",
           "PAPER_WINDOWS", "category_cmap", "color_of", "omega_axis", "sigma_axis", "phase_axis", "pi_ticks",
           "plain_numbers", "broken_phase", "phase_band", "phase_title", "mode_legend", "category_colorbar",
           "style_axes", "panel_title", "note", "uniform_value", "pi_fraction", "pi_multiple", "num", "run_title",
           "map_name", "figure", "save"]

# -- categorical colours -------------------------------------------------------------------------------
# The two shared names (diverged, stopped) mean the same in the mode and motion labels and get the same
# colour; no other colour is used by both, so green, say, is only ever "bounded".
MODE_COLORS = {
    "diverged": "0.30",      # dark grey (and hatched on the maps)
    "stopped": "0.86",       # light grey: the Eq. 9 equilibrium, pendulum at rest
    "irregular": "#bcbd22",  # olive
    "I": "#d62728",          # red: phi near 0
    "II": "#9467bd",         # purple: phi near pi/2 (or 3 pi/2)
    "IIIa": "#8c564b",       # brown: phi near pi, steady speeds
    "IIIb": "#e377c2",       # pink: phi near pi, alternating
    "max_steps": "0.60",     # mid grey: the solver ran out of steps before t_final (no result, not a divergence)
}
MOTION_COLORS = {
    "diverged": MODE_COLORS["diverged"],
    "stopped": MODE_COLORS["stopped"],
    "locked": "#1f77b4",     # blue
    "drifting": "#ff7f0e",   # orange
    "multi-peak": "#17becf",  # cyan
    "bounded": "#2ca02c",    # green
}
# The paper's regions (``region``: I..IIIb from phi_mean, as in Fig. 6a) share the mode colours; the amplitude
# regions of Fig. 6b (``amp_region``: i-iv along decreasing sigma) get their own.
REGION_COLORS = {n: MODE_COLORS[n] for n in ("diverged", "I", "II", "IIIa", "IIIb")} | {"other": "#dbdb8d"}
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
UNITS = {"omega": "rad/s", "sigma": "rad/(s·N)", "phi0": "rad", "t": "s", "theta": "rad", "theta_dot": "rad/s",
         "phi1": "rad", "phi2": "rad", "phi": "rad", "p1": "MPa", "p2": "MPa", "f1": "N", "f2": "N",
         "phi_mean": "rad", "phi_mean_raw": "rad", "phi_bar": "rad", "phi_R": "1", "amplitude": "rad", "swing": "rad",
         "posture": "rad", "speed1": "rad/s", "speed2": "rad/s", "alternation": "1", "speed_cv": "1",
         "eq9_residual": "rad/s", "peak_spread": "1", "n_peaks": "1", "t_end": "s", "rate": "1/s", "lle": "1/s"}
# "omega" labels an axis whose data are omega / pi, ticked in multiples of π by ``omega_axis``.
LABELS = {
    "omega": "ω (rad/s)",
    "sigma": "σ (rad/(s·N))",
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
    "phi_mean": "average phase difference φ̄ (rad)",
    "phi_mean_raw": "φ̄ without the pin rule (rad)",
    "phi_bar": "circular mean of φ (rad)",
    "phi_R": "locking R of φ (1: locked)",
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

FIGSIZE_PANEL = (4.2, 3.6)  # one map panel, inches: read at 100 % at the default dpi
DPI = 120


def color_of(name: str) -> str:
    """The colour of a mode, motion, region, amplitude-region or stability label (regions I..IIIb use the mode
    colours). Mode names win where a name is in several tables, and those tables agree on it."""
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


def category_colorbar(ax, mappable, names, values=None, *, fontsize: float = 8):
    """A colour bar beside ``ax`` that names each category (with ``values``, its share of the cells): the
    legend of a categorical map, in the place a continuous map has its colour bar, inside the space of ``ax``
    (it never lies over a neighbouring panel)."""
    names = [str(n) for n in names]
    cb = ax.figure.colorbar(mappable, ax=ax, ticks=np.arange(len(names)))
    labels = names if values is None else [f"{n} {100 * np.mean(np.asarray(values) == c):.1f} %"
                                           for c, n in enumerate(names)]
    cb.ax.set_yticklabels(labels, fontsize=fontsize)
    cb.ax.tick_params(length=0)
    cb.ax.minorticks_off()
    return cb


def mode_legend(ax, names, values=None, *, outside: bool = True, fontsize: float = 7, **kw):
    """A patch legend of categorical labels; with ``values`` (codes), each label's share of the cells."""
    from matplotlib.patches import Patch

    names = [str(n) for n in names]
    labels = names if values is None else [f"{n} {100 * np.mean(np.asarray(values) == c):.1f} %"
                                           for c, n in enumerate(names)]
    where = {"loc": "upper left", "bbox_to_anchor": (1.01, 1.0), "borderaxespad": 0} if outside else {}
    return ax.legend([Patch(color=color_of(n)) for n in names], labels, fontsize=fontsize, **(where | kw))


# -- axes ----------------------------------------------------------------------------------------------

def pi_ticks(ax, which: str = "y") -> None:
    """Tick labels of an axis whose data are in units of π written as multiples of π: 1.5 -> '3π/2'."""
    from matplotlib.ticker import FuncFormatter

    getattr(ax, f"{which}axis").set_major_formatter(FuncFormatter(lambda v, _pos: pi_fraction(v * math.pi)))


def omega_axis(ax, which: str = "y") -> None:
    """omega, the data passed as omega / pi, labelled 'ω (rad/s)' and ticked in multiples of π."""
    getattr(ax, f"set_{which}label")(LABELS["omega"])
    pi_ticks(ax, which)


def sigma_axis(ax, which: str = "x", nbins: int | None = None) -> None:
    """sigma, labelled 'σ (rad/(s·N))'; ``nbins``: at most that many ticks (a narrow panel's labels must not
    touch)."""
    getattr(ax, f"set_{which}label")(LABELS["sigma"])
    if nbins is not None:
        from matplotlib.ticker import MaxNLocator

        getattr(ax, f"{which}axis").set_major_locator(MaxNLocator(nbins))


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
    if math.isfinite(q) and abs(q) >= 1e-12:
        f = Fraction(q).limit_denominator(8)
        if abs(float(f) - q) < 1e-9:
            num, den = f.numerator, f.denominator
            sign = "−" if num < 0 else ""
            core = "π" if abs(num) == 1 else f"{abs(num)}π"
            return sign + core + ("" if den == 1 else f"/{den}")
    return pi_multiple(x, digits)  # 0, '?', or no simple fraction: '0.1π'


def run_title(controller, *, name: str = "", extra: str = "") -> str:
    """'ω = 0.2π rad/s, σ = −0.075 rad/(s·N), φ₀ = π/2, A = 0.08 MPa' for a Controller (prefixed by ``name``)."""
    c = controller
    text = (f"ω = {pi_multiple(float(c.omega))} rad/s, σ = {num(float(c.sigma))} rad/(s·N), "
            f"φ₀ = {pi_fraction(float(c.phi0))}, A = {float(c.A) / 1e6:.3g} MPa")
    return ": ".join(s for s in (name, text + (f" {extra}" if extra else "")) if s)


def pi_multiple(x: float, digits: int = 3) -> str:
    """x rad/s as a decimal multiple of π, as the paper writes frequencies: '0.2π', 'π', '−2π', '0'."""
    q = float(x) / math.pi
    if not math.isfinite(q):
        return "?"
    if abs(q) < 1e-12:
        return "0"
    core = f"{abs(q):.{digits}g}"
    return ("−" if q < 0 else "") + ("π" if core == "1" else f"{core}π")


def num(x: float, fmt: str = "g") -> str:
    """A number with a typographic minus sign ('−0.075', not '-0.075')."""
    return format(float(x), fmt).replace("-", "−")


def map_name(stem: str) -> str:
    """How a figure names a sweep file of `mpajax reproduce` ('fig6' -> 'Fig. 6 map'); a user's file by its stem."""
    return {"fig6": "Fig. 6 map", "fig10": "Fig. 10 map"}.get(str(stem), str(stem))


def uniform_value(values):
    """The one value every finite cell of ``values`` holds, or None (some differ, or none is finite)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return float(v[0]) if v.size and np.all(v == v[0]) else None


def note(ax, text: str, *, width: int = 40, fontsize: float = 9, y: float = 0.5):
    """A boxed note across the middle of ``ax`` (wrapped to ``width`` characters), for a panel whose empty or
    one-coloured look is the finding: the reader is told so instead of wondering whether it failed."""
    import textwrap

    body = "\n".join(textwrap.fill(par, width) for par in text.split("\n"))
    return ax.text(0.5, y, body, transform=ax.transAxes, ha="center", va="center", fontsize=fontsize, zorder=10,
                   bbox={"boxstyle": "round,pad=0.4", "fc": "white", "ec": "0.4", "alpha": 0.92})


def phase_band(ax, t, phi, *, color, label: str | None = None, bin_s: float = 1.0, short_s: float = 30.0,
               locked_R: float = 0.9, alpha: float = 0.35, lw: float = 1.0, pin: float = 1e-3) -> str:
    """The phase difference of a whole run on a [0, 2 pi) axis (``phase_axis``), readable however long.

    A run of ``short_s`` s or less is drawn as its curve (``broken_phase``). A longer one, where a phase that
    swings every cycle would fill the panel with strokes, is drawn per ``bin_s`` s bin as the range it covers
    (the arc the continuous phase sweeps, shaded; an arc across 0 / 2 pi is drawn at both edges) and, where
    it is locked there (resultant length >= ``locked_R``), its circular mean (line). ``label`` names the curve or
    band in a legend. Returns which was drawn, "curve" or "band" (the caller's title says what a band means:
    ``phase_title``)."""
    t = np.asarray(t, dtype=float)
    phi = np.asarray(phi, dtype=float)
    ok = np.isfinite(t) & np.isfinite(phi)
    t, phi = t[ok], phi[ok]
    if t.size == 0:
        return "curve"
    span = float(t[-1] - t[0])
    if span <= short_s:
        ax.plot(*broken_phase(t, phi, pin=pin), color=color, lw=lw, label=label)
        return "curve"
    n = max(1, int(round(span / bin_s)))
    edges = np.linspace(t[0], t[-1], n + 1)
    idx = np.clip(np.searchsorted(edges, t, side="right") - 1, 0, n - 1)
    u = np.unwrap(phi)  # the range a bin covers is that of the continuous phase, whatever the sampling
    lo, hi, mean = np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan)
    for k in range(n):
        uk = u[idx == k]
        if uk.size == 0:
            continue
        lo[k] = np.mod(uk.min() + pin, 2 * math.pi) - pin  # a phase pinned at 0 stays at 0, not 2 pi
        hi[k] = lo[k] + min(float(np.ptp(uk)), 2 * math.pi)
        z = np.mean(np.exp(1j * uk))
        if abs(z) >= locked_R:
            mean[k] = np.mod(np.angle(z) + pin, 2 * math.pi) - pin
    mid = 0.5 * (edges[:-1] + edges[1:])
    has = np.isfinite(lo)
    x = np.concatenate([[edges[0]], mid[has], [edges[-1]]])  # from the run's start to its end
    width = (hi - lo)[has]
    lo = np.unwrap(lo[has])  # continuous across 0 / 2 pi: the band never breaks or jumps across the panel
    lo, width = np.concatenate([lo[:1], lo, lo[-1:]]), np.concatenate([width[:1], width, width[-1:]])
    turns = range(int(np.floor(lo.min() / (2 * math.pi))) - 1, int(np.ceil((lo + width).max() / (2 * math.pi))) + 1)
    for k in turns:  # a copy per turn of the circle: whatever lies past 0 or 2 pi shows at the other edge
        ax.fill_between(x, lo - 2 * math.pi * k, lo + width - 2 * math.pi * k, color=color, alpha=alpha, lw=0,
                        label=label if k == turns[0] else None)
    xm, ym = broken_phase(mid, mean, pin=pin)
    if np.isfinite(ym).any():
        ax.plot(xm, ym, color=color, lw=lw)
    return "band"


def phase_title(how: str, extra: str = "") -> str:
    """The title of a whole-run phase panel drawn by ``phase_band`` (``how``: what it returned)."""
    what = "phase difference φ over the whole run" + (f" {extra}" if extra else "")
    if how == "band":
        return f"{what}\nshaded: its range in each 1 s; line: its circular mean where that range is narrow (R ≥ 0.9)"
    return what


def figure(figsize, **kw):
    """A new Figure in the house layout (constrained), made without pyplot: drawing and saving it neither needs
    nor changes the global backend, so a notebook keeps its inline backend and shows what it is given."""
    from matplotlib.figure import Figure

    return Figure(figsize=figsize, layout="constrained", **kw)


def save(fig, path, dpi: float | None = None):
    """Write ``fig`` to ``path`` (no file for None) at ``dpi`` (default DPI); return the figure."""
    if path is not None:
        fig.savefig(path, dpi=DPI if dpi is None else dpi)
    return fig
