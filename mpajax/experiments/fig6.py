"""Paper Fig. 6: phi0 = pi/2 over omega in [-2pi, 2pi] rad/s and sigma in [-0.2, 0.2] rad/(s N).

    python experiments/fig6.py [--n 201] [--out-dir results/fig6] [--jobs 2] [--method rk4|adaptive]

Writes fig6.npz (the `mpajax sweep` file contract) and fig6.png, drawn as the paper draws it: (a) the paper's
average phase difference phi_mean on its 0..2 pi range (cyclic colormap) with the paper's regions I, II, IIIa,
IIIb written in (`region`, docs/sweep.md), (b) the amplitude (mean of the theta peaks) with diverged cells
hatched and the amplitude regions i-iv (`amp_region`), (c) the locking phi_R (the circular resultant length,
which the paper's number cannot show), (d) the motion label (locked, bounded, multi-peak, drifting).
Resumable: rerun the same command after an interruption.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from mpajax import _style as _sty
from mpajax._style import LABELS as _LABELS
from mpajax._style import MODE_COLORS as _MODE_COLORS
from mpajax._style import MOTION_COLORS as MOTION_COLORS

_DIVERGED = _MODE_COLORS["diverged"]  # diverged cells: the house dark grey, hatched, on every map


def parse(argv, default_out: str):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=201, help="grid points per axis (default 201)")
    ap.add_argument("--out-dir", type=Path, default=Path(default_out))
    ap.add_argument("--t-final", type=float, default=80.0)
    ap.add_argument("--devices", type=int, default=None, help="CPU host devices (default 1)")
    ap.add_argument("--jobs", type=int, default=1, help="local processes sharing the chunk store (2 cores: "
                    "--jobs 2 measured 1.41x; benchmarks/parallel.py)")
    ap.add_argument("--method", choices=["rk4", "adaptive"], default="rk4",
                    help="rk4 (default): the fixed-step map path of mpajax sweep, step 0.025 s; adaptive: the "
                    "solve of simulate, Tsit5 rtol 1e-8 (the reference; docs/sweep.md)")
    args = ap.parse_args(argv)
    if args.n < 2:
        ap.error("--n must be >= 2")
    if args.jobs < 1:
        ap.error("--jobs must be >= 1")
    return args


def run_sweep(phi0, args, name):
    from mpajax import _sweep

    _sweep._local_cpu_devices(args.devices or 1)
    omega = np.linspace(-2 * np.pi, 2 * np.pi, args.n)
    sigma = np.linspace(-0.2, 0.2, args.n)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    return _sweep.sweep(omega, sigma, phi0, out=args.out_dir / f"{name}.npz", t_final=args.t_final, progress=True,
                        jobs=args.jobs, method=args.method)


def method_text(res) -> str:
    """How the map's cells were integrated, from the settings its file records (sweep_json); "" for a file
    that records none."""
    from mpajax._dataset import map_settings

    if "sweep_json" not in res:
        return ""
    s = map_settings(res)
    how = (f"adaptive Tsit5, rtol {s['rtol']:g}" if s.get("method", "adaptive") == "adaptive" else
           f"fixed-step {s['method'].upper()}, step {s['step']:g} s")
    return f"{how}, {s['t_final']:g} s cells"


def label_regions(ax, res, k, min_frac=0.02, key="mode", skip=()):
    """Write each label's name (``key``: mode, region, amp_region) inside each connected region holding
    >= min_frac of the grid, at the region's most interior cell (largest distance to its edge: a centroid
    can fall outside a non-convex region, e.g. on the pinch of region II at the origin)."""
    from scipy import ndimage

    mode, names = res[key][k], [str(x) for x in res[f"{key}_names"]]
    S, O = np.meshgrid(res["sigma"], res["omega"] / np.pi)  # the axes show omega in units of pi
    for code, name in enumerate(names):
        if name in skip:
            continue
        lab, n = ndimage.label(mode == code)
        for r in range(1, n + 1):
            region = lab == r
            if region.sum() < max(2, min_frac * mode.size):
                continue
            c = np.unravel_index(np.argmax(ndimage.distance_transform_edt(np.pad(region, 1))[1:-1, 1:-1]),
                                 region.shape)
            ax.text(S[c], O[c], name, ha="center", va="center", fontsize=8, weight="bold",
                    color="k", bbox={"boxstyle": "round,pad=0.15", "fc": "w", "alpha": 0.6, "lw": 0})


def summarize(res, k, rows=(0.2, 0.5, 1.0, 1.5)) -> str:
    """The numbers docs/sweep.md quotes: mode counts, the phi_bar ~ 0 area, and the mode sequence
    along decreasing sigma on a few omega > 0 rows (claim C7)."""
    names = [str(x) for x in res["mode_names"]]
    mode = res["mode"][k]
    lines = [f"phi0 = {res['phi0'][k]:.4f}: {mode.size} cells; modes " + ", ".join(
        f"{n} {int((mode == c).sum())}" for c, n in enumerate(names))]
    if "region" in res:
        rn = [str(x) for x in res["region_names"]]
        lines.append("  paper's regions (phi_mean) " + ", ".join(
            f"{n} {int((res['region'][k] == c).sum())}" for c, n in enumerate(rn)))
        an = [str(x) for x in res["amp_region_names"]]
        parts = []
        for c, n in enumerate(an):
            sel = res["amp_region"][k] == c
            med = f" (median amp {np.nanmedian(res['amplitude'][k][sel]):.3f})" if sel.any() and n not in (
                "diverged", "none") else ""
            parts.append(f"{n} {int(sel.sum())}{med}")
        lines.append("  amplitude regions " + ", ".join(parts))
        # the paper's correspondences (Sec. 3.2): ii matches region I, iii matches region II
        up = res["omega"][:, None] > 0
        for a, r in (("ii", "I"), ("iii", "II")):
            sa = (res["amp_region"][k] == an.index(a)) & up
            sr = (res["region"][k] == rn.index(r)) & up
            if sa.any() or sr.any():
                share = 100 * (sa & sr).sum() / max((sa | sr).sum(), 1)
                lines.append(f"  omega > 0: {a} {int(sa.sum())} cells, region {r} {int(sr.sum())}, both "
                             f"{int((sa & sr).sum())} ({share:.0f} % of either)")
        for w in rows:
            i = int(np.argmin(np.abs(res["omega"] / np.pi - w)))
            lines.append(f"  regions, omega = {res['omega'][i] / np.pi:.2f} pi, sigma decreasing: "
                         + _runs(res, k, i, res["region"][k][i], rn))
    near0 = (np.abs(np.angle(np.exp(1j * res["phi_bar"][k]))) < np.pi / 4) & ~res["diverged"][k]
    lines.append(f"  phi_bar within pi/4 of 0 (not diverged): {int(near0.sum())} cells "
                 f"({100 * near0.mean():.1f} %); mode I {int((mode == names.index('I')).sum())}")
    if "motion" in res:
        from mpajax._modes import motion_of_irregular

        mnames = [str(x) for x in res["motion_names"]]
        irr = motion_of_irregular(mode, res["motion"][k])
        lines.append("  motion " + ", ".join(f"{n} {int((res['motion'][k] == c).sum())}" for c, n in enumerate(mnames))
                     + "; of the irregular cells " + ", ".join(f"{n} {c}" for n, c in irr.items()))
    for w in rows:
        i = int(np.argmin(np.abs(res["omega"] / np.pi - w)))
        lines.append(f"  omega = {res['omega'][i] / np.pi:.2f} pi, sigma decreasing: "
                     + _runs(res, k, i, mode[i], names))
    return "\n".join(lines)


def _runs(res, k, i, labels, names) -> str:
    """The runs of one label along row i of the grid, sigma decreasing, each with its median amplitude."""
    segs, j0 = [], len(res["sigma"]) - 1
    for j in range(len(res["sigma"]) - 1, -1, -1):
        if j == 0 or labels[j - 1] != labels[j]:
            a = res["amplitude"][k, i, j:j0 + 1]
            amp = f"{np.nanmedian(a):.2f}" if np.isfinite(a).any() else "-"
            segs.append(f"{names[labels[j]]} [{res['sigma'][j0]:+.3f}..{res['sigma'][j]:+.3f}] amp {amp}")
            j0 = j - 1
    return "; ".join(segs)


_PHASE_TICKS = ([0, np.pi / 2, np.pi, 3 * np.pi / 2, 2 * np.pi], ["0", "π/2", "π", "3π/2", "2π"])


def _phase_colorbar(ax, im, label):
    cb = ax.figure.colorbar(im, ax=ax, ticks=_PHASE_TICKS[0])
    cb.ax.set_yticklabels(_PHASE_TICKS[1])
    cb.set_label(label)


def _uniform_note(ax, values, what: str, meaning: dict | None = None, phase: bool = False):
    """A note on a panel whose cells (the finite ones) all hold one value: the one colour is the finding.
    ``meaning``: words added for known values ({0.0: "the pendulum at rest"})."""
    v = _sty.uniform_value(values)
    if v is None or np.isfinite(np.asarray(values, dtype=float)).sum() < 2:
        return
    text = f"{what} = {_sty.pi_fraction(v) if phase else _sty.num(v, '.4g')} in every cell"
    extra = (meaning or {}).get(v)
    _sty.note(ax, text + (f": {extra}" if extra else ""))


def draw_phi_bar(ax, res, k, title):
    """The circular mean of phi on the cyclic colormap (diverged cells grey and hatched, never the white of
    twilight's 0 / 2 pi), the mode rule's labels written in."""
    pb = np.ma.masked_where(res["diverged"][k] | ~np.isfinite(res["phi_bar"][k]), res["phi_bar"][k])
    ax.set_facecolor(_DIVERGED)
    im = ax.pcolormesh(res["sigma"], res["omega"] / np.pi, pb, cmap=_sty.PHASE_CMAP, vmin=0,
                       vmax=2 * np.pi, shading="nearest")
    _hatch_diverged(ax, res, k)
    _phase_colorbar(ax, im, _LABELS["phi_bar"])
    _axes(ax, title)
    label_regions(ax, res, k)
    _uniform_note(ax, pb.filled(np.nan), "circular mean of φ", phase=True)


def draw_phi_mean(ax, res, k, title, meaning: dict | None = None):
    """The paper's panel (a): phi_mean on 0..2 pi (cyclic: 0 and 2 pi, both region I, share a colour), the
    paper's regions written in. Diverged cells grey and hatched, never a colour of the phase scale."""
    pm = np.ma.masked_where(res["diverged"][k] | ~np.isfinite(res["phi_mean"][k]), res["phi_mean"][k])
    ax.set_facecolor(_DIVERGED)
    im = ax.pcolormesh(res["sigma"], res["omega"] / np.pi, pm, cmap=_sty.PHASE_CMAP, vmin=0, vmax=2 * np.pi,
                       shading="nearest")
    _hatch_diverged(ax, res, k)
    _phase_colorbar(ax, im, "φ̄, mean of φ mod 2π over 70-80 s (rad)")
    _axes(ax, title)
    uniform = _sty.uniform_value(pm.filled(np.nan)) is not None
    if "region" in res and not uniform:
        outline_regions(ax, res, k)
        label_regions(ax, res, k, key="region", skip=("diverged",), min_frac=0.008)  # IIIa: thin strips
    _uniform_note(ax, pm.filled(np.nan), "φ̄", meaning, phase=True)


def outline_regions(ax, res, k, key="region", skip=("diverged",)):
    """Thin white lines between the paper's regions: IIIa and IIIb share the colour of pi, only the line and
    the label tell them apart."""
    names = [str(x) for x in res[f"{key}_names"]]
    lab = res[key][k]
    for code, name in enumerate(names):
        sel = lab == code
        if name in skip or not sel.any() or sel.all():
            continue
        ax.contour(res["sigma"], res["omega"] / np.pi, sel.astype(float), levels=[0.5], colors="w",
                   linewidths=0.5, alpha=0.8)


def draw_locking(ax, res, k, title):
    """phi_R, the circular resultant length of phi over the window: 1 locked, small where phi swings widely
    or slips. The white contour is the mode rule's locking threshold 0.8."""
    R = np.ma.masked_where(res["diverged"][k] | ~np.isfinite(res["phi_R"][k]), res["phi_R"][k])
    ax.set_facecolor(_DIVERGED)
    im = ax.pcolormesh(res["sigma"], res["omega"] / np.pi, R, cmap="magma", vmin=0, vmax=1, shading="nearest")
    if R.count() and R.min() < 0.8 < R.max():
        ax.contour(res["sigma"], res["omega"] / np.pi, R.filled(1.0), levels=[0.8], colors="w", linewidths=0.6)
    _hatch_diverged(ax, res, k)
    ax.figure.colorbar(im, ax=ax).set_label("locking R of φ (1: locked; white line: 0.8)")
    _axes(ax, title)
    _uniform_note(ax, R.filled(np.nan), "R", {1.0: "φ locked everywhere"})


def amplitude_top(res, layers=None) -> float:
    """The top of the amplitude colour scale over the given phi0 layers (all by default), so panels of one
    figure share it; an all-zero map (phi0 = 0) keeps [0, 0.1] rad instead of matplotlib's symmetric scale."""
    layers = range(len(res["phi0"])) if layers is None else layers
    tops = [np.nanmax(np.where(res["diverged"][k], np.nan, res["amplitude"][k]), initial=0.0) for k in layers]
    return max(0.1, *tops)


def draw_amplitude(ax, res, k, title, vmax=None):
    """The amplitude (mean of the theta peaks) on a scale from 0: the paper keeps negative amplitudes for
    divergence, drawn here dark grey and hatched. A stopped cell's value is its posture, which can lie below 0:
    drawn as 0 (the colour bar's triangle says values lie below it)."""
    amp = np.ma.masked_where(res["diverged"][k] | ~np.isfinite(res["amplitude"][k]), res["amplitude"][k])
    im = ax.pcolormesh(res["sigma"], res["omega"] / np.pi, amp, cmap=_sty.AMPLITUDE_CMAP, shading="nearest", vmin=0,
                       vmax=amplitude_top(res, [k]) if vmax is None else vmax)
    below = bool(amp.count() and amp.min() < 0)
    ax.figure.colorbar(im, ax=ax, extend="min" if below else "neither").set_label("amplitude (rad)")
    ax.set_facecolor(_DIVERGED)
    _hatch_diverged(ax, res, k)
    _axes(ax, title)
    if "amp_region" in res and _sty.uniform_value(amp.filled(np.nan)) is None:
        label_regions(ax, res, k, key="amp_region", skip=("diverged", "none"))
    _uniform_note(ax, amp.filled(np.nan), "amplitude", {0.0: "the pendulum at rest"})


def draw_motion(ax, res, k, title):
    """The motion label as a categorical map; its colour bar (the same place as the other panels' bars, so the
    panels of a figure line up) names each label with its share of the grid."""
    names = [str(x) for x in res["motion_names"]]
    motion = res["motion"][k]
    cmap, norm = _sty.category_cmap(names)
    im = ax.pcolormesh(res["sigma"], res["omega"] / np.pi, motion, cmap=cmap, shading="nearest", norm=norm)
    _hatch_diverged(ax, res, k)
    _sty.category_colorbar(ax, im, names, motion)
    _axes(ax, title)


def _hatch_diverged(ax, res, k):
    if res["diverged"][k].any():
        ax.contourf(res["sigma"], res["omega"] / np.pi, res["diverged"][k].astype(float), levels=[0.5, 1.5],
                    colors="none", hatches=["////"])


def _axes(ax, title):
    _sty.sigma_axis(ax)
    _sty.omega_axis(ax)
    ax.set_title(title, fontsize=10)


def plot(res, path=None, dpi=None):
    """fig6.png from a sweep holding phi0 = pi/2 (its first layer): e.g. ``plot(mpajax.load_sweep(F), "f.png")``.
    The paper's two panels (a) phi_mean and (b) amplitude on top, the locking and motion below. Returns the
    Figure (drawn without pyplot)."""
    fig = _sty.figure((12.5, 9.4))
    axs = fig.subplots(2, 2)
    draw_phi_mean(axs[0, 0], res, 0, "(a) average phase difference φ̄ (the paper's Fig. 6a)")
    draw_amplitude(axs[0, 1], res, 0, "(b) amplitude, mean of the θ peaks (Fig. 6b)")
    draw_locking(axs[1, 0], res, 0, "(c) locking of φ (not in the paper)")
    draw_motion(axs[1, 1], res, 0, "(d) motion of φ (not in the paper)")
    return save_map(fig, res, f"Paper Fig. 6: φ₀ = {_sty.pi_fraction(res['phi0'][0])}", path, dpi)


def diverged_legend(fig, res) -> None:
    """One legend entry under the figure for the dark grey, hatched cells (where any diverged)."""
    if np.asarray(res["diverged"]).any():
        from matplotlib.patches import Patch

        fig.legend([Patch(facecolor=_DIVERGED, edgecolor="k", hatch="////")],
                   ["diverged (the paper's negative amplitude)"], loc="outside lower center", fontsize=9)


def save_map(fig, res, name: str, path, dpi=None):
    """Title a map figure with its grid and how its cells were integrated (when the file records it), add the
    diverged-cell legend, save to ``path`` (if given); return the figure."""
    grid = f"{len(res['omega'])} × {len(res['sigma'])} cells"
    how = method_text(res)
    fig.suptitle(f"{name}; {grid}" + (f"; {how}" if how else ""), fontsize=11)
    diverged_legend(fig, res)
    return _sty.save(fig, path, dpi)


def main(argv=None):
    args = parse(argv, "results/fig6")
    res = run_sweep([np.pi / 2], args, "fig6")
    plot(res, args.out_dir / "fig6.png")
    print(f"wrote {args.out_dir}/fig6.npz and fig6.png ({method_text(res)})\n{summarize(res, 0)}", file=sys.stderr)


if __name__ == "__main__":
    main()
