"""Dynamic fit (``fit_dynamic``, ``fit_static_dynamic``): gamma, the regulator lag, the set-points' delay and
the angle offset from a log's angle and monitored pressures, by multiple shooting through the open-loop
plant (:mod:`.replay`, forward-mode Jacobians), with the static fit as the prior of the tension parameters;
and the open-loop errors a parameter set leaves on a stretch of a log (``replay_error``,
``prediction_error``) through the same plant model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import least_squares

from .._derivative import centred_slopes
from .._params import Params
from .._results import FitOutcome
from .logdata import IdentificationError, Sim2RealError, estimate_lag, log_data, samples_from_log, setpoints
from .replay import _explicit_S, _jump_times, _replay_exact, _replay_exact_jit
from .static import GAMMA_SCALE, FitResult, _check_identifiable, fit_static, identified_params

if TYPE_CHECKING:
    from typing import Any

    from jax.typing import ArrayLike

    from .logdata import LogLike

__all__ = ["fit_dynamic", "fit_static_dynamic", "dynamic_params", "replay_error", "prediction_error",
           "DYNAMIC_NAMES", "STATIC_NAMES"]

DYNAMIC_NAMES = ("gamma", "tau", "delay", "theta_offset")

GAP_WEIGHT = 30.0  # continuity residuals between shooting segments, in noise units: near-hard constraints

STATIC_NAMES = {"linear": ("S1", "S2", "S3", "S4"), "conservation": ("braid_angle", "C1", "C2")}

POSITIVE = ("C1", "C2")  # fitted in logs, here as in fit_conservation

_STATE_SCALE = np.array([1.0, 1.0, 1e5, 1e5])  # unknowns theta, theta', P1/1e5, P2/1e5 of a segment start

def _static_values(p: Params) -> np.ndarray:
    """The static fit's tension parameters (less gamma) that the dynamic fit holds, in STATIC_NAMES order."""
    if p.mpa.tension_model == "linear":
        return np.asarray([float(s) for s in p.mpa.S_fit])
    return np.asarray([float(x) for x in (p.mpa.braid_angle, p.mpa.C1, p.mpa.C2)])

def _with_static(p: Params, z, gamma):
    if p.mpa.tension_model == "linear":
        p = eqx.tree_at(lambda q: q.mpa.S_fit, p, tuple(z[i] for i in range(4)))
    else:
        p = eqx.tree_at(lambda q: (q.mpa.braid_angle, q.mpa.C1, q.mpa.C2), p, (z[0], z[1], z[2]))
    return eqx.tree_at(lambda q: q.mpa.gamma, p, gamma)

def _dyn_globals(g_free, args):
    """(gamma, tau, delay in samples, theta offset) from the fitted ones; held ones from args["g0"]."""
    g = args["g0"].at[jnp.asarray(args["free"])].set(g_free)
    return GAMMA_SCALE * g[0], jnp.exp(g[1]), g[2], g[3]

def _segment_out(v, nf, seg, args):
    """One shooting segment, v = (fitted globals, held static values z, start state): its data residuals
    in noise units (angle, pressure 1, pressure 2 at each sample) and its end state (theta, theta', P1, P2)."""
    gamma, tau, d, off = _dyn_globals(v[:nf], args)
    params = _with_static(args["params"], v[nf:-4], gamma)
    ts, kk, jumps, th_m, p1_m, p2_m, m = seg
    ys, P = _replay_exact(params, tau, d, v[-4:] * jnp.asarray(_STATE_SCALE), ts, kk, args["u1"], args["u2"],
                          jumps)
    sig_th, sig_p = args["sigma"][0], args["sigma"][1]
    r = jnp.concatenate([m[0] * (ys[:, 0] - (th_m - off)) / sig_th, m[1] * (P[:, 0] - p1_m) / sig_p,
                         m[2] * (P[:, 1] - p2_m) / sig_p])
    return jnp.concatenate([r, ys[-1], P[-1]])

def _kernel_args(free, g0, params: Params, t, u1, u2, idx, theta, p1, p2, mask, sigma=None, jumps=None) -> dict:
    """The arguments of the segment kernels: which globals are fitted (``free``) and the held ones (``g0``), the
    plant, the drive (u1, u2 per sample, Pa), and per segment (rows of ``idx``, sample indices into t and the
    drive) the sample times, the interval of each step, the measured angle and pressures and the residual
    weights; ``sigma`` (noise levels) and ``jumps`` (the solver's steps) where they are known already."""
    out = {"free": free, "g0": jnp.asarray(g0), "params": params, "u1": jnp.asarray(u1), "u2": jnp.asarray(u2),
           "ts": jnp.asarray(t[idx]), "kk": jnp.asarray(idx[:, :-1]), "theta": jnp.asarray(theta),
           "p1": jnp.asarray(p1), "p2": jnp.asarray(p2), "mask": jnp.asarray(mask)}
    return out | ({} if sigma is None else {"sigma": jnp.asarray(sigma)}) | ({} if jumps is None else {"jumps": jumps})


def _segments(args):
    return (args["ts"], args["kk"], args["jumps"], args["theta"], args["p1"], args["p2"], args["mask"])


