"""An unexpected exception in the command line: one line on stderr, the full trace in a file."""

from __future__ import annotations

import os
import sys
import tempfile
import time
import traceback

__all__ = ["crash_report", "EXIT_INTERNAL"]

EXIT_INTERNAL = 1


def crash_report(exc: BaseException, argv: list[str] | None = None, stream=None) -> str:
    """Write ``exc``'s traceback (with the command line, Python and platform) to a temporary file and
    print one line naming it on ``stream`` (stderr); return the file's path."""
    stream = sys.stderr if stream is None else stream
    fd, path = tempfile.mkstemp(prefix="mpajax-crash-", suffix=".txt")
    with os.fdopen(fd, "w") as fh:
        fh.write(f"mpajax {' '.join(argv or [])}\n{time.strftime('%Y-%m-%dT%H:%M:%S%z')}\n"
                 f"Python {sys.version.split()[0]} on {sys.platform}\n\n")
        fh.write("".join(traceback.format_exception(type(exc), exc, exc.__traceback__)))
    what = str(exc).splitlines()[0] if str(exc).strip() else ""
    print(f"mpajax: internal error: {type(exc).__name__}{': ' + what if what else ''} (full trace in {path}; "
          "please report it)", file=stream, flush=True)
    return path
