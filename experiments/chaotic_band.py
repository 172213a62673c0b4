"""The paper's "chaotic region between IIIa and IIIb" (Sec. 3.2): what makes its average phase difference speckle?

    python experiments/chaotic_band.py [--n 41] [--out-dir results/chaotic_band] [--lyapunov FILE.npz]

Per cell of the Fig. 6 grid (phi0 = pi/2; omega in [-2pi, 2pi], sigma in [-0.2, 0.2], n x n) one solve to 81 s
gives the paper's average phase difference phi_mean over 70-80 s and over the shifted windows 69-79 s and
71-81 s; a second solve from an initial state changed by 1e-9 rad (phi1(0) = phi0 + 1e-9) gives it again over
70-80 s. Stored per cell (chaotic_band.npz):

    phi_mean, phi_mean_raw          70-80 s (the raw one without the pin rule for a phase at 0; docs/model.md)
    d_window, d_window_raw          max over the two shifted windows of abs(phi_mean(shifted) - phi_mean(70-80))
    d_init, d_init_raw              abs(phi_mean(perturbed) - phi_mean), 70-80 s
    d_init_circ                     the same for the circular mean phi_bar (distance on the circle)
    phi_R, phi_bar, diverged

and chaotic_band.png: phi_mean, the two sensitivities (log scale) and, with --lyapunov (a lyapunov.npz from
experiments/lyapunov.py on a grid that holds this one or is held by it), the largest Lyapunov exponent beside
them. An exponent > 0 would make d_init grow to O(1) through chaos; a phase that merely crosses the 0 / 2 pi cut
of the plain mean makes d_window O(1) with no exponent. docs/lyapunov.md ("The chaotic band") reads the maps.
Resumable (chunk store in OUT/chaotic_band.chunks).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

FIELDS = ("phi_mean", "phi_mean_raw", "d_window", "d_window_raw", "d_init", "d_init_raw", "d_init_circ", "phi_R",
          "phi_bar", "diverged")
EPS = 1e-9  # rad, the change of phi1(0)
WINDOWS = ((70.0, 80.0), (69.0, 79.0), (71.0, 81.0))


def parse(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=41, help="grid points per axis (default 41)")
    ap.add_argument("--out-dir", type=Path, default=Path("results/chaotic_band"))
    ap.add_argument("--lyapunov", type=Path, default=None, help="lyapunov.npz to draw beside the sensitivities")
    ap.add_argument("--chunks", type=int, default=8, help="calls the grid is split into, for progress")
    args = ap.parse_args(argv)
    if args.n < 2:
        ap.error("--n must be >= 2")
    if args.lyapunov is not None and not args.lyapunov.exists():
        ap.error(f"--lyapunov {args.lyapunov}: no such file")
    return args


def band_grid(omega, sigma, phi0=math.pi / 2, params=None, eps=EPS):
    """The per-cell sensitivities on the grid omega x sigma (leaves shaped (len(omega), len(sigma)))."""
    import diffrax as dfx
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    from mpajax import Divergence, Params, Settings, circular_mean, initial_state, plain_mean, solve

    base = Params() if params is None else params
    settings = Settings(t_final=81.0, window=(69.0, 81.0))
    ts = jnp.asarray(settings.window_times())

    def run(p, y0):
        _, ys, _, div, res, _ = solve(p, y0, ts, jnp.asarray(0.0), jnp.asarray(settings.t_final), settings)
        return ys, (div != Divergence.none) | (res != dfx.RESULTS.successful)

    def cell(os):
        p = base.replace(omega=os[0], sigma=os[1], phi0=phi0)
        y0 = initial_state(p, jnp)
        ys, bad = run(p, y0)
        yp, badp = run(p, y0.at[2].add(eps))
        phi, php = ys[:, 2] - ys[:, 3], yp[:, 2] - yp[:, 3]

        def mask(w, y):
            return (ts >= w[0] - 1e-9) & (ts <= w[1] + 1e-9) & jnp.isfinite(y[:, 0])

        m = [plain_mean(phi, mask(w, ys)) for w in WINDOWS]
        mp_ = plain_mean(php, mask(WINDOWS[0], yp))
        pb, R = circular_mean(phi, mask(WINDOWS[0], ys))
        pbp, _ = circular_mean(php, mask(WINDOWS[0], yp))
        out = {"phi_mean": m[0][0], "phi_mean_raw": m[0][1],
               "d_window": jnp.maximum(jnp.abs(m[1][0] - m[0][0]), jnp.abs(m[2][0] - m[0][0])),
               "d_window_raw": jnp.maximum(jnp.abs(m[1][1] - m[0][1]), jnp.abs(m[2][1] - m[0][1])),
               "d_init": jnp.abs(mp_[0] - m[0][0]), "d_init_raw": jnp.abs(mp_[1] - m[0][1]),
               "d_init_circ": jnp.abs(jnp.arctan2(jnp.sin(pbp - pb), jnp.cos(pbp - pb))), "phi_R": R, "phi_bar": pb}
        out = {k: jnp.where(bad | badp, jnp.nan, v) for k, v in out.items()}
        return out | {"diverged": (bad | badp).astype(jnp.float64)}

    class Band(eqx.Module):
        phi_mean: jax.Array
        phi_mean_raw: jax.Array
        d_window: jax.Array
        d_window_raw: jax.Array
        d_init: jax.Array
        d_init_raw: jax.Array
        d_init_circ: jax.Array
        phi_R: jax.Array
        phi_bar: jax.Array
        diverged: jax.Array

    O, S = np.meshgrid(np.asarray(omega, float), np.asarray(sigma, float), indexing="ij")
    cells = jnp.stack([jnp.asarray(O.ravel()), jnp.asarray(S.ravel())], -1)
    r = jax.jit(lambda c: jax.lax.map(cell, c))(cells)
    return Band(**{k: jnp.reshape(v, O.shape) for k, v in r.items()})


def compute(n: int = 41, *, chunks: int = 8, store: Path | None = None, stream=sys.stderr) -> dict:
    import mpajax
    from mpajax import map_rows

    omega = np.linspace(-2 * np.pi, 2 * np.pi, n)
    sigma = np.linspace(-0.2, 0.2, n)
    t0 = time.time()
    r = map_rows(band_grid, omega, sigma, FIELDS, chunks=chunks, store=store, what="chaotic-band map",
                 tag="chaotic_band", stream=stream,
                 spec={"eps": EPS, "windows": WINDOWS, "params": mpajax.Params().to_dict()})
    r["diverged"] = r["diverged"] > 0.5
    return {"omega": omega, "sigma": sigma, **r, "seconds": time.time() - t0}


def lyapunov_on(res, path):
    """The Lyapunov map's exponent on this grid's cells (nearest cell), NaN where it has none within half a
    cell; and a mask of the cells it covers."""
    with np.load(path) as z:
        lo, ls, lle = z["omega"], z["sigma"], z["lle"]
    if lle.ndim == 3:
        lle = lle[0]
    io = np.abs(lo[None, :] - res["omega"][:, None]).argmin(1)
    js = np.abs(ls[None, :] - res["sigma"][:, None]).argmin(1)
    half_o = 0.5 * (np.diff(lo).min() if lo.size > 1 else np.inf)
    half_s = 0.5 * (np.diff(ls).min() if ls.size > 1 else np.inf)
    ok = (np.abs(lo[io] - res["omega"]) <= max(half_o, 1e-12))[:, None] & \
         (np.abs(ls[js] - res["sigma"]) <= max(half_s, 1e-12))[None, :]
    return np.where(ok, lle[np.ix_(io, js)], np.nan)


def summarise(res, lle=None) -> list[str]:
    ok = ~res["diverged"]
    lines = [f"chaotic band map: {res['omega'].size} x {res['sigma'].size} cells, phi0 = pi/2, "
             f"{int((~ok).sum())} diverged, {res.get('seconds', float('nan')):.0f} s"]
    for k, what in (("d_window", "window shift 70-80 -> 69-79 / 71-81"), ("d_init", f"initial state +{EPS:g} rad"),
                    ("d_window_raw", "window shift, raw plain mean (no pin rule)"),
                    ("d_init_raw", "initial state, raw plain mean"), ("d_init_circ", "initial state, circular mean")):
        d = res[k][ok]
        lines.append(f"  {what}: cells moving > 0.1 rad {int((d > 0.1).sum())}, > 1 rad {int((d > 1).sum())}; "
                     f"median {np.median(d):.2g} rad")
    big_w, big_i = ok & (res["d_window"] > 0.1), ok & (res["d_init"] > 0.1)
    lines.append(f"  cells moving > 0.1 rad under the window shift but not under the perturbation: "
                 f"{int((big_w & ~big_i).sum())}; under the perturbation but not the shift: "
                 f"{int((big_i & ~big_w).sum())}; both: {int((big_w & big_i).sum())}")
    low_R = ok & (res["phi_R"] < 0.8)
    lines.append(f"  of the cells moving > 0.1 rad under the window shift, phi_R < 0.8 (phase swinging widely or "
                 f"slipping): {int((big_w & low_R).sum())} of {int(big_w.sum())}")
    if lle is not None:
        have = ok & np.isfinite(lle)
        for name, sel in (("window-sensitive", big_w & have), ("perturbation-sensitive", big_i & have),
                          ("all", have)):
            if sel.any():
                lines.append(f"  largest Lyapunov exponent on {name} cells ({int(sel.sum())}): max {lle[sel].max():.3g}"
                             f" 1/s, median {np.median(lle[sel]):.2g}, above 0.03 1/s: {int((lle[sel] > 0.03).sum())}")
    return lines


def plot(res, path=None, lle=None, dpi=None):
    """phi_mean, its change under a 1 s window shift and under a 1e-9 rad change of the initial state, and with
    ``lle`` the Lyapunov exponent beside them. A panel where no cell moves says so (that is the finding).
    Returns the Figure (drawn without pyplot)."""
    from matplotlib.colors import LogNorm

    from mpajax.plotting import style as sty

    panels = 4 if lle is not None else 3
    fig = sty.figure((5.3 * panels, 4.8))
    axs = fig.subplots(1, panels)
    S, O = res["sigma"], res["omega"] / np.pi
    div = res["diverged"]
    floor = 1e-6  # rad: the bottom of the log scale of (b) and (c)

    def axes(ax, title):
        sty.sigma_axis(ax)
        sty.omega_axis(ax)
        ax.set_title(title, fontsize=10)
        ax.set_facecolor(sty.MODE_COLORS["diverged"])
        if div.any():
            ax.contourf(S, O, div.astype(float), levels=[0.5, 1.5], colors="none", hatches=["////"])

    pm = np.ma.masked_where(div, res["phi_mean"])
    im = axs[0].pcolormesh(S, O, pm, cmap=sty.PHASE_CMAP, vmin=0, vmax=2 * np.pi, shading="nearest")
    cb = fig.colorbar(im, ax=axs[0], ticks=[0, np.pi / 2, np.pi, 3 * np.pi / 2, 2 * np.pi])
    cb.ax.set_yticklabels(["0", "π/2", "π", "3π/2", "2π"])
    cb.set_label("φ̄ over 70-80 s (rad)")
    axes(axs[0], "(a) average phase difference φ̄, φ₀ = π/2")
    norm = LogNorm(floor, 2 * np.pi)
    for ax, key, title, what in (
            (axs[1], "d_window", "(b) change of φ̄ when the window\nmoves by 1 s", "the window moves"),
            (axs[2], "d_init", f"(c) change of φ̄ when φ₁(0)\nmoves by {EPS:g} rad", "the initial state moves")):
        d = np.ma.masked_where(div, np.clip(res[key], floor, None))
        im = ax.pcolormesh(S, O, d, cmap="inferno", norm=norm, shading="nearest")
        fig.colorbar(im, ax=ax).set_label("|change of φ̄| (rad, log scale)")
        axes(ax, title)
        moved = np.asarray(res[key])[~div]
        if moved.size and np.nanmax(moved) <= floor:  # all black: that is the result, not a failure
            sty.note(ax, f"no cell's φ̄ changes by more than {floor:g} rad when {what}: no sensitivity to it")
    if lle is not None:
        v = np.nanmax(np.abs(lle)) if np.isfinite(lle).any() else 0.1
        im = axs[3].pcolormesh(S, O, np.ma.masked_invalid(lle), cmap="coolwarm", vmin=-v, vmax=v, shading="nearest")
        fig.colorbar(im, ax=axs[3]).set_label("largest Lyapunov exponent (1/s)")
        axes(axs[3], "(d) largest Lyapunov exponent")
    fig.suptitle("What makes the paper's \"chaotic band\" speckle? (dark grey, hatched: diverged)", fontsize=11)
    return sty.save(fig, path, dpi)


def main(argv=None) -> int:
    import mpajax  # noqa: F401  (float64)

    args = parse(argv)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    res = compute(args.n, chunks=args.chunks, store=args.out_dir / "chaotic_band.chunks")
    lle = lyapunov_on(res, args.lyapunov) if args.lyapunov else None
    arrays = {k: v for k, v in res.items()} | ({"lle": lle} if lle is not None else {})
    np.savez(args.out_dir / "chaotic_band.npz", **arrays)
    plot(res, args.out_dir / "chaotic_band.png", lle)
    lines = summarise(res, lle)
    (args.out_dir / "chaotic_band.txt").write_text("\n".join(lines) + "\n")
    print("\n".join(lines), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
