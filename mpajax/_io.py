"""Output files: checked before any work, written at the end, atomically; strict JSON.

- :func:`check_output` refuses an output path before a command starts its work: a directory, a file name
  without the expected suffix (for a figure: any format matplotlib writes), a folder that cannot be made or
  written to.
- :func:`atomic_path` writes one file through a temporary beside it, renamed onto it only if the write
  succeeded; :class:`Outputs` stages several, so that a command that fails after rendering one of them
  leaves none: nothing that looks like a result.
  A write the system refuses (a full disk, a file too large, a name too long) is :func:`write_error`'s
  one-line OutputError, with the temporary removed.
- :func:`strict_json` / :func:`dumps` write JSON that strict parsers read: NaN and infinities become null
  (``allow_nan=False`` guarantees no bare ``NaN`` token), numpy scalars and arrays plain numbers and lists.
- :func:`release_stream` points a stdout or stderr whose reader went away at the null device.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
from pathlib import Path

__all__ = ["atomic_path", "Outputs", "OutputError", "check_output", "check_output_dir", "plot_formats",
           "strict_json", "dumps", "write_json", "write_error", "release_stream"]


class OutputError(ValueError):
    """An output path that cannot be written (a ValueError: bad input, reported on one line)."""


def write_error(path, e: OSError) -> OutputError:
    """The one-line OutputError for an output file the system would not write (a full disk, a file too large,
    no permission, a name too long)."""
    return OutputError(f"{path}: cannot write it ({e.strerror or type(e).__name__})")


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = ""):
    """Yield a temporary path beside ``path``; rename it onto ``path`` only if the block succeeds. An OSError
    in the block or the rename is raised as :func:`write_error`'s OutputError; the temporary never stays."""
    path = Path(path)
    try:  # (the temporary's name is cut short so that a name near the system's limit still has room for it)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name[:200]}.", suffix=suffix or path.suffix, dir=path.parent)
    except OSError as e:
        raise write_error(path, e) from None
    os.close(fd)
    try:
        yield tmp
        _publish(tmp, path)
    except OSError as e:
        raise write_error(path, e) from None
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _publish(tmp, path):
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; a result file gets the usual mode
    os.replace(tmp, path)


class Outputs:
    """Stage several output files; all appear at the end of a successful ``with`` block, none otherwise.

    ``stage(path)`` returns a temporary path beside ``path`` to write to (None passes through).
    """

    def __init__(self):
        self._staged: list[tuple[str, Path]] = []

    def stage(self, path) -> str | None:
        if path is None:
            return None
        path = Path(path)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=f".{path.name[:200]}.", suffix=path.suffix, dir=path.parent)
        except OSError as e:
            raise write_error(path, e) from None
        os.close(fd)
        self._staged.append((tmp, path))
        return tmp

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        try:
            if exc_type is None:
                for tmp, path in self._staged:
                    try:
                        _publish(tmp, path)
                    except OSError as e:
                        raise write_error(path, e) from None
        finally:
            for tmp, _ in self._staged:
                if os.path.exists(tmp):
                    os.unlink(tmp)
        if isinstance(exc, OSError) and self._staged:  # a write into a staged file failed: named by the file
            # it was for (the one its error names, else the last one staged: each is staged as it is written)
            path = next((p for t, p in self._staged if exc.filename in (t, str(p))), self._staged[-1][1])
            raise write_error(path, exc) from None
        return False


def plot_formats() -> tuple[str, ...]:
    """File suffixes (no dot) that matplotlib writes here. pgf is left out: it needs a LaTeX install."""
    from matplotlib.backend_bases import FigureCanvasBase

    return tuple(sorted(k for k in FigureCanvasBase.get_supported_filetypes() if k != "pgf"))


