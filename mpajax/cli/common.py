"""What every subcommand shares: the error type, the number parser, one group of parameter flags and the
one way they become a :class:`mpajax.Params` (docs/cli.md).

Bad input: one line ``mpajax: error: ...`` on stderr and exit code 2; no output file is written. This module
imports no JAX: ``mpajax --help`` builds every parser from it; the model loads when a subcommand runs.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from .._numbers import number, parse_number, parse_pressure, pressure

__all__ = ["EXIT_USAGE", "UsageError", "Parser", "number", "pressure", "key_value", "add_param_flags",
           "add_run_flags", "add_output_flags", "base_params", "load_params_file", "params_file", "params_from_args",
           "plant_from_args",
           "resolve_params", "check_out", "check_out_dir", "add_limit_flags", "print_json",
           "join_negative_values", "PRESSURE_KEYS", "SETTINGS_FLAGS", "add_solver_flags", "settings_from_args"]

EXIT_USAGE = 2


class UsageError(Exception):
    """Bad user input; reported on one line with exit code 2."""


class Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, not usage + message
        raise UsageError(message)


# Parameter fields whose value is a pressure: through --set they take a unit exactly as --A does
# (parse_pressure: 75kPa, 0.075MPa, 75000Pa; a bare number is Pa and must be >= 1 kPa). Every other field
# is a plain number with pi allowed (angles: --set braid_angle=25*pi/180, --set phi0=pi/2).
PRESSURE_KEYS = ("A", "C1", "C2")


def key_value(text: str) -> tuple[str, float]:
    """argparse type of ``--set KEY=VALUE``: a pressure key (``PRESSURE_KEYS``) with its unit, any other
    key a number (pi allowed)."""
    key, sep, val = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"{text!r} is not KEY=VALUE (e.g. C1=200kPa, braid_angle=25*pi/180)")
    try:
        return key, (parse_pressure(val) if key in PRESSURE_KEYS else parse_number(val))
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"{key}: {e}") from None


# The parameter flags, each written once: (flag, argparse keywords). Defaults are None so that a flag
# overrides --params / --preset only when given; the help says what applies otherwise.
_PARAM_FLAGS: dict[str, dict] = {
    "--params": dict(type=Path, metavar="FILE",
                     help="JSON parameter file: SI keys of Params.to_dict (an .npz's params_json or `mpajax "
                          "identify --out`); default: the built-in parameters (docs/model.md)"),
    "--set": dict(action="append", default=[], metavar="KEY=VALUE", type=key_value,
                  help="any other parameter field in SI units, repeatable, e.g. --set braid_angle=25*pi/180 "
                       "--set C1=200kPa; a pressure (A, C1, C2) takes its unit as --A does; default: none"),
    "--A": dict(type=pressure, help="pressure amplitude with its unit, e.g. 75kPa, 0.075MPa or 75000Pa (a bare "
                                    "number is Pa and must be >= 1 kPa; P = A (1 - sin phi), peak 2A <= 0.9 MPa); "
                                    "default: the --params file's or the preset's, else 80kPa"),
    "--gamma": dict(type=number, help="MPA velocity coefficient, N s/m (<= 0); default: the --params file's, "
                                      "else -150 N s/m"),
    "--tension-model": dict(choices=["linear", "conservation"],
                            help="tension model: linear = Eq. 18, conservation = Eq. 14; default: the --params "
                                 "file's, else linear"),
    "--slack": dict(action=argparse.BooleanOptionalAction, default=None,
                    help="clamp each tension at 0 N (an MPA cannot push); default: the --params file's, else off"),
}
_RUN_FLAGS: dict[str, dict] = {  # flag -> argparse keywords
    "--omega": dict(type=number, help="intrinsic angular velocity, rad/s (e.g. 0.2pi); default: the preset's"),
    "--sigma": dict(type=number, help="feedback gain, rad/(s N) (e.g. -0.075); default: the preset's"),
    "--phi0": dict(type=number, help="initial phase difference phi1 - phi2, rad (e.g. pi/2); default: the "
                                     "preset's"),
}


def add_param_flags(p, *flags: str, helps: dict[str, str] | None = None):
    """Add the shared parameter flags (all of them when ``flags`` is empty) to parser ``p``.

    ``helps`` replaces the help of a flag whose meaning a subcommand narrows (e.g. identify's --params).
    """
    for flag in flags or tuple(_PARAM_FLAGS):
        kw = dict(_PARAM_FLAGS[flag])
        if helps and flag in helps:
            kw["help"] = helps[flag]
        p.add_argument(flag, **kw)


def add_run_flags(p, *names: str, preset: bool = True, required: bool = False,
                  preset_help: str = "a named run of the paper (sets omega, sigma, phi0, A and the duration)"):
    """--preset and the controller's --omega, --sigma, --phi0 (all three when ``names`` is empty): which run.
    ``required``: the named flags must be given (a subcommand without presets)."""
    if preset:
        from .._presets import PRESETS  # a plain table: no JAX

        p.add_argument("--preset", choices=sorted(PRESETS), help=preset_help + "; default: none")
    for flag in names or tuple(_RUN_FLAGS):
        kw = dict(_RUN_FLAGS[flag])
        if required:
            kw.update(required=True, help=kw["help"].replace("; default: the preset's", " (required)"))
        p.add_argument(flag, **kw)


def add_output_flags(p, *, json_help: str | None = None, quiet_help: str | None = None):
    """--json (one JSON object on stdout) and --quiet (no progress on stderr), where a subcommand has them."""
    if json_help is not None:
        p.add_argument("--json", action="store_true", help=json_help + "; default: a line of text")
    if quiet_help is not None:
        p.add_argument("--quiet", action="store_true", help=quiet_help + "; default: shown")


def load_params_file(path: Path, flag: str = "--params"):
    """Params from a parameter file through the one loader (:mod:`mpajax._paramfile`: unknown keys, types,
    ranges and derived keys checked; a plain object, ``{"params": {...}}`` as `identify --out` writes, or an
    .npz's ``params_json``)."""
    return params_file(path, flag)[0]


def params_file(path: Path, flag: str = "--params"):
    """(Params, the fields the file sets) of ``--params FILE``; every error is one line naming the flag."""
    from .._paramfile import load_params_file as load

    return load(path, source=f"{flag} {path}")


def base_params(args):
    """Params from ``--params FILE`` when given, else the defaults."""
    from .._params import Params

    return load_params_file(args.params) if getattr(args, "params", None) else Params()


def _flag_values(args, run_flags: bool = True) -> dict:
    """{field: value} of the parameter flags given: --omega, --sigma, --phi0 (unless ``run_flags`` is False:
    a sweep's are grids), --A, --gamma, then --set, --tension-model and --slack."""
    keys = ("omega", "sigma", "phi0", "A", "gamma") if run_flags else ("A", "gamma")
    over = {k: getattr(args, k) for k in keys if getattr(args, k, None) is not None}
    for key, val in getattr(args, "set", None) or []:
        if key in _NOT_NUMBERS:
            raise UsageError(f"--set {key}=...: {_NOT_NUMBERS[key]}")
        over[key] = val
    if getattr(args, "tension_model", None):
        over["tension_model"] = args.tension_model
    if getattr(args, "slack", None) is not None:
        over["slack"] = args.slack
    return over


# Fields --set (a number) cannot give, and where to give them instead.
_NOT_NUMBERS = {"tension_model": "not a number: use --tension-model linear|conservation",
                "slack": "not a number: use --slack or --no-slack",
                "S_fit": "four numbers S1..S4: give them in a --params file ({\"S_fit\": [S1, S2, S3, S4]})"}


def params_from_args(args, base=None, *, run_flags: bool = True):
    """``base`` (default: :func:`base_params`) with every parameter flag that was given applied on top
    (:func:`_flag_values`). The one override merge."""
    base = base_params(args) if base is None else base
    over = _flag_values(args, run_flags)
    return base.replace(**over) if over else base


def plant_from_args(args, base):
    """``base`` with the plant flags given (``--set``, ``--gamma``, ``--slack``) applied: a subcommand whose
    controller settings come from elsewhere (``identify``: from the log). ``--set`` of a controller key
    (omega, sigma, phi0, A) is refused, naming where those come from."""
    over = _flag_values(args, run_flags=False)
    ctrl = [k for k in over if k in ("omega", "sigma", "phi0", "A")]
    if ctrl:
        raise UsageError(f"--set {ctrl[0]}=...: the controller settings (omega, sigma, phi0, A) come from the log "
                         "(or the --params file of a log without them); --set, --gamma and --slack set the plant "
                         "the fit starts from")
    return base.replace(**over) if over else base


def resolve_params(args):
    """Params and t_final of one run, lowest precedence first: defaults < --params FILE < --preset < flags
    (docs/cli.md, "Parameters"). omega, sigma and phi0 must each come from one of them."""
    from .._paramfile import resolve_run

    file = params_file(args.params) if getattr(args, "params", None) else None
    params, t_final = resolve_run(file=file, preset=getattr(args, "preset", None), flags=_flag_values(args))
    if getattr(args, "t_final", None) is not None:
        t_final = args.t_final
    return params, t_final  # None: the settings' default


def check_out(path: Path | None, suffix: str | None, flag: str, *, plot: bool = False):
    """An output file, checked before any work: ends in ``suffix`` (``plot``: a format matplotlib writes), is
    not a folder, lies where this process can write (:func:`mpajax._io.check_output`)."""
    from .._io import check_output

    check_output(path, flag, suffix, plot=plot)


def check_out_dir(path: Path | None, flag: str):
    """An output folder, checked before any work (:func:`mpajax._io.check_output_dir`)."""
    from .._io import check_output_dir

    check_output_dir(path, flag)


# The flag of each Settings field (mpajax._settings), for its error messages.
SETTINGS_FLAGS = {"t_final": "--t-final", "window": "--window", "dt": "--dt", "method": "--method", "step": "--step",
                  "solver": "--solver", "rtol": "--rtol", "atol": "--atol", "max_steps": "--max-steps", "dt0": "--dt0",
                  "two_phase": "--two-phase"}


def add_solver_flags(p):
    """--rtol and --atol of the adaptive solve (defaults: Settings')."""
    from .._settings import Settings

    p.add_argument("--rtol", type=number, help=f"relative tolerance of the solver (1); default: {Settings.rtol:g}")
    p.add_argument("--atol", type=number, help="absolute tolerance of the solver, in the state's units (rad, "
                   f"rad/s); default: {Settings.atol:g}")


def settings_from_args(args, **values):
    """The run's :class:`mpajax.Settings` from the flags a subcommand has (``--rtol``, ``--atol``, ``--dt``,
    ``--method``, ``--step``, ``--two-phase``) and ``values`` it resolved itself (t_final, window); a flag not given
    takes the Settings default. A value out of range is a UsageError naming its flag."""
    from .._settings import Settings, SettingsError

    for field in ("rtol", "atol", "dt", "method", "step"):
        if getattr(args, field, None) is not None:
            values.setdefault(field, getattr(args, field))
    if getattr(args, "two_phase", False):
        values.setdefault("two_phase", True)
    try:
        return Settings.build(None, **values)
    except SettingsError as e:
        flag = lambda field, value: f"{SETTINGS_FLAGS.get(field, field)} {'' if value is None else value}"  # noqa: E731
        raise UsageError(e.words(flag, sep=" ")) from None


def add_limit_flags(p, *, hours: bool = False):
    """--max-memory (and --max-hours): the pre-flight limits' overrides (:mod:`mpajax._limits`)."""
    p.add_argument("--max-memory", type=number, metavar="GB", help="refuse a run whose estimated memory exceeds "
                   "this, GiB; default: the memory the system reports available")
    if hours:
        p.add_argument("--max-hours", type=number, metavar="H", help="refuse a CPU run whose estimated time "
                       "exceeds this, h; default: 12 h")


def print_json(obj):
    """One strict JSON object on stdout (NaN and infinities as null)."""
    from .._io import dumps

    print(dumps(obj))


# A value that starts with a sign and then a digit, a point, pi, or inf/nan: a negative number, pressure
# (-5kPa), range (-2pi:2pi:5) or list (-pi,0), or a malformed one whose own error should be the one shown.
_SIGNED_VALUE = re.compile(r"^-\s*(?:\d|\.\d|pi|inf|nan)", re.IGNORECASE)


def join_negative_values(argv: list[str]) -> list[str]:
    """``--omega -0.2pi`` -> ``--omega=-0.2pi``, ``--A -5kPa`` -> ``--A=-5kPa``: argparse would read the value
    as an option and say "expected one argument". Any long flag followed by a token that starts with a sign
    and a digit, point or pi is joined (no option is spelt that way and no positional takes a number), so the
    value gets its own error (a range error for ``--A -5kPa``, as ``--A=-5kPa`` gives)."""
    out, i = [], 0
    while i < len(argv):
        tok = argv[i]
        nxt = argv[i + 1] if i + 1 < len(argv) else ""
        if tok.startswith("--") and len(tok) > 2 and "=" not in tok and _SIGNED_VALUE.match(nxt):
            out.append(f"{tok}={nxt}")
            i += 2
            continue
        out.append(tok)
        i += 1
    return out
