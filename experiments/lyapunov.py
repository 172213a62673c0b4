"""Largest Lyapunov exponent of the steady state over the (omega, sigma) plane of Fig. 6 / Fig. 10.

The logic is mpajax.experiments.lyapunov, shipped with the package so that `mpajax reproduce` runs from an
installed wheel; this script and `python -m mpajax.experiments.lyapunov` are the same command.
"""

import sys

from mpajax.experiments.lyapunov import main

if __name__ == "__main__":
    sys.exit(main())
