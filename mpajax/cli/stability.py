"""``mpajax stability``: kind, period and multipliers of the phi = 0 solution (docs/cli.md)."""

from __future__ import annotations

import math

from .common import UsageError, add_output_flags, add_param_flags, add_run_flags, params_from_args, print_json

__all__ = ["add_commands"]


def add_commands(sub) -> None:
    p = sub.add_parser("stability", help="linear stability of the phi = 0 (synchronous) solution")
    add_run_flags(p, "--omega", "--sigma", preset=False, required=True)
    add_param_flags(p)
    add_output_flags(p, json_help="print one JSON object")
    p.set_defaults(run=_run)


def _run(args) -> int:
    from .._stability import stability_summary

    for flag in ("omega", "sigma"):
        if not math.isfinite(getattr(args, flag)):
            raise UsageError(f"--{flag}: must be a finite number")
    params = params_from_args(args)  # ranges checked here, before any solve
    out = stability_summary(params)
    if not out["solver_ok"]:
        T = out["period"]
        shown = f"period {T:g} s" if isinstance(T, float) and math.isfinite(T) else "no finite period"
        raise UsageError(f"the period solve failed ({shown}: too long for the solver's max_steps); move away from "
                         "the equilibrium boundary")
    if args.json:
        print_json(out)
        return 0
    what = "stable" if out["stable"] else "unstable"
    if out["kind"] == "periodic":
        mags = ", ".join(f"{abs(complex(*z)):.4g}" for z in out["transverse"])
        print(f"phi = 0 is a periodic orbit, T = {out['period']:.6g} s: {what}; trivial multiplier "
              f"{out['trivial'][0]:.12f}, |transverse multipliers| {mags}; rate {out['rate']:.4g} 1/s")
    else:
        evs = ", ".join(f"{z[0]:.4g}{z[1]:+.4g}j" for z in out["transverse"])
        print(f"phi = 0 is an equilibrium (Eq. 9) at psi = {out['phase']:.6g} rad: {what}; phase eigenvalue "
              f"{out['trivial'][0]:.4g} 1/s, transverse eigenvalues {evs} 1/s")
    return 0
