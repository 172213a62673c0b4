"""Editing a run log's text in tests: corrupt its data rows the way a bad sensor or a truncated copy would."""

from pathlib import Path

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
