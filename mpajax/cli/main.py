"""The ``mpajax`` command line: one module per subcommand, the shared flags in :mod:`mpajax.cli.common`.

Bad input: one line ``mpajax: error: ...`` on stderr and exit code 2; no output file is written. Building
the parser imports no JAX (``mpajax --help`` stays fast); a subcommand imports the model when it runs.
"""

from __future__ import annotations

import argparse
import os
import sys

from . import identify, plot, reproduce, rig, simulate, stability, sweep
from .common import EXIT_USAGE, Parser, UsageError, join_negative_values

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
    return parser


# Errors that mean bad input wherever they come from: (module, class). Looked up in sys.modules, loaded by
# then if the error can be one, so that building the parser imports nothing heavy.
_USAGE_ERRORS = (("mpajax._params", "ParameterError"), ("mpajax._io", "OutputError"),
                 ("mpajax._limits", "LimitError"), ("mpajax._store", "StoreError"),
                 ("mpajax._settings", "SettingsError"))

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


def _one_line(e: Exception) -> str:
    return "; ".join(line.strip() for line in str(e).splitlines() if line.strip()) or type(e).__name__


def main(argv: list[str] | None = None) -> int:
    """Run ``mpajax ARGV`` (default: ``sys.argv[1:]``); return the exit code.

    Bad input: one line ``mpajax: error: ...`` on stderr, exit code 2. Anything unexpected: one line
    naming the file that holds the full trace, exit code 1 (:func:`mpajax._crash.crash_report`). A reader of
    stdout that goes away (``mpajax simulate --json | head -c 300``): nothing more is printed, exit code 141,
    as for a process ended by SIGPIPE."""
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        try:
            args = build_parser().parse_args(join_negative_values(argv))
            _use_compile_cache()
            return int(args.run(args) or 0)
        finally:
            sys.stdout.flush()  # here, where a closed stdout is caught, not at exit
    except BrokenPipeError:
        from .._io import release_stream

        release_stream(sys.stdout)
        return EXIT_SIGPIPE
    except UsageError as e:
        print(f"mpajax: error: {_one_line(e)}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("mpajax: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # noqa: BLE001 - the one place that turns any error into one line
        if _is_usage_error(e):
            print(f"mpajax: error: {_one_line(e)}", file=sys.stderr)
            return EXIT_USAGE
        from .._crash import EXIT_INTERNAL, crash_report

        crash_report(e, argv)
        return EXIT_INTERNAL
