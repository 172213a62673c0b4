"""``mpajax plot FILE.npz``: draw any sweep file (a map per phi0 layer) or simulate file (the Figs. 4/5 layout)
in the house style (mpajax/_style.py)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from . import _style as st

if TYPE_CHECKING:
    from collections.abc import Mapping

    from matplotlib.axes import Axes

__all__ = ["plot_file", "plot_sweep", "draw_map", "file_kind", "PlotError"]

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


def draw_map(ax: Axes, ds: Mapping, var: str, k: int = 0, *, title: str | None = None, colorbar: bool = True) -> None:
    """Draw layer ``k`` (a phi0 index) of the sweep array ``var`` on ``ax`` over (sigma, omega / pi) in the house
    style: phases on the cyclic colormap over [0, 2 pi], labels (mode, motion, region) in their colours with a
    legend of their shares, other arrays on viridis; diverged cells dark grey and hatched."""
    S, O = ds.coords["sigma"], ds.coords["omega"] / np.pi
    v = np.asarray(ds.data[var])
    div = np.asarray(ds.data["diverged"]) if "diverged" in ds.data else np.zeros(v.shape, bool)
    fig = ax.figure
    ax.set_facecolor(st.MODE_COLORS["diverged"])
    if var in ds.categories:
        names = ds.categories[var]
        cmap, norm = st.category_cmap(names)
        ax.pcolormesh(S, O, v[k], cmap=cmap, norm=norm, shading="nearest")
        st.mode_legend(ax, names, v[k])
    else:
        field = np.ma.masked_where(div[k] | ~np.isfinite(v[k].astype(float)), v[k].astype(float))
        if var in st.PHASE_KEYS:
            im = ax.pcolormesh(S, O, field, cmap=st.PHASE_CMAP, vmin=0, vmax=2 * np.pi, shading="nearest")
            if colorbar:
                cb = fig.colorbar(im, ax=ax, ticks=np.linspace(0, 2 * np.pi, 5))
                cb.ax.set_yticklabels(["0", "π/2", "π", "3π/2", "2π"])
        else:
            im = ax.pcolormesh(S, O, field, cmap=st.AMPLITUDE_CMAP, shading="nearest")
            cb = fig.colorbar(im, ax=ax) if colorbar else None
        if colorbar:
            cb.set_label(st.LABELS.get(var, f"{var} ({ds.units.get(var, '')})"))
    if div[k].any():
        ax.contourf(S, O, div[k].astype(float), levels=[0.5, 1.5], colors="none", hatches=["////"])
    st.sigma_axis(ax)
    st.omega_axis(ax)
    if title is None:
        title = f"{var}, φ₀ = {st.pi_fraction(ds.coords['phi0'][k])} (grey, hatched: diverged)"
    ax.set_title(title, fontsize=10)


def plot_sweep(ds: Mapping, out: str | Path, *, var: str | None = None, phi0: float | None = None) -> Path:
    """One map of ``var`` (default phi_mean, else phi_bar) per phi0 layer, or the layer ``phi0`` names, to ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    var = var or ("phi_mean" if "phi_mean" in ds.data else "phi_bar")
    allowed = [k for k, v in ds.data.items() if v.ndim == 3]
    if var not in allowed:
        raise PlotError(f"--var {var!r} is not an array of this sweep: allowed {', '.join(allowed)}")
    ks = _layers(ds, phi0)
    fig, axes = plt.subplots(1, len(ks), figsize=(5.2 * len(ks), 4.3), constrained_layout=True, squeeze=False)
    for ax, k in zip(axes[0], ks, strict=True):
        draw_map(ax, ds, var, k)
    src = ds.path.name if ds.path else "sweep"
    fig.suptitle(f"{src}: {' x '.join(str(c.size) for c in ds.coords.values())} (φ₀ x ω x σ)", fontsize=10)
    fig.savefig(out, dpi=st.DPI)
    plt.close(fig)
    return Path(out)


def plot_file(path: str | Path, out: str | Path, *, var: str | None = None, phi0: float | None = None) -> Path:
    """Draw ``path`` (a sweep or a simulate .npz) to the figure ``out`` (.png, .pdf, .svg, ...); PlotError on bad
    input, before any output is written."""
    from ._io import atomic_path

    path = Path(path)
    if not path.exists():
        raise PlotError(f"{path}: no such file")
    try:
        with np.load(path, allow_pickle=False) as z:
            kind = file_kind(z.files)
            arrays = {k: z[k] for k in z.files} if kind == "simulate" else None
    except (OSError, ValueError, EOFError) as e:  # EOFError: an empty file
        if isinstance(e, PlotError):
            raise
        raise PlotError(f"{path}: not a readable .npz ({e})") from None
    from ._io import OutputError, check_output

    try:
        check_output(out, "--out", plot=True)  # a figure format matplotlib writes, in a writable place
    except OutputError as e:
        raise PlotError(str(e)) from None
    if kind == "sweep":
        from ._dataset import load_sweep

        ds = load_sweep(path)
        with atomic_path(out) as tmp:
            plot_sweep(ds, tmp, var=var, phi0=phi0)
        return Path(out)
    if var is not None or phi0 is not None:
        raise PlotError("--var and --phi0 apply to sweep files; a simulate file is drawn as its time series")
    from ._plot import plot_timeseries

    title = path.name
    if "params_json" in arrays:
        c = json.loads(str(arrays["params_json"]))
        c = c.get("controller", c)
        try:
            from types import SimpleNamespace

            title = st.run_title(SimpleNamespace(**{k: c[k] for k in ("omega", "sigma", "phi0", "A")}), name=path.name)
        except (KeyError, TypeError):
            pass
    with atomic_path(out) as tmp:
        plot_timeseries(arrays["t"], arrays["theta"], arrays["phi1"] - arrays["phi2"], arrays["p1"], arrays["p2"],
                        tmp, title=title)
    return Path(out)