def _dyn_blocks(gz, S, args):
    """Every segment's outputs (``_segment_out``) and their Jacobian with respect to (fitted globals, z,
    that segment's start): the multiple-shooting Jacobian is block sparse, so each segment needs only
    those tangents, not one per unknown of the whole fit."""
    nf = len(args["free"])

    def one(s, sg):
        def f(v):
            out = _segment_out(v, nf, sg, args)
            return out, out

        J, out = jax.jacfwd(f, has_aux=True)(jnp.concatenate([gz, s]))
        return out, J

    return jax.vmap(one)(S, _segments(args))


def _dyn_outputs(gz, S, args):
    """Every segment's outputs alone (``_segment_out``), for scoring a parameter set: no tangents."""
    nf = len(args["free"])
    return jax.vmap(lambda s, sg: _segment_out(jnp.concatenate([gz, s]), nf, sg, args))(S, _segments(args))


# Module level, jitted once: logs of the same length with the same segments, fitted unknowns and tension
# model share one compile (the data, weights and parameter values are arguments).
_dyn_blocks_jit = eqx.filter_jit(_dyn_blocks)
_dyn_outputs_jit = eqx.filter_jit(_dyn_outputs)


def _lm(evaluate, x, *, max_nfev: int = 300, tol: float = 1e-10):
    """Levenberg-Marquardt on ``evaluate(x) -> (r, J, aux)``: scipy's ``least_squares(method="lm")``
    (MINPACK's lmder, Marquardt's scaling by the Jacobian's column norms, ``x_scale="jac"``) given our
    Jacobian, assembled in NumPy from the per-segment blocks of the compiled kernel. Returns (x, r, J,
    aux, iterations: Jacobian evaluations, outcome: a FitOutcome, converged or max_evaluations where
    ``max_nfev`` residual evaluations ran out; MINPACK's improper-input status raises as failed). A
    non-finite trial point counts as a huge residual, so its step is rejected."""
    memo: dict = {}

    def at(xv):  # one kernel call gives both r and J; lmder asks for J only at accepted points
        key = xv.tobytes()
        if key not in memo:
            memo.clear()
            r, J, aux = evaluate(np.array(xv))
            if not memo and xv is x and not np.all(np.isfinite(r)):
                raise IdentificationError("the dynamic fit's start values give a non-finite residual",
                                          FitOutcome.failed)
            memo[key] = (np.where(np.isfinite(r), r, 1e100), J, aux)
        return memo[key]

    at(x)
    res = least_squares(lambda xv: at(xv)[0], x, jac=lambda xv: at(xv)[1], method="lm", x_scale="jac",
                        ftol=tol, xtol=tol, gtol=tol, max_nfev=max_nfev)
    if res.status < 0:
        raise IdentificationError(f"the dynamic fit failed: {res.message}", FitOutcome.failed)
    r, J, aux = at(res.x)
    return res.x, r, J, aux, int(res.njev), FitOutcome.converged if res.status > 0 else FitOutcome.max_evaluations

def fit_dynamic(data: LogLike, params: Params, *, segment: float = 1.0, tau0: float | None = None,
                gamma0: float | None = None, delay0: float | None = None,
                setpoints_pa: tuple[ArrayLike, ArrayLike] | None = None, start: int = 0, stop: int | None = None,
                fit_delay: bool = True, fit_offset: bool = True, static: FitResult | None = None,
                init: FitResult | None = None, max_nfev: int = 300) -> FitResult:
    """Fit gamma, the regulator lag tau, the set-points' delay and the angle-sensor offset to a log by
    multiple shooting through the open-loop plant (Eqs. 1-5 + a first-order regulator lag).

    ``data``: a LoadedLog (or its data dict) with t, theta, p{1,2}_meas and the set-points; samples
    [start, stop) are fitted. The plant is driven by ``setpoints_pa`` (u1, u2 in Pa per sample), default
    ``logdata.setpoints(data)``: the set-points in force as the firmware reports them (which show its
    vents and clamping), or the commanded p{1,2}_cmd where the log has no firmware codes or config. The
    drive is delayed by ``delay`` (s; a fraction of a sample switches inside the interval: with the
    firmware's codes the delay is in [-dt, 0] and the command latency is dt + delay) and lagged by tau,
    solved exactly per interval (``_replay_exact``). Start values: gamma from ``gamma0`` or ``params``; tau
    and the delay from ``estimate_lag`` on the same samples unless given (``tau0``, ``delay0`` in s); the
    offset 0; or all from ``init``, an earlier dynamic fit of the same stretch. ``fit_delay`` /
    ``fit_offset`` False hold those at their start values.

    Each ``segment`` s is integrated from its own fitted start state (theta, theta', P1, P2), with the
    continuity gaps between segments as heavily weighted residuals. The residuals are the angle and the
    two monitored pressures, each divided by its noise level: the fit is repeated with the residual RMS
    per channel as the new levels (first nominal: 1e-3 rad, 1 kPa) until they change by less than 10 %.
    The standard errors, cov = s^2 (J^T J)^-1 from the Jacobian at the solution with s^2 = RSS / (N - p),
    are then those of the measurement noise actually left. They assume white residuals: honest when the
    plant model is right, too small when a model error leaves structure in the residuals (the fitted
    values then compensate for it). ``rms`` of the result is the angle residual RMS (rad); ``extra`` holds
    both noise levels.

    The tension parameters other than gamma (S1..S4, or braid angle, C1, C2) are held at ``params``'s,
    and the errors are then conditional on them (too small where those are uncertain). If they come from
    a static fit, pass it as ``static``: they are then fitted too, with the static fit as their prior (its
    values and covariance, less gamma, as whitened residuals; C1, C2 in logs, their prior no wider than a
    factor e), so the result combines both fits, the log's dynamics correct what the force data left
    uncertain, and the errors carry that uncertainty. With the prior, the tension parameters are in
    ``values`` too; ``extra["stderr_given_static"]`` holds the errors of the dynamic parameters with them
    held instead, and ``extra["prior_chi2"]`` how far the dynamics moved them (a note where p < 0.001).

    ``max_nfev``: residual evaluations per Levenberg-Marquardt pass at most. ``outcome`` of the result is
    ``FitOutcome.converged``, or ``FitOutcome.max_evaluations`` where a pass ran out (the noise levels are
    then not refined further, and the values and errors are those of its last point, with a note).
    """
    d, log = log_data(data), data
    st = _stretch(d, log, slice(start, stop), segment, setpoints_pa)
    free = (0, 1) + ((2,) if fit_delay else ()) + ((3,) if fit_offset else ())
    warm, tau0, delay0, g0, gvec = _start_values(st, params, free, init, tau0, gamma0, delay0)
    pa = _explicit_S(params)
    prior = _static_prior(static, pa, st.notes) if static is not None else None
    prob = _Shooting(st, pa, free, gvec, prior)
    x, sigma = _initial_unknowns(prob, st, gvec, init if warm else None)
    x, r, J, sigma, iterations, outcome = _fit_noise_levels(prob, x, sigma, max_nfev)
    return _dynamic_result(prob, st, x, r, J, sigma, iterations, outcome, tau0=tau0, delay0=delay0, g0=g0)


