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
    p.add_argument("--dynamic", action="store_true",
                   help="also fit gamma, the regulator lag and the angle offset through the plant's dynamics "
                        "(first 70 %% of the log, at most --fit-seconds) and report the held-out replay error")
    p.add_argument("--fit-seconds", type=float, default=6.0, help="longest stretch for the dynamic fit, s")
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
    if args.dynamic:
        out["dynamic"] = _dynamic(log.data, base, params, args.fit_seconds)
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
        if args.dynamic:
            d = out["dynamic"]
            est = ", ".join(f"{k} = {d['values'][k]:.5g} +- {d['stderr'][k]:.2g}" for k in d["values"])
            print(f"dynamic fit over {d['fit_samples']} samples: {est}; held-out angle RMS error "
                  f"{d['heldout_rms_before']:.4g} rad with the log's parameters, {d['heldout_rms_after']:.4g} rad "
                  "identified")
    return 0


def _dynamic(data, base, params, fit_seconds):
    import numpy as np

    from ._identify import IdentificationError, fit_dynamic, replay_error

    t = np.asarray(data["t"])
    n_fit = int(min(0.7 * t.size, np.searchsorted(t, t[0] + fit_seconds)))
    if t.size - n_fit < 20:
        raise UsageError(f"--dynamic: the log is too short to hold out a test stretch ({t.size} samples)")
    try:
        dyn = fit_dynamic({k: v[:n_fit] for k, v in data.items()}, params)
    except IdentificationError as e:
        raise UsageError(f"--dynamic: {e}") from None
    v = dyn.values
    before = replay_error(data, base, 0.1, start=n_fit)  # the log's parameters, a nominal 0.1 s lag
    after = replay_error(data, params.replace(gamma=min(v["gamma"], 0.0)), v["tau"], v["theta_offset"],
                         start=n_fit)
    return dyn.to_dict() | {"fit_samples": n_fit, "heldout_rms_before": before, "heldout_rms_after": after}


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
