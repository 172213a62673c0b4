"""Boundaries of the phi = 0 solution on a 1-D slice, located by gradient (docs/stability.md).

    python experiments/boundaries.py [--omega-pi 0.2] [--n 201] [--out-dir results/boundaries]
                                     [--sweep results/fig6/fig6.npz ...] [--quick] [--method rk4|adaptive]

Along sigma in [-0.2, 0.2] at fixed omega: the stability grid of phi = 0 (mpajax._stability) brackets
each boundary between neighbouring cells; mpajax._boundaries.locate finds it by safeguarded Newton on
a smooth indicator whose derivative is reverse-mode autodiff through the diffrax solve. For every
boundary the script also records the autodiff slope against a central finite difference, and the
shift of the root when the solver tolerances tighten (rtol = atol 1e-10 -> 1e-12).

For comparison it runs a direct 80 s sweep along the same slice from phi0 = 0.05 (the perturbation
the stability prediction is about; --method: the maps' fixed-step RK4 by default, or the adaptive
reference) and plots its mode labels, with the rows of any --sweep files at
the nearest omega. Writes boundaries.npz, boundaries.json and boundaries.png.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

TOL = 1e-9  # root tolerance in sigma: far below the grid step, so the root, not the bracket, is reported
RTOL, RTOL_TIGHT = 1e-10, 1e-12
FD_STEP = 1e-6
SIDE = 0.01  # sigma offset of the direct-simulation checks on each side of a Floquet boundary


def parse(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--omega-pi", type=float, default=0.2, help="omega / pi, rad/s (default 0.2)")
    ap.add_argument("--n", type=int, default=None, help="sigma grid points on [-0.2, 0.2] (default 201; quick 41)")
    ap.add_argument("--out-dir", type=Path, default=Path("results/boundaries"))
    ap.add_argument("--sweep", type=Path, nargs="*", default=[Path("results/fig6/fig6.npz"),
                                                              Path("results/fig10/fig10.npz")],
                    help="sweep files whose row at this omega is plotted (skipped when missing)")
    ap.add_argument("--quick", action="store_true", help="coarse grid (also MPAJAX_QUICK=1)")
    ap.add_argument("--method", choices=["rk4", "adaptive"], default="rk4",
                    help="integrator of the probe sweep along the slice (default rk4, the maps' method)")
    args = ap.parse_args(argv)
    args.quick = args.quick or os.environ.get("MPAJAX_QUICK", "0") not in ("", "0")
    if args.n is None:
        args.n = 41 if args.quick else 201
    if args.n < 2:
        ap.error("--n must be >= 2")
    return args


def compute(omega: float, n: int, *, phi0_probe: float = 0.05, quick: bool = False, method: str = "rk4") -> dict:
    from mpajax._boundaries import indicator_fn, locate, slice_boundaries, transverse_growth
    from mpajax._params import Params
    from mpajax._sweep import sweep

    t0 = time.time()
    sigma = np.linspace(-0.2, 0.2, n)
    base = Params().replace(omega=omega)
    found, grid = slice_boundaries(omega, sigma, base, tol=TOL, rtol=RTOL, atol=RTOL)
    rows = []
    for b in found:
        print(f"boundaries: {b.kind} root at sigma = {b.value:.10f} ({b.iterations} iterations, "
              f"{b.newton_steps} Newton) [{time.time() - t0:.0f} s]", file=sys.stderr)
        tight = indicator_fn(base, b.kind, rtol=RTOL_TIGHT, atol=RTOL_TIGHT)
        loose = indicator_fn(base, b.kind, rtol=RTOL, atol=RTOL)
        bt = locate(tight, *b.start, tol=TOL, kind=b.kind)
        fd = (loose(b.value + FD_STEP)[0] - loose(b.value - FD_STEP)[0]) / (2 * FD_STEP)
        row = b.to_dict() | {"value_tight": bt.value, "shift_tight": abs(bt.value - b.value),
                             "slope_fd": fd, "slope_rel_err": abs(fd - b.slope) / abs(fd)}
        if b.kind == "floquet":  # prediction vs direct simulation on both sides
            row["direct"] = [transverse_growth(base.replace(sigma=b.value + d), t_final=150.0 if quick else 300.0)
                             | {"sigma": b.value + d, "rate": loose(b.value + d)[0]} for d in (-SIDE, SIDE)]
        rows.append(row)
    probe = sweep([omega], sigma, [phi0_probe], base, method=method)
    res = {"omega": omega, "sigma": sigma, "kind": grid["kind"], "stable": grid["stable"], "rate": grid["rate"],
           "roots": np.array([r["value"] for r in rows]), "root_kinds": np.array([r["kind"] for r in rows]),
           "probe_phi0": phi0_probe, "probe_mode": probe["mode"][0, 0], "mode_names": probe["mode_names"],
           "probe_method": method,
           "boundaries": rows, "seconds": time.time() - t0}
    return res


def sweep_rows(res, paths) -> dict:
    """Mode labels of each sweep file's row nearest this omega, on its own sigma axis, by the label the figure
    gives the row."""
    from mpajax._style import map_name, pi_fraction, pi_multiple

    out = {}
    for path in paths:
        if not Path(path).exists():
            continue
        d = np.load(path)
        i = int(np.abs(d["omega"] - res["omega"]).argmin())
        at = "" if abs(d["omega"][i] - res["omega"]) < 1e-9 else f" at ω = {pi_multiple(d['omega'][i])}"
        for k, p0 in enumerate(d["phi0"]):
            out[f"{map_name(Path(path).stem)}, φ₀ = {pi_fraction(p0)}{at}"] = (d["sigma"], d["mode"][k, i])
    return out


_KIND_NAMES = {"floquet": "Floquet boundary (orbit)", "eigen": "eigenvalue boundary (equilibrium)",
               "onset": "onset of the equilibrium (Eq. 9)"}


def plot(res, rows: dict, path: Path | None = None, dpi=None):
    """The growth rate of phi = 0 along the slice with the located boundaries; per boundary the indicator around
    its root with the autodiff slope; the sweeps' mode labels along the slice. Returns the Figure (drawn without
    pyplot)."""
    from mpajax import _style as sty

    names = [str(x) for x in res["mode_names"]]
    roots = res["boundaries"]
    nz = max(len(roots), 1)
    fig = sty.figure((12, 8.2))
    gs = fig.add_gridspec(3, nz, height_ratios=[1.3, 1.0, 0.9])
    ax = fig.add_subplot(gs[0, :])
    S = res["sigma"]
    per = res["kind"] == 1
    # the sign of the rate says stable / unstable here, so the colour says only the kind of solution
    ax.plot(S[per], res["rate"][per], ".-", ms=3, lw=0.8, color="0.2", label="periodic orbit: max log|μ| / T")
    ax.plot(S[~per], res["rate"][~per], ".-", ms=3, lw=0.8, color="#2166ac",
            label="equilibrium (Eq. 9): max Re(transverse eigenvalue)")
    ax.axhline(0, color="k", lw=0.6)
    ax.set_yscale("symlog", linthresh=1e-3)
    for j, r in enumerate(roots):  # the labels alternate left / right of their lines, so neighbours never meet
        ax.axvline(r["value"], color="tab:red", lw=0.8, ls="--")
        left = j % 2 == 0 and j + 1 < len(roots)
        ax.annotate(f"{_KIND_NAMES.get(r['kind'], r['kind'])}\nσ = {sty.num(r['value'], '.6f')}", (r["value"], 0),
                    textcoords="offset points", xytext=(-4 if left else 4, 12), ha="right" if left else "left",
                    fontsize=8, color="tab:red")
    ax.set(xlabel=sty.LABELS["sigma"], ylabel=sty.LABELS["rate"],
           title=f"φ = 0 at ω = {sty.pi_multiple(float(res['omega']))} rad/s: growth rate and the boundaries located "
                 "by gradient (red; stable below 0)")
    ax.title.set_fontsize(11)
    ax.legend(fontsize=8, loc="upper right")
    ax.grid(alpha=0.3)
    from mpajax._boundaries import indicator_fn
    from mpajax._params import Params

    base = Params().replace(omega=float(res["omega"]))
    for j, r in enumerate(roots):
        ax = fig.add_subplot(gs[1, j])
        w = 4 * max(abs(r["start"][1] - r["start"][0]), 1e-6)
        xs = np.linspace(r["value"] - w, r["value"] + w, 9)
        f = indicator_fn(base, r["kind"], rtol=RTOL, atol=RTOL)
        ys = np.array([f(x)[0] for x in xs])
        ax.plot(xs, ys, "o", ms=3, label="indicator")
        ax.plot(xs, r["slope"] * (xs - r["value"]), "-", lw=0.8, label=f"autodiff slope {sty.num(r['slope'], '.4g')}")
        ax.axvline(r["value"], color="tab:red", lw=0.8, ls="--")
        ax.axvspan(*r["start"], color="0.9", label="grid bracket")
        ax.set(ylabel={"floquet": "max log|μ| / T (1/s)", "eigen": "max Re eig (1/s)",
                       "onset": "g(π/2) g(−π/2) (rad²/s²)"}[r["kind"]],
               title=f"{_KIND_NAMES.get(r['kind'], r['kind'])} at σ = {sty.num(r['value'], '.6f')}\n"
                     f"autodiff slope vs finite difference: rel. error {r['slope_rel_err']:.1e}\n"
                     f"root shift at tighter tolerances: {r['shift_tight']:.1e}")
        ax.title.set_fontsize(9)
        sty.sigma_axis(ax, nbins=5)  # a narrow panel: few ticks, so no two labels touch
        ax.legend(fontsize=7)
        sty.style_axes(ax)
    ax = fig.add_subplot(gs[2, :])
    how = {"rk4": ", RK4", "adaptive": ", adaptive"}.get(str(res.get("probe_method", "")), "")
    strips = {f"direct 80 s sweep{how} from φ₀ = {res['probe_phi0']:g} rad": (S, res["probe_mode"])} | rows
    cmap, norm = sty.category_cmap(names)
    for k, (sg, mode) in enumerate(strips.values()):
        edges = np.concatenate([[1.5 * sg[0] - 0.5 * sg[1]], 0.5 * (sg[1:] + sg[:-1]), [1.5 * sg[-1] - 0.5 * sg[-2]]])
        ax.pcolormesh(edges, [k - 0.4, k + 0.4], mode[None, :], cmap=cmap, norm=norm)
    ax.set_yticks(range(len(strips)), list(strips), fontsize=8)
    for r in roots:
        ax.axvline(r["value"], color="k", lw=1.0, ls="--")
    sty.mode_legend(ax, names, fontsize=8)
    ax.set(xlabel=sty.LABELS["sigma"], title="sweep mode labels along the slice (dashed: the located boundaries)")
    ax.title.set_fontsize(11)
    return sty.save(fig, path, dpi)


def main(argv=None) -> int:
    args = parse(argv)
    import mpajax  # noqa: F401  (float64)

    res = compute(args.omega_pi * np.pi, args.n, quick=args.quick, method=args.method)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    arrays = {k: v for k, v in res.items() if k not in ("boundaries", "seconds")}
    np.savez(args.out_dir / "boundaries.npz", **arrays)
    (args.out_dir / "boundaries.json").write_text(json.dumps(
        {"omega": res["omega"], "n": args.n, "tol": TOL, "rtol": RTOL, "rtol_tight": RTOL_TIGHT,
         "fd_step": FD_STEP, "seconds": res["seconds"], "boundaries": res["boundaries"]}, indent=1, default=float))
    plot(res, sweep_rows(res, args.sweep), args.out_dir / "boundaries.png")
    for r in res["boundaries"]:
        print(f"{r['kind']:8s} sigma = {r['value']:.10f} in grid bracket [{r['start'][0]:.4f}, {r['start'][1]:.4f}]; "
              f"slope {r['slope']:.6g} (FD {r['slope_fd']:.6g}, rel err {r['slope_rel_err']:.1e}); "
              f"shift at rtol {RTOL_TIGHT:g}: {r['shift_tight']:.1e}")
    print(f"wrote {args.out_dir}/boundaries.npz, boundaries.json, boundaries.png [{res['seconds']:.0f} s]",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
