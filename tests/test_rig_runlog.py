"""The run log reads by column name in generic CSV readers, and old logs (metadata line first) still load."""

import json

import numpy as np
import pytest

from mpajax.rig.runlog import COLUMNS, MAGIC, RunLog, load_log


def _write(path, n=4):
    log = RunLog(path, {"preset": "exp16", "params": {"omega": 2.5}})
    for i in range(n):
        # integral values: load_log casts the count columns to int
        log.row(**{c: 100 * i + k for k, c in enumerate(COLUMNS)})
    log.event("stop", why="test")
    log.close({"rows": n})
    return path


def test_genfromtxt_reads_the_columns_by_name(tmp_path):
    path = _write(tmp_path / "run.csv")
    arr = np.genfromtxt(path, names=True, comments="#", delimiter=",")
    assert arr.dtype.names == COLUMNS  # the metadata line is not taken for the header
    got = load_log(path)
    assert got.meta["preset"] == "exp16" and got.end == {"rows": 4} and len(got) == 4
    for c in COLUMNS:
        np.testing.assert_array_equal(arr[c], got.data[c].astype(float))


def test_pandas_reads_the_columns_by_name(tmp_path):
    pd = pytest.importorskip("pandas", reason="pandas not installed (pip install 'mpajax[data]')")
    path = _write(tmp_path / "run.csv")
    df = pd.read_csv(path, comment="#")
    assert tuple(df.columns) == COLUMNS and len(df) == 4
    np.testing.assert_array_equal(df["theta"].to_numpy(), load_log(path).data["theta"])


def test_log_with_the_metadata_line_first_still_loads(tmp_path):
    new = _write(tmp_path / "new.csv")
    lines = new.read_text().split("\n")
    old = tmp_path / "old.csv"
    old.write_text("\n".join([lines[1], lines[0], *lines[2:]]))
    a, b = load_log(new), load_log(old)
    assert a.meta == b.meta and a.events == b.events and a.end == b.end
    for c in COLUMNS:
        np.testing.assert_array_equal(a.data[c], b.data[c])
    bad = tmp_path / "bad.csv"
    bad.write_text(",".join(COLUMNS) + "\n1,2\n")
    with pytest.raises(ValueError, match="not an mpajax rig log"):
        load_log(bad)
    bad.write_text("a,b\n" + MAGIC + json.dumps({}) + "\n")
    with pytest.raises(ValueError, match="the column header must be seq,t,"):
        load_log(bad)
