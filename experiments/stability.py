"""Stability map of the phi = 0 (synchronous) solution over the (omega, sigma) plane of Fig. 6 / Fig. 10.

The logic is mpajax.experiments.stability, shipped with the package so that `mpajax reproduce` runs from an
installed wheel; this script and `python -m mpajax.experiments.stability` are the same command.
"""

import sys

from mpajax.experiments.stability import main

if __name__ == "__main__":
    sys.exit(main())
