"""The rk4 map path against the adaptive rtol 1e-8 reference on random cells of the 201 x 201 Fig. 6 grid.

    python benchmarks/fixedstep_accuracy.py [--cells 400] [--steps 0.025,0.04] [--seed 0]

Prints, per step: cells whose labels differ (every int8 label of the sweep file: mode, motion, ...), and
the largest differences of the phases on cells both call locked and of the amplitude on cells neither
calls diverged, with the CPU seconds of each path (the machine may be shared: CPU time, not wall).
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def _circ(a, b):
    return np.abs(np.angle(np.exp(1j * (np.asarray(a) - np.asarray(b)))))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=int, default=400)
    ap.add_argument("--steps", default="0.025,0.04")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    from mpajax._modes import LOCKED_MODES, MODE_NAMES, MOTION_NAMES
    from mpajax._sweep import sweep_cells

    rng = np.random.default_rng(a.seed)
    om_ax, sg_ax = np.linspace(-2 * np.pi, 2 * np.pi, 201), np.linspace(-0.2, 0.2, 201)
    io, js = rng.integers(0, 201, a.cells), rng.integers(0, 201, a.cells)
    runs = {}

    def run(label, **kw):
        c0 = time.process_time()  # compile included
        m = sweep_cells({"omega": om_ax[io], "sigma": sg_ax[js], "phi0": np.full(a.cells, np.pi / 2)}, **kw)
        cpu = time.process_time() - c0
        from mpajax._modes import classify_mode, classify_motion

        m["mode"], m["motion"] = classify_mode(m), classify_motion(m, 10.0)
        try:  # the region label, where this version of the package has it
            from mpajax._modes import classify_region

            m["region"] = classify_region(m)
        except (ImportError, TypeError, KeyError):
            pass
        runs[label] = (m, cpu)
        print(f"{label:24s} {cpu:7.1f} s cpu (compile included) for {a.cells} cells "
              f"({a.cells / cpu:6.1f} cells per cpu-s)", flush=True)

    run("adaptive rtol 1e-8")
    for h in (float(x) for x in a.steps.split(",")):
        run(f"rk4 step {h:g} s", method="rk4", step=h)
    ref = runs["adaptive rtol 1e-8"][0]
    names = list(MODE_NAMES)
    locked = np.isin(ref["mode"], [names.index(n) for n in LOCKED_MODES])
    print(f"reference: {int(locked.sum())} locked cells, modes "
          f"{ {n: int((ref['mode'] == i).sum()) for i, n in enumerate(names)} }")
    for label, (m, cpu) in runs.items():
        if label.startswith("adaptive"):
            continue
        both = locked & np.isin(m["mode"], [names.index(n) for n in LOCKED_MODES])
        diff = {k: np.nonzero(m[k] != ref[k])[0].tolist() for k in ("mode", "motion", "region") if k in m}
        phases = {k: float(_circ(m[k], ref[k])[both].max()) for k in ("phi_bar", "phi_mean") if k in m}
        da = np.abs(m["amplitude"] - ref["amplitude"])
        # amplitude by the reference's motion: on multi-peak (chaotic) cells no two solvers agree
        amp = {n: f"{da[ref['motion'] == i].max():.1e}" for i, n in enumerate(MOTION_NAMES)
               if n != "diverged" and (ref["motion"] == i).any()}
        print(f"{label}: labels differ {diff}; phases (locked) {phases}; amplitude by motion {amp} rad; "
              f"cpu ratio adaptive / rk4 {runs['adaptive rtol 1e-8'][1] / cpu:.1f}x")
        for k, idx in diff.items():
            for i in idx[:10]:
                print(f"   {k} differs at omega {om_ax[io[i]]:+.4f} sigma {sg_ax[js[i]]:+.4f}: ref {ref[k][i]} "
                      f"rk4 {m[k][i]} (phi_R {ref['phi_R'][i]:.3f} / {m['phi_R'][i]:.3f}, peak_spread "
                      f"{ref['peak_spread'][i]:.3f} / {m['peak_spread'][i]:.3f})")


if __name__ == "__main__":
    main()
