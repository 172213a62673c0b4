"""Stability map of the phi = 0 (synchronous) solution over the (omega, sigma) plane of Fig. 6 / Fig. 10.

    python experiments/stability.py [--n 51] [--out-dir results/stability] [--sweep results/fig6/fig6.npz ...]

Writes stability.npz (coords omega, sigma; arrays kind, stable, period, rate, max_mu, max_re, multipliers)
and stability.png: (a) equilibrium / periodic x stable / unstable, (b) the transverse growth rate
(max Re eigenvalue, or max log|mu| / T), (c) max |transverse multiplier| of the orbits (log scale),
and one panel per sweep layer found (mode map with the phi = 0 stability boundary drawn on it).
A grid whose points are a subset of the sweep's (n = 51 on the 201 grid) is compared cell by cell.
The grid runs in --chunks row blocks with a progress line after each; finished blocks are kept in
OUT_DIR/stability.chunks, so a killed run, rerun with the same arguments, resumes from them.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from mpajax.experiments._output import write_outputs

CATS = ("stable equilibrium", "unstable equilibrium", "stable orbit", "unstable orbit")


def parse(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=51, help="grid points per axis (default 51, a subset of 201)")
    ap.add_argument("--out-dir", type=Path, default=Path("results/stability"))
    ap.add_argument("--sweep", type=Path, nargs="*", default=[Path("results/fig6/fig6.npz"),
                                                              Path("results/fig10/fig10.npz"),
                                                              Path("results/fig10_n21/fig10.npz")],
                    help="sweep files to compare with (skipped when missing)")
    ap.add_argument("--chunks", type=int, default=8, help="calls the grid is split into, for progress and resume")
    args = ap.parse_args(argv)
    if args.n < 2:
        ap.error("--n must be >= 2")
    if args.chunks < 1:
        ap.error("--chunks must be >= 1")
    return args


FIELDS = ("kind", "stable", "period", "rate", "multipliers", "result")
_DTYPES = {"kind": np.int32, "stable": np.bool_, "multipliers": np.complex128, "result": np.int32}


def compute(n: int, *, chunks: int = 8, stream=sys.stderr, store: Path | None = None) -> dict:
    """The phi = 0 solution's stability over omega in [-2pi, 2pi] x sigma in [-0.2, 0.2], ``n`` points each.

    The grid runs as ``chunks`` compiled calls of equal row blocks (one compile; the last block padded),
    printing cells done, rate and ETA after each; with ``store`` (a folder) a killed run resumes from the
    blocks it finished (``mpajax._store.map_rows``).
    """
    import mpajax
    from mpajax import _stability as st
    from mpajax._store import map_rows

    omega = np.linspace(-2 * np.pi, 2 * np.pi, n)
    sigma = np.linspace(-0.2, 0.2, n)
    t0 = time.time()
    r = map_rows(st.stability_grid, omega, sigma, FIELDS, dtypes=_DTYPES, chunks=chunks, store=store,
                 what="stability map", tag="stability", stream=stream, spec={"params": mpajax.Params().to_dict()})
    mult = r["multipliers"]
    periodic = r["kind"] == 1
    tr = mult[..., 1:]
    res = {"omega": omega, "sigma": sigma, **r,
           "max_mu": np.where(periodic, np.abs(tr).max(-1), np.nan),
           "max_re": np.where(periodic, np.nan, tr.real.max(-1)),
           "trivial_err": np.where(periodic, np.abs(mult[..., 0] - 1.0), np.nan),
           "seconds": time.time() - t0}
    res["category"] = 2 * periodic + ~res["stable"]
    return res


def summarise(res) -> list[str]:
    cat, n = res["category"], res["category"].size
    lines = [f"{n} cells in {res['seconds']:.1f} s; solver failures: {int(np.sum(res['result'] != 0))}"]
    lines += [f"  {name}: {int(np.sum(cat == k))}" for k, name in enumerate(CATS)]
    err = res["trivial_err"][np.isfinite(res["trivial_err"])]
    if err.size:
        lines.append(f"  max |trivial multiplier - 1| over the orbits: {err.max():.2e}")
    return lines


def _sub_index(coarse, fine):
    """Indices of the coarse axis in the fine one, or None if it is not a subset."""
    idx = np.abs(fine[None, :] - coarse[:, None]).argmin(1)
    return idx if np.allclose(fine[idx], coarse, rtol=0, atol=1e-9) else None


def compare(res, path: Path) -> tuple[list[str], dict]:
    """Cross-table of phi = 0 stability against the sweep's modes at each phi0 layer of ``path``."""
    d = np.load(path)
    io, js = _sub_index(res["omega"], d["omega"]), _sub_index(res["sigma"], d["sigma"])
    names = [str(x) for x in d["mode_names"]]
    from mpajax._style import map_name, pi_fraction

    layers = {f"{map_name(path.stem)}, φ₀ = {pi_fraction(p0)}": (d["omega"], d["sigma"], d["mode"][k], names)
              for k, p0 in enumerate(d["phi0"])}
    if io is None or js is None:
        return [f"{path}: grid not a superset of the stability grid; plotted, no cell table"], layers
    lines = []
    for k, phi0 in enumerate(d["phi0"]):
        mode = d["mode"][k][np.ix_(io, js)]
        lines.append(f"{path} phi0 = {phi0:.4f}: sweep mode by phi = 0 stability (cells)")
        for s_name, mask in (("stable", res["stable"]), ("unstable", ~res["stable"])):
            counts = {names[c]: int(np.sum(mode[mask] == c)) for c in range(len(names)) if np.any(mode[mask] == c)}
            lines.append(f"  phi = 0 {s_name}: {counts}")
    return lines, layers


