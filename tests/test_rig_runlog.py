"""The run log: generic CSV readers take it as it is (numeric columns, default options), its metadata and
events are in a sidecar written as the run goes, format-1 logs still load, and rows the bridge cannot have
written (duplicated, out of sequence, absurd) are refused in one line."""

import json
import warnings

import numpy as np
import pytest

from mpajax.rig.runlog import (
    COLUMNS,
    FORMAT,
    MAGIC,
    VERSION,
    RunLog,
    copy_log,
    load_log,
    replace_log,
    sidecar_path,
)


def _row(i, **over):
    """Row i of a plausible run: seq and the firmware clock step by one frame, counters at 0."""
    row = {c: 2048 for c in COLUMNS} | {"seq": i, "t": 0.01 * i, "dt": 0.01 if i else 0.0, "t_us": 10_000 * i,
                                        "wall": 0.01 * i + 0.003, "theta": 0.1 * np.sin(i / 5), "f1": 50.0 + i,
                                        "f2": 40.0, "p1_ctrl": 7.5e4, "p2_ctrl": 7.5e4, "p1_cmd": 7.5e4,
                                        "p2_cmd": 7.5e4, "p1_meas": 7.4e4, "p2_meas": 7.6e4, "phi1": 0.01 * i,
                                        "phi2": 0.02 * i, "code1": 85, "code2": 85, "fw_sp1": 85, "fw_sp2": 85,
                                        "fw_flags": 0, "missed": 0, "bad": 0, "fault": 0}
    return row | over


def _write(path, n=4, close=True):
    log = RunLog(path, {"preset": "exp16", "params": {"omega": 2.5}})
    for i in range(n):
        log.row(**_row(i))
    log.event("stop", reason="completed", signal=None)
    if close:
        log.close({"rows": n})
    return log


def test_pandas_reads_numeric_columns_with_default_options(tmp_path):
    pd = pytest.importorskip("pandas", reason="pandas not installed (pip install 'mpajax[data]')")
    path = tmp_path / "run.csv"
    _write(path)
    df = pd.read_csv(path)  # no comment=, no skiprows=: as a user types it
    assert tuple(df.columns) == COLUMNS and len(df) == 4
    assert all(pd.api.types.is_numeric_dtype(df[c]) for c in COLUMNS), df.dtypes.to_dict()
    log = load_log(path)
    for c in COLUMNS:
        np.testing.assert_array_equal(df[c].to_numpy(), log.data[c])


def test_genfromtxt_reads_the_columns_by_name_with_default_options(tmp_path):
    path = tmp_path / "run.csv"
    _write(path)
    arr = np.genfromtxt(path, delimiter=",", names=True)
    assert arr.dtype.names == COLUMNS and arr.shape == (4,)
    got = load_log(path)
    for c in COLUMNS:
        np.testing.assert_array_equal(arr[c], got.data[c].astype(float))


def test_metadata_and_events_are_in_the_sidecar_as_the_run_goes(tmp_path):
    """Before the writer is closed (a killed bridge), the rows and the events so far are on disk: each line
    goes to the OS as it is written. The sidecar is strict JSON Lines, metadata first."""
    path = tmp_path / "run.csv"
    log = _write(path, n=3, close=False)
    got = load_log(path)
    assert len(got) == 3 and got.meta["preset"] == "exp16" and not got.complete
    assert got.events == [{"kind": "stop", "reason": "completed", "signal": None}]
    side = [json.loads(line) for line in sidecar_path(path).read_text().splitlines()]
    assert side[0]["format"] == FORMAT and side[0]["version"] == VERSION and side[0]["columns"] == list(COLUMNS)
    assert side[0]["meta"] == {"preset": "exp16", "params": {"omega": 2.5}} and side[1]["rows"] == 3
    assert log.close({"rows": 3}) is None
    assert load_log(path).end == {"rows": 3} and sidecar_path(path).name == "run.csv.meta.jsonl"


def test_a_cut_off_last_line_is_ignored_in_both_files(tmp_path):
    path = tmp_path / "run.csv"
    _write(path)
    path.write_text(path.read_text() + "4,0.04,0.0")  # the writer died mid-row
    sidecar_path(path).write_text(sidecar_path(path).read_text() + '{"event": {"kind": "fa')
    got = load_log(path)
    assert len(got) == 4 and got.end == {"rows": 4}


