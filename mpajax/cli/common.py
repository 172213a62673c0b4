"""What every subcommand shares: the error type, the number parser, one group of parameter flags and the
one way they become a :class:`mpajax.Params` (docs/cli.md).

Bad input: one line ``mpajax: error: ...`` on stderr and exit code 2; no output file is written. This module
imports no JAX: ``mpajax --help`` builds every parser from it; the model loads when a subcommand runs.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from .._numbers import parse_number

__all__ = ["EXIT_USAGE", "UsageError", "Parser", "number", "key_value", "add_param_flags", "add_run_flags",
           "add_output_flags", "base_params", "load_params_file", "params_from_args", "resolve_params",
           "check_out", "join_negative_values"]

EXIT_USAGE = 2
DEFAULT_T_FINAL = 80.0  # s, the paper's runs (Figs. 5-9)


class UsageError(Exception):
    """Bad user input; reported on one line with exit code 2."""


class Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, not usage + message
        raise UsageError(message)


def number(text: str) -> float:
    """argparse type of every numeric flag: ``-0.075``, ``1e-3``, ``0.2pi``, ``pi/2``, ``-3pi/4``."""
    try:
        return parse_number(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def key_value(text: str) -> tuple[str, float]:
    """argparse type of ``--set KEY=VALUE``."""
    key, sep, val = text.partition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"{text!r} is not KEY=VALUE (e.g. C1=2e5)")
    try:
        return key.strip(), parse_number(val)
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
                       "--set C1=2e5; default: none"),
    "--A": dict(type=number, help="pressure amplitude, Pa (P = A (1 - sin phi), peak 2A <= 0.9 MPa); default: "
                                  "the --params file's or the preset's, else 0.08e6 Pa"),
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
    """Params from a JSON file (a plain object, or ``{"params": {...}}`` as `identify --out` writes)."""
    from .._params import Params

    try:
        d = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise UsageError(f"{flag} {path}: no such file") from None
    except IsADirectoryError:
        raise UsageError(f"{flag} {path}: is a directory") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise UsageError(f"{flag} {path}: not valid JSON ({e})") from None
    if isinstance(d, dict) and isinstance(d.get("params"), dict):
        d = d["params"]
    if not isinstance(d, dict):
        raise UsageError(f"{flag} {path}: expected a JSON object of parameters")
    return Params.from_dict(d)


def base_params(args):
    """Params from ``--params FILE`` when given, else the defaults."""
    from .._params import Params

    return load_params_file(args.params) if getattr(args, "params", None) else Params()


def params_from_args(args, base=None, *, run_flags: bool = True):
    """``base`` (default: :func:`base_params`) with every parameter flag that was given applied on top:
    --omega, --sigma, --phi0 (unless ``run_flags`` is False: a sweep's are grids), --A, --gamma, then --set,
    --tension-model and --slack. The one override merge."""
    base = base_params(args) if base is None else base
    keys = ("omega", "sigma", "phi0", "A", "gamma") if run_flags else ("A", "gamma")
    over = {k: getattr(args, k) for k in keys if getattr(args, k, None) is not None}
    for key, val in getattr(args, "set", None) or []:
        over[key] = val
    if getattr(args, "tension_model", None):
        over["tension_model"] = args.tension_model
    if getattr(args, "slack", None) is not None:
        over["slack"] = args.slack
    return base.replace(**over) if over else base


def resolve_params(args):
    """Params and t_final from --params, --preset and explicit flags (flags win)."""
    from .._presets import preset

    base = base_params(args)
    t_final = DEFAULT_T_FINAL
    if getattr(args, "preset", None):
        base, t_final = preset(args.preset, base)
    elif args.omega is None or args.sigma is None or args.phi0 is None:
        raise UsageError("give --preset NAME, or all of --omega, --sigma and --phi0")
    params = params_from_args(args, base)
    if getattr(args, "t_final", None) is not None:
        t_final = args.t_final
    return params, t_final


def check_out(path: Path | None, suffix: str, flag: str):
    """An output file name: ends in ``suffix`` and is not a directory (checked before any work)."""
    if path is None:
        return
    if path.suffix.lower() != suffix:
        raise UsageError(f"{flag} {path}: the file name must end in {suffix}")
    if path.exists() and path.is_dir():
        raise UsageError(f"{flag} {path}: is a directory")


def join_negative_values(argv: list[str]) -> list[str]:
    """``--omega -0.2pi`` -> ``--omega=-0.2pi``: argparse would read ``-0.2pi`` as an option. Any long flag
    followed by a number, range or list that starts with a sign is joined (no positional takes a number)."""
    out, i = [], 0
    while i < len(argv):
        tok = argv[i]
        nxt = argv[i + 1] if i + 1 < len(argv) else ""
        if tok.startswith("--") and len(tok) > 2 and "=" not in tok and nxt.startswith("-") and len(nxt) > 1:
            try:
                parse_number(nxt)
                is_num = True
            except ValueError:
                is_num = ":" in nxt or "," in nxt  # ranges and lists start with a sign too
            if is_num:
                out.append(f"{tok}={nxt}")
                i += 2
                continue
        out.append(tok)
        i += 1
    return out
