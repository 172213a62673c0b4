"""``mpajax identify LOG [--model linear|conservation] [--out params.json] [--plot residuals.png]
[--split F] [--report DIR [--params FILE] [--horizon S]]``."""

from __future__ import annotations

import warnings
from pathlib import Path

from .common import (
    UsageError,
    add_output_flags,
    add_param_flags,
    check_in,
    check_out,
    check_out_dir,
    file_path,
    load_params_file,
    number,
    plant_from_args,
    print_json,
)

__all__ = ["add_commands"]


def add_commands(sub) -> None:
    p = sub.add_parser("identify", help="fit the MPA tension model to a rig log: static least squares, "
                       "and with --dynamic also the plant's dynamics (gamma, regulator lag and delay, angle offset)")
    p.add_argument("log", type=file_path, help="run log written by `mpajax rig --log`")
    p.add_argument("--model", choices=["linear", "conservation"], default="linear",
                   help="tension model fitted: linear = Eq. 18 (S1..S4 in m^2, m, N/m, N; gamma in N s/m), "
                        "conservation = Eq. 14 (braid angle rad, C1, C2 Pa, gamma N s/m); default: linear")
    p.add_argument("--pressure", choices=["meas", "cmd"], default="meas",
                   help="pressure regressor: the regulators' measured output (meas) or the command (cmd), Pa; "
                        "default: meas")
    p.add_argument("--out", type=file_path, metavar="FILE.json", help="write the parameters, accepted by `simulate "
                   "--params` and `sweep --params`; default: not written")
    p.add_argument("--plot", type=file_path, metavar="FILE.png", help="write the residual figure, in any format "
                   "matplotlib writes (from the suffix); default: not drawn")
    p.add_argument("--dynamic", action="store_true",
                   help="also fit gamma, the regulator lag and delay and the angle offset through the plant's "
                        "dynamics (the --split part, else the first 70 %% of the log; at most --fit-seconds) "
                        "and report the held-out replay error before and after that step; default: off")
    p.add_argument("--fit-seconds", type=number, default=6.0, help="longest stretch for the dynamic fit, s; "
                   "default: 6 s")
    p.add_argument("--split", type=number, metavar="F",
                   help="fit only the first fraction F in (0, 1) of the log's duration (default: all of it; "
                        "0.5 with --report); the rest is held out")
    p.add_argument("--report", type=Path, metavar="DIR",
                   help="sim-to-real report on the held-out part: DIR/sim2real.png, .json and .md, the "
                        "--params (default: the built-in defaults) before and the fitted parameters after; "
                        "default: no report")
    add_param_flags(p, "--params", "--set", "--gamma", "--slack",
                    helps={"--params": "the simulator's parameters before identification (JSON file; the log's "
                                       "controller settings are kept); default: the log's parameters, or with "
                                       "--report the built-in defaults",
                           "--gamma": "MPA velocity coefficient before identification, N s/m (<= 0); default: "
                                      "the --params file's, else the log's (with --report the built-in -150)",
                           "--slack": "clamp each tension at 0 N in the parameters before identification; "
                                      "default: the --params file's, else the log's"})
    p.add_argument("--horizon", type=number, default=1.5,
                   help="--report: length of each prediction from the measured state, s; default: 1.5 s")
    add_output_flags(p, json_help="print the fit as one JSON object")
    p.set_defaults(run=_run)


