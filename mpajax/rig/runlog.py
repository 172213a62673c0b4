"""The bridge's run log: a CSV of numbers that generic readers take as it is, and a JSON Lines sidecar.

``run.csv`` holds line 1, the column names, then one row per sensor sample and nothing else, so
``pandas.read_csv("run.csv")`` and ``numpy.genfromtxt("run.csv", delimiter=",", names=True)`` give numeric
columns with their default options. ``run.csv.meta.jsonl`` beside it (:func:`sidecar_path`) holds one JSON
object per line: first the format and the metadata (params, config, preset, port, firmware hello, start time),
then each event (a fault, the stop) and, for a run that ended normally, its end (counters, reason). Every line
of either file goes to the OS in one ``write`` as it happens (nothing waits in a buffer of this process), so a
killed bridge leaves every row and event up to the kill; both are fsync'ed about once a second.

Format 1 (older logs) kept everything in the CSV: a ``# mpajax-rig-log 1 {json}`` metadata line (first or
second) and ``# event`` / ``# end`` lines among the rows. :func:`load_log` reads both formats, and refuses
rows that the bridge cannot have written (duplicated, out of sequence, non-integer counts).
"""

from __future__ import annotations

import json
import os
import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["COLUMNS", "INTEGER_MAX", "RunLog", "LoadedLog", "LogError", "load_log", "check_rows", "sidecar_path",
           "replace_log", "copy_log", "MAGIC", "FORMAT", "VERSION", "SIDECAR_SUFFIX"]

MAGIC = "# mpajax-rig-log 1 "  # format 1's metadata line
FORMAT, VERSION = "mpajax-rig-log", 2
SIDECAR_SUFFIX = ".meta.jsonl"
# Units: s, rad, N, Pa; raw counts as sent by the firmware; counters cumulative since the run began.
# t is rig time from the firmware clock, wall the bridge's clock when the sample was handled.
COLUMNS = ("seq", "t", "dt", "t_us", "wall", "theta", "f1", "f2", "p1_ctrl", "p2_ctrl", "p1_cmd", "p2_cmd",
           "p1_meas", "p2_meas", "phi1", "phi2", "lc1", "lc2", "pot", "mon1", "mon2", "code1", "code2",
           "fw_sp1", "fw_sp2", "fw_flags", "missed", "bad", "fault")
UNITS = {"t": "s", "dt": "s", "t_us": "us", "wall": "s", "theta": "rad", "f1": "N", "f2": "N", "p1_ctrl": "Pa",
         "p2_ctrl": "Pa", "p1_cmd": "Pa", "p2_cmd": "Pa", "p1_meas": "Pa", "p2_meas": "Pa", "phi1": "rad",
         "phi2": "rad"}
# The integer columns and their largest value (u16 counts and codes, u8 flags, the u32 clock, counters).
INTEGER_MAX = {"seq": 0xFFFF, "t_us": 2**32 - 1, "lc1": 0xFFFF, "lc2": 0xFFFF, "pot": 0xFFFF, "mon1": 0xFFFF,
               "mon2": 0xFFFF, "code1": 0xFFFF, "code2": 0xFFFF, "fw_sp1": 0xFFFF, "fw_sp2": 0xFFFF,
               "fw_flags": 0xFF, "missed": 2**53, "bad": 2**53, "fault": 1}


class LogError(OSError):
    """A run log that cannot be written (full disk, file too large, I/O error): ``str`` is one line,
    ``log error: FILE: reason``; ``errno``, ``strerror`` (the reason) and ``filename`` as in OSError."""

    def __str__(self) -> str:
        return f"log error: {self.filename}: {self.strerror}"


def sidecar_path(path: str | Path) -> Path:
    """The metadata and events file of the run log at ``path``: its name with ``.meta.jsonl`` appended."""
    path = Path(path)
    return path.with_name(path.name + SIDECAR_SUFFIX)


def replace_log(src: str | Path, dst: str | Path) -> None:
    """``os.replace`` a run log and its sidecar (if it has one) onto ``dst``: the sidecar first, so a reader
    never finds the new rows beside the old metadata."""
    if sidecar_path(src).exists():
        os.replace(sidecar_path(src), sidecar_path(dst))
    os.replace(src, dst)