def plot(res, layers: dict, path: Path | None = None, dpi=None):
    """Top row: phi = 0 kind and stability, growth rate, multipliers; below, the sweep layers' modes, three to a
    row, every panel in the house style (mpajax._style) so each reads at 100 %. Returns the Figure (drawn
    without pyplot)."""
    from matplotlib.colors import LogNorm, SymLogNorm
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    from mpajax import _style as sty

    S, O = res["sigma"], res["omega"] / np.pi
    ncol = 3
    nrow = 1 + -(-len(layers) // ncol)
    fig = sty.figure((5.0 * ncol, 4.1 * nrow + 0.9))
    axes = fig.subplots(nrow, ncol, squeeze=False)
    ax = axes[0, 0]
    cmap, norm = sty.category_cmap(CATS)
    ax.pcolormesh(S, O, res["category"], cmap=cmap, norm=norm, shading="nearest")
    sty.mode_legend(ax, CATS, res["category"], outside=False, loc="lower right", fontsize=7, framealpha=0.85)
    ax.set_title("(a) φ = 0: kind and stability", fontsize=10)
    ax = axes[0, 1]
    lim = np.nanmax(np.abs(res["rate"]))
    im = ax.pcolormesh(S, O, res["rate"], cmap=sty.RATE_CMAP, norm=SymLogNorm(1e-3, vmin=-lim, vmax=lim),
                       shading="nearest")
    fig.colorbar(im, ax=ax, label="growth rate (1/s)", shrink=0.9)
    ax.set_title("(b) transverse growth rate:\nmax Re(eig) or max log|μ| / T", fontsize=10)
    ax = axes[0, 2]
    mu = np.ma.masked_invalid(res["max_mu"])
    if mu.count():
        im = ax.pcolormesh(S, O, mu, cmap="viridis", norm=LogNorm(vmin=max(mu.min(), 1e-12), vmax=mu.max()),
                           shading="nearest")
        fig.colorbar(im, ax=ax, label="max |μ| (orbits)", shrink=0.9)
    else:
        sty.note(ax, "no periodic orbit on this grid: φ = 0 is an equilibrium in every cell")
    ax.set_title("(c) largest transverse Floquet multiplier\n(light grey: an equilibrium, no multiplier)", fontsize=10)
    ax.set_facecolor(sty.MODE_COLORS["stopped"])
    mode_names = None
    for i, (title, (om, sg, mode, names)) in enumerate(layers.items()):
        ax = axes[1 + i // ncol, i % ncol]
        cmap, norm = sty.category_cmap(names)
        ax.pcolormesh(sg, om / np.pi, mode, cmap=cmap, norm=norm, shading="nearest")
        ax.set_title(f"({chr(ord('d') + i)}) sweep modes, {title}", fontsize=10)
        mode_names = names
    for ax in axes.flat[3 + len(layers):]:
        ax.set_visible(False)
    for ax in axes.flat[:3 + len(layers)]:
        if 0 < res["stable"].mean() < 1:
            ax.contour(S, O, res["stable"].astype(float), levels=[0.5], colors="k", linewidths=0.9)
        if 0 < res["kind"].mean() < 1:
            ax.contour(S, O, res["kind"].astype(float), levels=[0.5], colors="w", linewidths=0.9, linestyles="--")
        sty.sigma_axis(ax)
        sty.omega_axis(ax)
    # one legend under the figure: the lines on every panel, and the colours of the mode panels
    handles = [Line2D([], [], color="k", lw=0.9), Line2D([], [], color="0.5", lw=0.9, ls="--")]
    labels = ["stable / unstable boundary of φ = 0", "equilibrium / orbit boundary (white, dashed)"]
    if mode_names is not None:
        handles += [Patch(color=sty.color_of(n)) for n in mode_names]
        labels += [f"mode {n}" for n in mode_names]
    fig.legend(handles, labels, loc="outside lower center", ncol=min(len(labels), 5), fontsize=9)
    fig.suptitle("Stability of the synchronous solution φ = 0 (not in the paper)", fontsize=11)
    return sty.save(fig, path, dpi)


def main(argv=None) -> int:
    args = parse(argv)
    import mpajax  # noqa: F401  (float64)

    try:
        res = compute(args.n, chunks=args.chunks, store=args.out_dir / "stability.chunks")
    except ValueError as e:  # a store left by another map
        print(f"stability: error: {e}", file=sys.stderr)
        return 2
    lines = summarise(res)
    layers = {}
    for path in args.sweep:
        if path.exists():
            more, lay = compare(res, path)
            lines += more
            layers |= lay
    write_outputs(args.out_dir, "stability", {k: v for k, v in res.items() if k != "seconds"},
                  lambda path: plot(res, layers, path), lines)
    return 0


if __name__ == "__main__":
    sys.exit(main())
