"""What `mpajax reproduce` reads from its maps, from rk4 maps against adaptive ones, on an n x n grid.

    python benchmarks/reproduce_maps.py [--n 21] [--store DIR] [--reference FIG6.npz FIG10.npz]

Runs the Fig. 6 (phi0 pi/2) and Fig. 10 (phi0 0, pi) maps of the reproduce grid at n x n by both
methods, then prints per label (region, amp_region, mode, motion) the cells that differ and how many of
them lie on a boundary of the adaptive map (a 4-neighbour of another label), the region counts by method,
and the C5-C8 verdicts and measurements of `_reproduce.sweep_claims` under both measures. ``--store``
keeps the maps (chunk stores resume); ``--reference`` takes the adaptive maps from existing files (a
reproduce's fig6_nN/fig6.npz and fig10_nN/fig10.npz on the same grid and default parameters). CPU seconds per
method (the machine may be shared).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np


def boundary(label: np.ndarray) -> np.ndarray:
    b = np.zeros(label.shape, bool)
    for ax in (-2, -1):
        d = np.diff(label, axis=ax) != 0
        lo = [slice(None)] * label.ndim
        hi = [slice(None)] * label.ndim
        lo[ax], hi[ax] = slice(1, None), slice(None, -1)
        b[tuple(lo)] |= d
        b[tuple(hi)] |= d
    return b


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=21)
    ap.add_argument("--store", type=Path, default=None)
    ap.add_argument("--reference", type=Path, nargs=2, default=None, metavar=("FIG6", "FIG10"))
    a = ap.parse_args(argv)
    import json

    from mpajax import load_sweep, sweep
    from mpajax._params import Params
    from mpajax._reproduce import sweep_claims

    om, sg = np.linspace(-2 * np.pi, 2 * np.pi, a.n), np.linspace(-0.2, 0.2, a.n)
    maps = {}
    if a.reference:
        ref = tuple(load_sweep(f) for f in a.reference)
        for f, r in zip(a.reference, ref, strict=True):
            s = json.loads(str(r["sweep_json"]))["settings"]
            same = (np.array_equal(r["omega"], om) and np.array_equal(r["sigma"], sg)
                    and json.loads(str(r["params_json"])) == Params().to_dict())
            if s.get("method", "adaptive") != "adaptive" or not same:
                ap.error(f"--reference {f}: not an adaptive map of this grid with the default parameters")
        maps["adaptive"] = ref
        print(f"adaptive: from {a.reference[0]}, {a.reference[1]}", flush=True)
    for m in ("adaptive", "rk4"):
        if m in maps:
            continue
        c0 = time.process_time()
        out = {f: a.store / f"{f}_{m}_n{a.n}.npz" if a.store else None for f in ("fig6", "fig10")}
        maps[m] = (sweep(om, sg, [np.pi / 2], method=m, out=out["fig6"]),
                   sweep(om, sg, [0.0, np.pi], method=m, out=out["fig10"]))
        print(f"{m}: {3 * a.n * a.n} cells in {time.process_time() - c0:.1f} CPU-s (this process)", flush=True)
    for name, k in (("fig6", 0), ("fig10", 1)):
        ref, fast = maps["adaptive"][k], maps["rk4"][k]
        for key in ("region", "amp_region", "mode", "motion"):
            diff = ref[key] != fast[key]
            on_b = diff & boundary(ref[key])
            names = [str(x) for x in ref[f"{key}_names"]]
            cells = ", ".join(f"(phi0 {ref['phi0'][p]:.3f}, omega {ref['omega'][i] / np.pi:+.3f}pi, sigma "
                              f"{ref['sigma'][j]:+.4f}: {names[ref[key][p, i, j]]} -> {names[fast[key][p, i, j]]})"
                              for p, i, j in np.argwhere(diff))
            print(f"{name} {key}: {int(diff.sum())} of {diff.size} cells differ, {int(on_b.sum())} on a boundary"
                  + (f": {cells}" if cells else ""))
        rn = [str(x) for x in ref["region_names"]]
        for p in range(ref["region"].shape[0]):
            counts = {m: {r: int((maps[m][k]["region"][p] == c).sum()) for c, r in enumerate(rn)} for m in maps}
            print(f"{name} phi0 {ref['phi0'][p]:.3f} regions: adaptive {counts['adaptive']}; rk4 {counts['rk4']}")
    for measure in ("paper", "circular"):
        ref, fast = sweep_claims(*maps["adaptive"], measure), sweep_claims(*maps["rk4"], measure)
        for c in sorted(ref):
            same = ("same text" if ref[c][1] == fast[c][1] else
                    f"\n    adaptive: {ref[c][1]}\n    rk4:      {fast[c][1]}")
            print(f"{measure} {c}: holds adaptive {ref[c][0]}, rk4 {fast[c][0]}; {same}")


if __name__ == "__main__":
    main()