def _run(args) -> int:
    import numpy as np

    from .._io import Outputs, dumps
    from .._limits import check_duration
    from .._paramfile import params_of_log
    from .._params import Params
    from ..identify import (
        IdentificationError,
        Sim2RealError,
        check_split,
        fit_static,
        identified_params,
        identify_split,
        samples_from_log,
        with_log_controller,
    )
    from ..rig.runlog import load_log

    check_out(args.out, ".json", "--out")
    check_out(args.plot, None, "--plot", plot=True)
    check_out_dir(args.report, "--report")
    split = 0.5 if args.split is None and args.report is not None else args.split
    check_duration("--horizon", args.horizon)
    check_duration("--fit-seconds", args.fit_seconds)
    if split is not None and not 0.0 < split < 1.0:
        raise UsageError(f"--split {split:g}: must be a fraction of the log's duration in (0, 1), e.g. 0.5")
    check_in(args.log, "log file")
    try:
        log = load_log(args.log)
    except UnicodeDecodeError:  # a ValueError too: caught first
        raise UsageError(f"{args.log}: not a text file (a run log is CSV)") from None
    except ValueError as e:
        raise UsageError(str(e)) from None
    pre_notes = []
    if "params" in log.meta:
        logged = params_of_log(log.meta, str(args.log))  # checked even where only its controller is kept
    elif args.params is None:
        raise UsageError(f"{args.log}: the log's metadata holds no 'params' (not written by `mpajax rig`?): give "
                         "the parameters it ran with, --params FILE")
    else:
        logged = None
        pre_notes.append("the log's metadata holds no 'params': its controller settings (omega, sigma, phi0, A) "
                         f"are taken from --params {args.params}")
    if args.params is not None:
        base = with_log_controller(load_params_file(args.params), log)
    elif args.report is not None:
        base = with_log_controller(Params(), log)
    else:
        base = logged
    base = plant_from_args(args, base)  # flags last: defaults or the log < --params < --set/--gamma/--slack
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
                fit = fit_static(P, L, v, f, base, args.model)
                params = identified_params(base, fit)
        except (IdentificationError, Sim2RealError) as e:
            raise UsageError(f"{args.log}: {e}") from None
    _refuse_unconverged(fit, f"{args.log}: the {fit.model} fit")
    notes = pre_notes + [str(w.message) for w in caught] + fit.notes
    out = {"params": params.to_dict(), "fit": fit.to_dict() | {"notes": notes}, "log": str(args.log)}
    if split is not None:
        out["split"] = {"fraction": split, "fit_samples": n_id, "heldout_samples": len(log) - n_id}
    dyn_params = None
    if args.dynamic:
        out["dynamic"], dyn_params = _dynamic(log, base, params, fit, args, n_id)
    report = _report(log, base, params, split, args, dyn_params) if args.report is not None else None
    with Outputs() as staged:  # every file at the end, or none
        if args.out:
            Path(staged.stage(args.out)).write_text(dumps(out, indent=1) + "\n")
        if args.plot:
            P, L, v, f = samples_from_log(head, base, pressure=args.pressure)
            _plot(fit, P[np.isfinite(P) & np.isfinite(L) & np.isfinite(v) & np.isfinite(f)], staged.stage(args.plot))
        if report is not None:
            report = report(staged)
    if args.json:
        print_json(out["fit"] | ({"report": report} if report else {})
                   | ({"dynamic": out["dynamic"]} if args.dynamic else {}))
    else:
        est = ", ".join(f"{k} = {fit.values[k]:.5g} +- {fit.stderr[k]:.2g}" for k in fit.names)
        where = f" (first {split:g} of the log)" if split is not None else ""
        print(f"{fit.model} fit of {fit.n} samples{where}: {est}; residual RMS {fit.rms:.3g} N, condition "
              f"{fit.cond:.3g}")
        for n in notes:
            print(f"note: {n}")
        if args.dynamic:
            _print_dynamic(out["dynamic"], fit.model, "with --params" if args.params is not None else
                           "with the built-in defaults" if args.report is not None else "with the log's parameters")
        if report:
            b, a = report["before"], report["after"]
            print(f"sim-to-real on the held-out part ({report['restarts']} restarts, {args.horizon:g} s ahead): "
                  f"theta RMS {b['pred_theta_rms']:.3g} -> {a['pred_theta_rms']:.3g} rad (closed loop), "
                  f"{b['pred_open_loop_theta_rms']:.3g} -> {a['pred_open_loop_theta_rms']:.3g} rad (open loop); "
                  f"phi RMS {b['pred_phi_rms']:.3g} -> {a['pred_phi_rms']:.3g} rad; report in {args.report}")
            if "after_dynamic" in report:
                c = report["after_dynamic"]
                print(f"  with the dynamic fit's parameters: theta RMS {c['pred_theta_rms']:.3g} rad (closed loop), "
                      f"{c['pred_open_loop_theta_rms']:.3g} rad (open loop); phi RMS {c['pred_phi_rms']:.3g} rad")
    return 0


