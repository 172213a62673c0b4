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
