"""The ``mpajax`` command line (contracts in design.md section 3).

Bad input: one line ``mpajax: error: ...`` on stderr and exit code 2; no output file is written.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ._numbers import parse_number

EXIT_USAGE = 2


class UsageError(Exception):
    """Bad user input; reported on one line with exit code 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, not usage + message
        raise UsageError(message)


def _num(text: str) -> float:
    try:
        return parse_number(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _key_value(text: str) -> tuple[str, float]:
    key, sep, val = text.partition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"{text!r} is not KEY=VALUE (e.g. C1=2e5)")
    try:
        return key.strip(), parse_number(val)
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"{key}: {e}") from None


def _join_negative_values(argv: list[str], flags: set[str]) -> list[str]:
    """``--omega -0.2pi`` -> ``--omega=-0.2pi``: argparse would read ``-0.2pi`` as an option."""
    out, i = [], 0
    while i < len(argv):
        tok = argv[i]
        if tok in flags and i + 1 < len(argv) and argv[i + 1].startswith("-") and len(argv[i + 1]) > 1:
            nxt = argv[i + 1]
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


# Flags whose value may start with '-'; each subcommand module registers its own.
NUMERIC_FLAGS = {"--omega", "--sigma", "--phi0", "--A", "--t-final", "--dt", "--gamma", "--rtol", "--atol"}


def _add_simulate(sub):

    p = sub.add_parser("simulate", help="simulate one trajectory (Eqs. 1-8) and save / plot it")
    add_run_args(p)
    p.add_argument("--gamma", type=_num, help="MPA velocity coefficient, N s/m (<= 0)")
    p.add_argument("--tension-model", choices=["linear", "conservation"], help="Eq. 18 (default) or Eq. 14")
    p.add_argument("--slack", action=argparse.BooleanOptionalAction, default=None,
                   help="clamp tension at 0 (an MPA cannot push)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", type=_key_value,
                   help="any other parameter field, SI units, e.g. --set braid_angle=25*pi/180 --set C1=2e5")
    p.add_argument("--t-final", type=_num, help="duration, s (default 80, or the preset's)")
    p.add_argument("--dt", type=_num, default=0.01, help="sample interval, s (default 0.01)")
    p.add_argument("--rtol", type=_num, default=1e-8)
    p.add_argument("--atol", type=_num, default=1e-9)
    p.add_argument("--out", type=Path, help="write the trajectory to FILE.npz")
    p.add_argument("--plot", type=Path, help="write a figure to FILE.png")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.set_defaults(run=_run_simulate)


def add_run_args(p, preset_help: str = "a named run of the paper"):
    """The flags that pick one run's parameters: --preset, --params and the controller's values.

    ``resolve_params`` reads them; ``simulate`` and ``rig`` share them.
    """
    from ._presets import PRESETS

    p.add_argument("--preset", choices=sorted(PRESETS), help=preset_help)
    p.add_argument("--params", type=Path, help="JSON parameter file (params_json of an .npz, or identify output)")
    p.add_argument("--omega", type=_num, help="intrinsic angular velocity, rad/s (e.g. 0.2pi)")
    p.add_argument("--sigma", type=_num, help="feedback gain, rad/(s N)")
    p.add_argument("--phi0", type=_num, help="initial phase difference, rad")
    p.add_argument("--A", type=_num, help="pressure amplitude, Pa (P = A (1 - sin phi))")


def base_params(args):
    """Params from ``--params FILE`` when given, else the defaults."""
    from ._params import Params

    return load_params_file(args.params) if getattr(args, "params", None) else Params()