def _report(log, before, after, split, args, dynamic=None):
    """Compute the sim-to-real comparison; return a function that writes DIR/sim2real.{png,json,md} through
    an :class:`mpajax._io.Outputs` and returns the before/after summary (and after_dynamic, with --dynamic)."""
    from .._io import dumps
    from ..identify import Sim2RealError, plot_sim_to_real, report_markdown, sim_to_real, to_json

    try:
        res = sim_to_real(log, before, after, split=split, horizon=args.horizon,
                          extra=None if dynamic is None else {"after_dynamic": dynamic})
    except Sim2RealError as e:
        raise UsageError(f"--report: {e}") from None
    res["log"] = str(args.log)
    res["model"] = args.model
    before_src = f"--params {args.params}" if args.params else "the built-in defaults"
    notes = [f"before: {before_src} with the log's controller settings; after: the {args.model} fit of the first "
             f"{split:g} of the log ({res['n_id']} samples), `mpajax identify --report`."]
    if dynamic is not None:
        notes.append("after_dynamic: the dynamic fit's gamma and tension parameters (`--dynamic`: fitted inside "
                     "the same first part, jointly with the static fit as their prior). It is scored like the "
                     "others: the open-loop replay uses the same estimated lag, not the dynamic fit's, and its "
                     "angle offset is not applied.")

    def write(staged) -> dict:
        d = Path(args.report)
        plot_sim_to_real(res, staged.stage(d / "sim2real.png"))
        Path(staged.stage(d / "sim2real.json")).write_text(dumps(to_json(res), indent=1))
        Path(staged.stage(d / "sim2real.md")).write_text(
            report_markdown(res, f"Sim-to-real report: {args.log.name}", notes))
        return res["summary"] | {"restarts": res["restarts"]}

    return write


def _dynamic(log, base, params, fit, args, n_id):
    """``fit_static_dynamic`` on the --split part (without one: the first 70 % of the log), at most
    --fit-seconds of it, then the open-loop prediction error (from the measured state every segment, as
    long as the fit's segments) on the held-out part for the parameters before identification, the static
    fit, and the static + dynamic fit. Returns (the JSON block, the static + dynamic parameters)."""
    import math

    import numpy as np

    from ..identify import IdentificationError, Sim2RealError, estimate_lag, fit_static_dynamic, prediction_error

    t = np.asarray(log.data["t"])
    N = t.size
    n_fit = int(min(n_id if n_id < N else 0.7 * N, np.searchsorted(t, t[0] + args.fit_seconds)))
    held = n_id if n_id < N else n_fit  # with --split the held-out part; else what follows the dynamic fit
    if N - held < 20:
        raise UsageError(f"--dynamic: the log is too short to hold out a test stretch ({N} samples)")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the static fit's NaN warning was printed with the first fit
            p_dyn, static, dyn, offsets = fit_static_dynamic(log, base, model=args.model, stop=n_id, dyn_stop=n_fit,
                                                             pressure=args.pressure, first=fit)
        tau_e, d_e = estimate_lag(log, held)  # the lag the "before" sets are replayed with
    except (IdentificationError, Sim2RealError) as e:
        raise UsageError(f"--dynamic: {e}") from None
    _refuse_unconverged(static, f"--dynamic: the {static.model} static refit")
    _refuse_unconverged(dyn, "--dynamic: the dynamic fit")
    dt = float(np.median(np.diff(t)))
    v = dyn.values | {k: dyn.fixed[k] for k in ("tau", "delay", "theta_offset") if k in dyn.fixed}

    def score(p, tau, delay, off=0.0):  # 1 s-ahead open-loop predictions, through the fit's compiled kernel
        e = prediction_error(log, p, tau, delay, off, start=held, segment=dyn.fixed["segment"],
                             segments=dyn.fixed["segments"])
        return e if math.isfinite(e) else None  # None: the held-out part holds NaN, nothing to score

    out = dyn.to_dict() | {
        "fit_samples": n_fit, "heldout_start": held, "heldout_samples": N - held, "heldout_is_split": n_id < N,
        "lag_estimate": {"tau": tau_e, "delay": d_e * dt},
        "heldout_rms_base": score(base, tau_e, d_e * dt),
        "heldout_rms_before": score(params, tau_e, d_e * dt),
        "heldout_rms_after": score(p_dyn, v["tau"], v["delay"], v["theta_offset"]),
        "offset_rounds": offsets, "static_refit": static.to_dict(), "params": p_dyn.to_dict()}
    return out, p_dyn


