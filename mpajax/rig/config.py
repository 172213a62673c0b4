"""Rig configuration: serial settings, timing, safety limits, sensor calibration, virtual-rig plant.

``DEFAULTS`` are the built-in values; the template ``rig.toml`` shipped beside this module (``mpajax rig
--write-config FILE`` writes it; ``hardware/rig.toml`` is the same file) holds the same values (tests keep them
equal) and suits the virtual rig. A config file may give any subset; every key is checked for type and
range and an error names the key and what is allowed. Calibration maps raw firmware counts to SI:
value = scale * (counts - zero).
"""

from __future__ import annotations

import math
import stat
import tomllib
from dataclasses import dataclass
from pathlib import Path

from .._numbers import parse_pressure

__all__ = ["RigConfig", "ConfigError", "DEFAULTS", "load_config", "template_text", "P_REGULATOR_MAX_MPA",
           "MAX_CONFIG_BYTES"]

P_REGULATOR_MAX_MPA = 0.9  # SMC ITV1050 full scale
MAX_CONFIG_BYTES = 1 << 20  # a config is a few kB: more is not one (and /dev/zero would be read until memory ends)


class ConfigError(ValueError):
    """A bad rig configuration value (one line: the key, the value, what is allowed)."""


# section -> key -> (default, lo, hi, lo_open, unit). Integers are those whose default is an int.
_SPEC: dict[str, dict[str, tuple]] = {
    "serial": {
        "baudrate": (115200, 1200, 2_000_000, False, "baud"),
        "hello_timeout": (3.0, 0.1, 30.0, False, "s"),
        "hello_request_after": (1.0, 0.0, 30.0, False, "s"),
    },
    "timing": {
        "sample_rate": (100.0, 1.0, 1000.0, False, "Hz"),
        "sensor_timeout": (0.1, 0.005, 5.0, False, "s"),
        "max_seq_gap": (10, 0, 1000, False, "frames"),
    },
    "safety": {
        "p_max": (0.3, 0.0, P_REGULATOR_MAX_MPA, True, "MPa"),
        "theta_min": (-1.4, -math.pi, math.pi, False, "rad"),
        "theta_max": (1.4, -math.pi, math.pi, False, "rad"),
        "tension_min": (-300.0, -1e4, 1e4, False, "N"),
        "tension_max": (900.0, -1e4, 1e4, False, "N"),
        "max_vented_share": (0.01, 0.0, 1.0, False, "(fraction of samples)"),
        "pressure_tolerance": (0.05, 0.0, P_REGULATOR_MAX_MPA, True, "MPa"),
        "pressure_error_time": (1.0, 0.01, 3600.0, False, "s"),
    },
    "adc": {
        "volts_per_count": (5.0 / 1024 / 4, 0.0, 1.0, True, "V/count"),
        "max_count": (4092, 1, 65535, False, "counts"),
    },
    "load_cell_1": {
        "newton_per_count": (980.665 / 2.0 * 5.0 / 1024 / 4, 0.0, 100.0, True, "N/count"),
        "zero_count": (2048.0, 0.0, 65535.0, False, "counts"),
    },
    "load_cell_2": {
        "newton_per_count": (980.665 / 2.0 * 5.0 / 1024 / 4, 0.0, 100.0, True, "N/count"),
        "zero_count": (2048.0, 0.0, 65535.0, False, "counts"),
    },
    "potentiometer": {
        "rad_per_count": (math.radians(333.0) / 4096, -1.0, 1.0, False, "rad/count"),
        "zero_count": (2048.0, 0.0, 65535.0, False, "counts"),
    },
    "regulator": {
        "setpoint_mpa_per_volt": (0.18, 0.0, 10.0, True, "MPa/V"),
        "monitor_mpa_per_volt": (0.225, 0.0, 10.0, True, "MPa/V"),
        "monitor_zero_volt": (1.0, 0.0, 5.0, False, "V"),
    },
    "dac": {
        "volts_per_count": (5.0 / 1023, 0.0, 1.0, True, "V/count"),
        "max_code": (1023, 1, 65535, False, "counts"),
    },
    "virtual": {
        "regulator_tau": (0.05, 0.0, 2.0, True, "s"),
        "plant_rate": (1000.0, 100.0, 20000.0, False, "Hz"),
        "load_cell_noise": (1.5, 0.0, 1000.0, False, "counts rms"),
        "pot_noise": (0.5, 0.0, 1000.0, False, "counts rms"),
        "monitor_noise": (1.0, 0.0, 1000.0, False, "counts rms"),
    },
}

DEFAULTS: dict[str, dict] = {sec: {k: v[0] for k, v in keys.items()} for sec, keys in _SPEC.items()}


