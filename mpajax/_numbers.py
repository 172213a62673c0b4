"""Parsing of user-typed numbers with pi: ``0.2pi``, ``pi/2``, ``-3pi/4``, ``2*pi``, ``-0.075``; and of
pressures with a unit: ``75kPa``, ``0.075MPa``, ``75000Pa``."""

from __future__ import annotations

import argparse
import math
import re

__all__ = ["parse_number", "parse_range", "parse_list", "parse_pressure", "PRESSURE_UNITS", "MIN_BARE_PRESSURE",
           "number", "pressure"]

_NUM = r"(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?"
_EXPR = re.compile(rf"^\s*([+-]?)\s*({_NUM})?\s*(\*?\s*pi)?\s*(?:/\s*({_NUM}))?\s*$", re.IGNORECASE)


def parse_number(text: str) -> float:
    """A finite float from ``[sign][number][pi][/number]``; raises ValueError naming the input."""
    m = _EXPR.match(str(text))
    if not m or (m.group(2) is None and m.group(3) is None):
        raise ValueError(f"{text!r} is not a number: use e.g. -0.075, 1e-3, 0.2pi, pi/2, -3pi/4")
    sign, coef, has_pi, div = m.groups()
    if has_pi and has_pi.startswith("*") and coef is None:
        raise ValueError(f"{text!r} is not a number: use e.g. -0.075, 1e-3, 0.2pi, pi/2, -3pi/4")
    val = float(coef) if coef is not None else 1.0
    if has_pi:
        val *= math.pi
    if div is not None:
        d = float(div)
        if d == 0:
            raise ValueError(f"{text!r} divides by zero")
        val /= d
    val = -val if sign == "-" else val
    if not math.isfinite(val):
        raise ValueError(f"{text!r} is not a finite number")
    return val


def parse_range(text: str) -> tuple[float, float, int]:
    """``LO:HI:N`` -> (lo, hi, n), n >= 1 points; n = 1 needs lo == hi; lo < hi otherwise."""
    parts = str(text).split(":")
    if len(parts) != 3:
        raise ValueError(f"{text!r} is not a range: use LO:HI:N, e.g. -2pi:2pi:201")
    lo, hi = parse_number(parts[0]), parse_number(parts[1])
    try:
        n = int(parts[2])
    except ValueError:
        raise ValueError(f"{text!r}: N = {parts[2]!r} must be an integer >= 1") from None
    if n < 1:
        raise ValueError(f"{text!r}: N = {n} must be an integer >= 1")
    if n == 1 and lo != hi:
        raise ValueError(f"{text!r}: a 1-point range needs LO == HI")
    if n > 1 and not lo < hi:
        raise ValueError(f"{text!r}: LO must be below HI for N > 1 (empty range)")
    return lo, hi, n


def parse_list(text: str) -> list[float]:
    """``P[,P...]`` -> list of floats."""
    items = [s for s in str(text).split(",")]
    if not items or any(not s.strip() for s in items):
        raise ValueError(f"{text!r} is not a list: use P[,P...], e.g. 0,pi/2,pi")
    return [parse_number(s) for s in items]


PRESSURE_UNITS = {"pa": ("Pa", 1.0), "kpa": ("kPa", 1e3), "mpa": ("MPa", 1e6)}  # case-insensitive
MIN_BARE_PRESSURE = 1e3  # Pa: a bare number below this is taken for a unit mistake (0.075 meant as MPa)
_PRESSURE = re.compile(rf"^\s*([+-]?\s*{_NUM})\s*([A-Za-z]*)\s*$")


def parse_pressure(text, bare_unit: str = "Pa") -> float:
    """A pressure in Pa from ``75kPa``, ``0.075MPa``, ``75000Pa`` (unit case-insensitive, space allowed),
    or a bare number in ``bare_unit``. A bare number whose pressure is below 1 kPa is refused: the paper's
    pressures are 0.05-0.3 MPa, so ``0.075`` read as Pa would be a silent unit mistake. Raises ValueError
    naming the input and the units."""
    eg = "e.g. 75kPa, 0.075MPa or 75000Pa"
    if isinstance(text, bool):
        raise ValueError(f"{text!r} is not a pressure: give a number with a unit, {eg}")
    if isinstance(text, int | float):
        value, unit = float(text), ""
    else:
        m = _PRESSURE.match(str(text))
        if not m:
            raise ValueError(f"{text!r} is not a pressure: give a number with a unit, {eg}")
        value, unit = float(m.group(1).replace(" ", "")), m.group(2)
    if unit and unit.lower() not in PRESSURE_UNITS:
        raise ValueError(f"{text!r}: unknown pressure unit {unit!r}; use Pa, kPa or MPa, {eg}")
    if not math.isfinite(value):
        raise ValueError(f"{text!r} is not a finite pressure")
    name, scale = PRESSURE_UNITS[(unit or bare_unit).lower()]
    pa = value * scale
    if not unit and pa < MIN_BARE_PRESSURE:
        raise ValueError(f"{text!r} without a unit is read as {value:g} {name}, below 1 kPa: give the unit, {eg}")
    return pa


def number(text: str) -> float:
    """argparse type of every numeric flag: ``-0.075``, ``1e-3``, ``0.2pi``, ``pi/2``, ``-3pi/4``."""
    try:
        return parse_number(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def pressure(text: str) -> float:
    """argparse type of a pressure flag, in Pa: ``75kPa``, ``0.075MPa``, ``75000Pa``; a bare number is Pa
    and must be >= 1 kPa (``--A 0.075``, the paper's MPa without its unit, is refused naming the unit)."""
    try:
        return parse_pressure(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
