"""``mpajax reproduce [--quick] [--out DIR] [--force] [--method rk4|adaptive] [--gallery DIR]``."""

from __future__ import annotations

import sys
from pathlib import Path

from .common import add_output_flags, check_out_dir

__all__ = ["add_commands"]


def add_commands(sub) -> None:
    p = sub.add_parser("reproduce", help="run every experiment and write DIR/report.md with claims C1-C9")
    p.add_argument("--quick", action="store_true", help="coarse 21 x 21 sweeps (a few minutes on 2 cores); "
                   "default: the paper's grids")
    p.add_argument("--out", type=Path, metavar="DIR", help="output folder; default: results/reproduce, or "
                   "results/reproduce-quick with --quick")
    p.add_argument("--force", action="store_true", help="recompute everything instead of reusing cached arrays; "
                   "default: reuse")
    p.add_argument("--method", choices=("rk4", "adaptive"), default="rk4", help="integrator of the Fig. 6 / "
                   "Fig. 10 maps: rk4, the fixed-step path of mpajax sweep (step 0.025 s), or adaptive, the "
                   "reference Tsit5 solve (rtol 1e-8, several times slower); default: rk4")
    p.add_argument("--gallery", type=Path, metavar="DIR", help="also copy the key figures here (the README's "
                   "docs/figures); default: not copied")
    add_output_flags(p, quiet_help="no progress lines on stderr")
    p.set_defaults(run=_run)


def _run(args) -> int:
    from .._reproduce import reproduce

    check_out_dir(args.out, "--out")
    check_out_dir(args.gallery, "--gallery")
    report = reproduce(args.out, quick=args.quick, force=args.force, gallery=args.gallery, method=args.method,
                       log=(lambda m: None) if args.quiet else (lambda m: print(m, file=sys.stderr)))
    print(report)
    return 0
