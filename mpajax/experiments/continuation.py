"""Continuation in sigma of the anti-phase (region III) periodic orbit at fixed omega, with Floquet multipliers.

    python experiments/continuation.py [--omega 0.2pi] [--sigma-range -0.2:0.2] [--seeds -0.07,0.08]
        [--out-dir results/continuation] [--sweep results/reproduce/fig10_n201/fig10.npz ...] [--quick] [--verify]

For each seed sigma: simulate from phi0 = pi (the anti-phase start), take the orbit the run settles on as a
shooting guess (mpajax._periodic.orbit_guess / find_orbit; a swap-symmetric orbit is solved on the half
period), and continue it both ways in sigma (pseudo-arclength, continue_orbit) until sigma leaves the range
or the period runs away. Writes continuation.npz (sigma, T, amplitude, multipliers, stable flags, the mode
the sweep's rule would give each orbit, detected points with their type) and continuation.png: (a) theta
amplitude, (b) period (stable solid, unstable dashed, detected points marked), (c) |mu| of the nontrivial
multipliers with the unit circle, (d) the largest of them near 1, (e) the sweep's modes along the same omega
row (one strip per phi0 layer of each --sweep file, plus the rule applied to the continued stable orbits),
vertical lines at the points; and continuation.txt (the printed summary, the comparison of each sweep
boundary with the branches, and with --verify the kicked simulations on both sides of each point).
MPAJAX_QUICK=1 or --quick: a shorter run (T_max 15 s, coarser steps).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

from mpajax._numbers import number
from mpajax.experiments._output import write_outputs

DEFAULT_SWEEPS = [Path("results/reproduce/fig10_n201/fig10.npz"), Path("results/reproduce/fig6_n201/fig6.npz")]


def parse(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--omega", type=number, default=0.2 * np.pi, help="rad/s; '0.2pi' accepted (default 0.2pi)")
    ap.add_argument("--sigma-range", default="-0.2:0.2", help="LO:HI, rad/(s N) (default -0.2:0.2)")
    ap.add_argument("--seeds", default="-0.07,0.08",
                    help="comma-separated sigma values to seed from simulation (default -0.07,0.08)")
    ap.add_argument("--phi0", type=number, default=np.pi, help="initial phase difference of the seed runs")
    ap.add_argument("--t-max", type=float, default=None, help="stop a branch when T exceeds this, s (default 40)")
    ap.add_argument("--n-steps", type=int, default=None, help="max continuation steps per direction (default 300)")
    ap.add_argument("--out-dir", type=Path, default=Path("results/continuation"))
    ap.add_argument("--sweep", type=Path, nargs="*", default=None,
                    help="sweep npz files to compare with (default: the 201 x 201 fig10 and fig6 files, if present)")
    ap.add_argument("--quick", action="store_true", help="short run (also MPAJAX_QUICK=1)")
    ap.add_argument("--verify", action="store_true",
                    help="check each detected point's stability change by kicked direct simulations on both sides")
    args = ap.parse_args(argv)
    try:
        lo, hi = (float(x) for x in args.sigma_range.split(":"))
    except ValueError:
        ap.error(f"--sigma-range {args.sigma_range!r}: expected LO:HI")
    if not lo < hi:
        ap.error("--sigma-range: LO must be below HI")
    args.sigma_range = (lo, hi)
    try:
        args.seeds = [float(x) for x in args.seeds.split(",") if x.strip()]
    except ValueError:
        ap.error(f"--seeds {args.seeds!r}: expected comma-separated numbers")
    args.quick = args.quick or os.environ.get("MPAJAX_QUICK", "0") not in ("", "0")
    if args.sweep is None:
        args.sweep = [p for p in DEFAULT_SWEEPS if p.exists()]
    return args


def compute(omega: float = 0.2 * np.pi, sigma_range=(-0.2, 0.2), seeds=(-0.07, 0.08), *, phi0: float = np.pi,
            quick: bool = False, T_max: float | None = None, n_steps: int | None = None, log=print) -> dict:
    """Seed, find and continue the anti-phase orbit; returns a dict of arrays (see the module docstring)."""
    from mpajax import Params
    from mpajax import _periodic as per

    T_max = T_max or (15.0 if quick else 40.0)
    n_steps = n_steps or (150 if quick else 300)
    base = Params().replace(omega=float(omega), phi0=float(phi0))
    t0 = time.time()
    branches, info = [], []
    for seed in seeds:
        p = base.replace(sigma=float(seed))
        try:
            yg, Tg, wind = per.orbit_guess(p, t_transient=150.0)
        except ValueError as e:
            log(f"seed sigma = {seed}: no orbit guess ({e})")
            continue
        orb = per.find_orbit(p, yg, Tg, winding=wind)
        log(f"seed sigma = {seed}: converged {orb.converged}, T = {orb.T:.6f} s, winding {orb.winding}, "
            f"symmetric {orb.symmetric}, residual {orb.residual:.1e}, |trivial - 1| = {abs(orb.trivial - 1):.1e}, "
            f"max|mu| = {orb.max_floquet:.5f} ({time.time() - t0:.0f} s)")
        if not orb.converged:
            continue
        for direction in (-1.0, 1.0):
            k = [0]

            def progress(line, k=k):
                k[0] += 1
                if "detected" in line or k[0] % 10 == 0:
                    log("   " + line)

            br = per.continue_orbit(orb, direction=direction, n_steps=n_steps, bounds=sigma_range, T_max=T_max,
                                    ds_max=1.0 if quick else 0.5, keep_orbits=True, progress=progress)
            log(f"  branch from {seed} ({'down' if direction < 0 else 'up'}): {len(br.p)} points, sigma "
                f"{br.p.min():.5f}..{br.p.max():.5f}, stop: {br.stop_reason}; max residual {br.residual.max():.1e}; "
                f"{len(br.failures)} rejected steps ({time.time() - t0:.0f} s)")
            branches.append(br)
            info.append((seed, direction, orb.winding))
    return _assemble(branches, info, omega, sigma_range, time.time() - t0)


def _assemble(branches, info, omega, sigma_range, seconds) -> dict:
    from mpajax import _periodic as per

    cols = {k: [] for k in ("sigma", "T", "amplitude", "theta_min", "residual", "multipliers", "floquet",
                            "half_multipliers", "stable", "symmetry_defect", "branch", "sweep_mode", "phi_R",
                            "alternation", "phi_bar")}
    pts = {k: [] for k in ("type", "sigma", "tol", "T", "amplitude", "branch", "floquet")}
    ends = []
    for b, (br, (seed, direction, wind)) in enumerate(zip(branches, info, strict=True)):
        sm = [per.sweep_metrics(o) for o in br.orbits]
        cols["sigma"].append(br.p)
        for k in ("T", "amplitude", "theta_min", "residual", "multipliers", "floquet", "half_multipliers", "stable",
                  "symmetry_defect"):
            cols[k].append(getattr(br, k))
        cols["branch"].append(np.full(len(br.p), b))
        cols["sweep_mode"].append(np.array([m["mode"] for m in sm], dtype=np.int8))
        for k in ("phi_R", "alternation", "phi_bar"):
            cols[k].append(np.array([m[k] for m in sm]))
        for q in br.points:
            pts["type"].append(q["type"])
            pts["sigma"].append(q["p"])
            pts["tol"].append(q["tol_p"])
            pts["T"].append(q["T"])
            pts["amplitude"].append(q["amplitude"])
            pts["branch"].append(b)
            pts["floquet"].append(q["floquet"])
        ends.append(f"branch {b} (seed {seed}, {'down' if direction < 0 else 'up'}, winding {wind}): "
                    f"ends at sigma = {br.p[-1]:.6f}, T = {br.T[-1]:.4g} s: {br.stop_reason}")
    res = {k: (np.concatenate(v) if v else np.zeros(0)) for k, v in cols.items()}
    res.update({f"point_{k}": np.array(v) for k, v in pts.items()})
    if not pts["floquet"]:
        res["point_floquet"] = np.zeros((0, 3), complex)
    res.update(omega=np.array(float(omega)), sigma_range=np.array(sigma_range, float),
               branch_end_sigma=np.array([br.p[-1] for br in branches]),
               branch_end_T=np.array([br.T[-1] for br in branches]),
               branch_stop=np.array([br.stop_reason for br in branches], dtype=str), seconds=np.array(seconds))
    res["_ends"] = ends
    res["_branches"] = branches
    return res


def return_factor(orb, eps=1e-3, n_returns=40, n_samples=40001):
    """mpajax._periodic.return_factor (kept here for the script's callers)."""
    from mpajax._periodic import return_factor as rf

    return rf(orb, eps, n_returns, n_samples)


def verify(res, margin=3e-3, log=print) -> list[str]:
    """For each detected point, the nearest orbit on either side with | max|mu| - 1 | > margin: the measured
    per-return factor of a kicked direct simulation against max|mu| (both < 1: converges; > 1: leaves)."""
    lines = ["direct simulation on both sides of each point (kick 1e-3 in phi1 - phi2, 40 returns):"]
    for q_b, br in enumerate(res["_branches"]):
        for q in br.points:
            i = q["index"]
            sides = (next((o for o in br.orbits[i::-1] if abs(o.max_floquet - 1) > margin), None),
                     next((o for o in br.orbits[i + 1:] if abs(o.max_floquet - 1) > margin), None))
            for o in sides:
                if o is None:
                    continue
                g, n = return_factor(o)
                ok = (g < 1.0) == o.stable
                lines.append(f"  {q['type']} at {q['p']:+.6f} (branch {q_b}): orbit at sigma = {o.p:+.5f}, "
                             f"max|mu| = {o.max_floquet:.5f}, measured {g:.5f} ({n} returns) -> "
                             f"{'agrees' if ok else 'DISAGREES'}")
                log(lines[-1])
    return lines


def _unique_points(res):
    """Detected points, one per (type, sigma) (both directions from a seed may find the same one)."""
    out = []
    for i in np.argsort(res["point_sigma"]):
        s, typ = float(res["point_sigma"][i]), str(res["point_type"][i])
        if out and out[-1][1] == typ and abs(out[-1][0] - s) < 1e-7:
            continue
        out.append((s, typ, float(res["point_tol"][i]), float(res["point_T"][i]), int(res["point_branch"][i]),
                    res["point_floquet"][i]))
    return out


def summarise(res) -> list[str]:
    lines = [f"omega = {float(res['omega']) / np.pi:.4g} pi rad/s: {len(res['sigma'])} orbits on "
             f"{len(res['branch_end_sigma'])} branches in {float(res['seconds']):.0f} s; max periodicity residual "
             f"{np.max(res['residual']) if len(res['residual']) else float('nan'):.1e}"]
    lines += ["  " + e for e in res["_ends"]]
    lines.append("detected points (sigma, rad/(s N); bracket width; T, s):")
    for s, typ, tol, T, b, fl in _unique_points(res):
        lines.append(f"  {typ:28s} sigma = {s:+.9f} (+- {tol:.1e}), T = {T:.5f} s, branch {b}, "
                     f"|mu| = {np.round(np.abs(fl), 5).tolist()}")
    return lines


def sweep_rows(paths, omega) -> list[tuple[str, np.ndarray, np.ndarray, list[str], str]]:
    """(label, sigma, mode row, mode names, the row's name in the figure) of each phi0 layer of each sweep
    file, at the omega nearest."""
    from mpajax._style import map_name, pi_fraction, pi_multiple

    rows = []
    for path in paths:
        d = np.load(path)
        io = int(np.argmin(np.abs(d["omega"] - omega)))
        names = [str(x) for x in d["mode_names"]]
        at = "" if abs(d["omega"][io] - omega) < 1e-9 else f" at ω = {pi_multiple(d['omega'][io])}"
        for k, p0 in enumerate(d["phi0"]):
            rows.append((f"{path.parent.name} phi0={p0 / np.pi:.3g}pi (omega={d['omega'][io] / np.pi:.3g}pi)",
                         np.asarray(d["sigma"]), np.asarray(d["mode"][k, io]), names,
                         f"{map_name(path.stem)}, φ₀ = {pi_fraction(p0)}{at}"))
    return rows


def _orbit_state(res, sigma) -> str:
    """What the continued branches hold at ``sigma``: per branch the nearest orbit (if sigma lies inside the
    branch's range), its stability and the mode the sweep's rule gives it."""
    from mpajax._modes import MODE_NAMES

    out = []
    for b in np.unique(res["branch"]).astype(int):
        m = np.nonzero(res["branch"] == b)[0]
        s = res["sigma"][m]
        if not s.min() <= sigma <= s.max():
            continue
        i = m[np.argmin(np.abs(s - sigma))]
        out.append(f"b{b} {'stable' if res['stable'][i] else 'UNSTABLE'} ({MODE_NAMES[res['sweep_mode'][i]]})")
    return ", ".join(out) or "no continued orbit"


def compare(res, rows) -> list[str]:
    """Each mode boundary of each sweep row: the nearest detected point or branch end, and the continued
    orbits on either side (half a grid step away) with their stability and the mode rule's label."""
    marks = [(s, typ) for s, typ, *_ in _unique_points(res)]
    marks += [(float(s), "branch end (" + str(r).split(" =")[0] + ")") for s, r in
              zip(res["branch_end_sigma"], res["branch_stop"], strict=True) if "bounds" not in str(r)]
    lo, hi = (float(x) for x in res["sigma_range"])
    lines = []
    for label, sig, mode, names, *_ in rows:
        lines.append(f"sweep {label}: each boundary in [{lo}, {hi}]; nearest detected point or branch end; "
                     "continued orbits just left | just right (bN = branch N, the rule's mode in brackets)")
        for j in np.nonzero(mode[1:] != mode[:-1])[0]:
            sb = 0.5 * (sig[j] + sig[j + 1])
            if not lo <= sb <= hi:
                continue
            near = min(marks, key=lambda m: abs(m[0] - sb)) if marks else (np.nan, "-")
            lines.append(f"  {names[mode[j]]:>9s} | {names[mode[j + 1]]:<9s} at {sb:+.3f}: nearest {near[1]} at "
                         f"{near[0]:+.5f} (distance {abs(near[0] - sb):.4f}); {_orbit_state(res, sig[j])} | "
                         f"{_orbit_state(res, sig[j + 1])}")
    return lines


def plot(res, path=None, rows=(), dpi=None):
    """(a) amplitude and (b) period of the continued orbits (stable solid, unstable dashed; one colour per seed,
    named in the legend), (c) the multipliers, (d) the largest near 1, (e) the sweeps' mode labels along the
    same omega row. Returns the Figure (drawn without pyplot)."""
    import matplotlib
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    from mpajax import _style as sty
    from mpajax._modes import MODE_NAMES

    rows = list(rows)
    fig = sty.figure((10, 15.5))
    axes = fig.subplots(5, 1, sharex=True,
                        gridspec_kw={"height_ratios": [3, 2, 2, 1.6, 0.45 * (len(rows) + 1) + 0.6]})
    colors = matplotlib.rcParams["axes.prop_cycle"].by_key()["color"]
    sig = res["sigma"]
    markers = {"fold": "s", "branch point": "D", "symmetry-breaking pitchfork": "o", "period doubling": "^",
               "Neimark-Sacker": "*"}
    seeds = {}  # colour -> the seed sigma its branches start from (each seed is continued both ways)
    for b in np.unique(res["branch"]).astype(int):
        m = res["branch"] == b
        s, st = sig[m], res["stable"][m]
        color = colors[(b // 2) % 10]
        seeds.setdefault(color, float(s[0]))
        for ax, yv in ((axes[0], res["amplitude"][m]), (axes[1], res["T"][m])):
            for k in range(len(s) - 1):  # segment k..k+1 drawn solid when both ends are stable
                ax.plot(s[k:k + 2], yv[k:k + 2], "-" if (st[k] and st[k + 1]) else "--", color=color, lw=1.6)
        for j in range(3):
            axes[2].plot(s, np.abs(res["floquet"][m][:, j]), ".", ms=2.5, color=color)
    seen = set()
    for s, typ, _tol, T, b, _fl in _unique_points(res):
        i = int(np.argmin(np.abs(sig - s) + 1e9 * (res["branch"] != b)))
        seen.add(typ)
        axes[0].plot(s, res["amplitude"][i], markers.get(typ, "x"), color="k", mfc="none", ms=8)
        axes[1].plot(s, T, markers.get(typ, "x"), color="k", mfc="none", ms=8)
        for ax in axes:
            ax.axvline(s, color="0.5", lw=0.6, ls=":")
    handles = [Line2D([], [], color=c, lw=1.6) for c in seeds]
    labels = [f"from the orbit at σ = {sty.num(v, '.3g')}" for v in seeds.values()]
    handles += [Line2D([], [], color="k", ls="-"), Line2D([], [], color="k", ls="--")]
    labels += ["stable", "unstable"]
    handles += [Line2D([], [], ls="none", marker=markers.get(t, "x"), color="k", mfc="none", ms=8)
                for t in sorted(seen)]
    labels += sorted(seen)
    fig.legend(handles, labels, fontsize=9, loc="outside upper center", ncol=4)  # above the panels: covers none
    axes[0].set_ylabel("θ amplitude, max over the orbit (rad)")
    axes[0].set_title(f"(a) anti-phase orbit continued in σ, ω = {sty.pi_multiple(float(res['omega']))} rad/s "
                      "(not in the paper)", fontsize=11)
    axes[1].set_yscale("log")
    axes[1].set_ylabel("period T (s)")
    axes[1].set_title("(b) period (runs away at the branch ends inside the range: global, not local, bifurcations)",
                      fontsize=10)
    axes[2].axhline(1.0, color="r", lw=1)
    axes[2].set_yscale("log")
    axes[2].set_ylim(1e-3, 2.0)
    axes[2].set_ylabel("|μ| (3 nontrivial)")
    axes[2].set_title("(c) Floquet multipliers; red: the unit circle", fontsize=10)
    for b in np.unique(res["branch"]).astype(int):
        m = res["branch"] == b
        axes[3].plot(sig[m], np.abs(res["floquet"][m]).max(1), ".-", ms=2.5, lw=0.6, color=colors[(b // 2) % 10])
    axes[3].axhline(1.0, color="r", lw=1)
    axes[3].set_ylim(0.97, 1.015)
    axes[3].set_ylabel("max |μ|")
    axes[3].set_title("(d) the largest nontrivial multiplier, near the unit circle", fontsize=10)
    ax = axes[4]
    cmap, norm = sty.category_cmap(MODE_NAMES)
    labels = []
    for r, (_label, s, mode, _names, *name) in enumerate(rows):
        ds = np.diff(s).mean()
        ax.pcolormesh(np.append(s - ds / 2, s[-1] + ds / 2), [r, r + 0.8], mode[None, :].astype(float), cmap=cmap,
                      norm=norm)
        labels.append(name[0] if name else _label)
    r = len(rows)
    stab = res["stable"].astype(bool)
    ax.scatter(sig[stab], np.full(stab.sum(), r + 0.4), c=res["sweep_mode"][stab], cmap=cmap, norm=norm, s=6,
               marker="s")
    labels.append("mode rule on the stable\ncontinued orbits")
    ax.set_yticks(np.arange(len(labels)) + 0.4)
    ax.set_yticklabels(labels, fontsize=8)
    ax.set_ylim(-0.2, len(labels))
    ax.set_title(f"(e) sweep mode along the same ω row (ω = {sty.pi_multiple(float(res['omega']))} rad/s); "
                 "dotted lines: detected points", fontsize=10)
    ax.set_xlabel(sty.LABELS["sigma"])
    lo, hi = (float(x) for x in res["sigma_range"])
    ax.set_xlim(lo, hi)
    fig.legend([Patch(color=sty.color_of(n)) for n in MODE_NAMES], [f"mode {n}" for n in MODE_NAMES],
               ncol=len(MODE_NAMES), fontsize=8, loc="outside lower center")
    return sty.save(fig, path, dpi)


def main(argv=None) -> int:
    args = parse(argv)
    import mpajax  # noqa: F401  (float64)

    res = compute(args.omega, args.sigma_range, args.seeds, phi0=args.phi0, quick=args.quick, T_max=args.t_max,
                  n_steps=args.n_steps)
    rows = sweep_rows(args.sweep, args.omega)
    lines = summarise(res) + compare(res, rows)
    if args.verify:
        lines += verify(res)
    write_outputs(args.out_dir, "continuation", {k: v for k, v in res.items() if not k.startswith("_")},
                  lambda path: plot(res, path, rows), lines)
    return 0


if __name__ == "__main__":
    sys.exit(main())
