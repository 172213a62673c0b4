"""XLA's CPU vector width for `mpajax sweep`: 256-bit (XLA's default) against 512-bit vectors, and their results.

    python benchmarks/vector_width.py              # the 201 x 201 Fig. 6 map, 3 rounds
    python benchmarks/vector_width.py --map 64 --rounds 2

Each round runs the same ``mpajax sweep`` command (the N x N Fig. 6 map of benchmarks/sweep.py, its default
method, processes and devices) once with ``MPAJAX_CPU_VECTOR_WIDTH=256`` and once with ``512``, alternating which
goes first, in fresh processes timed from outside (wall, and CPU of the child). Each width has its own JAX
compilation cache: round 1 is cold (an empty cache), later rounds warm. Prints every run, the median ratios
256 / 512 of the warm rounds (> 1: the wider vector is faster), and how many numeric arrays of the two files
are equal bit for bit. mpajax asks for 512 by itself only where the CPU has AVX-512 (mpajax/_xlaflags.py).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from sweep import _timed  # noqa: E402  (the same timing from outside)

from mpajax._xlaflags import VECTOR_WIDTH_ENV, cpu_has_avx512  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--map", type=int, default=201, help="N for the N x N map (default 201)")
    ap.add_argument("--rounds", type=int, default=3, help="rounds of both widths (default 3; round 1 is cold)")
    args = ap.parse_args(argv)
    if args.map < 2 or args.rounds < 1:
        ap.error("--map must be >= 2 and --rounds >= 1")
    n = args.map
    print(f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, AVX-512: {cpu_has_avx512()}; "
          f"{n} x {n} map")
    runs: dict[str, list[tuple[float, float]]] = {"256": [], "512": []}
    with tempfile.TemporaryDirectory(prefix="mpajax-vw-") as tmp:
        tmp = Path(tmp)
        for r in range(args.rounds):
            for w in (("256", "512") if r % 2 == 0 else ("512", "256")):
                env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
                env.update({VECTOR_WIDTH_ENV: w, "JAX_COMPILATION_CACHE_DIR": str(tmp / f"cache{w}")})
                cmd = [sys.executable, "-m", "mpajax", "sweep", f"--omega=-2pi:2pi:{n}", f"--sigma=-0.2:0.2:{n}",
                       "--phi0", "pi/2", "--quiet", "--out", str(tmp / f"map{w}.npz")]
                wall, cpu, _ = _timed(cmd, env)
                runs[w].append((wall, cpu))
                print(f"round {r + 1} ({'cold' if r == 0 else 'warm'}) width {w}: {wall:6.2f} s wall, "
                      f"{cpu:6.2f} CPU-s", flush=True)
        a, b = np.load(tmp / "map256.npz"), np.load(tmp / "map512.npz")
        numeric = [k for k in a.files if a[k].dtype.kind in "biufc"]
        differ = [k for k in numeric if k not in b.files or a[k].shape != b[k].shape
                  or a[k].tobytes() != b[k].tobytes()]
    warm = slice(1, None) if args.rounds > 1 else slice(0, None)
    for i, what in ((0, "wall"), (1, "CPU")):
        ratio = statistics.median(x[i] / y[i] for x, y in zip(runs["256"][warm], runs["512"][warm], strict=True))
        print(f"{what} 256 / 512 ({'warm' if args.rounds > 1 else 'cold'}, median): {ratio:.3f}")
    print(f"{len(numeric) - len(differ)} of {len(numeric)} numeric arrays equal bit for bit"
          + (f"; differ: {', '.join(differ)}" if differ else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