@dataclass(frozen=True)
class RigConfig:
    """A validated configuration; ``values[section][key]``. Conversions count <-> SI live here."""

    values: dict
    source: str = "built-in defaults"

    def __getitem__(self, section: str) -> dict:
        return self.values[section]

    # Sensor counts -> SI (Pa, N, rad).
    def tension(self, i: int, counts) -> float:
        c = self.values[f"load_cell_{i}"]
        return c["newton_per_count"] * (counts - c["zero_count"])

    def angle(self, counts) -> float:
        c = self.values["potentiometer"]
        return c["rad_per_count"] * (counts - c["zero_count"])

    def monitor_pressure(self, counts) -> float:
        """Regulator monitor output -> measured pressure, Pa (ITV1050 monitor: 1-5 V for 0-0.9 MPa)."""
        r, a = self.values["regulator"], self.values["adc"]
        return 1e6 * r["monitor_mpa_per_volt"] * (counts * a["volts_per_count"] - r["monitor_zero_volt"])

    # Set-points: Pa <-> DAC code.
    def code_for(self, p_pa: float) -> int:
        """DAC code of a set-point in Pa (rounded, clipped to [0, max_code]; no safety limit: the bridge
        uses ``sample.setpoint_code``, which clamps to ``p_max_code``); p must be finite."""
        if not math.isfinite(p_pa):
            raise ValueError(f"set-point {p_pa!r} Pa is not finite")
        d, r = self.values["dac"], self.values["regulator"]
        code = round(p_pa * 1e-6 / r["setpoint_mpa_per_volt"] / d["volts_per_count"])
        return int(min(max(code, 0), d["max_code"]))

    def pressure_for(self, code: int) -> float:
        """Set-point in Pa that a DAC code asks the regulator for."""
        d, r = self.values["dac"], self.values["regulator"]
        return 1e6 * code * d["volts_per_count"] * r["setpoint_mpa_per_volt"]

    @property
    def p_max_pa(self) -> float:
        return 1e6 * self.values["safety"]["p_max"]

    @property
    def p_max_code(self) -> int:
        """The largest DAC code whose set-point (``pressure_for``) is at or below ``safety.p_max``."""
        top, p_max = self.values["dac"]["max_code"], self.p_max_pa
        c = self.code_for(p_max)
        while c > 0 and self.pressure_for(c) > p_max:
            c -= 1
        while c < top and self.pressure_for(c + 1) <= p_max:
            c += 1
        return c

    def to_dict(self) -> dict:
        return {sec: dict(keys) for sec, keys in self.values.items()}


def _check_value(where: str, sec: str, key: str, value):
    default, lo, hi, lo_open, unit = _SPEC[sec][key]
    name = f"{where}: {sec}.{key}"
    lo_s = "(" if lo_open else "["
    allowed = f"{lo_s}{lo:g}, {hi:g}] {unit}"
    shown = value
    if unit == "MPa" and isinstance(value, str | int | float) and not isinstance(value, bool):
        # A pressure: a number in MPa, or a string with its unit ("300kPa", "0.3MPa", "300000Pa"); below
        # 1 kPa is refused as a unit mistake (parse_pressure).
        try:
            value = parse_pressure(value, bare_unit="MPa") / 1e6
        except ValueError as e:
            raise ConfigError(f"{name} = {shown!r}: {e}; allowed {allowed}") from None
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{name} = {shown!r} must be an integer in {allowed}")
    elif isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{name} = {shown!r} must be a number in {allowed}")
    v = float(value)
    if not math.isfinite(v) or (v <= lo if lo_open else v < lo) or v > hi:
        raise ConfigError(f"{name} = {shown!r} is out of range: allowed {allowed}")
    return value if isinstance(default, int) else v


def make_config(overrides: dict | None = None, where: str = "config") -> RigConfig:
    """Defaults updated by ``overrides`` ({section: {key: value}}), every value validated."""
    values = {sec: dict(keys) for sec, keys in DEFAULTS.items()}
    for sec, keys in (overrides or {}).items():
        if sec not in _SPEC:
            raise ConfigError(f"{where}: unknown section [{sec}]: allowed {', '.join(_SPEC)}")
        if not isinstance(keys, dict):
            raise ConfigError(f"{where}: {sec} must be a table [{sec}] of keys")
        for key, value in keys.items():
            if key not in _SPEC[sec]:
                raise ConfigError(f"{where}: unknown key {sec}.{key}: allowed {', '.join(_SPEC[sec])}")
            values[sec][key] = _check_value(where, sec, key, value)
    if values["potentiometer"]["rad_per_count"] == 0:
        raise ConfigError(f"{where}: potentiometer.rad_per_count = 0 is not allowed: give a non-zero value in "
                          "[-1, 1] rad/count")
    s = values["safety"]
    if not s["theta_min"] < s["theta_max"]:
        raise ConfigError(f"{where}: safety.theta_min = {s['theta_min']:g} must be below "
                          f"safety.theta_max = {s['theta_max']:g} rad")
    if not s["tension_min"] < s["tension_max"]:
        raise ConfigError(f"{where}: safety.tension_min = {s['tension_min']:g} must be below "
                          f"safety.tension_max = {s['tension_max']:g} N")
    return RigConfig(values, where)


def template_text() -> str:
    """The config template shipped with the package (``mpajax/rig/rig.toml``): the built-in values, commented."""
    from importlib.resources import files

    return files(__package__).joinpath("rig.toml").read_text(encoding="utf-8")


def load_config(path: str | Path | None) -> RigConfig:
    """The built-in defaults (``path`` None) or a TOML file over them. Only a regular file of at most
    ``MAX_CONFIG_BYTES`` is read (not a device, pipe or socket). OSError other than a missing file is the
    caller's to report."""
    if path is None:
        return make_config()
    path = Path(path)
    try:
        st = path.stat()
    except FileNotFoundError:
        raise ConfigError(f"--config {path}: no such file") from None
    if not stat.S_ISREG(st.st_mode):
        raise ConfigError(f"--config {path}: not a regular file (a device, pipe or socket): give a TOML file")
    with open(path, "rb") as fh:
        raw = fh.read(MAX_CONFIG_BYTES + 1)
    if len(raw) > MAX_CONFIG_BYTES:
        raise ConfigError(f"--config {path}: larger than {MAX_CONFIG_BYTES >> 20} MiB, too large for a rig config "
                          "(a few kB of TOML)")
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"--config {path}: not valid TOML ({e})") from None
    return make_config(data, str(path))
