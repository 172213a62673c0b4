"""Paper Fig. 10: the Fig. 6 grid with phi0 = 0 and phi0 = pi.

    python experiments/fig10.py [--n 201] [--out-dir results/fig10] [--jobs 2] [--method rk4|adaptive]

Writes fig10.npz (arrays shaped (phi0, omega, sigma)), fig10.png, the paper's two panels: the average phase
difference phi_mean with its regions for (a) phi0 = 0 and (b) phi0 = pi; and fig10_extras.png, what the paper
does not show: per phi0 (one row each) the amplitude, the locking phi_R and the motion label.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from mpajax._style import figure, pi_fraction

from .fig6 import (
    amplitude_top,
    draw_amplitude,
    draw_locking,
    draw_motion,
    draw_phi_mean,
    method_text,
    parse,
    run_sweep,
    save_map,
    summarize,
)


def extras_path(path):
    """Where ``plot`` writes the extras beside ``path`` (fig10.png -> fig10_extras.png)."""
    path = Path(path)
    return path.with_name(f"{path.stem}_extras{path.suffix}")


def plot(res, path=None, extras=None, dpi=None):
    """fig10.png from a sweep holding phi0 = 0 and pi (its two layers): ``plot(mpajax.load_sweep(F), "f.png")``,
    the paper's panels; and the extras (amplitude, locking, motion per phi0) to ``extras`` (default: beside
    ``path``, ``extras_path``). Returns both Figures (drawn without pyplot)."""
    tags = [f"({'ab'[k]}) " if k < 2 else "" for k in range(len(res["phi0"]))]
    p0 = [pi_fraction(p) for p in res["phi0"]]
    fig = figure((12.5, 5.2))
    axs = fig.subplots(1, len(p0), squeeze=False)[0]
    for k, ax in enumerate(axs):
        # from phi0 = 0 the phase never moves: the paper's point (claim C5), said in the panel, not left to a colour
        meaning = {0.0: "from φ = 0, φ never moves (an equilibrium)"} if res["phi0"][k] == 0 else None
        draw_phi_mean(ax, res, k, f"{tags[k]}average phase difference φ̄, φ₀ = {p0[k]}", meaning)
    save_map(fig, res, "Paper Fig. 10", path, dpi)
    more = figure((16.5, 4.5 * len(p0) + 0.6))
    axs = more.subplots(len(p0), 3, squeeze=False)
    top = amplitude_top(res)  # one scale for the amplitude panels
    for k in range(len(p0)):
        draw_amplitude(axs[k, 0], res, k, f"amplitude, φ₀ = {p0[k]}", vmax=top)
        draw_locking(axs[k, 1], res, k, f"locking of φ, φ₀ = {p0[k]}")
        draw_motion(axs[k, 2], res, k, f"motion of φ, φ₀ = {p0[k]}")
    if extras is None and path is not None:
        extras = extras_path(path)
    save_map(more, res, "Beside paper Fig. 10 (not in the paper)", extras, dpi)
    return fig, more


def main(argv=None):
    args = parse(argv, "results/fig10")
    res = run_sweep([0.0, np.pi], args, "fig10")
    plot(res, args.out_dir / "fig10.png")
    print(f"wrote {args.out_dir}/fig10.npz, fig10.png and fig10_extras.png ({method_text(res)})", file=sys.stderr)
    for k in range(len(res["phi0"])):
        print(summarize(res, k), file=sys.stderr)


if __name__ == "__main__":
    main()
