"""The ``mpajax`` command line: one module per subcommand, the shared flags in :mod:`mpajax.cli.common`.

Bad input: one line ``mpajax: error: ...`` on stderr and exit code 2; no output file is written. Building
the parser imports no JAX (``mpajax --help`` stays fast); a subcommand imports the model when it runs.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import sys
import warnings

from . import identify, plot, reproduce, rig, simulate, stability, sweep
from .common import EXIT_USAGE, Parser, UsageError, join_negative_values, log, unknown_flags

__all__ = ["build_parser", "main", "EXIT_SIGPIPE"]

EXIT_SIGPIPE = 128 + 13  # what a shell reports for a writer ended by SIGPIPE

# in the order `mpajax --help` lists them
SUBCOMMANDS = (simulate, sweep, stability, identify, rig, reproduce, plot)


class _Version(argparse.Action):
    """--version: looks the version up only when asked (importlib.metadata costs ~0.1 s)."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None):
        super().__init__(option_strings, dest, nargs=0, default=default, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        from .. import _version

        print(f"mpajax {_version()}")
        parser.exit()


def build_parser() -> Parser:
    parser = Parser(prog="mpajax", description="A pendulum driven by two antagonistic McKibben actuators under "
                    "tension-feedback phase oscillators: simulation, sweeps, stability, identification and the "
                    "rig bridge.")
    parser.add_argument("--version", action=_Version, help="print the version and exit")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    for module in SUBCOMMANDS:
        module.add_commands(sub)
    for p in sub.choices.values():  # every subcommand: how much goes to stderr
        flags = {s for a in p._actions for s in a.option_strings}
        if "--quiet" not in flags:
            p.add_argument("--quiet", action="store_true", help="warnings and errors only on stderr; default: "
                           "progress and notes too")
        p.add_argument("--verbose", action="store_true", help="also debug lines on stderr (the settings and "
                       "files used); default: off")
    return parser


class _Stderr(logging.StreamHandler):
    """The ``mpajax`` logger's lines on whatever ``sys.stderr`` is when a line is written (tests swap it):
    INFO as it is (progress lines), the others as ``mpajax: warning: ...``, ``mpajax: debug: ...``."""

    def __init__(self):
        super().__init__(sys.stderr)

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, value):
        pass

    def format(self, record):
        msg = record.getMessage()
        if record.levelno == logging.INFO:
            return msg
        return f"mpajax: {record.levelname.lower()}: {msg}"

    def handleError(self, record):  # a stderr that is gone: the line is lost, the run goes on
        pass


@contextlib.contextmanager
def _logging():
    """The ``mpajax`` logger to stderr for one call of :func:`main` (INFO until the flags say otherwise)."""
    handler, saved = _Stderr(), (log.level, log.propagate)
    log.addHandler(handler)
    log.setLevel(logging.INFO)
    log.propagate = False  # a caller's own logging setup does not print each line twice
    try:
        yield
    finally:
        log.removeHandler(handler)
        log.setLevel(saved[0])
        log.propagate = saved[1]


def _parse(argv: list[str]):
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    try:
        args, extra = parser.parse_known_args(join_negative_values(argv))
    except UsageError as e:  # a required flag missing because it was mistyped: name the typo first
        p = sub.choices.get(argv[0]) if argv else None
        flags = {s for a in p._actions for s in a.option_strings} if p else set()
        typos = [t for t in argv[1:] if t.startswith("--") and t.split("=", 1)[0] not in flags]
        if p is None or not typos or "required" not in str(e):
            raise
        raise UsageError(f"{unknown_flags(p, typos)}; {e}") from None
    if extra:
        raise UsageError(unknown_flags(sub.choices[args.command], extra))
    log.setLevel(logging.DEBUG if args.verbose else logging.WARNING if args.quiet else logging.INFO)
    if args.verbose:
        from .. import _version

        log.debug(f"mpajax {_version()} on Python {sys.version.split()[0]}: {' '.join(argv)}")
    return args


# Errors that mean bad input wherever they come from: (module, class). Looked up in sys.modules, loaded by
# then if the error can be one, so that building the parser imports nothing heavy.
_USAGE_ERRORS = (("mpajax._params", "ParameterError"), ("mpajax._io", "OutputError"), ("mpajax._io", "InputError"),
                 ("mpajax._limits", "LimitError"), ("mpajax._store", "StoreError"),
                 ("mpajax._settings", "SettingsError"), ("mpajax._dataset", "SweepFileError"))

COMPILE_CACHE_ENV = "MPAJAX_COMPILE_CACHE"  # "0": no persistent compilation cache; a path: that folder