@dataclass
class _Stretch:
    """The fitted stretch of a log, cut to whole shooting segments."""

    t: np.ndarray  # sample times, s
    u1: np.ndarray  # set-points driving the plant, Pa
    u2: np.ndarray
    fill: list  # theta, p1_meas, p2_meas with NaN samples interpolated (start values only)
    finite: list  # where theta, p1_meas, p2_meas are finite (the residual mask)
    dt: float  # median sample period, s
    per: int  # samples per segment
    nseg: int
    n_used: int  # samples fitted: nseg * per + 1
    idx: np.ndarray  # (nseg, per + 1) sample index of each segment's samples, ends shared
    mask: np.ndarray  # (nseg, 3, per + 1) residual weights: finite, a shared end counted once
    drive: str  # where the set-points came from (logdata.setpoints)
    notes: list


def _stretch(d: dict, log, sl: slice, segment: float, setpoints_pa) -> _Stretch:
    """Step 1 of ``fit_dynamic``: samples ``sl`` of the log cut to whole ``segment``-s shooting segments, the
    drive (the firmware's set-points in force, the commands, or ``setpoints_pa``), and the residual mask (NaN
    samples of theta or the monitored pressures left out, interpolated for the start values only)."""
    t = np.asarray(d["t"], float)[sl]
    if setpoints_pa is None:
        U1, U2, drive = setpoints(log)
    else:
        (U1, U2), drive = setpoints_pa, "given"
    u1, u2 = np.asarray(U1, float)[sl], np.asarray(U2, float)[sl]
    theta_m = np.asarray(d["theta"], float)[sl]
    pm1, pm2 = np.asarray(d["p1_meas"], float)[sl], np.asarray(d["p2_meas"], float)[sl]
    if t.size < 3:
        raise IdentificationError(f"{t.size} samples: too few for a dynamic fit")
    dt = float(np.median(np.diff(t)))
    per = max(int(round(segment / dt)), 4)
    nseg = (t.size - 1) // per
    if nseg < 1:
        raise IdentificationError(f"{t.size} samples: need at least {per + 1} for one {segment:g} s segment")
    n_used = nseg * per + 1
    t, u1, u2, theta_m, pm1, pm2 = (a[:n_used] for a in (t, u1, u2, theta_m, pm1, pm2))
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(u1)) and np.all(np.isfinite(u2))):
        raise IdentificationError("the time or set-point columns hold NaN/inf in the fitted stretch")
    finite = [np.isfinite(a) for a in (theta_m, pm1, pm2)]
    n_bad = int(sum((~f).sum() for f in finite))
    notes = []
    if n_bad:
        if not all(f.sum() >= 2 for f in finite):
            raise IdentificationError("the fitted stretch holds fewer than 2 finite samples of theta, p1_meas "
                                      "or p2_meas")
        notes.append(f"dynamic fit: {n_bad} NaN/inf values of theta, p1_meas, p2_meas left out of the residuals")
    fill = [np.interp(t, t[f], a[f]) for f, a in zip(finite, (theta_m, pm1, pm2), strict=True)]
    idx = np.arange(nseg)[:, None] * per + np.arange(per + 1)[None, :]  # segment samples, ends shared
    mask = np.stack([f.astype(float)[idx] for f in finite], 1)  # (nseg, 3, per + 1)
    mask[:-1, :, -1] = 0.0  # a shared end sample counts once, in the later segment
    return _Stretch(t, u1, u2, fill, finite, dt, per, nseg, n_used, idx, mask, drive, notes)


