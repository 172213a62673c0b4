"""`mpajax stability` (docs/cli.md): JSON keys and the one-line exit-2 error paths."""

from __future__ import annotations

import json
import math

import pytest

from mpajax.cli import main


def _json(capsys, *argv):
    assert main(["stability", *argv, "--json"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1
    return json.loads(out[0])


def test_periodic_json(capsys):
    d = _json(capsys, "--omega", "0.2pi", "--sigma", "-0.17")
    assert d["kind"] == "periodic" and d["stable"] is False
    assert d["period"] == pytest.approx(1.48774, rel=1e-5)
    assert len(d["multipliers"]) == 4 and all(len(z) == 2 for z in d["multipliers"])
    assert d["multipliers"][0][0] == pytest.approx(1.0, abs=1e-8)
    assert max(math.hypot(*z) for z in d["transverse"]) == pytest.approx(1.41188, rel=1e-5)


def test_equilibrium_json_and_overrides(capsys, tmp_path):
    d = _json(capsys, "--omega=-0.2pi", "--sigma", "-0.075", "--A", "5e4", "--tension-model", "conservation")
    assert d["kind"] == "equilibrium" and d["period"] is None and d["stable"] is True
    assert d["A"] == 5e4 and d["tension_model"] == "conservation"
    assert all(z[0] < 0 for z in d["multipliers"])
    f = tmp_path / "p.json"
    f.write_text(json.dumps({"A": 6e4, "gamma": -100.0}))
    d = _json(capsys, "--omega", "0.2pi", "--sigma", "0.05", "--params", str(f))
    assert d["A"] == 6e4 and d["kind"] == "equilibrium"


def test_text_output(capsys):
    assert main(["stability", "--omega", "0.2pi", "--sigma", "0.05"]) == 0
    out = capsys.readouterr().out
    assert out.count("\n") == 1 and "equilibrium" in out and "stable" in out


@pytest.mark.parametrize("argv, needle", [
    (["--omega", "x", "--sigma", "0.1"], "--omega"),
    (["--omega", "1"], "--sigma"),
    (["--omega", "1", "--sigma", "1", "--A", "1e7"], "A"),
    (["--omega", "1", "--sigma", "1", "--params", "/no/such.json"], "no such file"),
    (["--omega", "1", "--sigma", "1", "--tension-model", "cubic"], "tension-model"),
])
def test_errors_one_line_exit_2(capsys, argv, needle):
    assert main(["stability", *argv]) == 2
    cap = capsys.readouterr()
    assert cap.out == ""
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mpajax: error:") and needle in lines[0]
