"""Rig logs and output files at the command line: `identify` and `replay` refuse a log with rows the bridge
cannot have written (one line, exit 2, no warning before it), and an output the system will not write (a file
too large, a name too long, a folder that cannot be written) is one named line with exit 2 and nothing partial
left behind."""

import json
import os
import types
import warnings

import numpy as np
import pytest

import mpajax
from mpajax.cli import main
from mpajax.rig.runlog import COLUMNS, sidecar_path

LONG = "x" * 300  # over every common file system's 255-byte name limit


@pytest.fixture(scope="module")
def runlog(tmp_path_factory):
    """A 2 s in-process virtual-rig log of exp16 (about 2 s to make)."""
    path = tmp_path_factory.mktemp("log") / "run.csv"
    mpajax.rig.virtual_log(mpajax.preset("exp16")[0], 2.0, path=path, preset="exp16")
    return path


def _edit(src, dst, edit):
    """A copy of the log at ``src`` (CSV and sidecar) whose data rows go through ``edit(rows) -> rows``."""
    lines = src.read_text().splitlines()
    dst.write_text("\n".join([lines[0], *edit(lines[1:])]) + "\n")
    sidecar_path(dst).write_bytes(sidecar_path(src).read_bytes())
    return dst


def _set(rows, k, column, value):
    parts = rows[k].split(",")
    parts[COLUMNS.index(column)] = value
    return rows[:k] + [",".join(parts)] + rows[k + 1:]


def _run(argv, capsys):
    """main(argv) -> (exit code, stderr lines, warnings that escaped, stdout)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rc = main(argv)
    out, err = capsys.readouterr()
    return rc, [ln for ln in err.splitlines() if ln.strip()], caught, out


@pytest.mark.parametrize("edit, words", [
    (lambda rows: [r for r in rows for _ in (0, 1)], "a duplicated row"),  # every row twice
    (lambda rows: _set(rows, 50, "seq", "1e+30"), "seq = 1e+30 is not a whole number in [0, 65535]"),
    (lambda rows: rows[:50] + rows[60:], "rows missing, reordered or edited"),  # ten rows cut out
    (lambda rows: rows[:100] + rows[:100], "seq goes back from 99 to 0"),  # two runs concatenated
    (lambda rows: [_set([r], 0, "t_us", "nan")[0] for r in rows], "t_us = nan is not a whole number"),
])
@pytest.mark.parametrize("command", ["identify", "replay"])
def test_identify_and_replay_refuse_rows_the_bridge_cannot_have_written(runlog, tmp_path, capsys, command, edit,
                                                                        words):
    """Refused, not cleaned (docs/rig.md, "The run log"): one line naming the row, exit 2, no NumPy
    RuntimeWarning (a NaN cast to an integer) and no output file."""
    bad = _edit(runlog, tmp_path / "bad.csv", edit)
    out = ["--out", str(tmp_path / "p.json")] if command == "identify" else ["--plot", str(tmp_path / "r.png")]
    rc, err, caught, _ = _run([command, str(bad), *out], capsys)
    assert rc == 2 and len(err) == 1 and err[0].startswith(f"mpajax: error: {bad}: row "), err
    assert words in err[0], err
    assert not caught, [str(w.message) for w in caught]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.csv", "bad.csv.meta.jsonl"]


def test_nan_sensor_rows_give_one_error_line_and_no_warning(runlog, tmp_path, capsys):
    """NaN in the signals from the 5th row on (a log the bridge could write only with broken sensors, but
    whose rows are in sequence): the fit refuses with one line, no warning printed before it."""
    from _logedit import write_with_nan_rows

    bad = write_with_nan_rows(runlog, tmp_path / "nan.csv", 5)
    rc, err, caught, _ = _run(["identify", str(bad)], capsys)
    assert rc == 2 and len(err) == 1 and "usable samples" in err[0], err
    assert not caught, [str(w.message) for w in caught]



def _no_sim(log, dt=0.01):
    """A stand-in for the replay's simulation (these tests are about the figure file, not the physics)."""
    d = log.data
    return types.SimpleNamespace(t=d["t"], phi=d["phi1"] - d["phi2"], theta=d["theta"], diverged=False,
                                 signals=lambda: {"p1": d["p1_meas"], "p2": d["p2_meas"]})


