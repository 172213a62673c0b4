"""Per-cell cost of the sweep on real Fig. 6 cells: the default solve vs the opt-in two-phase solve.

    python benchmarks/two_phase.py [--cells 64] [--seed 0]

Cells: a random sample of the 201 x 201 Fig. 6 grid (phi0 = pi/2, 80 s, window 70-80 s at 0.01 s:
1001 saved samples per cell, as in the real sweep), one host device, both variants in this process,
each timed after its compile. Prints cells/s, total solver steps, the mode agreement and the largest
metric difference on the cells both call locked (periodic) or stopped.
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=int, default=64)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    import jax

    jax.config.update("jax_enable_x64", True)
    from mpajax._modes import LOCKED_MODES, MODE_NAMES
    from mpajax._sweep import sweep_cells

    rng = np.random.default_rng(args.seed)
    grid_om, grid_sg = np.linspace(-2 * np.pi, 2 * np.pi, 201), np.linspace(-0.2, 0.2, 201)
    cells = {"omega": rng.choice(grid_om, args.cells), "sigma": rng.choice(grid_sg, args.cells),
             "phi0": np.full(args.cells, np.pi / 2)}
    dev = jax.local_devices()[:1]
    out, rate = {}, {}
    for tp in (False, True):
        sweep_cells({k: v[:1] for k, v in cells.items()}, lanes=args.cells, devices=dev, two_phase=tp)  # compile
        t0 = time.perf_counter()
        out[tp] = sweep_cells(cells, lanes=args.cells, devices=dev, two_phase=tp)
        rate[tp] = args.cells / (time.perf_counter() - t0)
    from mpajax._modes import classify_mode

    ma, mb = classify_mode(out[False]), classify_mode(out[True])
    locked = (ma == mb) & np.isin(ma, [MODE_NAMES.index(n) for n in ("stopped", *LOCKED_MODES)])
    print(f"{platform.processor() or platform.machine()}, jax {jax.__version__}, {args.cells} Fig. 6 cells, 1 device")
    for tp in (False, True):
        name = "two-phase" if tp else "default  "
        print(f"  {name}: {rate[tp]:6.1f} cells/s, {int(out[tp]['num_steps'].sum())} steps")
    print(f"  speed-up {rate[True] / rate[False]:.2f}x; modes equal in {int((ma == mb).sum())}/{ma.size} cells; "
          f"{int(locked.sum())} locked/stopped cells compared")
    for k in ("phi_bar", "phi_R", "amplitude", "speed1", "speed2", "alternation"):
        d = np.abs(out[False][k] - out[True][k])
        if k == "phi_bar":
            d = np.abs(np.angle(np.exp(1j * (out[False][k] - out[True][k]))))
        print(f"  max |diff| {k:11s} on locked/stopped cells: {d[locked].max() if locked.any() else float('nan'):.1e}")


if __name__ == "__main__":
    main()
