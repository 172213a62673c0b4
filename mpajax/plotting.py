"""Figures in the house style (``mpajax.plotting.style``: labels with units, one colour per mode / motion /
stability kind, the paper's time windows), for notebooks and scripts.

Every function draws on a matplotlib ``Figure`` it makes itself (returned) or on an Axes you pass, never
through pyplot: it neither selects nor needs a backend, so a notebook's inline backend shows what it returns.

    from mpajax import plotting
    plotting.plot_file("fig6.npz", "phi.png", var="phi_mean")   # what `mpajax plot` does
    fig = plotting.plot_sweep(mpajax.load_sweep("fig6.npz"), var="amplitude")  # a Figure, no file
    plotting.draw_map(ax, mpajax.load_sweep("fig6.npz"), "mode")  # one panel on your own axes
"""

from . import _style as style
from ._plot import plot_timeseries as plot_timeseries
from ._plot import timeseries_windows as timeseries_windows
from ._plotcmd import PlotError as PlotError
from ._plotcmd import draw_map as draw_map
from ._plotcmd import plot_file as plot_file
from ._plotcmd import plot_sweep as plot_sweep

__all__ = ["style", "plot_timeseries", "timeseries_windows", "PlotError", "draw_map", "plot_file", "plot_sweep"]
