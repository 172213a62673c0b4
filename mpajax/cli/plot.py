"""``mpajax plot FILE [--var NAME] [--phi0 P] [--dpi N] [--title T] --plot F.png``: draw any sweep file (.npz or
.nc; a map per phi0 layer) or simulate file (the Figs. 4/5 layout) in the house style (mpajax/_style.py)."""

from __future__ import annotations

from .common import UsageError, file_path, number, renamed_out

__all__ = ["add_commands"]


def add_commands(sub) -> None:
    p = sub.add_parser("plot", help="draw a sweep (.npz or .nc) or simulate .npz file as a figure in the house style")
    p.add_argument("file", type=file_path, help="a file of `mpajax sweep --out` (.npz or .nc) or `mpajax simulate "
                   "--out`")
    p.add_argument("--var", default=None, help="sweep array to map (default phi_mean, else phi_bar; e.g. amplitude, "
                   "mode, motion); any per-cell array of the file")
    p.add_argument("--phi0", type=number, default=None, help="draw only this phi0 layer, rad (pi expressions "
                   "allowed, e.g. pi/2; default: every layer)")
    p.add_argument("--plot", type=file_path, metavar="FIG", help="output figure, in any format matplotlib "
                   "writes (.png, .pdf, .svg, ...) (required)")
    p.add_argument("--out", type=file_path, metavar="FIG", dest="out_old", help="deprecated spelling of --plot "
                   "(--out is a data file everywhere else), kept for one release; default: none")
    p.add_argument("--dpi", type=number, default=None, help="resolution of a raster figure, dots per inch, "
                   "10 to 1200 (default 120; e.g. 200 for slides, 300 for print)")
    p.add_argument("--title", default=None, help="title over the figure ('' for none; default: the file and "
                   "its grid, or the run's parameters); $...$ is matplotlib mathtext, a literal $ is \\$")
    p.set_defaults(run=_run)


def _run(args) -> int:
    from .._plotcmd import PlotError, plot_file

    flag = renamed_out(args, "plot", "--plot", "FIG", "the figure", "plot")
    if args.plot is None:
        raise UsageError("plot: the following arguments are required: --plot FIG")
    try:
        out = plot_file(args.file, args.plot, var=args.var, phi0=args.phi0, dpi=args.dpi, title=args.title,
                        flag=flag)
    except PlotError as e:
        raise UsageError(str(e)) from None
    print(f"wrote {out}")
    return 0