def _refuse_unconverged(fit, what: str) -> None:
    """A fit that stopped short is not written out (its values are not a minimum): exit 2, naming the outcome."""
    from ..identify import FitOutcome, fit_outcome_name

    if not fit.converged:
        raise UsageError(f"{what} did not converge ({fit_outcome_name(fit.outcome)}): {FitOutcome[fit.outcome]}")


def _print_dynamic(d, model, base):
    est = ", ".join(f"{k} = {d['values'][k]:.5g} +- {d['stderr'][k]:.2g}" for k in d["values"])
    print(f"dynamic fit of the first {d['fit_samples']} samples ({d['fixed']['segments']} segments of "
          f"{d['fixed']['segment']:g} s, {len(d['offset_rounds'])} round(s) with the static fit): {est} "
          f"(tau, delay in s, offset in rad; the tension parameters refitted with the static fit as their "
          f"prior); residual RMS "
          f"{d['extra']['sigma_theta']:.3g} rad, {d['extra']['sigma_p']:.3g} Pa")
    for n in d["notes"]:
        if "strongly correlated" in n or "disagree" in n:
            print(f"note: dynamic fit: {n}")
    where = ("held-out part" if d["heldout_is_split"] else
             "samples after the dynamic fit's stretch (the static fit saw them: --split holds them out of both)")
    errs = [d[k] for k in ("heldout_rms_base", "heldout_rms_before", "heldout_rms_after")]
    if any(e is None for e in errs):
        print(f"dynamic fit: the {where} holds NaN: the open-loop prediction error is not scored")
        return
    lag = d["lag_estimate"]
    print(f"open-loop {d['fixed']['segment']:g} s predictions from the measured state over the {where} "
          f"({d['heldout_samples']} samples), angle RMS: {errs[0]:.4g} rad {base}, "
          f"{errs[1]:.4g} rad after the static {model} fit (both with the estimated lag "
          f"{1e3 * lag['tau']:.1f} ms, delay {1e3 * lag['delay']:.1f} ms), {errs[2]:.4g} rad after the dynamic step")
    if errs[2] > 1.05 * errs[1]:
        print(f"note: the dynamic step raised the held-out prediction error ({errs[1]:.4g} -> {errs[2]:.4g} rad): "
              "where the model lacks something, its values compensate for it; check them on held-out data before "
              "using them")


def _plot(fit, P, path):
    from .. import _style as st

    fig = st.figure((10, 3.8))  # drawn without pyplot: no backend needed
    a, b = fig.subplots(1, 2)
    a.plot(P / 1e6, fit.residuals, ".", ms=2, alpha=0.5)
    a.axhline(0, color="k", lw=0.8)
    a.set(xlabel="pressure P (MPa)", ylabel="residual f_model − f_measured (N)", title=f"{fit.model} model")
    a.grid(alpha=0.3)
    b.hist(fit.residuals, bins=60, color="tab:gray")
    b.set(xlabel="residual (N)", ylabel="samples", title=f"RMS {fit.rms:.3g} N, cond {fit.cond:.3g}")
    st.save(fig, path, 120)
