"""``mpajax reproduce [--quick] [--out-dir DIR] [--force] [--method rk4|adaptive] [--gallery DIR]``."""

from __future__ import annotations

from pathlib import Path

from .common import LogStream, add_output_flags, check_out_dir, renamed_out

__all__ = ["add_commands"]


def add_commands(sub) -> None:
    p = sub.add_parser("reproduce", help="run every experiment and write DIR/report.md with claims C1-C9")
    p.add_argument("--quick", action="store_true", help="coarse 21 x 21 maps and shorter runs instead of the "
                   "paper's grids: many times faster (its progress lines give the time left); default: the "
                   "paper's grids")
    p.add_argument("--out-dir", type=Path, metavar="DIR", help="output folder; default: results/reproduce (with "
                   "--quick results/reproduce-quick) in the checkout that holds the current folder, else in the "
                   "current folder (MPAJAX_OUT overrides), the folder the notebooks and mpajax.results read")
    p.add_argument("--out", type=Path, metavar="DIR", dest="out_old", help="deprecated spelling of --out-dir "
                   "(--out is a data file everywhere else), kept for one release; default: none")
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

    flag = renamed_out(args, "out_dir", "--out-dir", "DIR", "the folder", "reproduce")
    check_out_dir(args.out_dir, flag)
    check_out_dir(args.gallery, "--gallery")
    progress = LogStream()
    report = reproduce(args.out_dir, quick=args.quick, force=args.force, gallery=args.gallery, method=args.method,
                       log=(lambda m: None) if args.quiet else progress.write)
    print(report)
    return 0
