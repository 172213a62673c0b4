"""``mpajax stability``: kind, period and multipliers of the phi = 0 solution (design.md section 3)."""

from __future__ import annotations

import json
import math
from pathlib import Path

__all__ = ["add_commands", "report"]


def _num(text):
    from .cli import _num as num

    return num(text)


def add_commands(sub, numeric_flags: set) -> None:
    p = sub.add_parser("stability", help="linear stability of the phi = 0 (synchronous) solution")
    p.add_argument("--omega", type=_num, required=True, help="intrinsic angular velocity, rad/s (e.g. 0.2pi)")
    p.add_argument("--sigma", type=_num, required=True, help="feedback gain, rad/(s N)")
    p.add_argument("--params", type=Path, help="JSON parameter file (params_json of an .npz)")
    p.add_argument("--A", type=_num, help="pressure amplitude, Pa")
    p.add_argument("--tension-model", choices=["linear", "conservation"], help="Eq. 18 (default) or Eq. 14")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=_run)
    numeric_flags.update({"--omega", "--sigma", "--A"})


def _params(args):
    from .cli import base_params

    over = {"omega": args.omega, "sigma": args.sigma}
    if args.A is not None:
        over["A"] = args.A
    if args.tension_model:
        over["tension_model"] = args.tension_model
    return base_params(args).replace(**over)


def _pair(z) -> list[float]:
    return [float(z.real), float(z.imag)]


def report(params) -> dict:
    """The JSON-ready summary of :func:`mpajax._stability.stability` at ``params``."""
    import jax
    import numpy as np

    from ._stability import KINDS, stability

    r = jax.jit(stability)(params)  # leaves traced: one compile per tension model, not per value
    kind = KINDS[int(r.kind)]
    mult = np.asarray(r.multipliers)
    periodic = kind == "periodic"
    return {
        "kind": kind,
        "period": float(r.period) if periodic else None,
        "multipliers": [_pair(z) for z in mult],
        "stable": bool(r.stable),
        "trivial": _pair(mult[0]),
        "transverse": [_pair(z) for z in mult[1:]],
        "rate": float(r.rate),
        "phase": float(r.phase),
        "meaning": ("Floquet multipliers: trivial (phase direction) first, then transverse" if periodic
                    else "Jacobian eigenvalues, 1/s: along the manifold first, then transverse"),
        "solver_ok": int(r.result) == 0,
        "omega": float(params.controller.omega), "sigma": float(params.controller.sigma),
        "A": float(params.controller.A), "tension_model": params.mpa.tension_model,
    }


def _run(args) -> int:
    from .cli import UsageError

    for flag in ("omega", "sigma"):
        if not math.isfinite(getattr(args, flag)):
            raise UsageError(f"--{flag}: must be a finite number")
    out = report(_params(args))
    if not out["solver_ok"]:
        raise UsageError(f"the period solve failed (period {out['period']:g} s is too long for max_steps); "
                         "move away from the equilibrium boundary")
    if args.json:
        print(json.dumps(out))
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