def _start_values(st: _Stretch, params: Params, free, init, tau0, gamma0, delay0):
    """Step 2: start values of gamma, tau, the delay and the offset. From ``init`` when it is a dynamic fit of
    the same stretch with the same unknowns (``warm``), else gamma from ``gamma0`` or ``params``, tau and the
    delay from ``estimate_lag`` unless given, the offset 0. Returns (warm, tau0, delay0 (s), gamma0,
    gvec = the scaled globals (gamma / GAMMA_SCALE, log tau, delay in samples, offset))."""
    nf = len(free)
    warm = (init is not None and init.model == "dynamic" and init.unknowns is not None
            and init.names[:nf] == tuple(DYNAMIC_NAMES[i] for i in free)
            and init.fixed.get("segments") == st.nseg and init.extra.get("samples") == st.n_used)
    if warm:
        v0 = {**init.fixed, **init.values}
        tau0, delay0 = (v0["tau"] if tau0 is None else tau0), (v0["delay"] if delay0 is None else delay0)
        gamma0 = v0["gamma"] if gamma0 is None else gamma0
    elif tau0 is None or delay0 is None:
        try:
            tau_e, d_e = estimate_lag({"t": st.t, "p1_meas": st.fill[1], "p2_meas": st.fill[2]},
                                      setpoints_pa=(st.u1, st.u2))
        except Sim2RealError as e:
            raise IdentificationError(f"dynamic fit: {e}") from None
        tau0 = tau_e if tau0 is None else tau0
        delay0 = d_e * st.dt if delay0 is None else delay0
    g0 = float(params.mpa.gamma) if gamma0 is None else float(gamma0)
    off0 = float({**init.fixed, **init.values}.get("theta_offset", 0.0)) if warm else 0.0
    return warm, tau0, delay0, g0, np.array([g0 / GAMMA_SCALE, math.log(tau0), delay0 / st.dt, off0])


@dataclass
class _Prior:
    """The static fit as a prior on the tension parameters (``fit_dynamic(static=)``)."""

    names: tuple
    z_hat: np.ndarray  # its values
    z_se: np.ndarray  # its standard errors
    W: np.ndarray  # whitens the fitted zeta by the static fit's correlation
    pos: np.ndarray  # positive parameters (C1, C2), fitted in logs
    z_slog: np.ndarray  # per error, the step of log z (se / z_hat, at most 1), 0 where not positive


def _static_prior(static: FitResult, pa: Params, notes: list) -> _Prior:
    """Step 3: the static fit's values and (marginal) covariance, less gamma, as the prior; C1 and C2 stay
    positive (log z = log z_hat + s zeta with s = se / z_hat, at most 1: a factor e per error)."""
    model = pa.mpa.tension_model
    znames = STATIC_NAMES[model]
    if static.cov is None or static.model != model or not set(znames) <= set(static.names):
        raise IdentificationError(f"static = a {static.model} fit without its covariance: pass the {model} "
                                  "fit that gave params")
    iz = [static.names.index(nm) for nm in znames]
    z_hat = np.array([static.values[nm] for nm in znames])
    z_se = np.array([static.stderr[nm] for nm in znames])
    W = np.linalg.inv(np.linalg.cholesky(np.asarray(static.cov)[np.ix_(iz, iz)] / np.outer(z_se, z_se)))
    pos = np.array([nm in POSITIVE for nm in znames])
    z_slog = np.where(pos, np.minimum(z_se / np.where(pos, z_hat, 1.0), 1.0), 0.0)
    if np.any(pos & (z_se > z_hat)):
        notes.append("prior of " + ", ".join(nm for nm, p, a, b in zip(znames, pos, z_se, z_hat, strict=True)
                                             if p and a > b)
                     + ": the static fit's error exceeds the value, so it is narrowed to a factor e")
    return _Prior(znames, z_hat, z_se, W, pos, z_slog)


