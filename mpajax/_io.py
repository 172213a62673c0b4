"""Output files: checked before any work, written at the end, atomically; strict JSON.

- :func:`check_output` refuses an output path before a command starts its work: a directory, a file name
  without the expected suffix (for a figure: any format matplotlib writes), a folder that does not exist or
  cannot be written to.
- :func:`atomic_path` writes one file through a temporary beside it, renamed onto it only if the write
  succeeded; :class:`Outputs` stages several, so that a command that fails after rendering one of them
  leaves none: nothing that looks like a result.
  A write the system refuses (a full disk, a file too large, a name too long) is :func:`write_error`'s
  one-line OutputError, with the temporary removed.
- :func:`strict_json` / :func:`dumps` write JSON that strict parsers read: NaN and infinities become null
  (``allow_nan=False`` guarantees no bare ``NaN`` token), numpy scalars and arrays plain numbers and lists.
- :func:`release_stream` points a stdout or stderr whose reader went away at the null device.
- :func:`read_input` reads an input file only when it is a regular file of bounded size (not a folder, a
  device such as /dev/zero, a pipe or a socket): :class:`InputError` on one line otherwise.

A temporary's name carries its writer's process id and host; a write killed before it could remove its
temporary (SIGKILL, a power loss) leaves one, removed by the next process that writes in that folder once the
writer is gone.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import re
import socket
import stat
import tempfile
import zlib
from pathlib import Path

__all__ = ["atomic_path", "Outputs", "OutputError", "check_output", "check_output_dir", "plot_formats",
           "strict_json", "dumps", "write_json", "write_error", "release_stream", "InputError", "check_input",
           "read_input"]


class OutputError(ValueError):
    """An output path that cannot be written (a ValueError: bad input, reported on one line)."""


class InputError(ValueError):
    """An input file that cannot be read as one (a ValueError: bad input, reported on one line)."""


# This host, in a temporary's name: a process id means something only on the host that wrote it (a chunk
# store may live on a file system several hosts share).
_HOST = f"{zlib.crc32(socket.gethostname().encode()) & 0xFFFF:04x}"


def _temporary(path: Path, suffix: str) -> str:
    """A new empty temporary beside ``path``: ``.NAME.<pid>h<host>-<random><suffix>`` (NAME cut short, so a
    name near the system's limit still has room for the rest). The first temporary this process makes in a
    folder removes the ones there whose writer was a process of this host that no longer runs."""
    _remove_orphans(path.parent)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name[:200]}.{os.getpid()}h{_HOST}-", suffix=suffix, dir=path.parent)
    os.close(fd)
    return tmp


_ORPHAN = re.compile(r"\..+\.(\d+)h" + _HOST + r"-[A-Za-z0-9_]{8}(\.[^.]*)?")
_SWEPT: set[str] = set()  # folders this process has cleaned: once each (a chunk store holds thousands of files)


def _remove_orphans(folder: Path) -> None:
    key = os.path.abspath(folder)
    if key in _SWEPT:
        return
    _SWEPT.add(key)
    try:
        with os.scandir(folder) as entries:
            names = [e.name for e in entries if e.name.startswith(".")]
    except OSError:
        return
    for name in names:
        m = _ORPHAN.fullmatch(name)
        if m is None or _alive(int(m.group(1))):
            continue
        with contextlib.suppress(OSError):
            os.unlink(os.path.join(folder, name))


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, ValueError):  # another user's process, or not a pid at all
        return pid > 0
    return True


def write_error(path, e: OSError) -> OutputError:
    """The one-line OutputError for an output file the system would not write (a full disk, a file too large,
    no permission, a name too long)."""
    return OutputError(f"{path}: cannot write it ({e.strerror or type(e).__name__})")


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = ""):
    """Yield a temporary path beside ``path``; rename it onto ``path`` only if the block succeeds. An OSError
    in the block or the rename is raised as :func:`write_error`'s OutputError; the temporary never stays."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = _temporary(path, suffix or path.suffix)
    except OSError as e:
        raise write_error(path, e) from None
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
    logging.getLogger("mpajax").debug(f"wrote {path}")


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
            tmp = _temporary(path, path.suffix)
        except OSError as e:
            raise write_error(path, e) from None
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
    folder, lacks one of ``suffixes`` (``".npz"``; ``plot``: a format matplotlib writes), lies in a folder that
    does not exist, or where this process cannot write. None is no output."""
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
    try:
        if path.exists() and not path.is_dir():
            raise OutputError(f"{what}: exists and is not a folder")
    except OSError as e:  # a name too long, a loop of links
        raise OutputError(f"{what}: {e.strerror}") from None
    _writable_folder(path, what)


def check_input(path, what: str, error=InputError) -> os.stat_result:
    """The stat of an input file that is a regular file, else ``error`` (one line starting with ``what``):
    no such file, a folder, a device (/dev/zero), a pipe or a socket (reading one would block or never
    end), or a name the system refuses. Checked without opening it."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise error(f"{what}: no such file") from None
    except OSError as e:  # a name too long, not a folder on the way, no permission on the way
        raise error(f"{what}: {e.strerror or type(e).__name__}") from None
    if stat.S_ISDIR(st.st_mode):
        raise error(f"{what}: is a folder, give a file") from None
    if not stat.S_ISREG(st.st_mode):
        raise error(f"{what}: not a regular file (a device, pipe or socket): give a file") from None
    return st


def read_input(path, what: str, limit: int, error=InputError) -> bytes:
    """The bytes of a regular input file of at most ``limit`` bytes (:func:`check_input`), else ``error``."""
    check_input(path, what, error)
    try:
        with open(path, "rb") as fh:
            raw = fh.read(limit + 1)
    except OSError as e:
        raise error(f"{what}: cannot be read ({e.strerror or type(e).__name__})") from None
    if len(raw) > limit:
        raise error(f"{what}: larger than {_size(limit)}, too large for this kind of file") from None
    return raw


def _size(n: int) -> str:
    return f"{n >> 20} MiB" if n >= 1 << 20 and not n % (1 << 20) else f"{n} bytes"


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
