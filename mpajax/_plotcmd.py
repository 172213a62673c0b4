"""``mpajax plot FILE``: draw any sweep file (.npz or netCDF .nc; a map per phi0 layer) or simulate file (the
Figs. 4/5 layout) in the house style (mpajax/_style.py)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from . import _style as st

__all__ = ["plot_file", "plot_sweep", "draw_map", "file_kind", "PlotError", "check_dpi", "check_title"]

SIMULATE_KEYS = ("t", "theta", "phi1", "phi2", "p1", "p2")


class PlotError(ValueError):
    """Bad input to ``mpajax plot`` (one line naming the problem and what is allowed)."""


def file_kind(z) -> str:
    """'sweep' or 'simulate' for an opened .npz, else PlotError."""
    keys = set(z)
    if {"phi0", "omega", "sigma"} <= keys and ("mode" in keys or "phi_bar" in keys):
        return "sweep"
    if set(SIMULATE_KEYS) <= keys:
        return "simulate"
    raise PlotError(f"not a sweep or simulate file (keys: {', '.join(sorted(keys)[:12])}); allowed: a file of "
                    "`mpajax sweep --out` (phi0, omega, sigma, mode, ...) or `mpajax simulate --out` (t, theta, ...)")


def _layers(ds, phi0):
    all_p = ds.coords["phi0"]
    if phi0 is None:
        return list(range(all_p.size))
    k = int(np.argmin(np.abs(all_p - phi0)))
    if abs(all_p[k] - phi0) > 1e-6 * max(1.0, abs(phi0)):
        have = ", ".join(st.pi_fraction(p) for p in all_p)
        raise PlotError(f"--phi0 {phi0:.6g} is not a layer of this sweep: allowed {have}")
    return [k]


AMPLITUDE_KEYS = frozenset({"amplitude", "swing"})
DPI_RANGE = (10.0, 1200.0)


def check_dpi(dpi) -> None:
    """PlotError unless ``dpi`` is None or a number in DPI_RANGE."""
    if dpi is None:
        return
    lo, hi = DPI_RANGE
    try:
        ok, shown = lo <= float(dpi) <= hi, f"{float(dpi):g}"
    except (TypeError, ValueError):
        ok, shown = False, repr(dpi)
    if not ok:
        raise PlotError(f"--dpi {shown}: allowed a number of dots per inch from {lo:g} to {hi:g} (default {st.DPI})")


def check_title(title) -> None:
    """PlotError unless ``title`` is None or text matplotlib can draw (a $...$ part must be valid mathtext)."""
    if title is None:
        return
    if not isinstance(title, str) or any(ord(c) < 32 and c != "\n" for c in title):
        raise PlotError(f"--title {title!r}: allowed any text without control characters ('' for no title)")
    if (title.count("$") - title.count("\\$")) % 2 == 0 and "$" in title.replace("\\$", ""):
        from matplotlib.mathtext import MathTextParser

        try:
            MathTextParser("path").parse(title)
        except ValueError as e:
            why = str(e).strip().splitlines()[-1] if str(e).strip() else type(e).__name__
            why = why.split(": ", 1)[-1] if why.split(": ", 1)[0].endswith("Exception") else why
            why = why if len(why) <= 60 else why[:57] + "..."
            raise PlotError(f"--title {title!r}: not valid mathtext ({why}); write a literal $ as \\$") from None


def short_label(var: str) -> str:
    """A per-cell array's name in words, without its unit ('amplitude (rad)' -> 'amplitude')."""
    label = st.LABELS.get(var, var)
    return label.rsplit(" (", 1)[0] if label.endswith(")") else label


def draw_map(ax, ds, var: str, k: int = 0, *, title: str | None = None, colorbar: bool = True) -> None:
    """Draw layer ``k`` (a phi0 index) of the sweep array ``var`` on ``ax`` over (sigma, omega) in the house
    style: phases on the cyclic colormap over [0, 2 pi]; amplitudes from 0 (the paper keeps negative values for
    divergence); labels (mode, motion, region) in their colours, named with their shares on a colour bar (with
    ``colorbar=False``, or on a figure without a layout engine, a legend inside ``ax``); other arrays on viridis.
    Diverged cells dark grey and hatched. Everything stays inside the space of ``ax``: a neighbouring panel is
    never covered. A map of one value everywhere says so in a note."""
    S, O = ds.coords["sigma"], ds.coords["omega"] / np.pi
    v = np.asarray(ds.data[var])
    div = np.asarray(ds.data["diverged"]) if "diverged" in ds.data else np.zeros(v.shape, bool)
    fig = ax.figure
    ax.set_facecolor(st.MODE_COLORS["diverged"])
    label = st.LABELS.get(var, f"{var} ({ds.units.get(var, '')})" if ds.units.get(var) else var)
    if var in ds.categories:
        names = ds.categories[var]
        cmap, norm = st.category_cmap(names)
        im = ax.pcolormesh(S, O, v[k], cmap=cmap, norm=norm, shading="nearest")
        # a colour bar naming the labels needs a layout engine to make room for its names; without one (a
        # plain figure) they would spill over the next panel, so the legend goes inside this panel instead
        if colorbar and fig.get_layout_engine() is not None:
            st.category_colorbar(ax, im, names, v[k]).set_label(label)
        else:
            st.mode_legend(ax, names, v[k], outside=False, loc="best", framealpha=0.85)
    else:
        field = np.ma.masked_where(div[k] | ~np.isfinite(v[k].astype(float)), v[k].astype(float))
        cb = None
        if var in st.PHASE_KEYS:
            im = ax.pcolormesh(S, O, field, cmap=st.PHASE_CMAP, vmin=0, vmax=2 * np.pi, shading="nearest")
            if colorbar:
                cb = fig.colorbar(im, ax=ax, ticks=np.linspace(0, 2 * np.pi, 5))
                cb.ax.set_yticklabels(["0", "π/2", "π", "3π/2", "2π"])
        elif var in AMPLITUDE_KEYS:
            # a stopped cell's "amplitude" is its posture, which can be below 0: drawn as 0 (the triangle says so)
            top = max(0.1, float(field.max())) if field.count() else 0.1
            im = ax.pcolormesh(S, O, field, cmap=st.AMPLITUDE_CMAP, vmin=0, vmax=top, shading="nearest")
            if colorbar:
                cb = fig.colorbar(im, ax=ax, extend="min" if field.count() and field.min() < 0 else "neither")
        else:
            im = ax.pcolormesh(S, O, field, cmap=st.AMPLITUDE_CMAP, shading="nearest")
            cb = fig.colorbar(im, ax=ax) if colorbar else None
        if cb is not None:
            cb.set_label(label)
        one = st.uniform_value(field.filled(np.nan))
        if one is not None and field.count() > 1:
            value = st.pi_fraction(one) if var in st.PHASE_KEYS else f"{st.num(one, '.4g')}"
            st.note(ax, f"{short_label(var)} = {value} in every cell that did not diverge")
    if div[k].any():
        ax.contourf(S, O, div[k].astype(float), levels=[0.5, 1.5], colors="none", hatches=["////"])
    st.sigma_axis(ax)
    st.omega_axis(ax)
    if title is None:
        title = f"{short_label(var)}, φ₀ = {st.pi_fraction(ds.coords['phi0'][k])}" + (
            " (hatched: diverged)" if div[k].any() else "")
    ax.set_title(title, fontsize=10)


