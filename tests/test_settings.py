"""The one settings object (mpajax.Settings): validated once, immutable, the source of every default and key."""

import ast
import json
import math
import pickle
from pathlib import Path

import numpy as np
import pytest

import mpajax
from mpajax import Params, Settings, SettingsError
from mpajax._settings import FIELDS


def test_defaults_and_the_derived_window():
    s = Settings()
    assert (s.t_final, s.window, s.dt, s.method, s.step) == (80.0, (70.0, 80.0), 0.01, "adaptive", None)
    assert Settings(t_final=30.0).window == (20.0, 30.0)  # the last 10 s of a shorter run
    assert Settings(t_final=5.0).window == (0.0, 5.0)
    assert Settings(method="RK4").step == 0.025 and Settings(method="RK4").method == "rk4"
    # replace() derives from what was given: a default window follows t_final, an explicit one stays
    assert Settings(t_final=20.0).replace(t_final=40.0).window == (30.0, 40.0)
    assert Settings(t_final=100.0, window=(60, 70)).replace(t_final=200.0).window == (60.0, 70.0)
    assert Settings(method="rk4").replace(method="adaptive").step is None  # the default step goes with rk4
    assert Settings(rtol=1e-6).replace(rtol=None).rtol == Settings().rtol  # None: back to the default


def test_immutable_hashable_picklable_and_equal_by_value():
    s = Settings(method="rk4", t_final=40.0)
    with pytest.raises(AttributeError):
        s.t_final = 1.0
    assert s == Settings(method="rk4", t_final=40, step=0.025, window=(30, 40))
    assert hash(s) == hash(Settings(method="rk4", t_final=40, step=0.025, window=(30, 40)))
    back = pickle.loads(pickle.dumps(s))
    assert back == s and back.replace(t_final=20.0).window == (10.0, 20.0)


def test_to_dict_round_trip_and_the_recorded_form():
    for s in (Settings(), Settings(method="rk4", step=0.02, t_final=30), Settings(two_phase=True, rtol=1e-7),
              Settings(dt0=1e-4, max_steps=1000, solver="dopri5")):
        d = s.to_dict()
        assert Settings.from_dict(json.loads(json.dumps(d))) == s
    # The form files and store keys record: optional entries only when set, so stores and sweep files written
    # with the default settings stay valid when an option is added.
    assert Settings().to_dict() == {"t_final": 80.0, "window": [70.0, 80.0], "dt": 0.01, "solver": "tsit5",
                                    "rtol": 1e-8, "atol": 1e-9, "max_steps": 2**20}
    assert set(Settings(method="rk4").to_dict()) - set(Settings().to_dict()) == {"method", "step"}
    assert Settings(two_phase=True, t_final=10, window=(0, 10)).two_phase is False  # nothing to skip
    with pytest.raises(SettingsError, match="not a setting"):
        Settings.from_dict({"t_final": 1.0, "tolerance": 1e-3})


@pytest.mark.parametrize("kw, field, words", [
    ({"t_final": -1.0}, "t_final", "t_final = -1: must be a finite number of seconds > 0"),
    ({"t_final": math.nan}, "t_final", "must be a finite number of seconds > 0"),
    ({"t_final": "80"}, "t_final", "t_final = '80': must be"),
    ({"t_final": True}, "t_final", "must be"),
    ({"window": (5.0, 90.0)}, "window", "window = (5, 90): need 0 <= start < end <= t_final = 80 s"),
    ({"window": (10.0, 10.0)}, "window", "need 0 <= start < end"),
    ({"window": 70.0}, "window", "must be (start, end) in seconds"),
    ({"dt": 0.0}, "dt", "dt = 0: must be in (0, t_final = 80] s"),
    ({"dt": 100.0}, "dt", "must be in (0, t_final = 80] s"),
    ({"dt0": -1e-3}, "dt0", "must be in (0, t_final"),
    ({"method": "euler"}, "method", "method = 'euler': not a method: allowed adaptive, rk4"),
    ({"solver": "rk45"}, "solver", "not a solver: allowed tsit5, dopri5, dopri8, kvaerno5"),
    ({"rtol": 0.0}, "rtol", "rtol = 0: must be in (0, 1)"),
    ({"atol": 2.0}, "atol", "atol = 2: must be in (0, 1)"),
    ({"max_steps": 0}, "max_steps", "must be an integer in [1, "),
    ({"max_steps": 1.5}, "max_steps", "must be an integer"),
    ({"step": 0.01}, "step", "step = 0.01: only with method 'rk4'"),
    ({"method": "rk4", "step": 0.0}, "step", "must be in (0, t_final = 80] s"),
    ({"method": "rk4", "two_phase": True}, "two_phase", "two_phase: an option of method 'adaptive' only"),
])
def test_bad_values_name_the_setting_and_what_is_allowed(kw, field, words):
    with pytest.raises(SettingsError) as e:
        Settings(**kw)
    assert e.value.field == field and words in str(e.value)
    assert isinstance(e.value, ValueError)


