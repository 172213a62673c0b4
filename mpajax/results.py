"""The arrays behind every figure of `mpajax reproduce`, computed once and cached by their parameters.

For notebooks and scripts: each function returns the cached arrays (running the experiment first if they are
missing) under ``out`` (default: ``MPAJAX_OUT``, else ``results/reproduce``; ``MPAJAX_QUICK=1`` selects the
coarse 21 x 21 grids and ``results/reproduce-quick``).

    import mpajax.results as R
    d = R.timeseries("fig5")              # t, y, p1, p2, f1, f2, params of the Fig. 4/5 run
    f6 = R.sweep_result("fig6")           # the Fig. 6 sweep (mpajax.load_sweep's arrays)
"""

from ._claims import CLAIMS as CLAIMS
from ._claims import sweep_claims as sweep_claims
from ._reproduce import boundaries_result as boundaries_result
from ._reproduce import continuation_result as continuation_result
from ._reproduce import default_out as default_out
from ._reproduce import lyapunov_map as lyapunov_map
from ._reproduce import quick_mode as quick_mode
from ._reproduce import rig_claim as rig_claim
from ._reproduce import rig_log as rig_log
from ._reproduce import single_run_claims as single_run_claims
from ._reproduce import stability_map as stability_map
from ._reproduce import sweep_result as sweep_result
from ._reproduce import timeseries as timeseries

__all__ = ["CLAIMS", "boundaries_result", "continuation_result", "default_out", "lyapunov_map", "quick_mode",
           "rig_claim", "rig_log", "single_run_claims", "stability_map", "sweep_claims", "sweep_result", "timeseries"]
