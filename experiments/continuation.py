"""Continuation in sigma of the anti-phase (region III) periodic orbit at fixed omega, with Floquet multipliers.

The logic is mpajax.experiments.continuation, shipped with the package so that `mpajax reproduce` runs from an
installed wheel; this script and `python -m mpajax.experiments.continuation` are the same command.
"""

import sys

from mpajax.experiments.continuation import main

if __name__ == "__main__":
    sys.exit(main())