def _writable_folder(folder: Path, what: str):
    """The nearest existing ancestor of ``folder`` must be a folder this process may write to."""
    probe = folder
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if not probe.is_dir():
        raise OutputError(f"{what}: {probe} is not a folder")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise OutputError(f"{what}: cannot write in {probe} (permission denied)")
    try:  # the test that also holds for root and for special file systems (/proc): make a file there
        fd, tmp = tempfile.mkstemp(prefix=".mpajax-probe-", dir=probe)
    except OSError as e:
        raise OutputError(f"{what}: cannot write in {probe} ({e.strerror})") from None
    os.close(fd)
    os.unlink(tmp)


def check_output(path, flag: str, suffixes: tuple[str, ...] | str | None = None, *, plot: bool = False) -> None:
    """Refuse an output file path before any work: OutputError (one line naming ``flag``) when ``path`` is a
    folder, lacks one of ``suffixes`` (``".npz"``; ``plot``: a format matplotlib writes), or lies where this
    process cannot write. None is no output."""
    if path is None:
        return
    path = Path(path)
    what = f"{flag} {path}"
    try:
        if str(path).endswith(os.sep) or path.is_dir():
            raise OutputError(f"{what}: is a folder, give a file name")
        exists = path.exists()
    except OSError as e:  # a name too long, a loop of links
        raise OutputError(f"{what}: {e.strerror}") from None
    suffix = path.suffix.lower().lstrip(".")
    if plot:
        fmts = plot_formats()
        if suffix not in fmts:
            raise OutputError(f"{what}: the figure format must be one matplotlib writes: {', '.join(fmts)} "
                              f"(from the file name's suffix)")
    elif suffixes:
        allowed = (suffixes,) if isinstance(suffixes, str) else tuple(suffixes)
        if "." + suffix not in allowed:
            raise OutputError(f"{what}: the file name must end in {' or '.join(allowed)}")
    if exists and not os.access(path, os.W_OK):
        raise OutputError(f"{what}: exists and is not writable")
    _writable_folder(path.parent, what)


def check_output_dir(path, flag: str) -> None:
    """Refuse an output folder path before any work (an existing file, or a place that cannot be written)."""
    if path is None:
        return
    path = Path(path)
    what = f"{flag} {path}"
    if path.exists() and not path.is_dir():
        raise OutputError(f"{what}: exists and is not a folder")
    _writable_folder(path, what)


def release_stream(stream) -> None:
    """Point ``stream``'s file descriptor at the null device after a write to it failed (its reader is gone):
    what is still buffered, and the interpreter's flush at exit, then go nowhere instead of failing again
    (the Python docs' recipe for a closed stdout). A stream without a descriptor is left as it is."""
    try:
        fd = stream.fileno()
    except (AttributeError, OSError, ValueError):
        return
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, fd)
    finally:
        os.close(null)


def strict_json(obj):
    """``obj`` with NaN / inf floats as None, numpy scalars and arrays as Python numbers and lists, tuples as
    lists: what ``json.dumps(..., allow_nan=False)`` accepts."""
    if isinstance(obj, dict):
        return {str(k): strict_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [strict_json(v) for v in obj]
    if isinstance(obj, bool) or obj is None or isinstance(obj, str):
        return obj
    if isinstance(obj, int):
        return obj
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    import numpy as np

    if isinstance(obj, np.ndarray):
        return strict_json(obj.tolist())
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return strict_json(float(obj))
    if isinstance(obj, complex | np.complexfloating):
        return [strict_json(float(obj.real)), strict_json(float(obj.imag))]
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    raise TypeError(f"not JSON-ready: {type(obj).__name__}")


def dumps(obj, **kw) -> str:
    """Strict JSON text of ``obj`` (see :func:`strict_json`)."""
    return json.dumps(strict_json(obj), allow_nan=False, **kw)


def write_json(path, obj, indent: int | None = 1) -> None:
    """Strict JSON to ``path``, atomically."""
    with atomic_path(path) as tmp:
        Path(tmp).write_text(dumps(obj, indent=indent) + "\n")
