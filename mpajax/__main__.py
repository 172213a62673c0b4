"""``python -m mpajax``: the ``mpajax`` command (:mod:`mpajax.cli.main`)."""

import sys

from .cli.main import main

sys.exit(main())
