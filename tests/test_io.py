"""Output files (mpajax._io): checked before the work, staged and published together, strict JSON."""

import json
import math
import os

import numpy as np
import pytest

from mpajax._io import OutputError, Outputs, check_output, check_output_dir, dumps, write_json


@pytest.mark.parametrize("name, kw, needle", [
    ("x.txt", {"suffixes": ".npz"}, "must end in .npz"),
    ("x.npz", {"plot": True}, "figure format must be one matplotlib writes"),
    ("x.pgf", {"plot": True}, "figure format"),
])
def test_check_output_refuses(tmp_path, name, kw, needle):
    with pytest.raises(OutputError, match=needle):
        check_output(tmp_path / name, "--out", **kw)


def test_check_output_places(tmp_path):
    with pytest.raises(OutputError, match="is a folder"):
        check_output(tmp_path, "--out", ".npz")
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(OutputError, match="is not a folder"):
        check_output(f / "x.npz", "--out", ".npz")
    with pytest.raises(OutputError, match="exists and is not a folder"):
        check_output_dir(f, "--report")
    if os.geteuid() != 0:  # root may write anywhere
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        with pytest.raises(OutputError, match="permission denied"):
            check_output(ro / "x.npz", "--out", ".npz")
        ro.chmod(0o700)
    for ok in ("a.png", "a.PDF", "a.svg", "a.jpg"):
        check_output(tmp_path / ok, "--plot", plot=True)
    with pytest.raises(OutputError, match="the folder .*sub/dir does not exist"):  # a typo makes no folders
        check_output(tmp_path / "sub/dir/a.tiff", "--plot", plot=True)
    assert not (tmp_path / "sub").exists()
    check_output(None, "--out", ".npz")


def test_outputs_appear_together_or_not_at_all(tmp_path):
    a, b = tmp_path / "a.npz", tmp_path / "b.png"
    with pytest.raises(RuntimeError), Outputs() as out:
        np.savez(out.stage(a), x=np.ones(2))
        raise RuntimeError("the plot failed")
    assert sorted(os.listdir(tmp_path)) == []  # no result, no temporary left
    with Outputs() as out:
        np.savez(out.stage(a), x=np.ones(2))
        with open(out.stage(b), "w") as fh:
            fh.write("png")
        assert out.stage(None) is None
        assert not a.exists()  # staged, not yet published
    assert sorted(os.listdir(tmp_path)) == ["a.npz", "b.png"]


def test_strict_json():
    obj = {"a": math.nan, "b": [np.float64(np.inf), 1, np.int64(3)], "c": np.array([1.0, np.nan]),
           "d": np.bool_(True), "e": 1 + 2j, "f": (1, "x")}
    text = dumps(obj)
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text) == {"a": None, "b": [None, 1, 3], "c": [1.0, None], "d": True, "e": [1.0, 2.0],
                                "f": [1, "x"]}
    with pytest.raises(TypeError):
        dumps({"x": object()})


def test_write_json(tmp_path):
    write_json(tmp_path / "o.json", {"v": math.nan})
    assert json.loads((tmp_path / "o.json").read_text()) == {"v": None}


def test_crash_report_one_line_and_full_trace(tmp_path, monkeypatch):
    import io

    from mpajax._crash import crash_report

    monkeypatch.setenv("TMPDIR", str(tmp_path))
    import tempfile
    monkeypatch.setattr(tempfile, "tempdir", None)  # re-read TMPDIR
    try:
        raise RuntimeError("boom\nsecond line")
    except RuntimeError as e:
        err = io.StringIO()
        path = crash_report(e, ["simulate", "--preset", "fig5"], stream=err)
    lines = err.getvalue().splitlines()
    assert len(lines) == 1 and "RuntimeError: boom" in lines[0] and path in lines[0]
    text = open(path).read()
    assert path.startswith(str(tmp_path)) and "Traceback" in text and "simulate --preset fig5" in text
