"""Loaded at interpreter start by the sweep subprocesses of tests/test_sweep_cli.py (this folder goes on
their PYTHONPATH, and the spawned --jobs workers inherit it): every chunk the sweep writes to its store is
followed by a pause of MPAJAX_TEST_CHUNK_PAUSE s, so a test can kill a run between chunks. The test hook
lives here, not in the package."""

import os
import time

from mpajax import _store

_write = _store._Store.write


def _write_then_pause(self, index, out):
    _write(self, index, out)
    time.sleep(float(os.environ.get("MPAJAX_TEST_CHUNK_PAUSE", "0")))


_store._Store.write = _write_then_pause