def plot_sweep(ds, out=None, *, var: str | None = None, phi0: float | None = None, dpi: float | None = None,
               title: str | None = None):
    """One map of ``var`` (default phi_mean, else phi_bar) per phi0 layer, or the layer ``phi0`` names, saved to
    ``out`` (if given) at ``dpi``; ``title`` over them (default: the file and its grid; "" for none). Returns
    the Figure, drawn without pyplot (no backend is selected)."""
    if var is not None and not var.strip():
        raise PlotError("--var '': give an array name, e.g. phi_mean, amplitude, mode")
    var = var or ("phi_mean" if "phi_mean" in ds.data else "phi_bar")
    allowed = [k for k, v in ds.data.items() if v.ndim == 3]
    if var not in allowed:
        raise PlotError(f"--var {var!r} is not an array of this sweep: allowed {', '.join(allowed)}")
    ks = _layers(ds, phi0)
    fig = st.figure((5.4 * len(ks), 4.5))
    axes = fig.subplots(1, len(ks), squeeze=False)
    for ax, k in zip(axes[0], ks, strict=True):
        draw_map(ax, ds, var, k)
    if title is None:
        src = ds.path.name if ds.path else "sweep"
        title = f"{src}: {' × '.join(str(c.size) for c in ds.coords.values())} cells (φ₀ × ω × σ)"
    if title:
        fig.suptitle(title, fontsize=11)
    return st.save(fig, out, dpi)


def plot_file(path, out, *, var: str | None = None, phi0: float | None = None, dpi: float | None = None,
              title: str | None = None, flag: str = "--plot") -> Path:
    """Draw ``path`` (a sweep .npz or .nc, or a simulate .npz) to the figure ``out`` (.png, .pdf, .svg, ...) at
    ``dpi`` (default ``_style.DPI``) under ``title`` (default: what the file is; "" for none); PlotError on bad
    input (``flag`` names the figure's flag in it), before any output is written."""
    from ._dataset import SweepFileError, read_arrays, upgrade
    from ._io import atomic_path

    check_dpi(dpi)
    check_title(title)
    path = Path(path)
    if var is not None and not var.strip():
        raise PlotError("--var '': give an array name, e.g. phi_mean, amplitude, mode")
    try:
        arrays = read_arrays(path)
    except SweepFileError as e:
        raise PlotError(str(e)) from None
    kind = file_kind(arrays)
    from ._io import OutputError, check_output

    try:
        check_output(out, flag, plot=True)  # a figure format matplotlib writes, in a writable place
    except OutputError as e:
        raise PlotError(str(e)) from None
    if kind == "sweep":
        from ._dataset import SweepData

        try:
            ds = SweepData(upgrade(arrays, path), path=path)
        except (ValueError, KeyError, TypeError) as e:  # a record (sweep_json) that is not what mpajax writes
            raise PlotError(f"{path}: not a readable sweep file ({type(e).__name__}: {e})") from None
        with atomic_path(out) as tmp:
            plot_sweep(ds, tmp, var=var, phi0=phi0, dpi=dpi, title=title)
        return Path(out)
    if var is not None or phi0 is not None:
        raise PlotError("--var and --phi0 apply to sweep files; a simulate file is drawn as its time series")
    from ._plot import plot_timeseries

    default = path.name
    if "params_json" in arrays:
        try:
            from types import SimpleNamespace

            c = json.loads(str(arrays["params_json"]))
            c = c.get("controller", c)
            default = st.run_title(SimpleNamespace(**{k: c[k] for k in ("omega", "sigma", "phi0", "A")}),
                                   name=path.name)
        except (KeyError, TypeError, ValueError, AttributeError):  # an unreadable record: the file's name
            pass
    with atomic_path(out) as tmp:
        plot_timeseries(arrays["t"], arrays["theta"], arrays["phi1"] - arrays["phi2"], arrays["p1"], arrays["p2"],
                        tmp, title=default if title is None else title, dpi=dpi)
    return Path(out)