def copy_log(src: str | Path, dst: str | Path) -> None:
    """Copy a run log and its sidecar (if it has one) to ``dst``."""
    import shutil

    if sidecar_path(src).exists():
        shutil.copyfile(sidecar_path(src), sidecar_path(dst))
    shutil.copyfile(src, dst)


class RunLog:
    """Append-only writer of a run log and its sidecar: ``row(**values)``, ``event(kind, **info)``,
    ``close(summary)``. A write that fails raises :class:`LogError` and ends writing to that file (no row or
    line after a partial one); ``close`` never raises and returns the first error, or None."""

    def __init__(self, path: str | Path, meta: dict):
        from .._io import dumps

        self.path = Path(path)
        self.sidecar = sidecar_path(self.path)
        self.rows = 0
        self.error: LogError | None = None
        self._fds: dict[Path, int] = {}
        self._failed: dict[Path, LogError] = {}
        self._lock = threading.Lock()
        self._closed = threading.Event()
        made = []
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            for p in (self.path, self.sidecar):
                existed = os.path.lexists(p)
                self._fds[p] = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o666)
                if not existed:
                    made.append(p)
            self._put(self.path, ",".join(COLUMNS) + "\n")
            self._put(self.sidecar, dumps({"format": FORMAT, "version": VERSION, "log": self.path.name,
                                           "columns": list(COLUMNS), "units": UNITS, "meta": meta}) + "\n")
        except OSError as e:  # nothing half-made is left behind: the run has not started
            for fd in self._fds.values():
                os.close(fd)
            for p in made:
                p.unlink(missing_ok=True)
            if isinstance(e, LogError):
                raise
            raise LogError(e.errno, e.strerror, str(e.filename or self.path)) from None
        # Onto the disk about once a second (power loss), from a thread: an fsync can block for long
        # enough on a busy disk to hold up the control loop.
        threading.Thread(target=self._sync_loop, daemon=True).start()

    def _sync_loop(self) -> None:
        while not self._closed.wait(1.0):
            with self._lock:
                for fd in self._fds.values():
                    try:
                        os.fsync(fd)
                    except OSError:
                        pass

    def _put(self, p: Path, text: str) -> None:
        """One line to the OS, in one write where it fits (a killed process leaves whole lines)."""
        if p in self._failed:
            raise self._failed[p]
        data = text.encode()
        try:
            while data:
                data = data[os.write(self._fds[p], data):]
        except OSError as e:
            err = self._failed[p] = LogError(e.errno, e.strerror, str(p))
            self.error = self.error or err
            raise err from None

    def row(self, **values) -> None:
        self._put(self.path, ",".join(_fmt(values[c]) for c in COLUMNS) + "\n")
        self.rows += 1

    def event(self, kind: str, **info) -> None:
        from .._io import dumps

        self._put(self.sidecar, dumps({"event": {"kind": kind, **info}, "rows": self.rows}) + "\n")

    def close(self, summary: dict) -> LogError | None:
        from .._io import dumps

        if self._closed.is_set():
            return self.error
        try:
            self._put(self.sidecar, dumps({"end": summary, "rows": self.rows}) + "\n")
        except LogError:
            pass
        self._closed.set()
        with self._lock:
            for p, fd in self._fds.items():
                try:
                    os.fsync(fd)
                except OSError as e:
                    if e.errno not in (22, 95):  # EINVAL, EOPNOTSUPP: a device or pipe, nothing to sync
                        self.error = self.error or LogError(e.errno, e.strerror, str(p))
                os.close(fd)
            self._fds.clear()
        return self.error


def _fmt(v) -> str:
    if isinstance(v, bool):
        return str(int(v))
    if isinstance(v, int | np.integer):
        return str(int(v))
    return repr(float(v))  # shortest text that reads back to the same float


@dataclass
class LoadedLog:
    meta: dict
    data: dict[str, np.ndarray]
    events: list[dict] = field(default_factory=list)
    end: dict | None = None  # None: the run did not end normally (crash, kill)
    version: int = VERSION

    def __len__(self) -> int:
        return int(self.data["seq"].size)

    @property
    def complete(self) -> bool:
        return self.end is not None


