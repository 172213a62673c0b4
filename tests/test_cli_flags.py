"""Edge contracts of the parameter flags: pressures through --set take their unit as --A does, a negative
value after a flag without '=' gets the value's own error (not argparse's "expected one argument"), and
`mpajax identify` takes the plant flags with the documented precedence. Bad input: exit 2, one line naming
the problem and what is allowed, no file left."""

import json
import math

import pytest

from mpajax.cli.common import join_negative_values, resolve_params
from mpajax.cli.main import build_parser


def _params(*argv):
    """The Params and t_final `mpajax simulate ARGV` would run (parsed as main parses, nothing solved)."""
    return resolve_params(build_parser().parse_args(join_negative_values(["simulate", *argv])))[0]


def test_set_takes_pressure_units_and_pi_expressions():
    p = _params("--preset", "fig5", "--set", "A=75kPa", "--set", "C1=0.25MPa", "--set", "C2=30000Pa",
                "--set", "braid_angle=25*pi/180", "--set", "phi0=-pi/4")
    assert float(p.controller.A) == pytest.approx(75e3, rel=1e-15)
    assert float(p.mpa.C1) == pytest.approx(2.5e5, rel=1e-15) and float(p.mpa.C2) == 3e4
    assert float(p.mpa.braid_angle) == pytest.approx(math.radians(25), rel=1e-15)
    assert float(p.controller.phi0) == pytest.approx(-math.pi / 4, rel=1e-15)
    assert float(_params("--preset", "fig5", "--set", "A=75000").controller.A) == 75e3  # bare: Pa, as --A
    assert float(_params("--preset", "fig5", "--A", "60kPa").controller.A) == float(
        _params("--preset", "fig5", "--set", "A=60kPa").controller.A)


def test_negative_values_without_equals_sign():
    p = _params("--omega", "-0.2pi", "--sigma", "-0.075", "--phi0", "-pi/2", "--gamma", "-1.2e2")
    assert (float(p.controller.omega), float(p.controller.sigma), float(p.controller.phi0), float(p.mpa.gamma)) \
        == pytest.approx((-0.2 * math.pi, -0.075, -math.pi / 2, -120.0), rel=1e-15)
    a = build_parser().parse_args(join_negative_values(["sweep", "--omega", "-2pi:2pi:3", "--sigma", "-1:1:3",
                                                        "--phi0", "-pi,0"]))
    assert (a.omega, a.sigma, a.phi0) == ("-2pi:2pi:3", "-1:1:3", "-pi,0")


