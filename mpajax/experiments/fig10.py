"""Paper Fig. 10: the Fig. 6 grid with phi0 = 0 and phi0 = pi.

    python experiments/fig10.py [--n 201] [--out-dir results/fig10] [--jobs 2]

Writes fig10.npz (arrays shaped (phi0, omega, sigma)) and fig10.png, one row per phi0 as fig6.png: the paper's
average phase difference phi_mean (its panels (a), (b)) with its regions, the amplitude, the locking phi_R and the
motion label.
"""

from __future__ import annotations

import sys

import numpy as np

from .fig6 import draw_amplitude, draw_locking, draw_motion, draw_phi_mean, parse, run_sweep, summarize


def main(argv=None):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    args = parse(argv, "results/fig10")
    res = run_sweep([0.0, np.pi], args, "fig10")
    fig, axs = plt.subplots(2, 4, figsize=(24, 9), constrained_layout=True)
    for k, (tag, lab) in enumerate((("a", "0"), ("b", "π"))):
        draw_phi_mean(axs[k, 0], res, k, f"({tag}) average phase difference φ_mean, φ0 = {lab} ({args.n}×{args.n})")
        draw_amplitude(axs[k, 1], res, k, f"amplitude (mean of θ peaks), φ0 = {lab}")
        draw_locking(axs[k, 2], res, k, f"locking φ_R, φ0 = {lab}")
        draw_motion(axs[k, 3], res, k, f"motion of φ, φ0 = {lab}")
    fig.savefig(args.out_dir / "fig10.png", dpi=120)
    print(f"wrote {args.out_dir}/fig10.npz and fig10.png", file=sys.stderr)
    for k in range(len(res["phi0"])):
        print(summarize(res, k), file=sys.stderr)


if __name__ == "__main__":
    main()
