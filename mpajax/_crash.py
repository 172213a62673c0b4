"""An unexpected exception in the command line: one line on stderr, the full trace in a file.

The reporter never fails itself: where the trace file cannot be written (a full disk, a file size limit, no
temporary folder) the line says so instead of naming a file, and where stderr is gone nothing is printed.
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
import time
import traceback

__all__ = ["crash_report", "EXIT_INTERNAL"]

EXIT_INTERNAL = 1


def crash_report(exc: BaseException, argv: list[str] | None = None, stream=None) -> str | None:
    """Write ``exc``'s traceback (with the command line, Python and platform) to a temporary file and
    print one line naming it on ``stream`` (stderr); return the file's path (None: it could not be written)."""
    stream = sys.stderr if stream is None else stream
    try:
        what = str(exc).splitlines()[0][:300] if str(exc).strip() else ""
    except Exception:  # noqa: BLE001 - an exception whose str() fails is still reported by its type
        what = ""
    path, where = None, ""
    try:
        path = _write_trace(exc, argv)
        where = f"full trace in {path}"
    except Exception as e:  # noqa: BLE001 - never fail while reporting a failure
        where = f"no trace file: {getattr(e, 'strerror', None) or type(e).__name__}"
    with contextlib.suppress(Exception):
        print(f"mpajax: internal error: {type(exc).__name__}{': ' + what if what else ''} ({where}; please report "
              "it)", file=stream, flush=True)
    return path


def _write_trace(exc: BaseException, argv) -> str:
    fd, path = tempfile.mkstemp(prefix="mpajax-crash-", suffix=".txt")
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(f"mpajax {' '.join(argv or [])}\n{time.strftime('%Y-%m-%dT%H:%M:%S%z')}\n"
                     f"Python {sys.version.split()[0]} on {sys.platform}\n\n")
            fh.write("".join(traceback.format_exception(type(exc), exc, exc.__traceback__)))
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(path)  # a cut-off trace is no report
        raise
    return path