def test_replay_plot_that_cannot_be_written_is_one_named_line(runlog, tmp_path, capsys, monkeypatch,
                                                               file_size_limit):
    import mpajax.rig.replay as rp

    monkeypatch.setattr(rp, "simulate_log", _no_sim)
    real = rp.plot_replay
    monkeypatch.setattr(rp, "plot_replay", lambda *a, **k: (file_size_limit(10_000), real(*a, **k)))
    out = tmp_path / "out"
    out.mkdir()
    png = out / "r.png"
    rc, err, _, _ = _run(["replay", str(runlog), "--plot", str(png)], capsys)
    assert rc == 2 and err == [f"mpajax: error: {png}: cannot write it (File too large)"], err
    assert list(out.iterdir()) == []  # no figure, no temporary dot-file
    file_size_limit(None)
    rc, err, _, _ = _run(["replay", str(runlog), "--plot", str(out / (LONG + ".png"))], capsys)
    assert rc == 2 and len(err) == 1 and err[0].endswith("File name too long"), err
    assert list(out.iterdir()) == []


def test_identify_out_that_cannot_be_written_is_one_named_line(runlog, tmp_path, capsys, monkeypatch,
                                                               file_size_limit):
    import mpajax._io as io_

    real = io_.Outputs.stage
    monkeypatch.setattr(io_.Outputs, "stage", lambda self, p: (file_size_limit(100), real(self, p))[1])
    out = tmp_path / "out"
    out.mkdir()
    pj = out / "p.json"
    rc, err, _, _ = _run(["identify", str(runlog), "--out", str(pj)], capsys)
    assert rc == 2 and err == [f"mpajax: error: {pj}: cannot write it (File too large)"], err
    assert list(out.iterdir()) == []
    monkeypatch.undo()
    file_size_limit(None)
    rc, err, _, _ = _run(["identify", str(runlog), "--out", str(out / (LONG + ".json"))], capsys)
    assert rc == 2 and len(err) == 1 and err[0].endswith("File name too long"), err
    near = out / ("y" * 250 + ".json")  # a name near the limit: its temporary's name must still fit
    rc, err, _, _ = _run(["identify", str(runlog), "--out", str(near)], capsys)
    assert rc == 0 and json.loads(near.read_text())["params"] and os.listdir(out) == [near.name], err


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root may write in any folder")
def test_outputs_in_a_folder_that_cannot_be_written_are_refused_before_any_work(runlog, tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        for argv in (["identify", str(runlog), "--out", str(ro / "p.json")],
                     ["replay", str(runlog), "--plot", str(ro / "r.png")]):
            rc, err, _, _ = _run(argv, capsys)
            assert rc == 2 and len(err) == 1 and "permission denied" in err[0], err
        assert list(ro.iterdir()) == []
    finally:
        ro.chmod(0o755)


def test_a_figure_in_a_folder_where_no_file_can_be_made_is_refused(runlog, tmp_path, capsys):
    """/proc/self is a folder where nobody, root included, may make a file."""
    rc, err, _, _ = _run(["replay", str(runlog), "--plot", "/proc/self/r.png"], capsys)
    assert rc == 2 and len(err) == 1 and err[0].startswith("mpajax: error: --plot /proc/self/r.png: "), err


def test_rig_log_name_too_long_is_refused_before_the_port_is_opened(tmp_path, capsys):
    rc, err, _, _ = _run(["rig", "--port", "/dev/nonexistent", "--log", str(tmp_path / (LONG + ".csv"))], capsys)
    assert rc == 2 and len(err) == 1 and "File name too long" in err[0] and "--log" in err[0], err
    # a name that fits, but whose metadata file's name (.meta.jsonl appended) would not
    rc, err, _, _ = _run(["rig", "--port", "/dev/nonexistent", "--log", str(tmp_path / ("z" * 250 + ".csv"))], capsys)
    assert rc == 2 and len(err) == 1 and "File name too long" in err[0], err
    assert list(tmp_path.iterdir()) == []


def test_the_replay_of_a_good_log_reads_both_files(runlog, tmp_path, capsys, monkeypatch):
    import mpajax.rig.replay as rp

    monkeypatch.setattr(rp, "simulate_log", _no_sim)
    rc, err, _, out = _run(["replay", str(runlog), "--plot", str(tmp_path / "r.png"), "--json"], capsys)
    assert rc == 0 and (tmp_path / "r.png").stat().st_size > 10_000, err
    summary = json.loads(out)
    assert summary["samples"] == 201 and summary["complete"] and np.isfinite(summary["phi_bar_rig"])


def test_replay_folds_warnings_into_its_one_error_line(runlog, tmp_path, capsys, monkeypatch):
    import mpajax.rig.replay as rp

    def sim(log, dt=0.01):
        np.log(np.array([-1.0]))  # NumPy's RuntimeWarning, as odd data can give it
        raise ValueError("the log spans no time: nothing to simulate")

    monkeypatch.setattr(rp, "simulate_log", sim)
    rc, err, caught, _ = _run(["replay", str(runlog), "--plot", str(tmp_path / "r.png")], capsys)
    assert rc == 2 and len(err) == 1 and not caught, err
    assert err[0] == ("mpajax: error: the log spans no time: nothing to simulate (warnings: invalid value "
                      "encountered in log)")
