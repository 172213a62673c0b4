"""One parameter-file loader (mpajax._paramfile): one rule per test, and the documented precedence
defaults < file < preset < flags."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from mpajax import Params
from mpajax._paramfile import ParamFileError, load_params_file, params_of_log, resolve_run
from mpajax._presets import PRESETS


def write(tmp_path, obj, name="p.json"):
    f = tmp_path / name
    f.write_text(obj if isinstance(obj, str) else json.dumps(obj))
    return f


def refused(tmp_path, obj, needle):
    f = write(tmp_path, obj)
    with pytest.raises(ParamFileError) as e:
        load_params_file(f)
    msg = str(e.value)
    assert "\n" not in msg and str(f) in msg and needle in msg, msg
    return msg


def test_unknown_key_names_the_closest_valid_one(tmp_path):
    assert "did you mean 'omega'" in refused(tmp_path, {"m": 2.0, "omgea": 3.0}, "unknown parameter 'omgea'")
    assert "did you mean 'gamma'" in refused(tmp_path, {"gama": -100}, "unknown parameter 'gama'")
    msg = refused(tmp_path, {"mass": 2}, "unknown parameter 'mass'")
    assert "allowed: l0, m, g" in msg  # no close match: the allowed keys


@pytest.mark.parametrize("value, kind", [(True, "a bool"), ("heavy", "a string"), ([1, 2], "a list"),
                                         ({"v": 1}, "an object"), (None, "null")])
def test_wrong_type_is_refused(tmp_path, value, kind):
    refused(tmp_path, {"m": value}, f"m must be a number (SI units), got {kind}")


def test_other_typed_fields(tmp_path):
    refused(tmp_path, {"slack": 1}, "slack must be true or false")
    refused(tmp_path, {"tension_model": "cubic"}, "allowed linear, conservation")
    refused(tmp_path, {"S_fit": [1, 2]}, "S_fit must be null or a list of 4 numbers")
    refused(tmp_path, {"S_fit": [1, 2, "x", 4]}, "S_fit[2] must be a number")
    refused(tmp_path, '{"m": NaN}', "NaN is not a number in strict JSON")
    refused(tmp_path, '{"m": 1e999}', "must be a finite number")


@pytest.mark.parametrize("obj, needle", [({"A": 1e6}, "Controller.A = 1e+06 is out of range"),
                                         ({"m": -1.0}, "Pendulum.m = -1 is out of range"),
                                         ({"gamma": 5.0}, "MPA.gamma = 5 is out of range"),
                                         ({"braid_angle": 1.2}, "MPA.braid_angle")])
def test_out_of_range_is_refused(tmp_path, obj, needle):
    refused(tmp_path, obj, needle)


@pytest.mark.parametrize("obj, needle", [([1], "expected a JSON object of parameters, got a list"),
                                         (3, "got int"), ('"x"', "got a string"),
                                         ({"params": [1]}, "'params' must be an object"),
                                         ({"params": {}, "omega": 1.0}, "'omega' is beside 'params'"),
                                         ("{not json", "not valid JSON")])
def test_not_a_parameter_object(tmp_path, obj, needle):
    refused(tmp_path, obj, needle)


def test_directory_missing_file_and_npz(tmp_path):
    with pytest.raises(ParamFileError, match="is a folder"):
        load_params_file(tmp_path)
    with pytest.raises(ParamFileError, match="no such file"):
        load_params_file(tmp_path / "nope.json")
    p = Params().replace(gamma=-120.0, omega=1.5)
    np.savez(tmp_path / "run.npz", params_json=json.dumps(p.to_dict()))
    got, given = load_params_file(tmp_path / "run.npz")
    assert float(got.mpa.gamma) == -120.0 and float(got.controller.omega) == 1.5 and "omega" in given
    np.savez(tmp_path / "bare.npz", x=np.zeros(2))
    with pytest.raises(ParamFileError, match="holds no params_json"):
        load_params_file(tmp_path / "bare.npz")


def test_special_and_hostile_files_are_one_line_errors(tmp_path):
    """A device, a pipe, an oversized file, JSON nested past the interpreter's recursion limit and integers
    beyond a float or past Python's digit limit: each a ParamFileError naming the file, never a hang, a
    read until memory runs out, a RecursionError or an OverflowError."""
    import os

    from mpajax._paramfile import MAX_PARAMS_BYTES

    fifo = tmp_path / "fifo.json"
    os.mkfifo(fifo)  # opening it would wait for a writer forever
    for path, needle in ((Path("/dev/zero"), "not a regular file"), (fifo, "not a regular file"),
                         (fifo.with_suffix(".npz"), "no such file")):
        with pytest.raises(ParamFileError, match=needle):
            load_params_file(path)
    os.mkfifo(tmp_path / "fifo.npz")
    with pytest.raises(ParamFileError, match="not a regular file"):
        load_params_file(tmp_path / "fifo.npz")
    cases = {"big.json": ('{"m": 1' + " " * MAX_PARAMS_BYTES + "}", "larger than 4 MiB"),
             "nested.json": ("[" * 100_000 + "]" * 100_000, "nested too deeply"),
             "digits.json": ('{"m": ' + "1" * 5000 + "}", "not a usable JSON number"),
             "overflow.json": ('{"m": ' + "1" * 400 + "}", "m = a 400-digit integer must be a finite number"),
             "float.json": ('{"m": 1e400}', "must be a finite number")}
    for name, (text, needle) in cases.items():
        (tmp_path / name).write_text(text)
        with pytest.raises(ParamFileError, match=needle) as e:
            load_params_file(tmp_path / name)
        assert str(e.value).startswith(str(tmp_path / name)) and "\n" not in str(e.value)


def test_round_trip_and_derived_keys(tmp_path):
    p = Params().replace(gamma=-80.0, braid_angle=0.45, S_fit=(1e-4, 2e-3, 30.0, -1.0))
    d = p.to_dict()
    got, _ = load_params_file(write(tmp_path, {"params": d, "fit": {"rms": 1.0}}))  # identify --out form
    assert got.to_dict() == d
    d["S1"] = d["S1"] * 2  # a derived value edited by hand: it would have no effect, so it is refused
    refused(tmp_path, d, "S1 = ")
    d = Params().to_dict() | {"I": 1.0}
    refused(tmp_path, d, "I = 1 is derived from the other values")


def test_log_without_params_is_refused():
    with pytest.raises(ParamFileError, match="log.csv: the log's metadata holds no 'params'"):
        params_of_log({"config": {}}, "log.csv")
    with pytest.raises(ParamFileError, match="metadata 'params': unknown parameter 'omgea'"):
        params_of_log({"params": {"omgea": 1.0}}, "log.csv")
    assert float(params_of_log({"params": {"omega": 2.0}}, "log.csv").controller.omega) == 2.0


def test_precedence_defaults_file_preset_flags(tmp_path):
    """defaults < file < preset < flags, each layer visible in the result."""
    f = write(tmp_path, {"omega": 1.0, "sigma": 0.02, "phi0": 0.3, "gamma": -90.0, "A": 0.06e6})
    file = load_params_file(f)
    # The file alone is a whole run: it holds omega, sigma and phi0.
    p, t = resolve_run(file=file)
    assert (float(p.controller.omega), float(p.controller.sigma), float(p.controller.phi0)) == (1.0, 0.02, 0.3)
    assert t is None and float(p.pendulum.m) == Params().pendulum.m  # untouched: the default
    # The preset beats the file for what it names; the file's other values stay.
    p, t = resolve_run(file=file, preset="fig7")
    assert float(p.controller.sigma) == PRESETS["fig7"]["sigma"] and t == PRESETS["fig7"]["t_final"]
    assert float(p.mpa.gamma) == -90.0 and float(p.controller.A) == 0.06e6  # fig7 keeps A: the file's
    p, _ = resolve_run(file=file, preset="exp16")
    assert float(p.controller.A) == PRESETS["exp16"]["A"]
    # A flag beats both.
    p, _ = resolve_run(file=file, preset="fig7", flags={"sigma": -0.1, "gamma": -10.0, "phi0": None})
    assert float(p.controller.sigma) == -0.1 and float(p.mpa.gamma) == -10.0
    assert math.isclose(float(p.controller.phi0), PRESETS["fig7"]["phi0"])


def test_run_needs_controller_settings_from_some_layer(tmp_path):
    plant = load_params_file(write(tmp_path, {"gamma": -90.0}))
    with pytest.raises(ParamFileError, match="missing: omega, sigma, phi0"):
        resolve_run(file=plant)
    with pytest.raises(ParamFileError, match="missing: phi0"):
        resolve_run(file=plant, flags={"omega": 1.0, "sigma": 0.0})
    p, _ = resolve_run(file=plant, flags={"omega": 1.0, "sigma": 0.0, "phi0": 0.0})
    assert float(p.mpa.gamma) == -90.0
    with pytest.raises(ParamFileError, match="unknown preset 'fig99'"):
        resolve_run(preset="fig99")
