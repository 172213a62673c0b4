"""What ``mpajax identify`` does with a log, as library functions: the static fit (of the whole log or of its
first part), the dynamic step scored on samples it did not fit, the sim-to-real report and the residual figure.

The command line parses its flags, calls these and prints what they return; a script or notebook calls the same.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .._params import Params
from .._results import FitOutcome, fit_outcome_name
from .dynamic import fit_static_dynamic, prediction_error
from .logdata import IdentificationError, estimate_lag, log_data, samples_from_log
from .report import plot_sim_to_real, report_markdown, to_json
from .scoring import check_split, sim_to_real
from .static import FitResult, fit_static, identified_params, identify_split

if TYPE_CHECKING:
    from collections.abc import Callable

    from .logdata import LogLike

__all__ = ["identify_static", "identify_dynamic", "require_converged", "plot_static_fit", "sim_to_real_report",
           "write_sim_to_real", "DYNAMIC_SHARE", "MIN_SCORED"]

DYNAMIC_SHARE = 0.7  # without a split, the dynamic fit takes at most this first share of the log ...
MIN_SCORED = 20  # ... and at least this many samples after it are scored


def require_converged(fit: FitResult, what: str) -> None:
    """Refuse a fit that stopped short (its values are its last point, not a minimum): IdentificationError
    naming ``what`` and the outcome."""
    if not fit.converged:
        raise IdentificationError(f"{what} did not converge ({fit_outcome_name(fit.outcome)}): "
                                  f"{FitOutcome[fit.outcome]}", fit.outcome)


def identify_static(log: LogLike, base: Params, *, model: str = "linear", split: float | None = None,
                    pressure: str = "meas", horizon: float | None = None) -> tuple[Params, FitResult, int]:
    """The static fit of ``model`` on the log's samples before ``split`` (a fraction of its duration; None: all of
    them). With ``horizon`` (s) the split is first checked to leave room for the sim-to-real predictions of that
    length after it (``check_split``), before any fitting.

    Returns (``base`` with the fitted values, the FitResult, the number of samples fitted: the held-out part starts
    there). Warnings of the fit (dropped NaN rows) propagate; a fit that did not converge is refused
    (``require_converged``)."""
    d = log_data(log)
    if split is not None:
        check_split(d["t"], split, 1e-9 if horizon is None else horizon)
        params, fit, n_id = identify_split(log, base, model=model, split=split, pressure=pressure)
    else:
        n_id = np.asarray(d["t"]).size
        fit = fit_static(*samples_from_log(d, base, pressure=pressure), base, model)
        params = identified_params(base, fit)
    require_converged(fit, f"the {fit.model} fit")
    return params, fit, n_id


def identify_dynamic(log: LogLike, base: Params, params: Params, fit: FitResult, *, model: str = "linear",
                     pressure: str = "meas", n_id: int | None = None,
                     fit_seconds: float = 6.0) -> tuple[dict, Params]:
    """The dynamic step after a static fit, scored on samples it did not fit.

    ``fit_static_dynamic`` (gamma, the regulator lag and delay, the angle offset, with the static fit as the prior)
    on the fitted part (``n_id`` samples, from ``identify_static``; without a split, the first DYNAMIC_SHARE of
    the log), at most ``fit_seconds`` of it. Then the open-loop prediction error (from the measured state every
    segment, as long as the fit's segments) after it, of three parameter sets: ``base`` (before identification),
    ``params`` (the static fit) and the static + dynamic fit; ``base`` and ``params`` are replayed with the lag
    estimated on the scored part. A score is None where the scored part holds NaN.

    Returns (the JSON block ``mpajax identify --dynamic`` writes, the static + dynamic parameters). A log that
    leaves fewer than MIN_SCORED samples to score, or a fit that stops short, is refused (IdentificationError)."""
    t = np.asarray(log_data(log)["t"])
    N = t.size
    n_id = N if n_id is None else n_id
    n_fit = int(min(n_id if n_id < N else DYNAMIC_SHARE * N, np.searchsorted(t, t[0] + fit_seconds)))
    held = n_id if n_id < N else n_fit  # with a split the held-out part; else what follows the dynamic fit
    if N - held < MIN_SCORED:
        raise IdentificationError(f"the log is too short to hold out a test stretch ({N} samples)")
    p_dyn, static, dyn, offsets = fit_static_dynamic(log, base, model=model, stop=n_id, dyn_stop=n_fit,
                                                     pressure=pressure, first=fit)
    tau_e, d_e = estimate_lag(log, held)  # the lag the "before" sets are replayed with
    require_converged(static, f"the {static.model} static refit")
    require_converged(dyn, "the dynamic fit")
    dt = float(np.median(np.diff(t)))
    v = dyn.values | {k: dyn.fixed[k] for k in ("tau", "delay", "theta_offset") if k in dyn.fixed}

    def score(p, tau, delay, off=0.0):  # open-loop predictions through the fit's compiled kernel
        e = prediction_error(log, p, tau, delay, off, start=held, segment=dyn.fixed["segment"],
                             segments=dyn.fixed["segments"])
        return e if math.isfinite(e) else None

    out = dyn.to_dict() | {
        "fit_samples": n_fit, "heldout_start": held, "heldout_samples": N - held, "heldout_is_split": n_id < N,
        "lag_estimate": {"tau": tau_e, "delay": d_e * dt},
        "heldout_rms_base": score(base, tau_e, d_e * dt),
        "heldout_rms_before": score(params, tau_e, d_e * dt),
        "heldout_rms_after": score(p_dyn, v["tau"], v["delay"], v["theta_offset"]),
        "offset_rounds": offsets, "static_refit": static.to_dict(), "params": p_dyn.to_dict()}
    return out, p_dyn


def plot_static_fit(fit: FitResult, log: LogLike, base: Params, path: str | Path | None = None, *,
                    pressure: str = "meas", stop: int | None = None, dpi: float = 120):
    """The static fit's residuals against pressure, and their histogram, for the samples [0, stop) it was fitted
    on: a matplotlib Figure, also written to ``path`` where given (any format matplotlib writes, from the
    suffix). Drawn on its own Figure, so no backend is selected (a notebook shows the returned figure)."""
    from matplotlib.figure import Figure

    d = log_data(log)
    head = d if stop is None else {k: np.asarray(v)[:stop] for k, v in d.items()}
    P, L, v, f = samples_from_log(head, base, pressure=pressure)
    P = P[np.isfinite(P) & np.isfinite(L) & np.isfinite(v) & np.isfinite(f)]  # the rows the fit kept
    fig = Figure(figsize=(10, 3.8), layout="constrained")
    a, b = fig.subplots(1, 2)
    a.plot(P / 1e6, fit.residuals, ".", ms=2, alpha=0.5)
    a.axhline(0, color="k", lw=0.8)
    a.set(xlabel="pressure P (MPa)", ylabel="residual f_model − f_measured (N)", title=f"{fit.model} model")
    a.grid(alpha=0.3)
    b.hist(fit.residuals, bins=60, color="tab:gray")
    b.set(xlabel="residual (N)", ylabel="samples", title=f"RMS {fit.rms:.3g} N, cond {fit.cond:.3g}")
    if path is not None:
        fig.savefig(path, dpi=dpi)
    return fig


def sim_to_real_report(log: LogLike, before: Params, after: Params, *, split: float, horizon: float = 1.5,
                       model: str = "linear", before_source: str = "the built-in defaults",
                       dynamic: Params | None = None, source: str = "") -> tuple[dict, list[str]]:
    """``sim_to_real`` of ``before`` and ``after`` (the ``model`` fit of the first ``split`` of the log), and
    ``dynamic`` (the dynamic fit's parameters, as "after_dynamic") where given, with the notes the report prints
    under its table. ``before_source`` says where ``before`` came from, ``source`` names the log."""
    res = sim_to_real(log, before, after, split=split, horizon=horizon,
                      extra=None if dynamic is None else {"after_dynamic": dynamic})
    res["log"] = source
    res["model"] = model
    notes = [f"before: {before_source} with the log's controller settings; after: the {model} fit of the first "
             f"{split:g} of the log ({res['n_id']} samples), `mpajax identify --report`."]
    if dynamic is not None:
        notes.append("after_dynamic: the dynamic fit's gamma and tension parameters (`--dynamic`: fitted inside "
                     "the same first part, jointly with the static fit as their prior). It is scored like the "
                     "others: the open-loop replay uses the same estimated lag, not the dynamic fit's, and its "
                     "angle offset is not applied.")
    return res, notes


def write_sim_to_real(res: dict, notes: list[str], directory: str | Path, *, title: str,
                      stage: Callable[[Path], str | Path] | None = None) -> dict:
    """DIR/sim2real.png, .json and .md of a ``sim_to_real_report``; ``stage`` (e.g. ``mpajax._io.Outputs.stage``)
    maps each final path to the path to write. Returns the summary per parameter set and the restarts."""
    from .._io import dumps

    stage = (lambda p: p) if stage is None else stage
    d = Path(directory)
    plot_sim_to_real(res, stage(d / "sim2real.png"))
    Path(stage(d / "sim2real.json")).write_text(dumps(to_json(res), indent=1))
    Path(stage(d / "sim2real.md")).write_text(report_markdown(res, title, notes))
    return res["summary"] | {"restarts": res["restarts"]}
