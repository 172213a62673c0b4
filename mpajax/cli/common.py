"""What every subcommand shares: the error type, the number parser, one group of parameter flags and the
one way they become a :class:`mpajax.Params` (docs/cli.md).

Bad input: one line ``mpajax: error: ...`` on stderr and exit code 2; no output file is written. This module
imports no JAX: ``mpajax --help`` builds every parser from it; the model loads when a subcommand runs.
Progress, notes and warnings go through the ``mpajax`` logger (:data:`log`), which ``main`` sends to stderr
(``--quiet``: warnings only; ``--verbose``: debug lines too).
"""

from __future__ import annotations

import argparse
import contextlib
import difflib
import logging
import math
import os
import re
from pathlib import Path

from .._numbers import number, parse_number, parse_pressure, pressure

__all__ = ["EXIT_USAGE", "EXIT_MAX_STEPS", "UsageError", "Terminated", "stop_signals_raise", "Parser", "number",
           "pressure", "key_value", "add_param_flags",
           "add_run_flags", "add_output_flags", "base_params", "load_params_file", "params_file", "params_from_args",
           "plant_from_args",
           "resolve_params", "check_out", "check_out_dir", "add_limit_flags", "print_json",
           "join_negative_values", "PRESSURE_KEYS", "SETTINGS_FLAGS", "add_solver_flags", "settings_from_args",
           "file_path", "memory", "check_in", "integer", "log", "LogStream", "warn_if_degrees", "unknown_flags",
           "deprecated_flag", "check_run_given", "run_t_final"]

EXIT_USAGE = 2
EXIT_MAX_STEPS = 3  # the run ended: its files are written, but a solve ran out of --max-steps before t_final
log = logging.getLogger("mpajax")


class UsageError(Exception):
    """Bad user input; reported on one line with exit code 2."""


class Terminated(KeyboardInterrupt):
    """A stop signal (SIGTERM, as a batch scheduler sends at its time limit), raised in the main thread where
    Ctrl-C raises KeyboardInterrupt, so that the same cleanup runs; the command ends with exit code 128 +
    ``signum``."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = int(signum)


@contextlib.contextmanager
def stop_signals_raise():
    """While inside: SIGTERM raises :class:`Terminated` in the main thread (a no-op in another thread, where no
    handler can be set); the previous handler is put back after."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def raise_terminated(signum, frame):
        raise Terminated(signum)

    before = signal.signal(signal.SIGTERM, raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, before)