class _Shooting:
    """Step 4: the multiple-shooting least-squares problem. Unknowns x = (fitted globals, the tension
    parameters in units of their prior's errors when ``prior`` is given, each segment's start state /
    _STATE_SCALE); ``evaluate`` gives the weighted residuals (data, continuity gaps, prior) and their
    Jacobian, assembled from the per-segment blocks of the compiled kernel."""

    def __init__(self, st: _Stretch, pa: Params, free, gvec, prior: _Prior | None):
        self.st, self.free, self.prior = st, free, prior
        self.nf = len(free)
        self.model = pa.mpa.tension_model
        self.z_hat = _static_values(pa) if prior is None else prior.z_hat
        self.nz = len(STATIC_NAMES[self.model])
        self.nzf = self.nz if prior is not None else 0
        self.n_x = self.nf + self.nzf + 4 * st.nseg
        self.R = 3 * (st.per + 1)  # data residuals per segment
        self.n_data = int(st.mask.sum())
        i, f = st.idx, st.fill
        self.args = _kernel_args(free, gvec, pa, st.t, st.u1, st.u2, i, f[0][i], f[1][i], f[2][i], st.mask)

    def z_of(self, xv):
        """The tension parameters: fitted in units of their static errors, or held."""
        pr = self.prior
        if pr is None:
            return self.z_hat
        zeta = xv[self.nf: self.nf + self.nz]
        return np.where(pr.pos, pr.z_hat * np.exp(np.clip(pr.z_slog * zeta, -50.0, 50.0)), pr.z_hat + pr.z_se * zeta)

    def dz(self, xv):
        """d z / d zeta."""
        return np.where(self.prior.pos, self.z_of(xv) * self.prior.z_slog, self.prior.z_se)

    def evaluate(self, xv, sig, jumps):
        """(weighted residuals, Jacobian, None) with the segments' Jacobians put in place."""
        nf, nz, nzf, nseg, R = self.nf, self.nz, self.nzf, self.st.nseg, self.R
        a = self.args | {"sigma": jnp.asarray(sig), "jumps": jumps}
        out, Jb = _dyn_blocks_jit(jnp.asarray(np.concatenate([xv[:nf], self.z_of(xv)])),
                                  jnp.asarray(xv[nf + nzf:].reshape(nseg, 4)), a)
        out, Jb = np.asarray(out), np.array(Jb)
        if self.prior is not None:
            Jb[:, :, nf: nf + nz] *= self.dz(xv)
        w4 = GAP_WEIGHT * np.array([1 / sig[0], 0.1 / sig[0], 1 / sig[1], 1 / sig[1]])
        rows = nseg * R + 4 * (nseg - 1) + nzf
        r, J = np.zeros(rows), np.zeros((rows, self.n_x))
        for j in range(nseg):
            rs, c = slice(j * R, (j + 1) * R), nf + nzf + 4 * j
            r[rs], J[rs, : nf + nzf], J[rs, c: c + 4] = out[j, :R], Jb[j, :R, : nf + nzf], Jb[j, :R, nf + nz:]
            if j < nseg - 1:  # continuity: the end of segment j is the start of segment j + 1
                gs = slice(nseg * R + 4 * j, nseg * R + 4 * j + 4)
                r[gs] = w4 * (out[j, R:] - xv[c + 4: c + 8] * _STATE_SCALE)
                J[gs, : nf + nzf] = w4[:, None] * Jb[j, R:, : nf + nzf]
                J[gs, c: c + 4] = w4[:, None] * Jb[j, R:, nf + nz:]
                J[gs, c + 4: c + 8] = -np.diag(w4 * _STATE_SCALE)
        if self.prior is not None:  # the prior: the static fit's estimate, whitened by its covariance
            r[-nz:], J[-nz:, nf: nf + nz] = self.prior.W @ xv[nf: nf + nz], self.prior.W
        return r, J, None

    def jumps_for(self, xv):
        """The solver steps to every sample time and to the drive's switch inside each interval."""
        dl = float(self.args["g0"][2]) if 2 not in self.free else float(xv[self.free.index(2)])
        return jnp.asarray(np.stack([_jump_times(self.st.t[i], dl) for i in self.st.idx]))

    def noise(self, r, sig):
        """Residual RMS per channel (rad, Pa)."""
        st = self.st
        rr = (r[: st.nseg * self.R].reshape(st.nseg, 3, st.per + 1) ** 2).sum(axis=(0, 2))
        n_ch = st.mask.sum(axis=(0, 2))
        return np.array([math.sqrt(rr[0] / n_ch[0]) * sig[0],
                         math.sqrt((rr[1] + rr[2]) / (n_ch[1] + n_ch[2])) * sig[1]])


def _initial_unknowns(prob: _Shooting, st: _Stretch, gvec, init: FitResult | None):
    """Step 5: the unknowns and noise levels to start from: a warm ``init``'s (its prior-unit tension
    parameters converted to this prior's units), else the start globals, the prior's values and each
    segment's measured start state (theta' by ``centred_slopes``), with nominal levels 1e-3 rad, 1 kPa."""
    nf, nz, pr = prob.nf, prob.nz, prob.prior
    if init is not None and init.unknowns.size == prob.n_x:
        x = np.asarray(init.unknowns, float).copy()
        sigma = np.asarray([init.extra["sigma_theta"], init.extra["sigma_p"]])
        if pr is not None and all(nm in init.values for nm in pr.names):  # in units of this prior
            zp = np.array([init.values[nm] for nm in pr.names])
            ratio = np.where(pr.pos, np.maximum(zp, 1e-300) / np.where(pr.pos, pr.z_hat, 1.0), 1.0)
            x[nf: nf + nz] = np.where(pr.pos, np.log(ratio) / np.where(pr.pos, pr.z_slog, 1.0),
                                      (zp - pr.z_hat) / pr.z_se)
        return x, sigma
    thd = centred_slopes(st.t, st.fill[0])
    x = np.concatenate([gvec[list(prob.free)], np.zeros(prob.nzf),
                        (np.stack([st.fill[0], thd, st.fill[1], st.fill[2]], 1)[st.idx[:, 0]]
                         / _STATE_SCALE).ravel()])
    return x, np.array([1e-3, 1e3])