BAD = {  # argv -> what the one line must say
    "A-neg-space": (["simulate", "--preset", "fig5", "--A", "-5kPa"], "Controller.A = -5000 is out of range: allowed"),
    "A-neg-eq": (["simulate", "--preset", "fig5", "--A=-5kPa"], "Controller.A = -5000 is out of range: allowed"),
    "set-A-neg": (["simulate", "--preset", "fig5", "--set", "A=-5kPa"], "Controller.A = -5000 is out of range"),
    "set-A-bare-mpa": (["simulate", "--preset", "fig5", "--set", "A=0.075"], "read as 0.075 Pa, below 1 kPa"),
    "set-C1-unit": (["simulate", "--preset", "fig5", "--set", "C1=3bar"], "unknown pressure unit 'bar'"),
    "set-C2-neg": (["simulate", "--preset", "fig5", "--set", "C2=-1kPa"], "MPA.C2"),
    "gamma-typo": (["simulate", "--preset", "fig5", "--gamma", "-1e2x"], "'-1e2x' is not a number"),
    "sigma-inf": (["simulate", "--preset", "fig5", "--sigma", "-inf"], "'-inf' is not a number"),
    "t-neg": (["simulate", "--preset", "fig5", "--t-final", "-1e3"], "--t-final -1000: must be"),
    "sweep-A-neg": (["sweep", "--omega", "0:1:2", "--sigma", "-1:1:2", "--phi0", "0", "--A", "-5kPa"],
                    "Controller.A = -5000"),
    "stab-A-neg": (["stability", "--omega", "1", "--sigma", "-0.1", "--A", "-5kPa"], "Controller.A = -5000"),
    "rig-A-neg": (["rig", "--port", "/dev/nonexistent-port", "--A", "-5kPa"], "Controller.A = -5000"),
    "vr-speed-neg": (["virtual-rig", "--speed", "-5"], "--speed -5: must be in [0.01, 100]"),
    "vr-seed-neg": (["virtual-rig", "--seed", "-1"], "--seed -1: must be an integer in [0, 2^63)"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_values_get_one_line_and_no_file(case, cli_run, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    argv, words = BAD[case]
    out = {"simulate": ["--out", "o.npz"], "sweep": ["--out", "o.npz"], "rig": ["--log", "o.csv"]}.get(argv[0], [])
    r = cli_run([*argv, *out])
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and lines[0].startswith("mpajax: error: "), r.stderr
    assert words in lines[0] and "expected one argument" not in lines[0], lines[0]
    assert list(tmp_path.iterdir()) == []


# -- identify: the plant flags ------------------------------------------------------------------------------

class _Reached(BaseException):  # not an Exception: main() turns those into an internal-error line
    pass


def _write_log(path, params):
    from mpajax.rig.runlog import COLUMNS, MAGIC

    lines = [",".join(COLUMNS), MAGIC + json.dumps({"params": params})]
    lines += [",".join({"t": repr(0.01 * i), "seq": str(i)}.get(c, "0") for c in COLUMNS) for i in range(30)]
    path.write_text("\n".join(lines) + "\n")


@pytest.fixture
def identify_base(monkeypatch, tmp_path):
    """run(argv) -> the Params the static fit would start from (the fit itself replaced by a tripwire)."""
    import mpajax.identify as ident
    from mpajax import preset
    from mpajax.cli import main
    seen = {}

    def fit_static(P, L, v, f, base, model):
        seen["base"] = base
        raise _Reached

    monkeypatch.setattr(ident, "fit_static", fit_static)
    _write_log(tmp_path / "run.csv", preset("exp16")[0].replace(gamma=-90.0, m=0.9).to_dict())
    (tmp_path / "plant.json").write_text(json.dumps({"gamma": -100.0, "m": 0.7, "omega": 5.0}))
    monkeypatch.chdir(tmp_path)

    def run(*argv):
        seen.clear()
        with pytest.raises(_Reached):
            main(["identify", "run.csv", *argv])
        return seen["base"]

    return run


def test_identify_takes_the_plant_flags_over_the_log_and_the_file(identify_base):
    b = identify_base()  # the log's parameters
    assert (float(b.mpa.gamma), float(b.pendulum.m)) == (-90.0, 0.9)
    b = identify_base("--gamma", "-120", "--set", "m=0.5", "--set", "C1=0.2MPa", "--slack")
    assert (float(b.mpa.gamma), float(b.pendulum.m), float(b.mpa.C1), b.mpa.slack) == (-120.0, 0.5, 2e5, True)
    b = identify_base("--params", "plant.json")  # the file over the log's plant; the log's controller kept
    assert (float(b.mpa.gamma), float(b.pendulum.m)) == (-100.0, 0.7)
    assert float(b.controller.omega) == pytest.approx(0.8 * math.pi, rel=1e-15)
    b = identify_base("--params", "plant.json", "--gamma", "-130")  # a flag over the file
    assert (float(b.mpa.gamma), float(b.pendulum.m)) == (-130.0, 0.7)


@pytest.mark.parametrize("argv, words", [
    (["--set", "omega=1"], "--set omega=...: the controller settings (omega, sigma, phi0, A) come from the log"),
    (["--set", "A=75kPa"], "--set A=...: the controller settings"),
    (["--gamma", "5"], "MPA.gamma = 5 is out of range"),
    (["--gamma", "-5x"], "'-5x' is not a number"),
    (["--set", "mass=1"], "mass"),
])
def test_identify_refuses_bad_plant_flags(argv, words, cli_run, tmp_path, monkeypatch):
    from mpajax import Params

    monkeypatch.chdir(tmp_path)
    _write_log(tmp_path / "run.csv", Params().to_dict())
    r = cli_run(["identify", "run.csv", "--out", "p.json", *argv])
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and words in lines[0], r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.csv"]
