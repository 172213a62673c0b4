"""Paper Fig. 6: phi0 = pi/2 over omega in [-2pi, 2pi] rad/s and sigma in [-0.2, 0.2] rad/(s N).

The logic is mpajax.experiments.fig6, shipped with the package so that `mpajax reproduce` runs from an
installed wheel; this script and `python -m mpajax.experiments.fig6` are the same command.
"""

import sys

from mpajax.experiments.fig6 import main

if __name__ == "__main__":
    sys.exit(main())
