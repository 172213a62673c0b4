"""``mpajax identify LOG [--model linear|conservation] [--out params.json] [--plot residuals.png]``."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

from .cli import UsageError

__all__ = ["add_commands"]


def add_commands(sub, numeric_flags: set[str]) -> None:
    p = sub.add_parser("identify", help="fit the MPA tension model to a rig log (static least squares)")
    p.add_argument("log", type=Path, help="run log written by `mpajax rig --log`")
    p.add_argument("--model", choices=["linear", "conservation"], default="linear",
                   help="Eq. 18 (S1..S4, gamma) or Eq. 14 (braid angle, C1, C2, gamma)")
    p.add_argument("--pressure", choices=["meas", "cmd"], default="meas",
                   help="regressor: the regulators' measured output (default) or the command")
    p.add_argument("--out", type=Path, help="parameters JSON, accepted by `simulate --params` and `sweep --params`")
    p.add_argument("--plot", type=Path, help="residual figure, PNG")
    p.add_argument("--json", action="store_true", help="print the fit as one JSON object")
    p.set_defaults(run=_run)


def _run(args) -> int:
    import numpy as np

    from ._identify import IdentificationError, fit_conservation, fit_linear, identified_params, samples_from_log
    from ._io import atomic_path
    from ._params import Params
    from .rig.runlog import load_log

    for flag, path, suffix in (("--out", args.out, ".json"), ("--plot", args.plot, ".png")):
        if path is not None and path.suffix.lower() != suffix:
            raise UsageError(f"{flag} {path}: the file name must end in {suffix}")
    if not args.log.is_file():
        raise UsageError(f"{args.log}: no such log file")
    try:
        log = load_log(args.log)
    except ValueError as e:
        raise UsageError(str(e)) from None
    base = Params.from_dict(log.meta.get("params", {}))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            P, L, v, f = samples_from_log(log.data, base, pressure=args.pressure)
            if args.model == "linear":
                fit = fit_linear(P, L, v, f, L_tilde=float(base.mpa.L_tilde))
            else:
                fit = fit_conservation(P, L, v, f, base.mpa)
        except IdentificationError as e:
            raise UsageError(f"{args.log}: {e}") from None
    notes = [str(w.message) for w in caught] + fit.notes
    params = identified_params(base, fit)
    out = {"params": params.to_dict(), "fit": fit.to_dict() | {"notes": notes}, "log": str(args.log)}
    if args.out:
        with atomic_path(args.out) as tmp:
            Path(tmp).write_text(json.dumps(out, indent=1))
    if args.plot:
        with atomic_path(args.plot) as tmp:
            _plot(fit, P[np.isfinite(P) & np.isfinite(L) & np.isfinite(v) & np.isfinite(f)], tmp)
    if args.json:
        print(json.dumps(out["fit"]))
    else:
        est = ", ".join(f"{k} = {fit.values[k]:.5g} +- {fit.stderr[k]:.2g}" for k in fit.names)
        print(f"{fit.model} fit of {fit.n} samples: {est}; residual RMS {fit.rms:.3g} N, condition {fit.cond:.3g}")
        for n in notes:
            print(f"note: {n}")
    return 0


def _plot(fit, P, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.8), constrained_layout=True)
    a.plot(P / 1e6, fit.residuals, ".", ms=2, alpha=0.5)
    a.axhline(0, color="k", lw=0.8)
    a.set(xlabel="pressure P [MPa]", ylabel="residual f_model - f_measured [N]", title=f"{fit.model} model")
    a.grid(alpha=0.3)
    b.hist(fit.residuals, bins=60, color="tab:gray")
    b.set(xlabel="residual [N]", ylabel="samples", title=f"RMS {fit.rms:.3g} N, cond {fit.cond:.3g}")
    fig.savefig(path, dpi=120)
    plt.close(fig)