class Parser(argparse.ArgumentParser):
    """One line per error (not usage + message), suggestions for a mistyped choice, and no prefix matching:
    ``--om`` is not taken for ``--omega`` (an abbreviation that runs silently today can mean another flag
    tomorrow)."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message):
        m = re.search(r"invalid choice: '([^']*)' \(choose from (.*)\)", message)
        if m:
            close = difflib.get_close_matches(m.group(1), re.findall(r"'([^']*)'", m.group(2)), n=1, cutoff=0.6)
            if close:
                message += f" (did you mean {close[0]!r}?)"
        raise UsageError(message)


def unknown_flags(parser: argparse.ArgumentParser, extra: list[str]) -> str:
    """The message for arguments ``parser`` does not take, with the closest flag it has for each one that
    looks like a flag (``--omgea`` -> ``--omega``)."""
    flags = sorted({s for a in parser._actions for s in a.option_strings if s.startswith("--")})
    hints = []
    for tok in extra:
        if tok.startswith("--"):
            name = tok.split("=", 1)[0]
            close = [f for f in flags if f.startswith(name)][:3]  # an abbreviation: no prefix matching here
            close = close or ["--" + c for c in difflib.get_close_matches(name[2:], [f[2:] for f in flags], n=1,
                                                                           cutoff=0.6)]
            hints.append(f"{name} (did you mean {' or '.join(close)}?)" if close else name)
    prog = parser.prog.removeprefix("mpajax ")
    if not hints:
        return f"{prog}: unrecognized argument{'s' if len(extra) > 1 else ''}: {' '.join(extra)}"
    return f"{prog}: unrecognized argument{'s' if len(hints) > 1 else ''}: {', '.join(hints)}"


class LogStream:
    """A text stream whose lines go to :data:`log` at INFO (progress lines of code that writes to a stream)."""

    def write(self, text: str) -> int:
        for line in text.splitlines():
            if line.strip():
                log.info(line)
        return len(text)

    def flush(self) -> None:
        pass


def file_path(text: str) -> Path:
    """argparse type of a file name. A name that ends in '/' names a folder: refused (``Path`` would drop the
    slash, and ``--out out.npz/`` would write out.npz); so is an empty name."""
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty file name: give a file name")
    if text.endswith(("/", "/.")) or text in (".", "..") or (os.altsep and text.endswith(os.altsep)):
        raise argparse.ArgumentTypeError(f"{text!r} ends in '/', which names a folder: give a file name")
    return Path(text)


# Memory sizes take a unit; a bare number is GiB (the system's way to count memory).
_BYTES = {"b": 1, "kb": 1e3, "mb": 1e6, "gb": 1e9, "tb": 1e12, "kib": 2**10, "mib": 2**20, "gib": 2**30,
          "tib": 2**40}
_SIZE = re.compile(r"^\s*([0-9.eE+-]+)\s*([A-Za-z]*)\s*$")


def memory(flag: str, unit: str = "GiB", bare: str | None = None):
    """argparse type of a memory size, returning it in ``unit`` (MB, GiB, ...): ``8GiB``, ``512MB``, ``0.5GB``
    (case-insensitive), a bare number GiB. ``bare``: the unit a bare number keeps for now, with a warning
    (a flag whose bare unit was another)."""
    def parse(text: str) -> float:
        m = _SIZE.match(text)
        if not m or m.group(2).lower() not in ("", *_BYTES):
            raise argparse.ArgumentTypeError(f"{text!r} is not a memory size: give a number and a unit, e.g. 8GiB, "
                                             "512MB (units B, kB, MB, GB, TB, KiB, MiB, GiB, TiB)")
        try:
            value = float(m.group(1))
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a memory size, e.g. 8GiB or 512MB") from None
        if not math.isfinite(value) or value <= 0:
            raise argparse.ArgumentTypeError(f"{text!r}: a memory size must be finite and > 0")
        given = m.group(2).lower()
        if not given and bare is not None:
            log.warning(f"{flag} {text}: a bare number is read as {bare} for one more release; write "
                        f"{text}{bare} (a bare number will then be GiB, as for every memory flag)")
            given = bare.lower()
        return value * _BYTES[given or "gib"] / _BYTES[unit.lower()]
    return parse


def integer(text: str) -> int:
    """argparse type of a whole number (a count, a seed): ``"2.5"``, ``"nan"`` or ``""`` named as not one."""
    try:
        return int(text.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number, e.g. 4") from None


def deprecated_flag(old: str, new: str, where: str) -> None:
    """The warning of a flag kept under its old name for one release."""
    log.warning(f"{where} {old} is deprecated and goes in the next release: use {new}")


def renamed_out(args, dest: str, flag: str, metavar: str, what: str, where: str) -> str:
    """Resolve ``--out`` kept for one release as the old spelling of ``flag`` (stored in ``args.<dest>``): refused
    beside ``flag``, else moved into ``dest`` with the deprecation warning. Returns the spelling the user gave."""
    if args.out_old is None:
        return flag
    if getattr(args, dest) is not None:
        raise UsageError(f"{where}: give {what} once, with {flag} (--out is its deprecated spelling)")
    deprecated_flag(f"--out {metavar}", f"{flag} {metavar}", where)
    setattr(args, dest, args.out_old)
    return "--out"


def warn_if_degrees(flag: str, value: float) -> None:
    """An angle in radians that reads like degrees (a whole number beyond a turn: ``--phi0 90``) gets a
    warning; it still runs as given."""
    v = float(value)
    if math.isfinite(v) and abs(v) > 2 * math.pi and v == round(v):
        log.warning(f"{flag} {v:g}: read as {v:g} rad ({v / (2 * math.pi):.3g} turns); if that is degrees, write "
                    f"{v:g}*pi/180")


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
    "--params": dict(type=file_path, metavar="FILE",
                     help="JSON parameter file: SI keys of Params.to_dict (an .npz's params_json or `mpajax "
                          "identify --out`); default: the built-in parameters (docs/calibration.md)"),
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

        p.add_argument("--preset", choices=sorted(PRESETS),
                       help=preset_help if "default" in preset_help else preset_help + "; default: none")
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
    from .._io import check_input

    check_input(path, f"{flag} {path}", UsageError)  # a folder, device or pipe: refused before JAX is imported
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
    flagged, seen = set(over), {}
    for key, val in getattr(args, "set", None) or []:
        if key in _NOT_NUMBERS:
            raise UsageError(f"--set {key}=...: {_NOT_NUMBERS[key]}")
        if key in flagged:  # which one would win is a guess the user should not have to make
            raise UsageError(f"--set {key}=... and --{key} both give {key}: keep one")
        if key in seen and seen[key] != val:
            raise UsageError(f"--set {key}= is given twice ({seen[key]:g} and {val:g}): keep one")
        seen[key] = over[key] = val
    if "phi0" in over and not getattr(args, "_degrees_checked", False):  # read more than once per run: say it once
        warn_if_degrees("--phi0" if "phi0" in flagged else "--set phi0=", over["phi0"])
        args._degrees_checked = True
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
    axes = [k for k in ("omega", "sigma", "phi0") if k in over] if not run_flags else []
    if axes:  # a sweep: the grid sets them in every cell, so a --set of one would be recorded but never run
        raise UsageError(f"--set {axes[0]}=...: {axes[0]} is an axis of the sweep's grid: give it with "
                         f"--{axes[0]} {'P[,P...]' if axes[0] == 'phi0' else 'LO:HI:N'}")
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

    check_run_given(args)
    file = params_file(args.params) if getattr(args, "params", None) else None
    params, _ = resolve_run(file=file, preset=getattr(args, "preset", None), flags=_flag_values(args))
    return params, run_t_final(args)


def run_t_final(args) -> float | None:
    """The duration of one run without loading the model: --t-final, else the preset's, else None (the
    settings' default)."""
    if getattr(args, "t_final", None) is not None:
        return args.t_final
    if getattr(args, "preset", None) is not None:
        from .._presets import PRESETS  # a plain table: no JAX

        return PRESETS[args.preset]["t_final"]
    return None


