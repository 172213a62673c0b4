"""Sim-to-real report: how well a parameter set predicts a rig log's held-out part, before and after
identification.

The log is split in time at ``split`` (fraction of its duration): the static fit (``identify_split``) sees
only the samples before the split; every error below is measured only on the samples after it.

Error measures on the held-out part (all in rad):

- **k-second-ahead prediction** ("multiple shooting" style): at restart points every ``horizon`` s the model
  is re-initialised from the measured state and run for ``horizon`` s, then compared with the log.
  (a) closed loop, ``mpajax.simulate`` with the log's controller settings from (theta, theta', phi1, phi2):
  RMS error of theta and of the wrapped phase difference phi = phi1 - phi2;
  (b) open loop, the dynamic fit's replay model (``replay``: the set-points in force, ``setpoints``, delayed
  and lagged, the lag solved exactly per interval), from (theta, theta', P1, P2 measured): RMS error of theta.
  A span holding a watchdog-vented sample (``vented``) is left out: the simulator cannot vent.
- **free run**: the closed loop from the measured state at the split over the whole held-out part, compared
  per window by features that survive phase drift: the circular mean and resultant length of phi, the swing
  (max - min) / 2 and the mean posture of theta (and, drift-sensitive, the plain RMS errors).
- **open-loop replay** of the whole held-out part from its start.

theta' of a measured state is the least-squares slope over 5 samples centred on it (inside the held-out
part). The regulator lag and command delay for (b) are estimated from the identification part
(``estimate_lag``) and are the same for every parameter set, so the comparison is about the parameters alone.
The logs of the tests and experiments/sim2real.py come from ``mpajax.rig.virtual_log`` (deterministic,
in-process).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import jax.numpy as jnp
import numpy as np

from .._derivative import centred_slopes
from .._params import Params
from .._simulate import simulate
from .logdata import (
    CONTROLLER_KEYS,
    Sim2RealError,
    estimate_lag,
    log_data,
    setpoints,
    split_index,
    vented,
    with_log_controller,
)
from .replay import _explicit_S, _jump_times, _replay_exact_jit

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

    from .logdata import LogLike

__all__ = ["check_split", "sim_to_real", "MIN_RESTARTS"]

MIN_RESTARTS = 2

def _plan(t, split, horizon):
    """(n_id, samples per prediction m, restart indices) or a Sim2RealError saying what is too short."""
    if not (isinstance(horizon, int | float) and math.isfinite(horizon) and horizon > 0):
        raise Sim2RealError(f"horizon = {horizon!r}: must be a positive number of seconds")
    n_id = split_index(t, split)
    t = np.asarray(t, float)
    N = t.size
    dt = float(np.median(np.diff(t)))
    m = max(int(round(horizon / dt)), 2)  # samples per prediction
    k0 = n_id + 2  # first restart: theta' from 5 samples inside the held-out part
    ks = k0 + m * np.arange(max((N - 1 - k0) // m, 0))
    if ks.size < MIN_RESTARTS:
        held_s = float(t[-1] - t[n_id]) if n_id < N else 0.0
        raise Sim2RealError(
            f"the held-out part is too short: {held_s:.3g} s ({N - n_id} samples) after split {split:g} of a "
            f"{t[-1] - t[0]:.3g} s log, but {MIN_RESTARTS} predictions of horizon {horizon:g} s need at least "
            f"{MIN_RESTARTS * m * dt + 3 * dt:.3g} s; lower the split or the horizon, or record a longer log")
    return n_id, m, ks

def check_split(t: ArrayLike, split: float, horizon: float = 1.5) -> int:
    """Index of the first held-out sample, after checking that the split is in (0, 1) and that the held-out
    part holds at least 2 predictions of ``horizon`` s (Sim2RealError otherwise): before any fitting."""
    return _plan(t, split, horizon)[0]

def _wrap(x):
    return (np.asarray(x) + np.pi) % (2 * np.pi) - np.pi

def _rms(x):
    x = np.asarray(x, float)
    return float(np.sqrt(np.mean(x**2))) if np.all(np.isfinite(x)) else math.inf

def _circ(phi):
    c, s = float(np.mean(np.cos(phi))), float(np.mean(np.sin(phi)))
    return math.atan2(s, c) % (2 * math.pi), math.hypot(c, s)

def _features(t, theta, phi, edges):
    rows = []
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        w = (t >= a) & (t < b) & np.isfinite(theta)
        if w.sum() < 2:
            rows.append([math.nan] * 4)
            continue
        m, R = _circ(phi[w])
        rows.append([m, R, float(np.ptp(theta[w]) / 2), float(np.mean(theta[w]))])
    return np.asarray(rows)

def _log_vents(log) -> dict:
    from ..rig.replay import log_vents

    return log_vents(log)


def sim_to_real(log: LogLike, params_before: Params, params_after: Params, *, split: float = 0.5, horizon: float = 1.5,
                window: float | None = None, tau: float | tuple[float, float] | None = None,
                log_controller: bool = True, extra: dict[str, Params] | None = None) -> dict:
    """Sim-to-real errors of ``params_before`` and ``params_after`` on the held-out part of a rig log.

    ``log``: a LoadedLog (or its ``data`` dict) with columns t, theta, phi1, phi2, p{1,2}_cmd, p{1,2}_meas
    (and fw_sp{1,2}, fw_flags where present: the set-points in force and the watchdog's vents).
    ``horizon``: s per k-second-ahead prediction; restarts every ``horizon`` s from 2 samples after the
    split; a restart whose span holds a vented sample is left out (the simulator cannot vent), and at least
    2 must remain. ``window``: s per feature window of the free run (default: the held-out part in 4).
    ``tau``: regulator lag (s) of the open-loop replay, or a pair (tau, delay in samples; a lone tau: delay
    0, each sample's set-point held over its interval); default ``estimate_lag`` on the identification
    part. ``log_controller``: run the closed loop with the log's controller settings (meta params) rather
    than the ones in the given parameter sets. ``extra``: more labelled parameter sets scored the same way
    (e.g. the true plant of a virtual rig).

    Returns a dict with ``summary`` (per set: the scalar errors), ``series`` (time series for the figure)
    and the settings used; ``to_json`` drops the series.
    """
    d = log_data(log)
    missing = [c for c in ("t", "theta", "phi1", "phi2", "p1_cmd", "p2_cmd", "p1_meas", "p2_meas") if c not in d]
    if missing:
        raise Sim2RealError(f"the log lacks the column(s) {', '.join(missing)}")
    t = np.asarray(d["t"], float)
    n_id, m, ks = _plan(t, split, horizon)
    N = t.size
    dt = float(np.median(np.diff(t)))
    k0 = int(ks[0])
    held_s = float(t[-1] - t[n_id])
    theta = np.asarray(d["theta"], float)
    phi1, phi2 = np.asarray(d["phi1"], float), np.asarray(d["phi2"], float)
    phi = phi1 - phi2
    u1, u2, u_source = setpoints(log)
    pm1, pm2 = (np.asarray(d[f"p{i}_meas"], float) for i in (1, 2))
    bad = [c for c, a in (("theta", theta), ("phi1", phi1), ("phi2", phi2), ("set-point 1", u1),
                          ("set-point 2", u2), ("p1_meas", pm1), ("p2_meas", pm2)) if not np.all(np.isfinite(a[n_id:]))]
    if bad:
        raise Sim2RealError(f"the held-out part holds NaN/inf in {', '.join(bad)}: it cannot be scored")
    vent = vented(log)
    keep = np.array([not vent[k: k + m + 1].any() for k in ks])
    if keep.sum() < MIN_RESTARTS:
        raise Sim2RealError(f"only {int(keep.sum())} of {ks.size} prediction spans of the held-out part are free of "
                            f"watchdog vents ({int(vent[n_id:].sum())} vented samples): too few to score")
    ks = ks[keep]
    if tau is None:
        tau, delay = estimate_lag(d, n_id, setpoints_pa=(u1, u2))
    else:
        tau, delay = (float(tau), 0.0) if np.ndim(tau) == 0 else (float(tau[0]), float(tau[1]))
    thd = np.full(N, np.nan)
    thd[n_id:] = centred_slopes(t[n_id:], theta[n_id:])
    # One uniform grid for every run, from each start over the rest of the held-out part: restart r is
    # compared on t[ks[r]] + g[:m + 1] (measured values interpolated, so a missed frame does not shift the
    # comparison), and the run from k0 over the whole grid is the free run (closed loop) and the whole
    # held-out replay (open loop). One grid shape: one compile per parameter structure.
    g = dt * np.arange(int(np.floor((t[-1] - t[k0]) / dt + 1e-9)) + 1)
    starts = np.unique(np.concatenate([[k0], ks]))
    row = {int(k): i for i, k in enumerate(starts)}
    tq = t[ks][:, None] + g[None, : m + 1]  # (restarts, m + 1) comparison times
    th_m = np.interp(tq, t, theta)
    ph_m = np.interp(tq, t, phi)
    sets = {"before": params_before, "after": params_after, **(extra or {})}
    if log_controller:
        sets = {k: with_log_controller(v, log) for k, v in sets.items()}
    runs = {k: _explicit_S(v) for k, v in sets.items()}

    t_free = t[k0] + g
    th_free_m, ph_free_m = np.interp(t_free, t, theta), np.interp(t_free, t, phi)
    window = held_s / 4 if window is None else float(window)
    n_win = max(int(g[-1] // window), 1)
    edges = t[k0] + window * np.arange(n_win + 1)
    feat_meas = _features(t_free, th_free_m, ph_free_m, edges)

    # The open-loop runs: from each start over len(g) samples of the log (times past its end extended by dt,
    # set-points held there), one shape for every start and set, hence one compile per log length.
    n_g = g.size
    t_ext = np.concatenate([t, t[-1] + dt * np.arange(1, n_g + 1)])
    U1, U2 = jnp.asarray(u1, dtype=float), jnp.asarray(u2, dtype=float)
    seg = {int(k): (jnp.asarray(t_ext[k: k + n_g]), jnp.arange(k, k + n_g - 1),
                    jnp.asarray(_jump_times(t_ext[k: k + n_g], delay))) for k in starts}

    def open_loop(p, k):  # theta on t[k] + g
        ts, kk, jumps = seg[int(k)]
        ys, _ = _replay_exact_jit(p, jnp.asarray(tau, dtype=float), jnp.asarray(float(delay)),
                                  jnp.asarray([theta[k], thd[k], pm1[k], pm2[k]]), ts, kk, U1, U2, jumps)
        return np.interp(t[k] + g, t_ext[k: k + n_g], np.asarray(ys[:, 0]))

    summary, series = {}, {}
    for name, p in runs.items():
        cl = [simulate(p, float(g[-1]), ts=g, y0=[theta[k], thd[k], phi1[k], phi2[k]]) for k in starts]
        # a loop, not vmap: compiling the batched solve costs more than batching saves on these few restarts
        ol = np.stack([open_loop(p, k) for k in starts])
        th_cl = np.stack([np.asarray(cl[row[int(k)]].theta[: m + 1]) for k in ks])
        ph_cl = np.stack([np.asarray(cl[row[int(k)]].phi[: m + 1]) for k in ks])
        th_ol = np.stack([ol[row[int(k)], : m + 1] for k in ks])
        free = cl[row[k0]]
        th_f, ph_f = np.asarray(free.theta), np.asarray(free.phi)
        feat = _features(t_free, th_f, ph_f, edges)
        e_th = np.array([_rms(a - b) for a, b in zip(th_cl, th_m, strict=True)])
        e_ph = np.array([_rms(_wrap(a - b)) for a, b in zip(ph_cl, ph_m, strict=True)])
        e_ol = np.array([_rms(a - b) for a, b in zip(th_ol, th_m, strict=True)])
        dfe = np.abs(feat - feat_meas)
        dfe[:, 0] = np.abs(_wrap(feat[:, 0] - feat_meas[:, 0]))
        summary[name] = {
            "pred_theta_rms": _rms(e_th), "pred_phi_rms": _rms(e_ph), "pred_open_loop_theta_rms": _rms(e_ol),
            "replay_theta_rms": _rms(ol[row[k0]] - th_free_m),
            "free_theta_rms": _rms(th_f - th_free_m), "free_phi_rms": _rms(_wrap(ph_f - ph_free_m)),
            "free_phi_bar_err": float(np.nanmean(dfe[:, 0])), "free_phi_R_err": float(np.nanmean(dfe[:, 1])),
            "free_swing_err": float(np.nanmean(dfe[:, 2])), "free_posture_err": float(np.nanmean(dfe[:, 3])),
            "free_diverged": bool(free.diverged),
        }
        series[name] = {"pred_theta": th_cl, "pred_phi": ph_cl, "pred_open_loop_theta": th_ol,
                        "err_theta": e_th, "err_phi": e_ph, "err_open_loop": e_ol, "free_theta": th_f,
                        "free_phi": ph_f, "features": feat}
    return {
        "split": float(split), "n_id": int(n_id), "n_heldout": int(N - n_id), "t_split": float(t[n_id]),
        "t_end": float(t[-1]), "horizon": float(m * dt), "restarts": int(ks.size),
        "restarts_vented": int((~keep).sum()), "vented_heldout": int(vent[n_id:].sum()),
        "vents": _log_vents(log),  # the whole run's watchdog vents and whether it is degraded (docs/rig.md)
        "tau": float(tau), "delay": float(delay * dt), "setpoints": u_source, "window": float(window),
        "controller": {k: float(getattr(sets["before"].controller, k)) for k in CONTROLLER_KEYS},
        "params": {k: v.to_dict() for k, v in sets.items()},
        "summary": summary,
        "series": {"t": t, "theta": theta, "phi": phi, "t_pred": tq, "t_restart": t[ks], "edges": edges,
                   "features_meas": feat_meas, "t_free": t_free, **series},
    }
