import math

import pytest

from mpajax._numbers import parse_list, parse_number, parse_range


@pytest.mark.parametrize("text,value", [
    ("0.2pi", 0.2 * math.pi), ("pi/2", math.pi / 2), ("-0.075", -0.075), ("-0.2pi", -0.2 * math.pi),
    ("2*pi", 2 * math.pi), ("pi", math.pi), ("-3pi/4", -0.75 * math.pi), ("1e-3", 1e-3), (".5", 0.5),
    ("+2", 2.0), ("PI/4", math.pi / 4), ("0", 0.0),
])
def test_parse_number(text, value):
    assert parse_number(text) == pytest.approx(value, rel=1e-15)


@pytest.mark.parametrize("text", ["", "abc", "pi pi", "2pi3", "1/0", "nan", "inf", "--1", "*pi", "1e999"])
def test_parse_number_rejects(text):
    with pytest.raises(ValueError, match="number|zero|finite"):
        parse_number(text)


def test_ranges_and_lists():
    assert parse_range("-2pi:2pi:5") == pytest.approx((-2 * math.pi, 2 * math.pi, 5))
    assert parse_range("0.1:0.1:1") == (0.1, 0.1, 1)
    assert parse_list("0,pi/2,pi") == pytest.approx([0, math.pi / 2, math.pi])
    for bad, msg in [("1:0:5", "empty range"), ("0:1:0", ">= 1"), ("0:1", "LO:HI:N"), ("0:1:x", "integer"),
                     ("0:1:1", "LO == HI")]:
        with pytest.raises(ValueError, match=msg):
            parse_range(bad)
    with pytest.raises(ValueError, match="list"):
        parse_list("0,,1")


@pytest.mark.parametrize("text,pa", [("75kPa", 75e3), ("0.075MPa", 75e3), ("75000Pa", 75e3), ("75 kpa", 75e3),
                                     ("0.3 MPa", 3e5), ("1e5", 1e5), ("75000", 75e3), ("1000", 1e3), ("0Pa", 0.0)])
def test_parse_pressure(text, pa):
    from mpajax._numbers import parse_pressure

    assert parse_pressure(text) == pytest.approx(pa, rel=1e-15)


@pytest.mark.parametrize("text,words", [
    ("0.075", ["'0.075' without a unit is read as 0.075 Pa", "below 1 kPa", "75kPa", "0.075MPa"]),
    ("999", ["below 1 kPa"]), ("0", ["below 1 kPa"]), ("-5", ["below 1 kPa"]),
    ("3bar", ["unknown pressure unit 'bar'", "Pa, kPa or MPa"]), ("kPa", ["not a pressure"]),
    ("inf", ["not a pressure"]), ("1e999kPa", ["not a finite pressure"]),
])
def test_parse_pressure_refuses_a_bare_number_below_1_kpa_naming_the_unit(text, words):
    from mpajax._numbers import parse_pressure

    with pytest.raises(ValueError) as e:
        parse_pressure(text)
    for w in words:
        assert w in str(e.value)


def test_pressure_flags_take_units_and_refuse_a_bare_mpa_value(capsys):
    from mpajax.cli import main

    assert main(["simulate", "--preset", "exp16", "--A", "0.075", "--t-final", "0.1"]) == 2  # before any solve
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--A" in err[0] and "read as 0.075 Pa" in err[0] and "0.075MPa" in err[0]
    for cmd in (["sweep", "--omega", "0:1:2", "--sigma", "0:1:2", "--phi0", "0"], ["stability", "--omega", "1",
                                                                                   "--sigma", "0"]):
        assert main([*cmd, "--A", "0.08"]) == 2 and "below 1 kPa" in capsys.readouterr().err
    from mpajax.cli.main import build_parser

    for cmd in (["simulate", "--preset", "exp16"], ["rig", "--port", "x"]):
        assert build_parser().parse_args([*cmd, "--A", "0.075MPa"]).A == pytest.approx(75e3, rel=1e-15)