def load_log(path: str | Path) -> LoadedLog:
    """Read a run log (either format), including one cut off by a crash (a partial last line is ignored).

    Raises ValueError (one line) if the file is not a run log, its sidecar is missing or broken, or its rows
    are not the bridge's (see :func:`check_rows`).
    """
    path = Path(path)
    lines = path.read_text().split("\n")
    header = ",".join(COLUMNS)
    if lines[0].startswith(MAGIC) or (len(lines) >= 2 and lines[1].startswith(MAGIC)):
        return _load_v1(path, lines)
    if lines[0] != header:
        if lines[0].startswith("seq,"):
            raise ValueError(f"{path}: the column header must be {header}")
        raise ValueError(f"{path}: not an mpajax rig log (its first line must be the column header {header})")
    side = sidecar_path(path)
    if not side.is_file():
        raise ValueError(f"{path}: not a complete mpajax rig log: its metadata file {side.name} is missing (the "
                         "bridge writes it beside the log: keep or copy both)")
    meta, events, end = _read_sidecar(side)
    rows, where = _rows(path, lines, 1)
    return LoadedLog(meta, _columns(path, rows, where), events, end, VERSION)


def _read_sidecar(side: Path) -> tuple[dict, list[dict], dict | None]:
    text = side.read_text()
    lines = text.split("\n")
    if lines and lines[-1] != "":
        lines = lines[:-1]  # no newline at the end: the writer died mid-line
    objs = []
    for i, line in enumerate(lines, 1):
        if not line:
            continue
        try:
            obj = json.loads(line)
        except json.JSONDecodeError as e:
            raise ValueError(f"{side}: line {i} is not valid JSON ({e})") from None
        if not isinstance(obj, dict):
            raise ValueError(f"{side}: line {i} is not a JSON object")
        objs.append(obj)
    if not objs or objs[0].get("format") != FORMAT or not isinstance(objs[0].get("meta"), dict):
        raise ValueError(f"{side}: not an mpajax rig log's metadata (its first line must be "
                         f'{{"format": "{FORMAT}", "version": {VERSION}, ..., "meta": {{...}}}})')
    if objs[0].get("version") != VERSION:
        raise ValueError(f"{side}: format version {objs[0].get('version')!r}; this mpajax reads {VERSION} (and 1)")
    events = [o["event"] for o in objs[1:] if isinstance(o.get("event"), dict)]
    ends = [o["end"] for o in objs[1:] if isinstance(o.get("end"), dict)]
    return objs[0]["meta"], events, (ends[-1] if ends else None)


def _load_v1(path: Path, lines: list[str]) -> LoadedLog:
    header, meta_line = (lines[1], lines[0]) if lines[0].startswith(MAGIC) else (lines[0], lines[1])
    try:
        meta = json.loads(meta_line[len(MAGIC):])
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: metadata line is not valid JSON ({e})") from None
    if tuple(header.split(",")) != COLUMNS:
        raise ValueError(f"{path}: the column header must be {','.join(COLUMNS)}")
    events, end = [], None
    body = list(lines)
    for i, line in enumerate(lines[2:], 2):
        if line.startswith("#"):
            body[i] = ""
            try:
                if line.startswith("# event "):
                    events.append(json.loads(line[8:]))
                elif line.startswith("# end "):
                    end = json.loads(line[6:])
            except json.JSONDecodeError as e:
                if i < len(lines) - 1:  # a cut-off last line is a crash; anything else is damage
                    raise ValueError(f"{path}: line {i + 1} is not valid JSON ({e})") from None
    rows, where = _rows(path, body, 2)
    return LoadedLog(meta, _columns(path, rows, where), events, end, 1)


