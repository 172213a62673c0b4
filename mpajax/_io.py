"""Output files: checked before any work, written at the end, atomically; strict JSON.

- :func:`check_output` refuses an output path before a command starts its work: a directory, a file name
  without the expected suffix (for a figure: any format matplotlib writes), a folder that does not exist or
  cannot be written to.
- :func:`atomic_path` writes one file through a temporary beside it, renamed onto it only if the write
  succeeded; :class:`Outputs` stages several, so that a command that fails after rendering one of them
  leaves none: nothing that looks like a result.
- :func:`strict_json` / :func:`dumps` write JSON that strict parsers read: NaN and infinities become null
  (``allow_nan=False`` guarantees no bare ``NaN`` token), numpy scalars and arrays plain numbers and lists.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
from pathlib import Path

__all__ = ["atomic_path", "Outputs", "OutputError", "check_output", "check_output_dir", "plot_formats",
           "strict_json", "dumps", "write_json"]


class OutputError(ValueError):
    """An output path that cannot be written (a ValueError: bad input, reported on one line)."""


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = ""):
    """Yield a temporary path beside ``path``; rename it onto ``path`` only if the block succeeds."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix or path.suffix, dir=path.parent)
    os.close(fd)
    try:
        yield tmp
        _publish(tmp, path)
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
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix, dir=path.parent)
        os.close(fd)
        self._staged.append((tmp, path))
        return tmp

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        try:
            if exc_type is None:
                for tmp, path in self._staged:
                    _publish(tmp, path)
        finally:
            for tmp, _ in self._staged:
                if os.path.exists(tmp):
                    os.unlink(tmp)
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
    folder, lacks one of ``suffixes`` (``".npz"``; ``plot``: a format matplotlib writes), lies in a folder that
    does not exist, or where this process cannot write. None is no output."""
    if path is None:
        return
    path = Path(path)
    what = f"{flag} {path}"
    if str(path).endswith(os.sep) or path.is_dir():
        raise OutputError(f"{what}: is a folder, give a file name")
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
    if path.exists() and not os.access(path, os.W_OK):
        raise OutputError(f"{what}: exists and is not writable")
    parent = path.parent
    if not parent.exists():  # a typo in a folder name must not create folders: make it first
        raise OutputError(f"{what}: the folder {parent} does not exist (create it first)")
    _writable_folder(parent, what)


def check_output_dir(path, flag: str) -> None:
    """Refuse an output folder path before any work (an existing file, or a place that cannot be written)."""
    if path is None:
        return
    path = Path(path)
    what = f"{flag} {path}"
    if path.exists() and not path.is_dir():
        raise OutputError(f"{what}: exists and is not a folder")
    _writable_folder(path, what)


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
