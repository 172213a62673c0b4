"""Rig configuration: built-in values equal the shipped template and hardware/rig.toml, `rig --write-config`
writes the template; bad values and files that are not configs get one clear line; conversions."""

import math
import tomllib
from pathlib import Path

import pytest

from mpajax.cli import main
from mpajax.rig.config import DEFAULTS, ConfigError, load_config, make_config, template_text

RIG_TOML = Path(__file__).resolve().parents[1] / "hardware" / "rig.toml"


def test_builtin_defaults_equal_the_shipped_template_and_hardware_rig_toml():
    """The template in the package (what `--write-config` writes) is hardware/rig.toml, byte for byte, and
    holds exactly the values `mpajax rig` uses without --config."""
    assert template_text() == RIG_TOML.read_text()
    from_file = tomllib.loads(template_text())
    assert from_file == DEFAULTS  # same sections, keys and values
    for sec, keys in DEFAULTS.items():
        for key, value in keys.items():
            assert type(from_file[sec][key]) is type(value), f"{sec}.{key}"
    assert load_config(RIG_TOML).to_dict() == load_config(None).to_dict()


def test_write_config_writes_the_template_and_keeps_an_existing_file(tmp_path, capsys):
    path = tmp_path / "my-rig.toml"
    assert main(["rig", "--write-config", str(path)]) == 0  # no --port needed
    assert path.read_text() == template_text()
    assert load_config(path).to_dict() == load_config(None).to_dict()
    assert f"--config {path}" in capsys.readouterr().err
    path.write_text("[safety]\np_max = 0.2\n")  # the user's calibration
    assert main(["rig", "--write-config", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "exists; give --force to overwrite it" in err[0]
    assert path.read_text() == "[safety]\np_max = 0.2\n"
    assert main(["rig", "--write-config", str(path), "--force"]) == 0 and path.read_text() == template_text()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["my-rig.toml"]  # no temporary left
    assert main(["rig", "--write-config", str(tmp_path)]) == 2 and "is a folder" in capsys.readouterr().err
    assert main(["rig"]) == 2
    assert "--port is required" in capsys.readouterr().err


def test_a_config_that_is_not_a_small_regular_file_is_refused_at_once(tmp_path, capsys):
    """/dev/zero would be read until memory runs out; an oversized file is not a config either; a name too
    long is the system's one-line reason."""
    big = tmp_path / "big.toml"
    big.write_text("# padding\n" * 200_000)  # 2 MB of comments
    for path, words in (("/dev/zero", "not a regular file"), (str(big), "larger than 1 MiB"),
                        (str(tmp_path / ("x" * 300 + ".toml")), "File name too long")):
        assert main(["rig", "--port", "/dev/null", "--config", path]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"--config {path}" in err[0] and words in err[0], err


@pytest.mark.parametrize("text, words", [
    ("[safety]\np_max = 1.2\n", ["safety.p_max = 1.2", "out of range", "(0, 0.9] MPa"]),
    ("[safety]\np_max = 0\n", ["safety.p_max = 0", "(0, 0.9] MPa"]),
    ("[safety]\np_max = 'high'\n", ["safety.p_max = 'high'", "not a pressure", "75kPa"]),
    ("[safety]\np_max = 0.0005\n", ["safety.p_max = 0.0005", "read as 0.0005 MPa, below 1 kPa", "give the unit"]),
    ("[safety]\np_max = '1200kPa'\n", ["safety.p_max = '1200kPa'", "out of range", "(0, 0.9] MPa"]),
    ("[safety]\np_max = '3bar'\n", ["unknown pressure unit 'bar'", "Pa, kPa or MPa"]),
    ("[safety]\ntension_min = 10.0\ntension_max = 5.0\n", ["tension_min = 10 must be below", "tension_max = 5"]),
    ("[timing]\nmax_seq_gap = 2.5\n", ["timing.max_seq_gap", "must be an integer"]),
    ("[serial]\nbaudrate = 115200.5\n", ["serial.baudrate", "must be an integer", "[1200, 2e+06] baud"]),
    ("[timing]\nsensor_timeout = -1\n", ["timing.sensor_timeout = -1", "[0.005, 5] s"]),
    ("[safety]\ntheta_min = 1.0\ntheta_max = 0.5\n", ["theta_min = 1 must be below", "theta_max = 0.5"]),
    ("[safety]\npmax = 0.2\n", ["unknown key safety.pmax", "allowed p_max, theta_min, theta_max"]),
    ("[safty]\np_max = 0.2\n", ["unknown section [safty]", "allowed serial"]),
    ("[potentiometer]\nrad_per_count = 0\n", ["potentiometer.rad_per_count = 0", "non-zero"]),
    ("[safety\n", ["not valid TOML"]),
])
def test_bad_config_values_name_the_key_and_the_allowed_range(tmp_path, text, words):
    path = tmp_path / "rig.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_config(path)
    msg = str(e.value)
    assert "\n" not in msg and str(path) in msg
    for w in words:
        assert w in msg


def test_cli_reports_a_bad_config_in_one_line_with_exit_code_2(tmp_path, capsys):
    path = tmp_path / "rig.toml"
    path.write_text("[safety]\np_max = 2.0\n")
    assert main(["rig", "--port", "/dev/null", "--config", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "safety.p_max = 2.0" in err[0] and "(0, 0.9] MPa" in err[0]
    assert main(["virtual-rig", "--config", str(tmp_path / "missing.toml")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_cli_rejects_bad_rig_flags(capsys):
    assert main(["virtual-rig", "--drop", "1.5"]) == 2
    assert "--drop 1.5: must be a probability in [0, 1]" in capsys.readouterr().err
    assert main(["virtual-rig", "--speed", "-2"]) == 2
    assert "--speed -2" in capsys.readouterr().err
    assert main(["rig", "--port", "/nonexistent/port", "--duration", "5"]) == 2
    assert "--port /nonexistent/port: cannot open it" in capsys.readouterr().err


@pytest.mark.parametrize("text", ["0.075", "'75kPa'", "'0.075MPa'", "'75000Pa'", "'75 kpa'"])
def test_a_pressure_in_the_config_takes_a_unit(tmp_path, text):
    path = tmp_path / "rig.toml"
    path.write_text(f"[safety]\np_max = {text}\n")
    assert load_config(path)["safety"]["p_max"] == pytest.approx(0.075, rel=1e-12)  # stored in MPa


def test_partial_config_keeps_other_defaults(tmp_path):
    path = tmp_path / "rig.toml"
    path.write_text("[safety]\np_max = 0.2\n")
    cfg = load_config(path)
    assert cfg["safety"]["p_max"] == 0.2 and cfg["safety"]["theta_max"] == DEFAULTS["safety"]["theta_max"]
    assert cfg["dac"] == DEFAULTS["dac"]


def test_conversions():
    cfg = make_config()
    assert cfg.tension(1, 2048) == 0.0
    assert cfg.tension(2, 2048 + 100) == pytest.approx(100 * 980.665 / 2 * 5 / 4096)
    assert cfg.angle(2048) == 0.0
    assert cfg.monitor_pressure(round(1.0 / cfg["adc"]["volts_per_count"])) == pytest.approx(0.0, abs=300)  # 1 V
    assert cfg.monitor_pressure(4096) == pytest.approx(0.9e6)  # 5 V -> 0.9 MPa
    assert cfg.code_for(0.9e6) == 1023 and cfg.code_for(5e6) == 1023 and cfg.code_for(-1.0) == 0
    assert cfg.pressure_for(cfg.code_for(0.15e6)) == pytest.approx(0.15e6, abs=0.9e6 / 1023)
    with pytest.raises(ValueError, match="not finite"):
        cfg.code_for(math.nan)
