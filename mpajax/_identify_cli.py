"""``mpajax identify LOG [--model linear|conservation] [--out params.json] [--plot residuals.png]
[--split F] [--report DIR [--params FILE] [--horizon S]]``."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

from .cli import UsageError, _num

__all__ = ["add_commands"]


def add_commands(sub, numeric_flags: set[str]) -> None:
    numeric_flags.update({"--split", "--horizon", "--fit-seconds"})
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
    p.add_argument("--split", type=_num, metavar="F",
                   help="fit only the first fraction F in (0, 1) of the log's duration (default: all of it; "
                        "0.5 with --report); the rest is held out")
    p.add_argument("--report", type=Path, metavar="DIR",
                   help="sim-to-real report on the held-out part: DIR/sim2real.png, .json and .md, the "
                        "--params (default: the built-in defaults) before and the fitted parameters after")
    p.add_argument("--params", type=Path,
                   help="the simulator's parameters before identification (JSON; the log's controller settings "
                        "are kept); default: the log's parameters, or with --report the built-in defaults")
    p.add_argument("--horizon", type=_num, default=1.5,
                   help="--report: seconds per prediction from the measured state (default 1.5)")
    p.add_argument("--json", action="store_true", help="print the fit as one JSON object")
    p.set_defaults(run=_run)


def _run(args) -> int:
    import numpy as np

    from ._identify import IdentificationError, fit_conservation, fit_linear, identified_params, samples_from_log
    from ._io import atomic_path
    from ._params import Params
    from ._sim2real import Sim2RealError, check_split, identify_split, with_log_controller
    from .cli import load_params_file
    from .rig.runlog import load_log

    for flag, path, suffix in (("--out", args.out, ".json"), ("--plot", args.plot, ".png")):
        if path is not None and path.suffix.lower() != suffix:
            raise UsageError(f"{flag} {path}: the file name must end in {suffix}")
    if args.report is not None and args.report.exists() and not args.report.is_dir():
        raise UsageError(f"--report {args.report}: exists and is not a directory")
    split = 0.5 if args.split is None and args.report is not None else args.split
    if not args.horizon > 0:
        raise UsageError(f"--horizon {args.horizon:g}: must be > 0 s")
    if split is not None and not 0.0 < split < 1.0:
        raise UsageError(f"--split {split:g}: must be a fraction of the log's duration in (0, 1), e.g. 0.5")
    if not args.log.is_file():
        raise UsageError(f"{args.log}: no such log file")
    try:
        log = load_log(args.log)
    except ValueError as e:
        raise UsageError(str(e)) from None
    if args.params is not None:
        base = with_log_controller(load_params_file(args.params), log)
    elif args.report is not None:
        base = with_log_controller(Params(), log)
    else:
        base = Params.from_dict(log.meta.get("params", {}))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            if split is not None:  # the fit sees the samples before the split only
                check_split(log.data["t"], split, args.horizon if args.report is not None else 1e-9)
                params, fit, n_id = identify_split(log, base, model=args.model, split=split,
                                                   pressure=args.pressure)
                head = {k: v[:n_id] for k, v in log.data.items()}
            else:
                head, n_id = log.data, len(log)
                P, L, v, f = samples_from_log(head, base, pressure=args.pressure)
                if args.model == "linear":
                    fit = fit_linear(P, L, v, f, L_tilde=float(base.mpa.L_tilde))
                else:
                    fit = fit_conservation(P, L, v, f, base.mpa)
                params = identified_params(base, fit)
        except (IdentificationError, Sim2RealError) as e:
            raise UsageError(f"{args.log}: {e}") from None
    notes = [str(w.message) for w in caught] + fit.notes
    out = {"params": params.to_dict(), "fit": fit.to_dict() | {"notes": notes}, "log": str(args.log)}
    if split is not None:
        out["split"] = {"fraction": split, "fit_samples": n_id, "heldout_samples": len(log) - n_id}
    if args.dynamic:
        out["dynamic"] = _dynamic(log.data, base, params, args.fit_seconds, limit=n_id)
    report = _report(log, base, params, split, args) if args.report is not None else None
    if args.out:
        with atomic_path(args.out) as tmp:
            Path(tmp).write_text(json.dumps(out, indent=1))
    if args.plot:
        P, L, v, f = samples_from_log(head, base, pressure=args.pressure)
        with atomic_path(args.plot) as tmp:
            _plot(fit, P[np.isfinite(P) & np.isfinite(L) & np.isfinite(v) & np.isfinite(f)], tmp)
    if args.json:
        print(json.dumps(out["fit"] | ({"report": report} if report else {})))
    else:
        est = ", ".join(f"{k} = {fit.values[k]:.5g} +- {fit.stderr[k]:.2g}" for k in fit.names)
        where = f" (first {split:g} of the log)" if split is not None else ""
        print(f"{fit.model} fit of {fit.n} samples{where}: {est}; residual RMS {fit.rms:.3g} N, condition "
              f"{fit.cond:.3g}")
        for n in notes:
            print(f"note: {n}")
        if args.dynamic:
            d = out["dynamic"]
            est = ", ".join(f"{k} = {d['values'][k]:.5g} +- {d['stderr'][k]:.2g}" for k in d["values"])
            print(f"dynamic fit over {d['fit_samples']} samples: {est}; held-out angle RMS error "
                  f"{d['heldout_rms_before']:.4g} rad with the log's parameters, {d['heldout_rms_after']:.4g} rad "
                  "identified")
        if report:
            b, a = report["before"], report["after"]
            print(f"sim-to-real on the held-out part ({report['restarts']} restarts, {args.horizon:g} s ahead): "
                  f"theta RMS {b['pred_theta_rms']:.3g} -> {a['pred_theta_rms']:.3g} rad (closed loop), "
                  f"{b['pred_open_loop_theta_rms']:.3g} -> {a['pred_open_loop_theta_rms']:.3g} rad (open loop); "
                  f"phi RMS {b['pred_phi_rms']:.3g} -> {a['pred_phi_rms']:.3g} rad; report in {args.report}")
    return 0


def _report(log, before, after, split, args) -> dict:
    """Write DIR/sim2real.{png,json,md}; return the before/after summary."""
    from ._io import atomic_path
    from ._sim2real import Sim2RealError, plot_sim_to_real, report_markdown, sim_to_real, to_json

    try:
        res = sim_to_real(log, before, after, split=split, horizon=args.horizon)
    except Sim2RealError as e:
        raise UsageError(f"--report: {e}") from None
    res["log"] = str(args.log)
    res["model"] = args.model
    d = Path(args.report)
    d.mkdir(parents=True, exist_ok=True)
    plot_sim_to_real(res, d / "sim2real.png")
    with atomic_path(d / "sim2real.json") as tmp:
        Path(tmp).write_text(json.dumps(to_json(res), indent=1))
    before_src = f"--params {args.params}" if args.params else "the built-in defaults"
    with atomic_path(d / "sim2real.md") as tmp:
        Path(tmp).write_text(report_markdown(res, f"Sim-to-real report: {args.log.name}", [
            f"before: {before_src} with the log's controller settings; after: the {args.model} fit of the first "
            f"{split:g} of the log ({res['n_id']} samples), `mpajax identify --report`."]))
    return res["summary"] | {"restarts": res["restarts"]}


def _dynamic(data, base, params, fit_seconds, limit=None):
    import numpy as np

    from ._identify import IdentificationError, fit_dynamic, replay_error

    t = np.asarray(data["t"])
    n_fit = int(min(0.7 * t.size, np.searchsorted(t, t[0] + fit_seconds), t.size if limit is None else limit))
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
