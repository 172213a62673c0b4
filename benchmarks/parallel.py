"""Ways to use several CPU cores for one sweep, timed on the same cells in one run.

    python benchmarks/parallel.py [--n 32] [--t-final 80] [--workers 2]

Runs the same `mpajax sweep` grid (omega 0.1pi..0.6pi x sigma -0.08..0.04, phi0 pi/2; n x n cells) as:
  1. one process, one device (the baseline);
  2. one process, `--devices W` host devices (XLA's forced host platform device count);
  3. `--jobs W`: W worker processes of one device each sharing the chunk store;
each from a cold start in a fresh store (compile included: what a user waits for), and prints wall seconds,
cells/s and the ratio against the baseline, and checks that every variant gives the baseline's arrays.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

KEYS = ("phi_bar", "phi_R", "amplitude", "swing", "speed1", "speed2", "alternation", "num_steps", "mode",
        "motion")


def run(tag: str, extra: list[str], n: int, t_final: float, tmp: Path) -> tuple[float, dict]:
    out = tmp / f"{tag}.npz"
    cmd = [sys.executable, "-m", "mpajax.cli", "sweep", "--omega", f"0.1pi:0.6pi:{n}", "--sigma", f"-0.08:0.04:{n}",
           "--phi0", "pi/2", "--t-final", str(t_final), "--out", str(out), "--quiet", *extra]
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, env=env, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    with np.load(out) as z:
        return wall, {k: z[k] for k in KEYS}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=32, help="grid points per axis (default 32: 1024 cells)")
    ap.add_argument("--t-final", type=float, default=80.0)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 2)
    args = ap.parse_args(argv)
    w = args.workers
    cells = args.n * args.n
    print(f"{cells} cells of {args.t_final:g} s, {os.cpu_count()} CPUs, {w} workers; load before "
          f"{os.getloadavg()[0]:.2f}")
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        rows = [("1 process, 1 device", ["--devices", "1"]),
                (f"1 process, {w} host devices", ["--devices", str(w)]),
                (f"--jobs {w} (processes of 1 device)", ["--jobs", str(w)])]
        base = None
        for i, (label, extra) in enumerate(rows):
            wall, res = run(f"v{i}", extra, args.n, args.t_final, tmp)
            if base is None:
                base = (wall, res)
            same = all(np.array_equal(res[k], base[1][k], equal_nan=True) for k in KEYS)
            print(f"{label:<36} {wall:7.1f} s {cells / wall:7.1f} cells/s  x{base[0] / wall:5.2f}  "
                  f"{'identical arrays' if same else 'ARRAYS DIFFER'}")


if __name__ == "__main__":
    main()
