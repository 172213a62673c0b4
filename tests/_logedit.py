"""Editing a run log's text in tests: corrupt its data rows the way a bad sensor or a truncated copy would."""

from pathlib import Path

from mpajax.rig.runlog import sidecar_path

SIGNALS = ("theta", "f1", "f2", "p1_meas", "p2_meas")


def with_nan_rows(path: Path, start: int, columns=SIGNALS) -> str:
    """The text of the run log at ``path`` with ``columns`` set to nan in every data row from ``start`` on
    (0: the first row after the column header); comment lines (#) are kept as they are."""
    lines = Path(path).read_text().split("\n")
    cols = next(ln for ln in lines if ln and not ln.startswith("#")).split(",")  # the column header
    rows = [i for i, ln in enumerate(lines) if ln and not ln.startswith("#")][1:]  # data rows after the header
    for i in rows[start:]:
        parts = lines[i].split(",")
        for c in columns:
            parts[cols.index(c)] = "nan"
        lines[i] = ",".join(parts)
    return "\n".join(lines)


def write_with_nan_rows(path: Path, dst: Path, start: int, columns=SIGNALS) -> Path:
    """``with_nan_rows`` written to ``dst``, with the log's metadata file copied beside it (a run log is both)."""
    dst = Path(dst)
    dst.write_text(with_nan_rows(path, start, columns))
    if sidecar_path(path).exists():
        sidecar_path(dst).write_bytes(sidecar_path(path).read_bytes())
    return dst