def _rows(path: Path, lines: list[str], start: int) -> tuple[np.ndarray, np.ndarray]:
    """The data rows of ``lines[start:]`` as floats, and the line number of each; a cut-off last line is left
    out, any other line that is not a row of len(COLUMNS) numbers is an error."""
    body = lines[start:]
    if body and body[-1] != "":  # no newline at the end: the writer died mid-line
        body = body[:-1]
    idx = [i for i, ln in enumerate(body) if ln]
    parts = [body[i].split(",") for i in idx]
    try:
        arr = np.array(parts, dtype=float).reshape(-1, len(COLUMNS))
    except ValueError:
        for i, p in zip(idx, parts, strict=True):
            if len(p) != len(COLUMNS):
                raise ValueError(f"{path}: line {start + i + 1} has {len(p)} fields, not the {len(COLUMNS)} "
                                 "columns") from None
            try:
                [float(x) for x in p]
            except ValueError:
                raise ValueError(f"{path}: line {start + i + 1} holds a field that is not a number") from None
        raise
    return arr, np.asarray(idx, dtype=np.int64) + start + 1


def _columns(path: Path, arr: np.ndarray, lineno: np.ndarray) -> dict[str, np.ndarray]:
    data = {c: arr[:, i] for i, c in enumerate(COLUMNS)}
    check_rows(data, str(path), lineno)
    for c in INTEGER_MAX:
        data[c] = data[c].astype(np.int64)
    return data


def check_rows(data: dict, where: str = "the log", lineno=None) -> None:
    """Refuse rows the bridge cannot have written (ValueError, one line naming the first bad row):

    - an integer column (``INTEGER_MAX``) that is not a whole number in [0, its maximum], or a ``t`` that is
      not finite;
    - between two rows without a fault: a repeated seq (a duplicated row), a seq that goes back, a ``missed``
      that does not grow by the frames the seq skipped (rows missing or edited), or a ``t`` that does not grow.

    The faulting row (``fault`` = 1) is exempt from the sequence rules: the bridge logs it as it came (a seq
    jump, a frozen clock). Rows are refused, not cleaned: a log with such rows was edited, concatenated or
    damaged, and which of its rows are the real ones cannot be known from the file.
    """
    n = np.asarray(data["seq"]).size
    line = (lambda k: f"row {k + 1}") if lineno is None else (lambda k: f"row {k + 1} (line {lineno[k]})")
    for c, hi in INTEGER_MAX.items():
        x = np.asarray(data[c], float)
        with np.errstate(invalid="ignore"):
            bad = ~(np.isfinite(x) & (x == np.round(x)) & (x >= 0) & (x <= hi))
        if bad.any():
            k = int(np.argmax(bad))
            raise ValueError(f"{where}: {line(k)}: {c} = {float(x[k])!r} is not a whole number in [0, {hi}]: not a row "
                             "the bridge wrote")
    t = np.asarray(data["t"], float)
    if not np.all(np.isfinite(t)):
        k = int(np.argmax(~np.isfinite(t)))
        raise ValueError(f"{where}: {line(k)}: t = {float(t[k])!r}: the rig time must be a finite number")
    if n < 2:
        return
    seq, missed = np.asarray(data["seq"], np.int64), np.asarray(data["missed"], np.int64)
    fault = np.asarray(data["fault"], np.int64)
    pair = (fault[:-1] == 0) & (fault[1:] == 0)
    d = (seq[1:] - seq[:-1]) % 65536
    dm = missed[1:] - missed[:-1]
    checks = (
        (d == 0, lambda k: f"seq {seq[k + 1]} repeats the row before's: a duplicated row (the bridge drops a "
                           "repeated frame; it never logs one twice)"),
        (d >= 32768, lambda k: f"seq goes back from {seq[k]} to {seq[k + 1]} (the bridge drops an older frame)"),
        (dm != d - 1, lambda k: f"seq steps from {seq[k]} to {seq[k + 1]} ({d[k] - 1} frames lost) but missed "
                                f"grows by {dm[k]}: rows missing, reordered or edited"),
        (~(t[1:] > t[:-1]), lambda k: f"t does not increase ({float(t[k])!r} -> {float(t[k + 1])!r} s)"),
    )
    first = [(int(np.argmax(pair & bad)), why) for bad, why in checks if (pair & bad).any()]
    if first:
        k, why = min(first, key=lambda kw: kw[0])  # the earliest bad row, whatever is wrong with it
        raise ValueError(f"{where}: {line(k + 1)}: {why(k)}; refused: a log with rows the bridge cannot have "
                         "written (edited, concatenated or damaged) is not read")