def check_run_given(args) -> None:
    """Before the model loads: a run needs a --preset, a --params file (read later, with the model) or each
    of --omega, --sigma and --phi0 (a flag or --set)."""
    if getattr(args, "preset", None) is not None or getattr(args, "params", None):
        return
    given = _flag_values(args)
    missing = [k for k in ("omega", "sigma", "phi0") if k not in given]
    if missing:
        raise UsageError("give --preset NAME, a --params file that holds omega, sigma and phi0, or all of --omega, "
                         f"--sigma and --phi0 (missing: {', '.join(missing)})")


def check_out(path: Path | None, suffix: str | None, flag: str, *, plot: bool = False):
    """An output file, checked before any work: ends in ``suffix`` (``plot``: a format matplotlib writes), is
    not a folder, lies where this process can write (:func:`mpajax._io.check_output`)."""
    from .._io import check_output

    check_output(path, flag, suffix, plot=plot)


def check_in(path: Path, what: str = "file"):
    """An input file, checked before it is opened: it exists and is a regular file (not a folder, a device
    or a pipe, which would be read forever or wait forever) (:func:`mpajax._io.check_input`)."""
    from .._io import check_input

    try:
        check_input(path, str(path), UsageError)
    except UsageError as e:
        if str(e).endswith(": no such file"):
            raise UsageError(f"{path}: no such {what}") from None
        raise


def check_out_dir(path: Path | None, flag: str):
    """An output folder, checked before any work (:func:`mpajax._io.check_output_dir`)."""
    from .._io import check_output_dir

    check_output_dir(path, flag)


# The flag of each Settings field (mpajax._settings), for its error messages.
SETTINGS_FLAGS = {"t_final": "--t-final", "window": "--window", "dt": "--dt", "method": "--method", "step": "--step",
                  "solver": "--solver", "rtol": "--rtol", "atol": "--atol", "max_steps": "--max-steps", "dt0": "--dt0",
                  "two_phase": "--two-phase"}


def add_solver_flags(p):
    """--rtol, --atol and --max-steps of the adaptive solve (defaults: Settings')."""
    from .._settings import Settings

    p.add_argument("--rtol", type=number, help=f"relative tolerance of the solver (1); default: {Settings.rtol:g}")
    p.add_argument("--atol", type=number, help="absolute tolerance of the solver, in the state's units (rad, "
                   f"rad/s); default: {Settings.atol:g}")
    p.add_argument("--max-steps", type=int, metavar="N", help="most steps of one adaptive solve (count); a run "
                   "estimated to need more is refused before it starts, one that runs out ends with exit code "
                   f"{EXIT_MAX_STEPS}; default: {Settings.max_steps}")


def settings_from_args(args, **values):
    """The run's :class:`mpajax.Settings` from the flags a subcommand has (``--rtol``, ``--atol``, ``--dt``,
    ``--method``, ``--step``, ``--two-phase``) and ``values`` it resolved itself (t_final, window); a flag not given
    takes the Settings default. A value out of range is a UsageError naming its flag."""
    from .._settings import Settings, SettingsError

    for field in ("rtol", "atol", "dt", "method", "step", "max_steps"):
        if getattr(args, field, None) is not None:
            values.setdefault(field, getattr(args, field))
    if getattr(args, "two_phase", False):
        values.setdefault("two_phase", True)
    try:
        settings = Settings.build(None, **values)
        log.debug(f"settings: {settings.to_dict()}")
        return settings
    except SettingsError as e:
        flag = lambda field, value: f"{SETTINGS_FLAGS.get(field, field)} {'' if value is None else value}"  # noqa: E731
        raise UsageError(e.words(flag, sep=" ")) from None


def add_limit_flags(p, *, hours: bool = False):
    """--max-memory (and --max-hours): the pre-flight limits' overrides (:mod:`mpajax._limits`)."""
    p.add_argument("--max-memory", type=memory("--max-memory"), metavar="SIZE", help="refuse a run whose estimated "
                   "memory exceeds this, with its unit (e.g. 16GiB, 500MB; a bare number is GiB); default: the "
                   "memory the system reports available")
    if hours:
        from .._limits import DEFAULT_MAX_HOURS

        p.add_argument("--max-hours", type=number, metavar="H", help="refuse a run whose estimated time (from a "
                       "rate measured on this machine) exceeds this, h; default: "
                       f"{DEFAULT_MAX_HOURS:g} h")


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