def _fit_noise_levels(prob: _Shooting, x, sigma, max_nfev: int = 300):
    """Step 6: Levenberg-Marquardt in the current noise units, repeated with the residual RMS per channel as
    the new levels until they change by less than 10 % (at most 4 fits), or until a fit runs out of its
    ``max_nfev`` evaluations. Returns (x, r, J in the final units, sigma, iterations, outcome)."""
    iterations = 0
    for _ in range(4):
        # the step grid follows the delay at every point, so r and J are of one function
        x, r, J, _, it, outcome = _lm(lambda xv, s=sigma: prob.evaluate(xv, s, prob.jumps_for(xv)), x,
                                      max_nfev=max_nfev)
        iterations += it
        if outcome != FitOutcome.converged:
            return x, r, J, sigma, iterations, outcome
        new = prob.noise(r, sigma)
        if not np.all(np.isfinite(new) & (new > 0)):
            raise IdentificationError(f"the dynamic fit's residuals are degenerate (angle {new[0]:g} rad, "
                                      f"pressure {new[1]:g} Pa)")
        change = np.max(np.abs(new / sigma - 1.0))
        sigma = new
        if change < 0.1:
            break
    r, J, _ = prob.evaluate(x, sigma, prob.jumps_for(x))  # in the final noise units
    return x, r, J, sigma, iterations, outcome


def _dynamic_result(prob: _Shooting, st: _Stretch, x, r, J, sigma, iterations, outcome, *, tau0, delay0,
                    g0) -> FitResult:
    """Step 7: the FitResult: values, standard errors (cov = s^2 (J^T J)^-1, of the reported values through
    their scales), the errors with the tension parameters held, the residuals' lag-1 autocorrelation, the
    prior's chi-square, and the notes."""
    nf, nz, nzf, n_x, nseg, R, per, dt = prob.nf, prob.nz, prob.nzf, prob.n_x, st.nseg, prob.R, st.per, st.dt
    joint, model, notes = prob.prior is not None, prob.model, st.notes
    if outcome != FitOutcome.converged:
        notes.append(f"dynamic fit: {FitOutcome[outcome]} ({iterations} Jacobian evaluations)")
    names = tuple(DYNAMIC_NAMES[i] for i in prob.free)
    znames_fit = STATIC_NAMES[model] if joint else ()
    names_all = names + znames_fit + tuple(
        f"seg{j}_{k}" for j in range(nseg) for k in ("theta", "theta_dot", "P1", "P2"))
    cond = _check_identifiable(J, names_all, prob.n_data)
    s2 = float(r[: nseg * R] @ r[: nseg * R]) / max(prob.n_data + nzf - n_x, 1)
    cov = s2 * np.linalg.inv(J.T @ J)
    gamma, tau, dl, off = (float(v) for v in _dyn_globals(jnp.asarray(x[:nf]), prob.args))
    full = {"gamma": gamma, "tau": tau, "delay": dl * dt, "theta_offset": off}
    if joint:
        full |= dict(zip(znames_fit, prob.z_of(x).tolist(), strict=True))
    scale = np.array([{"gamma": GAMMA_SCALE, "tau": tau, "delay": dt, "theta_offset": 1.0}[nm] for nm in names]
                     + (prob.dz(x).tolist() if joint else []))
    cov_r = cov[: nf + nzf, : nf + nzf] * np.outer(scale, scale)  # of the reported values
    se = dict(zip(names + znames_fit, np.sqrt(np.maximum(np.diag(cov_r), 0.0)).tolist(), strict=True))
    keep = np.r_[np.arange(nf), np.arange(nf + nzf, n_x)]  # the tension parameters taken as exact
    cov_c = s2 * np.linalg.inv((J.T @ J)[np.ix_(keep, keep)])
    se_given = dict(zip(names, (scale[:nf] * np.sqrt(np.maximum(np.diag(cov_c)[:nf], 0.0))).tolist(), strict=True))
    held = {nm: full[nm] for nm in DYNAMIC_NAMES if nm not in names}
    ra = r[: nseg * R].reshape(nseg, 3, per + 1)[:, 0]  # angle residuals per segment (masked ones are 0)
    rho = float(np.sum(ra[:, 1:] * ra[:, :-1]) / max(np.sum(ra**2), 1e-300))
    if rho > 0.5:
        notes.append(f"the angle residuals are strongly correlated (lag-1 autocorrelation {rho:.2f}): a model error "
                     "rather than sensor noise, so the fitted values compensate for it and the standard errors "
                     "are too small")
    notes.append(f"multiple shooting over {nseg} segments of {per * dt:.3g} s ({st.n_used} samples), driven by the "
                 + {"fw_sp": "set-points the firmware reports", "p_cmd": "commanded set-points",
                    "given": "given set-points"}[st.drive])
    prior_chi2 = None
    if joint:
        notes.append(f"{', '.join(znames_fit)} refitted jointly, with the {model} static fit as their prior")
        from scipy.stats import chi2

        prior_chi2 = float(r[-nz:] @ r[-nz:])  # how far the dynamics moved them, in the static fit's errors
        if chi2.sf(prior_chi2, nz) < 1e-3:
            notes.append(f"the log's dynamics disagree with the static fit (chi-square {prior_chi2:.3g} for {nz} "
                         f"values, p < 0.001): a model error, which the refitted values compensate for")
    names_out = names + znames_fit
    return FitResult("dynamic", names_out, {nm: full[nm] for nm in names_out}, se, cond, float(sigma[0]),
                     prob.n_data, r, fixed={"segment": float(per * dt), "segments": nseg, **held}, notes=notes,
                     extra={"sigma_theta": float(sigma[0]), "sigma_p": float(sigma[1]), "s2": s2,
                            "drive": st.drive, "samples": st.n_used, "iterations": iterations,
                            "residual_autocorr": rho, "prior_chi2": prior_chi2, "tau_start": float(tau0),
                            "delay_start": float(delay0), "gamma_start": g0, "stderr_given_static": se_given},
                     cov=cov_r, unknowns=x, outcome=outcome)

