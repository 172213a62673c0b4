"""The bridge's run log: CSV that is usable after a crash.

Line 1: the column names; line 2: ``# mpajax-rig-log 1 {json}`` (params, config, preset, port, firmware hello,
start time). In that order ``np.genfromtxt(path, names=True, comments="#", delimiter=",")`` and
``pandas.read_csv(path, comment="#")`` read the columns by name (with the comment first, genfromtxt takes it for
the header); logs written with the metadata line first still load. Then one row per sensor sample, each
written and flushed before the next sample is handled, so a killed bridge leaves every sample up to the kill.
``# event {json}`` lines mark faults and stops; ``# end {json}`` (counters, reason) closes a run that ended normally.
"""

from __future__ import annotations

import json
import os
import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["COLUMNS", "RunLog", "LoadedLog", "load_log", "MAGIC"]

MAGIC = "# mpajax-rig-log 1 "
# Units: s, rad, N, Pa; raw counts as sent by the firmware; counters cumulative since the run began.
# t is rig time from the firmware clock, wall the bridge's clock when the sample was handled.
COLUMNS = ("seq", "t", "dt", "t_us", "wall", "theta", "f1", "f2", "p1_ctrl", "p2_ctrl", "p1_cmd", "p2_cmd",
           "p1_meas", "p2_meas", "phi1", "phi2", "lc1", "lc2", "pot", "mon1", "mon2", "code1", "code2",
           "fw_sp1", "fw_sp2", "fw_flags", "missed", "bad", "fault")


class RunLog:
    """Append-only writer: ``row(**values)`` writes one line and flushes it."""

    def __init__(self, path: str | Path, meta: dict):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = open(self.path, "w", buffering=1)  # open for the whole run
        self._write(",".join(COLUMNS) + "\n" + MAGIC + json.dumps(meta) + "\n")
        # Onto the disk about once a second (power loss), from a thread: an fsync can block for long
        # enough on a busy disk to hold up the control loop.
        self._closed = threading.Event()
        threading.Thread(target=self._sync_loop, daemon=True).start()

    def _sync_loop(self) -> None:
        fd = self._fh.fileno()
        while not self._closed.wait(1.0):
            try:
                os.fsync(fd)
            except OSError:
                return

    def _write(self, text: str) -> None:
        self._fh.write(text)
        self._fh.flush()  # into the OS: survives the process being killed

    def row(self, **values) -> None:
        self._write(",".join(_fmt(values[c]) for c in COLUMNS) + "\n")

    def event(self, kind: str, **info) -> None:
        self._write("# event " + json.dumps({"kind": kind, **info}) + "\n")

    def close(self, summary: dict) -> None:
        if self._fh.closed:
            return
        self._write("# end " + json.dumps(summary) + "\n")
        self._closed.set()
        os.fsync(self._fh.fileno())
        self._fh.close()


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

    def __len__(self) -> int:
        return int(self.data["seq"].size)

    @property
    def complete(self) -> bool:
        return self.end is not None


def load_log(path: str | Path) -> LoadedLog:
    """Read a run log, including one cut off by a crash (a partial last line is ignored).

    Raises ValueError (one line) if the file is not a run log.
    """
    path = Path(path)
    lines = path.read_text().split("\n")
    # the header then the metadata line; logs before 2026-12-16 have them the other way round
    if len(lines) >= 2 and lines[0].startswith(MAGIC):
        meta_line, header = lines[0], lines[1]
    elif len(lines) >= 2 and lines[1].startswith(MAGIC):
        header, meta_line = lines[0], lines[1]
    else:
        raise ValueError(f"{path}: not an mpajax rig log (the column header and a line starting with "
                         f"{MAGIC.strip()!r} must open it)")
    try:
        meta = json.loads(meta_line[len(MAGIC):])
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: metadata line is not valid JSON ({e})") from None
    if tuple(header.split(",")) != COLUMNS:
        raise ValueError(f"{path}: the column header must be {','.join(COLUMNS)}")
    body = lines[2:]
    if body and body[-1] != "":  # no newline at the end: the writer died mid-line
        body = body[:-1]
    rows, events, end = [], [], None
    for line in body:
        if not line:
            continue
        if line.startswith("# event "):
            events.append(json.loads(line[8:]))
        elif line.startswith("# end "):
            end = json.loads(line[6:])
        elif not line.startswith("#"):
            parts = line.split(",")
            if len(parts) == len(COLUMNS):
                rows.append([float(x) for x in parts])
    arr = np.array(rows, dtype=float).reshape(-1, len(COLUMNS))
    data = {c: arr[:, i] for i, c in enumerate(COLUMNS)}
    for c in ("seq", "t_us", "lc1", "lc2", "pot", "mon1", "mon2", "code1", "code2", "fw_sp1", "fw_sp2",
              "fw_flags", "missed", "bad", "fault"):
        data[c] = data[c].astype(np.int64)
    return LoadedLog(meta, data, events, end)