def load_params_file(path: Path):
    from ._params import Params

    try:
        d = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise UsageError(f"--params {path}: no such file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise UsageError(f"--params {path}: not valid JSON ({e})") from None
    if isinstance(d, dict) and isinstance(d.get("params"), dict):
        d = d["params"]
    if not isinstance(d, dict):
        raise UsageError(f"--params {path}: expected a JSON object of parameters")
    return Params.from_dict(d)


def resolve_params(args):
    """Params and t_final from --params, --preset and explicit flags (flags win)."""
    from ._presets import preset

    base = base_params(args)
    t_final = 80.0
    if getattr(args, "preset", None):
        base, t_final = preset(args.preset, base)
    elif args.omega is None or args.sigma is None or args.phi0 is None:
        raise UsageError("give --preset NAME, or all of --omega, --sigma and --phi0")
    over = {k: getattr(args, k) for k in ("omega", "sigma", "phi0", "A", "gamma")
            if getattr(args, k, None) is not None}
    for key, val in getattr(args, "set", []):
        over[key] = val
    if getattr(args, "tension_model", None):
        over["tension_model"] = args.tension_model
    if getattr(args, "slack", None) is not None:
        over["slack"] = args.slack
    params = base.replace(**over)
    if getattr(args, "t_final", None) is not None:
        t_final = args.t_final
    return params, t_final


def _check_out(path: Path | None, suffix: str, flag: str):
    if path is None:
        return
    if path.suffix.lower() != suffix:
        raise UsageError(f"{flag} {path}: the file name must end in {suffix}")
    if path.exists() and path.is_dir():
        raise UsageError(f"{flag} {path}: is a directory")


def _run_simulate(args) -> int:
    import numpy as np

    from ._io import atomic_path
    from ._metrics import window_metrics
    from ._simulate import simulate

    params, t_final = resolve_params(args)
    _check_out(args.out, ".npz", "--out")
    _check_out(args.plot, ".png", "--plot")
    if not t_final > 0:
        raise UsageError(f"--t-final {t_final:g}: must be > 0 s")
    if not 0 < args.dt <= t_final:
        raise UsageError(f"--dt {args.dt:g}: must be in (0, t_final = {t_final:g}] s")
    for flag, tol in (("--rtol", args.rtol), ("--atol", args.atol)):
        if not 0 < tol < 1:
            raise UsageError(f"{flag} {tol:g}: must be in (0, 1)")
    sol = simulate(params, float(t_final), dt=float(args.dt), rtol=args.rtol, atol=args.atol)
    sig = sol.signals()
    t = np.asarray(sol.t)
    ok = np.isfinite(np.asarray(sol.theta))
    arrays = {"t": t[ok], "theta": np.asarray(sol.theta)[ok], "theta_dot": np.asarray(sol.theta_dot)[ok],
              "phi1": np.asarray(sol.phi1)[ok], "phi2": np.asarray(sol.phi2)[ok]}
    for k in ("p1", "p2", "f1", "f2"):
        arrays[k] = np.asarray(sig[k])[ok]
    # The paper's 70-80 s window; a shorter run is summarised over its last 10 s.
    window = (70.0, 80.0) if t_final >= 80 else (max(0.0, t_final - 10.0), float(t_final))
    met = {k: float(v) for k, v in window_metrics(sol.t, sol.y, window).items()}
    summary = {"t_end": float(sol.t_end), "diverged": bool(sol.diverged), "cause": sol.cause,
               "num_steps": int(sol.num_steps), "window": list(window), **met}
    pdict = params.to_dict()
    if args.out:
        with atomic_path(args.out) as tmp, open(tmp, "wb") as fh:
            np.savez(fh, **arrays, params_json=json.dumps(pdict), summary_json=json.dumps(summary))
    if args.plot:
        from ._plot import plot_timeseries

        title = (f"omega = {params.controller.omega / np.pi:.3g}pi rad/s, sigma = {params.controller.sigma:g}, "
                 f"phi0 = {params.controller.phi0 / np.pi:.3g}pi, A = {params.controller.A / 1e6:.3g} MPa "
                 f"({params.mpa.tension_model})")
        with atomic_path(args.plot) as tmp:
            plot_timeseries(arrays["t"], arrays["theta"], arrays["phi1"] - arrays["phi2"], arrays["p1"],
                            arrays["p2"], tmp, title=title)
    if args.json:
        print(json.dumps(summary))
    else:
        # a divergence can stop the solve within milliseconds: show enough digits to see where
        t_end = f"{float(sol.t_end):.3g}" if sol.diverged else f"{float(sol.t_end):.2f}"
        state = f"diverged ({sol.cause})" if sol.diverged else "steady"
        print(f"simulated {t_end} s in {int(sol.num_steps)} steps: {state}; "
              f"window {window[0]:g}-{window[1]:g} s: phi_mean = {met['phi_mean']:.4f} rad (plain mean), "
              f"phi_bar = {met['phi_bar']:.4f} rad (circular, R = {met['phi_R']:.3f}), "
              f"amplitude = {met['amplitude']:.4f} rad")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="mpajax", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    _add_simulate(sub)
    for hook in _extra_commands():
        hook(sub, NUMERIC_FLAGS)
    return parser


# Subcommands that live with their subsystem; each module has add_commands(sub, numeric_flags).
SUBSYSTEM_CLIS: tuple[str, ...] = ("mpajax.rig._cli", "mpajax._sweep_cli", "mpajax._identify_cli",
                                   "mpajax._reproduce_cli",
                                   "mpajax._stability_cli")


def _extra_commands():
    import importlib

    return [importlib.import_module(mod).add_commands for mod in SUBSYSTEM_CLIS]


def main(argv: list[str] | None = None) -> int:
    from ._params import ParameterError

    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        parser = build_parser()
        args = parser.parse_args(_join_negative_values(argv, NUMERIC_FLAGS))
        return int(args.run(args) or 0)
    except (UsageError, ParameterError) as e:
        print(f"mpajax: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("mpajax: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