def dynamic_params(params: Params, dyn: FitResult) -> Params:
    """``params`` with a dynamic fit's gamma, and its tension parameters where it refitted them."""
    v = dyn.values
    out = params.replace(gamma=min(v["gamma"], 0.0))
    if all(k in v for k in STATIC_NAMES["linear"]):
        return out.replace(S_fit=[v[k] for k in STATIC_NAMES["linear"]])
    if all(k in v for k in STATIC_NAMES["conservation"]):
        return out.replace(braid_angle=v["braid_angle"], C1=max(v["C1"], 0.0), C2=max(v["C2"], 0.0))
    return out

def fit_static_dynamic(data: LogLike, base: Params, *, model: str = "linear", stop: int | None = None,
                       dyn_stop: int | None = None, pressure: str = "meas", rounds: int = 4,
                       first: FitResult | None = None, **dynamic_kw: Any):
    """The static fit (``fit_linear`` / ``fit_conservation`` on samples [0, stop)) and ``fit_dynamic`` on
    samples [0, dyn_stop) (default: stop), alternated: an angle-sensor offset biases the static fit (its
    lengths and velocities come from the logged angle), so each round refits it on theta less the
    dynamic fit's offset (from the third round a secant step), until the offset moves by less than its
    standard error (at most ``rounds`` rounds). Each dynamic fit takes that round's static fit as the
    prior of the tension parameters (``fit_dynamic(static=)``).

    ``first``: the static fit of the first round (on the logged angle as it is), if already made.

    Returns (params, static_fit, dynamic_fit, offsets): ``base`` with the dynamic fit's gamma and tension
    parameters in place (``dynamic_params``), both fits of the last round, and the offset each round's
    static fit was made with.
    Warnings of the static fit (dropped NaN rows) propagate.
    """
    d = log_data(data)
    stop = np.asarray(d["t"]).size if stop is None else stop
    dyn_stop = stop if dyn_stop is None else min(dyn_stop, stop)
    head = {k: np.asarray(d[k])[:stop] for k in ("t", "theta", "f1", "f2", f"p1_{pressure}", f"p2_{pressure}")}
    off, offsets, dyn, history = 0.0, [], None, []
    for _ in range(max(int(rounds), 1)):
        offsets.append(off)
        P, L, v, f = samples_from_log(head | {"theta": head["theta"] - off}, base, pressure=pressure)
        fit = first if first is not None and off == 0.0 else fit_static(P, L, v, f, base, model)
        params = identified_params(base, fit)
        dyn = fit_dynamic(data, params, stop=dyn_stop, static=fit, init=dyn, **dynamic_kw)
        if "theta_offset" not in dyn.values or not (fit.converged and dyn.converged):
            break  # no offset to refine, or a fit stopped short: the rounds would build on its last point
        new = dyn.values["theta_offset"]
        if abs(new - off) < dyn.stderr["theta_offset"]:  # a change within its noise moves the static fit by
            break  # far less than its own errors (an offset of 0.01 rad moves S1..S4 by about 1 error)
        # the next offset: a secant step on new(off) = off once two rounds are known, else new itself
        prev = history[-1] if history else None
        history.append((off, new))
        if prev is not None and off != prev[0]:
            slope = (new - prev[1]) / (off - prev[0])
            off = off + (new - off) / (1.0 - slope) if abs(slope) < 0.9 else new
        else:
            off = new
    return dynamic_params(params, dyn), fit, dyn, offsets