def compile_cache_dir() -> str | None:
    """The folder of JAX's persistent compilation cache for the command line: ``$MPAJAX_COMPILE_CACHE`` if it is a
    path, else ``$XDG_CACHE_HOME/mpajax/jax`` (``~/.cache/mpajax/jax``); None when it is turned off
    (``MPAJAX_COMPILE_CACHE=0``) or the user chose one for JAX (``JAX_COMPILATION_CACHE_DIR``)."""
    choice = os.environ.get(COMPILE_CACHE_ENV, "")
    if choice in ("0", "off", "false", "no") or "JAX_COMPILATION_CACHE_DIR" in os.environ:
        return None
    if choice not in ("", "1", "on", "true", "yes"):
        return choice
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "mpajax", "jax")


def _use_compile_cache() -> None:
    """Turn on JAX's persistent compilation cache (a second run of the same programs loads them instead of
    compiling). Set in the environment before JAX starts, so worker processes inherit it; a folder that cannot be
    made leaves the cache off, and a process that has started JAX already (``main`` called from Python) keeps its
    own configuration."""
    path = compile_cache_dir()
    if path is None or "jax" in sys.modules:
        return
    try:
        os.makedirs(path, exist_ok=True)
    except OSError:
        return
    os.environ["JAX_COMPILATION_CACHE_DIR"] = path
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.1")


def _is_usage_error(e: Exception) -> bool:
    for mod, name in _USAGE_ERRORS:
        m = sys.modules.get(mod)
        if m is not None and isinstance(e, getattr(m, name)):
            return True
    return False


def _one_line(e: Exception, caught=()) -> str:
    """The error's message on one line, with the warnings the run gave before it folded in."""
    text = "; ".join(line.strip() for line in str(e).splitlines() if line.strip()) or type(e).__name__
    seen = list(dict.fromkeys(str(w.message).splitlines()[0] for w in caught if str(w.message).strip()))
    return text + (f" (warnings: {'; '.join(seen)})" if seen and "(warnings: " not in text else "")


def _check_vector_width() -> None:
    """A bad MPAJAX_CPU_VECTOR_WIDTH is bad input here (the import only warned and kept XLA's default)."""
    from .._xlaflags import requested_width

    try:
        requested_width()
    except ValueError as e:
        raise UsageError(str(e)) from None


def main(argv: list[str] | None = None) -> int:
    """Run ``mpajax ARGV`` (default: ``sys.argv[1:]``); return the exit code.

    Bad input: one line ``mpajax: error: ...`` on stderr, exit code 2. Anything unexpected: one line
    naming the file that holds the full trace, exit code 1 (:func:`mpajax._crash.crash_report`). A reader of
    stdout that goes away (``mpajax simulate --json | head -c 300``): nothing more is printed, exit code 141,
    as for a process ended by SIGPIPE."""
    argv = list(sys.argv[1:] if argv is None else argv)
    with _logging():
        return _main(argv)


def _main(argv: list[str]) -> int:
    caught: list = []
    try:
        try:
            with warnings.catch_warnings(record=True) as caught:  # under the filters in force
                args = _parse(argv)
                _check_vector_width()
                _use_compile_cache()
                code = _run(args)
            for w in caught:  # a run that ends well shows its warnings as it would have
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno, source=w.source)
            return code
        finally:
            sys.stdout.flush()  # here, where a closed stdout is caught, not at exit
    except BrokenPipeError:
        from .._io import release_stream

        release_stream(sys.stdout)
        return EXIT_SIGPIPE
    except UsageError as e:
        _say(f"mpajax: error: {_one_line(e, caught)}")
        return EXIT_USAGE
    except KeyboardInterrupt as e:
        from .common import Terminated

        if isinstance(e, Terminated):
            import signal

            _say(f"mpajax: terminated ({signal.Signals(e.signum).name})")
            return 128 + e.signum
        _say("mpajax: interrupted")
        return 130
    except Exception as e:  # noqa: BLE001 - the one place that turns any error into one line
        if _is_usage_error(e):
            _say(f"mpajax: error: {_one_line(e, caught)}")
            return EXIT_USAGE
        from .._crash import EXIT_INTERNAL, crash_report

        crash_report(e, argv)
        return EXIT_INTERNAL


# Commands that handle stop signals themselves: the rig bridge and the virtual rig end their loops between two
# steps (their commands and logs must not be cut inside one).
_OWN_SIGNALS = {"rig", "virtual-rig"}


def _run(args) -> int:
    """The subcommand; SIGTERM (a scheduler's time limit, `kill`) stops it as Ctrl-C does (the same cleanup: a
    sweep's workers stopped, finished chunks and blocks kept), ending in ``mpajax: terminated (SIGTERM)``."""
    if args.command in _OWN_SIGNALS:
        return int(args.run(args) or 0)
    from .common import stop_signals_raise

    with stop_signals_raise():
        return int(args.run(args) or 0)


def _say(line: str) -> None:
    """The closing line on stderr; a stderr that is gone loses it, and the exit code still says how it ended."""
    with contextlib.suppress(OSError, ValueError):
        print(line, file=sys.stderr, flush=True)
