"""The ``mpajax`` command (``python -m mpajax.cli`` runs the same); see :mod:`mpajax.cli.main`."""

from .main import main as main

__all__ = ["main"]