def replay_error(data: LogLike, params: Params, tau: float, theta_offset: float = 0.0, *, start: int = 0,
                 stop: int | None = None, delay: float = 0.0,
                 setpoints_pa: tuple[ArrayLike, ArrayLike] | None = None) -> float:
    """RMS angle error (rad) of the open-loop plant replayed over samples [start, stop) of a log.

    Starts 2 samples in, from the measured state there (theta less ``theta_offset``, theta' as the slope
    of the first 5 samples, the monitored pressures), and is driven by ``setpoints_pa`` (default
    ``logdata.setpoints(data)``: the firmware's set-points in force, or the commands) delayed by
    ``delay`` s through the lag ``tau``: the sim-to-real error a parameter set leaves on that stretch.
    NaN where the stretch holds NaN.
    """
    d, log = log_data(data), data
    t = np.asarray(d["t"], float)
    stop = t.size if stop is None else stop
    u1, u2 = setpoints(log)[:2] if setpoints_pa is None else setpoints_pa
    dt = float(np.median(np.diff(t)))
    theta = np.asarray(d["theta"], float) - theta_offset
    k = start + 2  # the replay starts here, theta' the centred 5-sample slope inside [start, stop)
    if stop - start < 6:
        return math.nan
    thd = centred_slopes(t[start: start + 5], theta[start: start + 5])[2]
    y0 = np.asarray([theta[k], thd, d["p1_meas"][k], d["p2_meas"][k]], dtype=float)
    if not np.all(np.isfinite(y0)):
        return math.nan
    ys, _ = _replay_exact_jit(_explicit_S(params), jnp.asarray(tau, dtype=float), jnp.asarray(delay / dt),
                              jnp.asarray(y0), jnp.asarray(t[k:stop]), jnp.arange(k, stop - 1),
                              jnp.asarray(u1, dtype=float), jnp.asarray(u2, dtype=float),
                              jnp.asarray(_jump_times(t[k:stop], delay / dt)))
    return float(np.sqrt(np.mean((np.asarray(ys[:, 0]) - theta[k:stop]) ** 2)))

def prediction_error(data: LogLike, params: Params, tau: float, delay: float = 0.0, theta_offset: float = 0.0, *,
                     start: int = 0, stop: int | None = None, segment: float = 1.0, segments: int = 3,
                     setpoints_pa: tuple[ArrayLike, ArrayLike] | None = None) -> float:
    """RMS angle error (rad) of ``segment``-s-ahead open-loop predictions over samples [start, stop).

    From 2 samples after ``start``, every ``segment`` s, the plant starts from the measured state (theta
    less ``theta_offset``, theta' the centred 5-sample slope, the monitored pressures) and runs for
    ``segment`` s, driven as in ``fit_dynamic`` (the set-points delayed by ``delay`` s, lag ``tau``); the
    samples after each start are scored (a last, partial segment too). The predictions go through the
    dynamic fit's segment model without its tangents, ``segments`` at a time (one compile per segment length
    and count). NaN where the stretch holds NaN.
    """
    d, log = log_data(data), data
    t = np.asarray(d["t"], float)
    N = t.size if stop is None else min(stop, np.asarray(d["t"]).size)
    t = t[:N]
    u1, u2 = setpoints(log)[:2] if setpoints_pa is None else setpoints_pa
    cols = [np.asarray(d["theta"], float)[:N] - theta_offset, np.asarray(d["p1_meas"], float)[:N],
            np.asarray(d["p2_meas"], float)[:N], np.asarray(u1, float)[:N], np.asarray(u2, float)[:N]]
    a0 = start + 2
    dt = float(np.median(np.diff(t)))
    per = max(int(round(segment / dt)), 4)
    if N - a0 < 3 or not all(np.all(np.isfinite(c[start:N])) for c in cols):
        return math.nan
    nseg_all = -(-(N - 1 - a0) // per)  # the last one may be partial
    nchunk = -(-nseg_all // segments)
    n_win = segments * per + 1
    n_pad = a0 + nchunk * segments * per + 1 - N  # samples past the end: edge values, not scored
    tt = np.concatenate([t, t[-1] + dt * np.arange(1, n_pad + 1)]) if n_pad > 0 else t
    cols = [np.concatenate([c, np.full(n_pad, c[-1])]) if n_pad > 0 else c for c in cols]
    th, p1, p2, w1, w2 = cols
    thd = np.full(tt.size, np.nan)
    thd[a0 - 2: N] = centred_slopes(t[a0 - 2: N], th[a0 - 2: N])
    pa = _explicit_S(params)
    g = np.array([float(params.mpa.gamma) / GAMMA_SCALE, math.log(tau), delay / dt, 0.0])
    idx = np.arange(segments)[:, None] * per + np.arange(per + 1)[None, :]
    sq, n = 0.0, 0
    for c in range(nchunk):
        b = a0 + c * segments * per
        k0 = b + idx[:, 0]
        S = np.stack([th[k0], np.where(k0 < N, thd[np.minimum(k0, N - 1)], 0.0), p1[k0], p2[k0]], 1)
        m = ((b + idx) < N) & (idx % per != 0)  # scored: inside the log, after each start
        jumps = jnp.asarray(np.stack([_jump_times(tt[b + i], delay / dt) for i in idx]))
        args = _kernel_args((0, 1, 2, 3), g, pa, tt[b:], w1[b: b + n_win], w2[b: b + n_win], idx, th[b + idx],
                            p1[b + idx], p2[b + idx], np.ones((segments, 3, per + 1)), sigma=np.ones(2), jumps=jumps)
        out = _dyn_outputs_jit(jnp.asarray(np.concatenate([g, _static_values(pa)])),
                               jnp.asarray(np.nan_to_num(S) / _STATE_SCALE), args)
        e = np.asarray(out)[:, : per + 1]  # model - (measured - offset), rad
        sq, n = sq + float(np.sum(e[m] ** 2)), n + int(m.sum())
    return math.sqrt(sq / n) if n else math.nan
