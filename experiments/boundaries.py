"""Boundaries of the phi = 0 solution on a 1-D slice, located by gradient (issue 4, item 3).

The logic is mpajax.experiments.boundaries, shipped with the package so that `mpajax reproduce` runs from an
installed wheel; this script and `python -m mpajax.experiments.boundaries` are the same command.
"""

import sys

from mpajax.experiments.boundaries import main

if __name__ == "__main__":
    sys.exit(main())