def test_unknown_option_is_refused_by_every_entry_point():
    with pytest.raises(SettingsError, match="tolerance = 0.001: not a setting: allowed t_final, window"):
        Settings().replace(tolerance=1e-3)
    with pytest.raises(SettingsError, match="not a setting"):
        mpajax.simulate(Params(), 1.0, tolerance=1e-3)
    with pytest.raises(SettingsError, match="not a setting"):
        mpajax.sweep_cells({"omega": [1.0], "sigma": [0.0], "phi0": [0.0]}, tolerance=1e-3)
    with pytest.raises(SettingsError, match="simulate integrates with method 'adaptive'"):
        mpajax.simulate(Params(), settings=Settings(method="rk4"))
    with pytest.raises(TypeError, match="settings must be a mpajax.Settings"):
        mpajax.simulate(Params(), settings={"t_final": 1.0})


def test_sample_counts_match_the_grids():
    for t_final, dt in ((80.0, 0.01), (1.0, 0.3), (0.7, 0.1), (10.0, 5.0), (3.0, 0.007)):
        s = Settings(t_final=t_final, dt=dt, window=(0.0, t_final))
        assert s.n_samples() == s.sample_times().size
        assert abs(s.n_window_samples() - s.window_times().size) <= 1
        assert s.sample_times()[-1] <= t_final
    assert Settings(method="rk4").n_steps() == 3200


def test_window_times_are_the_grid_samples_in_the_window():
    """The window's samples are sample_times()' entries there, bit for bit, built without the whole grid (a
    1e9 s run's would be 745 GiB)."""
    for t_final, dt, window in ((80.0, 0.01, None), (20.0, 0.01, None), (80.3, 0.07, (12.345, 80.3)),
                                (3.0, 0.007, (0.0, 3.0)), (100.0, 0.025, (33.3, 66.6)), (1.0, 0.3, (0.0, 1.0))):
        s = Settings(t_final=t_final, dt=dt, window=window)
        ts = s.sample_times()
        want = ts[(ts >= s.window[0]) & (ts <= s.window[1])]
        got = s.window_times()
        assert got.dtype == want.dtype and np.array_equal(got, want), (t_final, dt, window)
    assert Settings(t_final=1e9).window_times().size == 1001


def test_simulate_settings_and_keywords_are_one_thing():
    """Keyword options of simulate are the settings they replace: the same solve, bit for bit."""
    p = Params().replace(omega=0.2 * math.pi, sigma=-0.075, phi0=math.pi / 2)
    a = mpajax.simulate(p, 3.0, rtol=1e-7, dt=0.05)
    b = mpajax.simulate(p, settings=Settings(t_final=3.0, rtol=1e-7, dt=0.05))
    np.testing.assert_array_equal(np.asarray(a.y), np.asarray(b.y))
    assert a.t.shape == (61,)


def test_cli_words_a_bad_setting_with_its_flag(capsys, tmp_path):
    from mpajax.cli import main

    grid = ["--omega=0.2pi:0.3pi:2", "--sigma=-0.05:-0.05:1", "--phi0", "pi/2", "--quiet"]
    out = tmp_path / "x.npz"
    assert main(["sweep", *grid, "--rtol", "2", "--out", str(out)]) == 2
    assert main(["simulate", "--preset", "fig5", "--dt", "100"]) == 2
    assert main(["sweep", *grid, "--window", "5:90", "--out", str(out)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert "--rtol 2: must be in (0, 1)" in err[0]
    assert "--dt 100: must be in (0, t_final = 80] s" in err[1]
    assert "--window" in err[2] and "need 0 <= start < end <= t_final = 80 s" in err[2]
    assert not out.exists() and not (tmp_path / "x.chunks").exists()


def test_defaults_are_written_once():
    """No function of the run path re-types a settings default: its parameters for settings fields default to
    None (taken from Settings) or to a named constant, never to a literal."""
    root = Path(mpajax.__file__).parent
    run_path = ("_simulate", "_batch", "_sweep", "_lyapunov", "_metrics", "_claims", "_reproduce", "_limits",
                "cli/simulate", "cli/sweep", "cli/common", "experiments/fig6", "experiments/fig10",
                "experiments/lyapunov")
    found = []
    for name in run_path:
        tree = ast.parse((root / f"{name}.py").read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                a = node.args
                pos = a.posonlyargs + a.args
                pairs = [*zip(pos[len(pos) - len(a.defaults):], a.defaults, strict=True),
                         *zip(a.kwonlyargs, a.kw_defaults, strict=True)]
                found += [f"{name}.py:{node.lineno} {node.name}({arg.arg}={ast.unparse(d)})" for arg, d in pairs
                          if arg.arg in FIELDS and isinstance(d, ast.Constant | ast.Tuple | ast.BinOp)
                          and not (isinstance(d, ast.Constant) and d.value is None)]
    assert not found, "settings defaults written outside mpajax/_settings.py: " + "; ".join(found)
