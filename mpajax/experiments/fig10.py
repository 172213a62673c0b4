"""Paper Fig. 10: the Fig. 6 grid with phi0 = 0 and phi0 = pi.

    python experiments/fig10.py [--n 201] [--out-dir results/fig10] [--jobs 2] [--method rk4|adaptive]

Writes fig10.npz (arrays shaped (phi0, omega, sigma)) and fig10.png, one column per phi0 (the paper's (a) 0 and
(b) pi), one row per panel of fig6.png: the paper's average phase difference phi_mean with its regions, the
amplitude, the locking phi_R and the motion label.
"""

from __future__ import annotations

import sys

import numpy as np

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


def plot(res, path) -> None:
    """fig10.png from a sweep holding phi0 = 0 and pi (its two layers): ``plot(mpajax.load_sweep(F), "f.png")``."""
    import matplotlib.pyplot as plt

    n = f"{len(res['sigma'])}×{len(res['omega'])}"
    # the paper's (a) phi0 = 0 and (b) phi0 = pi side by side, one row per quantity: every panel the size of
    # fig6.png's, readable at 100 % (a row of four would be too wide to read); the amplitude panels share one scale
    fig, axs = plt.subplots(4, 2, figsize=(12.5, 18), constrained_layout=True)
    top = amplitude_top(res)
    for k, (tag, lab) in enumerate((("a", "0"), ("b", "π"))):
        draw_phi_mean(axs[0, k], res, k, f"({tag}) average phase difference φ_mean, φ0 = {lab} ({n})")
        draw_amplitude(axs[1, k], res, k, f"amplitude (mean of θ peaks), φ0 = {lab}", vmax=top)
        draw_locking(axs[2, k], res, k, f"locking φ_R, φ0 = {lab}")
        draw_motion(axs[3, k], res, k, f"motion of φ, φ0 = {lab}")
    save_map(fig, res, "fig10 (paper Fig. 10)", path)


def main(argv=None):
    import matplotlib

    matplotlib.use("Agg")

    args = parse(argv, "results/fig10")
    res = run_sweep([0.0, np.pi], args, "fig10")
    plot(res, args.out_dir / "fig10.png")
    print(f"wrote {args.out_dir}/fig10.npz and fig10.png ({method_text(res)})", file=sys.stderr)
    for k in range(len(res["phi0"])):
        print(summarize(res, k), file=sys.stderr)


if __name__ == "__main__":
    main()
