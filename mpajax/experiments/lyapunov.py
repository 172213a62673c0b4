"""Largest Lyapunov exponent of the steady state over the (omega, sigma) plane of Fig. 6 / Fig. 10.

    python experiments/lyapunov.py [--n 51] [--phi0 pi/2] [--out-dir results/lyapunov]
                                   [--sweep results/reproduce/fig6_n201/fig6.npz] [--quick]

Each cell runs ``mpajax._lyapunov.lyapunov`` from the paper's initial state (theta = theta_dot = 0,
phi1 = phi0, phi2 = 0): state and tangent to 110 s, the exponent fitted over 70-110 s (docs/lyapunov.md).
Writes lyapunov.npz (omega, sigma, phi0, lle, lle_mean, spread, result, divergence, num_steps, seconds)
and lyapunov.png: (a) the LLE on a diverging colormap centred at 0, (b) the convergence spread; with
``--sweep`` the IIIa / IIIb outlines of the sweep's mode labels (its layer at the same phi0) are drawn on
both, and where the grid is a subset of the sweep's, LLE statistics per mode are printed.
``--quick`` (or MPAJAX_QUICK=1): a 21 x 21 grid (a subset of the 201 sweeps), about a minute on 2 cores.
Each finished row block is kept in OUT_DIR/lyapunov.chunks: a killed run, rerun with the same arguments,
resumes from the blocks it had finished.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from mpajax._numbers import number
from mpajax.experiments._output import write_outputs

QUICK_N = 21
LLE_POSITIVE = 0.01  # 1/s: cells above it are counted and listed (a threshold for the summary only)


def parse(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=None, help="grid points per axis (default 51; 21 with --quick)")
    ap.add_argument("--phi0", type=number, default=math.pi / 2, help="initial phase difference (pi/2, 0, pi)")
    ap.add_argument("--out-dir", type=Path, default=Path("results/lyapunov"))
    ap.add_argument("--sweep", type=Path, default=None, help="sweep npz whose IIIa/IIIb outlines to draw")
    ap.add_argument("--quick", action="store_true", help=f"coarse {QUICK_N} x {QUICK_N} grid (also MPAJAX_QUICK=1)")
    ap.add_argument("--chunks", type=int, default=8, help="calls the grid is split into, for progress")
    ap.add_argument("--t-transient", type=float, default=None, help="s (default 70)")
    ap.add_argument("--t-total", type=float, default=None, help="s (default 110)")
    args = ap.parse_args(argv)
    args.quick = args.quick or os.environ.get("MPAJAX_QUICK", "") not in ("", "0")
    if args.n is None:
        args.n = QUICK_N if args.quick else 51
    if args.n < 2:
        ap.error("--n must be >= 2")
    if args.chunks < 1:
        ap.error("--chunks must be >= 1")
    if args.sweep is not None and not args.sweep.exists():
        ap.error(f"--sweep {args.sweep}: no such file")
    return args


PART_FIELDS = ("lle", "lle_mean", "spread", "result", "divergence", "num_steps")
_PART_DTYPES = {"result": np.int16, "divergence": np.int8, "num_steps": np.int64}


def compute(n: int = 51, phi0: float = math.pi / 2, *, chunks: int = 8, stream=sys.stderr, store: Path | None = None,
            **kw) -> dict:
    """LLE over omega in [-2pi, 2pi] x sigma in [-0.2, 0.2], ``n`` points each, from ``phi0``.

    The grid runs as ``chunks`` compiled calls of equal row blocks (one compile; the last block padded),
    printing cells done, rate and ETA after each; with ``store`` (a folder) a killed run resumes from the
    blocks it finished (``mpajax._store.map_rows``). Keywords go to ``lyapunov`` (t_transient, t_total, ...).
    """
    import mpajax
    from mpajax import _lyapunov as ly
    from mpajax._store import map_rows

    omega = np.linspace(-2 * np.pi, 2 * np.pi, n)
    sigma = np.linspace(-0.2, 0.2, n)
    kw = {k: v for k, v in kw.items() if v is not None}
    t0 = time.time()
    r = map_rows(lambda om, sg: ly.lyapunov_grid(om, sg, phi0, **kw), omega, sigma, PART_FIELDS,
                 dtypes=_PART_DTYPES, chunks=chunks, store=store, what="Lyapunov map", tag="lyapunov", stream=stream,
                 spec={"phi0": float(phi0), "kw": kw, "params": mpajax.Params().to_dict()})
    return {"omega": omega, "sigma": sigma, "phi0": float(phi0), **r, "seconds": time.time() - t0,
            "t_transient": float(kw.get("t_transient", ly.T_TRANSIENT)),
            "t_total": float(kw.get("t_total", ly.T_TOTAL))}


def load_layer(path: Path, phi0: float, key: str = "mode"):
    """(omega, sigma, labels, names) of the sweep's layer at ``phi0`` (``key``: mode, or region, the paper's
    regions), or None if it has none (or no such label)."""
    d = np.load(path)
    k = np.flatnonzero(np.isclose(d["phi0"], phi0, atol=1e-9))
    if k.size == 0 or key not in d.files:
        return None
    return d["omega"], d["sigma"], d[key][k[0]], [str(x) for x in d[f"{key}_names"]]


def _sub_index(coarse, fine):
    idx = np.abs(fine[None, :] - coarse[:, None]).argmin(1)
    return idx if np.allclose(fine[idx], coarse, rtol=0, atol=1e-9) else None


def summarise(res, layer=None) -> list[str]:
    lle = res["lle"]
    ok = np.isfinite(lle)
    lines = [f"{lle.size} cells at phi0 = {res['phi0'] / np.pi:.3g} pi in {res['seconds']:.1f} s; "
             f"failed (diverged / solver): {int(np.sum(~ok))}"]
    if ok.any():
        lines.append(f"  lle: min {np.nanmin(lle):.4f}, max {np.nanmax(lle):.4f} 1/s; "
                     f"> {LLE_POSITIVE} 1/s: {int(np.sum(lle > LLE_POSITIVE))} cells; "
                     f"|lle| <= {LLE_POSITIVE}: {int(np.sum(np.abs(lle) <= LLE_POSITIVE))}; "
                     f"< -{LLE_POSITIVE}: {int(np.sum(lle < -LLE_POSITIVE))}")
        lines.append(f"  spread: median {np.nanmedian(res['spread']):.2e}, max {np.nanmax(res['spread']):.2e} 1/s")
        top = np.argsort(np.where(ok, lle, -np.inf).ravel())[::-1][:8]
        for f in top:
            i, j = np.unravel_index(f, lle.shape)
            if lle[i, j] > LLE_POSITIVE:
                lines.append(f"    omega {res['omega'][i] / np.pi:+.2f} pi, sigma {res['sigma'][j]:+.3f}: "
                             f"lle {lle[i, j]:.4f} (spread {res['spread'][i, j]:.4f}) 1/s")
    if layer is not None:
        om, sg, mode, names = layer
        io, js = _sub_index(res["omega"], om), _sub_index(res["sigma"], sg)
        if io is None or js is None:
            lines.append("  sweep grid is not a superset of this grid: outlines drawn, no per-mode table")
        else:
            m = mode[np.ix_(io, js)]
            lines.append("  LLE by sweep mode (cells; median, max, count > "
                         f"{LLE_POSITIVE} 1/s; NaN = failed here):")
            for c, name in enumerate(names):
                sel = m == c
                if sel.any():
                    v = lle[sel]
                    fin = v[np.isfinite(v)]
                    med = f"{np.median(fin):+.4f}" if fin.size else "nan"
                    mx = f"{fin.max():+.4f}" if fin.size else "nan"
                    lines.append(f"    {name:9s} {int(sel.sum()):5d}: median {med}, max {mx}, "
                                 f"positive {int(np.sum(fin > LLE_POSITIVE))}, NaN {int(np.sum(~np.isfinite(v)))}")
    return lines


def plot(res, path=None, layer=None, dpi=None):
    """LLE map (and convergence spread) to ``path``; ``layer`` from :func:`load_layer` adds IIIa/IIIb outlines.
    Returns the Figure (drawn without pyplot)."""
    from matplotlib.colors import LogNorm, SymLogNorm
    from matplotlib.lines import Line2D

    from mpajax import _style as sty

    S, O = res["sigma"], res["omega"] / np.pi  # the house axes: omega in units of pi rad/s
    lle = np.ma.masked_invalid(res["lle"])
    fig = sty.figure((12, 5.2))
    axes = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1.2, 1]})
    lim = float(np.nanmax(np.abs(res["lle"]))) if np.isfinite(res["lle"]).any() else 1.0
    norm = SymLogNorm(linthresh=LLE_POSITIVE, linscale=1.0, vmin=-lim, vmax=lim, base=10)
    im = axes[0].pcolormesh(S, O, lle, cmap=sty.RATE_CMAP, norm=norm, shading="nearest")
    fig.colorbar(im, ax=axes[0], label=f"largest Lyapunov exponent (1/s; linear within ±{LLE_POSITIVE:g})")
    axes[0].set_title(f"(a) largest Lyapunov exponent, φ₀ = {sty.pi_fraction(res['phi0'])},\nfit over "
                      f"{res['t_transient']:g}-{res['t_total']:g} s; dark grey: diverged or failed", fontsize=10)
    sp = np.ma.masked_invalid(np.maximum(res["spread"], 1e-6))
    im = axes[1].pcolormesh(S, O, sp, cmap="viridis", norm=LogNorm(vmin=1e-6, vmax=max(float(sp.max()), 1e-5)),
                            shading="nearest")
    fig.colorbar(im, ax=axes[1], label="|slope 1st half − 2nd half| (1/s)")
    axes[1].set_title("(b) convergence: spread of the\ntwo half-window fits", fontsize=10)
    handles = []
    if layer is not None:
        om, sg, mode, names = layer
        for name in ("IIIa", "IIIb"):
            color = sty.color_of(name)
            if name in names and np.any(mode == names.index(name)):
                for ax in axes:
                    ax.contour(sg, om / np.pi, (mode == names.index(name)).astype(float), levels=[0.5],
                               colors=color, linewidths=0.9)
                handles.append(Line2D([], [], color=color, lw=0.9, label=f"outline of the sweep's {name}"))
    for ax in axes:
        ax.set_facecolor(sty.MODE_COLORS["diverged"])
        sty.sigma_axis(ax)
        sty.omega_axis(ax)
    if handles:  # one legend under both panels: it covers neither map
        fig.legend(handles=handles, loc="outside lower center", ncol=len(handles), fontsize=9)
    fig.suptitle("Largest Lyapunov exponent of the steady state (not in the paper)", fontsize=11)
    return sty.save(fig, path, dpi)


def main(argv=None) -> int:
    args = parse(argv)
    import mpajax  # noqa: F401  (float64)

    try:
        res = compute(args.n, args.phi0, chunks=args.chunks, t_transient=args.t_transient, t_total=args.t_total,
                      store=args.out_dir / "lyapunov.chunks")
    except ValueError as e:  # a store left by another map
        print(f"lyapunov: error: {e}", file=sys.stderr)
        return 2
    layer = load_layer(args.sweep, args.phi0) if args.sweep is not None else None
    if args.sweep is not None and layer is None:
        print(f"{args.sweep}: no layer at phi0 = {args.phi0:g}; no outlines", file=sys.stderr)
    lines = summarise(res, layer)
    # outlines of the paper's regions IIIa / IIIb (read from phi_mean) where the sweep has them, else its modes
    outline = (load_layer(args.sweep, args.phi0, "region") or layer) if args.sweep is not None else None
    write_outputs(args.out_dir, "lyapunov", res, lambda path: plot(res, path, outline), lines)
    return 0


if __name__ == "__main__":
    sys.exit(main())