def test_format_1_logs_still_load(tmp_path):
    """Logs written before the sidecar: the metadata line first, or second after the header, and the events
    and the end as comment lines among the rows."""
    new = tmp_path / "new.csv"
    _write(new)
    rows = new.read_text().splitlines()[1:]
    meta = MAGIC + json.dumps({"preset": "exp16", "params": {"omega": 2.5}})
    body = [rows[0], rows[1], '# event {"kind": "stop", "reason": "completed", "signal": null}', *rows[2:],
            '# end {"rows": 4}']
    for name, head in (("first.csv", [meta, ",".join(COLUMNS)]), ("second.csv", [",".join(COLUMNS), meta])):
        (tmp_path / name).write_text("\n".join(head + body) + "\n")
        a, b = load_log(new), load_log(tmp_path / name)
        assert a.meta == b.meta and a.events == b.events and a.end == b.end and b.version == 1
        for c in COLUMNS:
            np.testing.assert_array_equal(a.data[c], b.data[c])


def test_what_is_not_a_log_is_named(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b\n1,2\n")
    with pytest.raises(ValueError, match="not an mpajax rig log"):
        load_log(bad)
    bad.write_text("a,b\n" + MAGIC + json.dumps({}) + "\n")
    with pytest.raises(ValueError, match="the column header must be seq,t,"):
        load_log(bad)
    path = tmp_path / "run.csv"
    _write(path)
    sidecar_path(path).unlink()
    with pytest.raises(ValueError, match=r"its metadata file run\.csv\.meta\.jsonl is missing"):
        load_log(path)
    sidecar_path(path).write_text('{"format": "other"}\n')
    with pytest.raises(ValueError, match="not an mpajax rig log's metadata"):
        load_log(path)


def test_moving_and_copying_a_log_take_its_sidecar(tmp_path):
    src = tmp_path / "a.partial.csv"
    _write(src)
    replace_log(src, tmp_path / "a.csv")
    assert not src.exists() and not sidecar_path(src).exists()
    copy_log(tmp_path / "a.csv", tmp_path / "b.csv")
    assert load_log(tmp_path / "b.csv").end == load_log(tmp_path / "a.csv").end == {"rows": 4}


def _edited(tmp_path, rows):
    path = tmp_path / "run.csv"
    log = RunLog(path, {"params": {}})
    for r in rows:
        log.row(**r)
    log.close({})
    return path


@pytest.mark.parametrize("rows, words", [
    ([_row(i // 2) for i in range(10)], "row 2 (line 3): seq 0 repeats the row before's: a duplicated row"),
    ([_row(0), _row(1), _row(3, missed=1, t=0.03), _row(2, missed=1, t=0.04)],
     "row 4 (line 5): seq goes back from 3 to 2"),
    ([_row(0), _row(1), _row(5, t=0.05)], "row 3 (line 4): seq steps from 1 to 5 (3 frames lost) but missed grows"),
    ([_row(0), _row(1, seq=1e30)], "row 2 (line 3): seq = 1e+30 is not a whole number in [0, 65535]"),
    ([_row(0), _row(1, seq=1.5)], "seq = 1.5 is not a whole number"),
    ([_row(0), _row(1, t_us=float("nan"))], "row 2 (line 3): t_us = nan is not a whole number"),
    ([_row(0), _row(1, t=float("nan"))], "t = nan: the rig time must be a finite number"),
    ([_row(0), _row(1, t=0.0)], "t does not increase (0.0 -> 0.0 s)"),
])
def test_rows_the_bridge_cannot_have_written_are_refused_in_one_line(tmp_path, rows, words):
    path = _edited(tmp_path, rows)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no RuntimeWarning (a NaN cast to int) before the error
        with pytest.raises(ValueError) as e:
            load_log(path)
    msg = str(e.value)
    assert "\n" not in msg and words in msg and msg.startswith(f"{path}: row "), msg


def test_the_faulting_row_and_lost_frames_are_the_bridges_own(tmp_path):
    """What the bridge does write: frames lost with missed counting them, NaN controller output and sensor
    columns, and a faulting last row that came with a seq jump and a frozen clock."""
    rows = [_row(0), _row(1), _row(4, missed=2, t=0.04), _row(5, missed=2, t=0.05, theta=float("nan")),
            _row(30005, missed=2, t=0.05, fault=1, p1_ctrl=float("nan"))]
    got = load_log(_edited(tmp_path, rows))
    assert len(got) == 5 and got.data["seq"][-1] == 30005 and got.data["fault"][-1] == 1
