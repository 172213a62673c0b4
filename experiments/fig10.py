"""Paper Fig. 10: the Fig. 6 grid with phi0 = 0 and phi0 = pi.

The logic is mpajax.experiments.fig10, shipped with the package so that `mpajax reproduce` runs from an
installed wheel; this script and `python -m mpajax.experiments.fig10` are the same command.
"""

import sys

from mpajax.experiments.fig10 import main

if __name__ == "__main__":
    sys.exit(main())
