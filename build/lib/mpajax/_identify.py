"""Identification of the MPA tension model from measured (P, L, v, f) samples (static fit).

Linear approximation, Eq. 18:     f = S1 P + S2 P L + S3 L + S4 + gamma v
Conservation-law model, Eq. 14:   f = -P G1(L) + G2(L) + gamma v, over (braid_angle, C1, C2, gamma)

Both by Levenberg-Marquardt (optimistix) on the residuals, with standard errors from the Jacobian at the
optimum, cov = s^2 (J^T J)^-1, s^2 = RSS / (N - p). Parameters the data cannot separate are found from the
column-scaled Jacobian's singular values and named in the error; the rubber volume V_r (wall) only ever
appears multiplied by C1 and C2 in Eq. 16, so it is held at its given value and C1, C2 are fitted.

Dynamic fit (``fit_dynamic``, ``fit_static_dynamic``): gamma, the regulator lag, the set-points' delay and
the angle offset from a log's angle and monitored pressures, by multiple shooting through the open-loop
plant (diffrax, forward-mode Jacobians), with the static fit as the prior of the tension parameters.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from dataclasses import dataclass, field

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from ._params import MPA, Params
from ._pendulum import contraction_velocities, mpa_lengths
from ._tension import conservation_tension

__all__ = ["FitResult", "IdentificationError", "fit_linear", "fit_conservation", "fit_dynamic", "fit_static_dynamic",
           "dynamic_params", "samples_from_log", "identified_params", "replay_plant", "replay_error",
           "prediction_error"]

COND_LIMIT = 1e8  # column-scaled condition number above which a fit is refused


class IdentificationError(ValueError):
    """The data cannot determine the model (too few samples, NaNs everywhere, collinear regressors)."""


@dataclass
class FitResult:
    model: str
    names: tuple[str, ...]
    values: dict[str, float]
    stderr: dict[str, float]
    cond: float  # condition number of the column-scaled Jacobian at the optimum
    rms: float  # residual RMS, N
    n: int  # samples used
    residuals: np.ndarray = field(repr=False)
    fixed: dict[str, float] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    extra: dict = field(default_factory=dict)  # fit-specific diagnostics (the dynamic fit's noise levels)
    cov: np.ndarray | None = field(default=None, repr=False)  # covariance of the values, in ``names`` order
    unknowns: np.ndarray | None = field(default=None, repr=False)  # the dynamic fit's solution vector

    def to_dict(self) -> dict:
        out = {"model": self.model, "values": self.values, "stderr": self.stderr, "cond": self.cond,
               "rms": self.rms, "n": self.n, "fixed": self.fixed, "notes": self.notes}
        return out | ({"extra": self.extra} if self.extra else {})


def _clean(P, L, v, f):
    arrs = [np.asarray(a, dtype=float).ravel() for a in (P, L, v, f)]
    if len({a.size for a in arrs}) != 1:
        raise IdentificationError(f"P, L, v, f must have one length each; got {[a.size for a in arrs]}")
    ok = np.all([np.isfinite(a) for a in arrs], axis=0)
    if (~ok).any():
        warnings.warn(f"identify: dropped {int((~ok).sum())} of {ok.size} samples with NaN/inf", stacklevel=3)
    return [a[ok] for a in arrs]


def _check_identifiable(J, names, n):
    p = len(names)
    if n < 2 * p:
        raise IdentificationError(f"{n} usable samples for {p} parameters ({', '.join(names)}): need >= {2 * p}")
    scale = np.linalg.norm(J, axis=0)
    dead = [nm for nm, s in zip(names, scale, strict=True) if not s > 0]
    if dead:
        raise IdentificationError(f"unidentifiable: {', '.join(dead)} (the data never excite them)")
    Js = J / scale
    _, sv, Vt = np.linalg.svd(Js, full_matrices=False)
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf
    if cond > COND_LIMIT:
        weak = Vt[sv < sv[0] / COND_LIMIT]
        involved = sorted({names[i] for row in weak for i in np.flatnonzero(np.abs(row) > 0.1)},
                          key=names.index)
        raise IdentificationError(
            f"unidentifiable from these data: {', '.join(involved)} are collinear (condition number "
            f"{cond:.2g} > {COND_LIMIT:g}); vary the pressure and the length over the log")
    return cond


# The residuals and transforms are module-level and the data travel in ``args`` as arrays, padded to a
# power of two (``_padded``), so the jitted solve below is traced once per model and size class.
_LINEAR_SCALE = np.array([1e-3, 1e-2, 1e4, 1e3, 1e2])  # typical S1..S4, gamma: LM works on O(1) unknowns


def _padded(P, L, v, f):
    """(P, L, v, f) as arrays padded with copies of the first sample, and the weights (1, then 0 on the
    padding): logs of nearby lengths share one compile, and the padding adds exact zeros to the fit."""
    n = P.size
    m = max(256, 1 << max(n - 1, 0).bit_length())
    return (*(jnp.asarray(np.concatenate([a, np.full(m - n, a[0] if n else 0.0)])) for a in (P, L, v, f)),
            jnp.asarray(np.concatenate([np.ones(n), np.zeros(m - n)])))


def _linear_residual(y, args):
    Pa, La, va, fa, w = args
    S = y * _LINEAR_SCALE
    return w * ((S[0] * Pa + S[1] * Pa * La + S[2] * La + S[3] + S[4] * va - fa) / 10.0)


def _linear_transform(y):
    return y * _LINEAR_SCALE


def _conservation_mpa(mpa, y):
    return eqx.tree_at(lambda m: (m.braid_angle, m.C1, m.C2, m.gamma), mpa,
                       (y[0], jnp.exp(y[1]), jnp.exp(y[2]), 100.0 * y[3]))


def _conservation_residual(y, args):
    Pa, La, va, fa, w, mpa = args
    return w * ((conservation_tension(_conservation_mpa(mpa, y), Pa, La, va) - fa) / 10.0)


def _conservation_transform(y):
    return jnp.stack([y[0], jnp.exp(y[1]), jnp.exp(y[2]), 100.0 * y[3]])


@eqx.filter_jit
def _jacobian(residual, y, args):
    return jax.jacfwd(residual)(y, args)


@eqx.filter_jit
def _least_squares(residual, transform, y0, args):
    sol = optx.least_squares(residual, optx.LevenbergMarquardt(rtol=1e-10, atol=1e-10), y0, args,
                             max_steps=2000, throw=False)
    y = sol.value
    return (sol.result, residual(y, args), jax.jacfwd(residual)(y, args), transform(y),
            jax.jacfwd(transform)(y))


def _solve(residual, y0, args, names, n, transform):
    """LM fit, then standard errors of the reported parameters (delta method through ``transform``)."""
    result, r, J, vals, T = _least_squares(residual, transform, y0, args)
    if result != optx.RESULTS.successful:
        raise IdentificationError(f"the least-squares fit did not converge ({result})")
    r, J, vals, T = np.asarray(r)[:n], np.asarray(J)[:n], np.asarray(vals), np.asarray(T)  # less the padding
    cond = _check_identifiable(J, names, n)
    dof = max(n - len(names), 1)
    s2 = float(r @ r) / dof
    cov = s2 * np.linalg.inv(J.T @ J)
    cov = T @ cov @ T.T
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    return vals, se, cond, r, cov


def fit_linear(P, L, v, f, *, L_tilde: float = 0.3) -> FitResult:
    """Fit S1..S4 and gamma of Eq. 18 to samples (Pa, m, m/s, N). ``L_tilde`` is recorded only."""
    P, L, v, f = _clean(P, L, v, f)
    names = ("S1", "S2", "S3", "S4", "gamma")
    args = _padded(P, L, v, f)
    y0 = jnp.zeros(5)
    _check_identifiable(np.asarray(_jacobian(_linear_residual, y0, args))[: P.size], names, P.size)
    vals, se, cond, r, cov = _solve(_linear_residual, y0, args, names, P.size, _linear_transform)
    return FitResult("linear", names, dict(zip(names, vals.tolist(), strict=True)),
                     dict(zip(names, se.tolist(), strict=True)), cond, float(np.sqrt(np.mean((r * 10) ** 2))),
                     int(P.size), r * 10.0, fixed={"L_tilde": float(L_tilde)}, cov=cov)


def fit_conservation(P, L, v, f, mpa: MPA | None = None) -> FitResult:
    """Fit braid_angle, C1, C2, gamma of Eq. 14 (wall, hence V_r, held: only V_r C1, V_r C2 are identifiable)."""
    mpa = MPA(tension_model="conservation") if mpa is None else mpa
    P, L, v, f = _clean(P, L, v, f)
    names = ("braid_angle", "C1", "C2", "gamma")
    y0 = jnp.asarray([float(mpa.braid_angle), math.log(max(float(mpa.C1), 1.0)), math.log(max(float(mpa.C2), 1.0)),
                      float(mpa.gamma) / 100.0])
    # Eq. 14 reads neither S_fit, tension_model nor slack: dropped, and the geometry as arrays, so that
    # MPAs differing in those or in their values share one compiled fit.
    geom = jax.tree.map(lambda a: jnp.asarray(a, dtype=float),
                        dataclasses.replace(mpa, S_fit=None, tension_model="conservation", slack=False))
    args = (*_padded(P, L, v, f), geom)
    _check_identifiable(np.asarray(_jacobian(_conservation_residual, y0, args))[: P.size], names, P.size)
    vals, se, cond, r, cov = _solve(_conservation_residual, y0, args, names, P.size, _conservation_transform)
    return FitResult("conservation", names, dict(zip(names, vals.tolist(), strict=True)),
                     dict(zip(names, se.tolist(), strict=True)), cond, float(np.sqrt(np.mean((r * 10) ** 2))),
                     int(P.size), r * 10.0, fixed={"wall": float(mpa.wall)},
                     notes=["V_r enters Eq. 16 only as V_r C1 and V_r C2: wall held at its given value"], cov=cov)


def fit_static(P, L, v, f, base: Params, model: str = "linear") -> FitResult:
    """The static fit of ``model``: :func:`fit_linear` (Eq. 18) or :func:`fit_conservation` (Eq. 14), from
    ``base``'s geometry."""
    if model == "linear":
        return fit_linear(P, L, v, f, L_tilde=float(base.mpa.L_tilde))
    if model == "conservation":
        return fit_conservation(P, L, v, f, base.mpa)
    raise IdentificationError(f"model = {model!r}: allowed linear, conservation")


def samples_from_log(data: dict, params: Params, *, pressure: str = "meas"):
    """(P, L, v, f) of both MPAs from a rig log's columns (t, theta, f1, f2, p{1,2}_{meas|cmd}).

    L and v come from the logged angle through Eqs. 3-4; theta' by central differences of theta in t.
    """
    t, theta = np.asarray(data["t"], float), np.asarray(data["theta"], float)
    if t.size < 3:
        raise IdentificationError(f"{t.size} samples in the log: need at least 3 to estimate theta'")
    theta_dot = np.gradient(theta, t)
    L1, L2 = mpa_lengths(params.pendulum, theta)
    v1, v2 = contraction_velocities(params.pendulum, theta, theta_dot)
    P1, P2 = np.asarray(data[f"p1_{pressure}"], float), np.asarray(data[f"p2_{pressure}"], float)
    cat = np.concatenate
    return cat([P1, P2]), cat([L1, L2]), cat([v1, v2]), cat([np.asarray(data["f1"]), np.asarray(data["f2"])])


def identified_params(base: Params, fit: FitResult) -> Params:
    """``base`` with the fitted values in place (linear: S_fit and gamma; conservation: the physical ones)."""
    v = fit.values
    if fit.model == "linear":
        return base.replace(S_fit=[v["S1"], v["S2"], v["S3"], v["S4"]], gamma=min(v["gamma"], 0.0),
                            tension_model="linear")
    return base.replace(braid_angle=v["braid_angle"], C1=max(v["C1"], 0.0), C2=max(v["C2"], 0.0),
                        gamma=min(v["gamma"], 0.0), tension_model="conservation")


# -- dynamic fit: the open-loop plant replayed against a log -------------------------------------------------

DYNAMIC_NAMES = ("gamma", "tau", "delay", "theta_offset")
GAP_WEIGHT = 30.0  # continuity residuals between shooting segments, in noise units: near-hard constraints


def _plant_rhs(t, y, args):
    """Eqs. 1-5 with the regulator lag P_i' = (u_i - P_i) / tau; u_i held over each sample interval
    [t_k, t_k+1), k at most kmax (the last interval the solve needs)."""
    from ._dynamics import plant_vector_field

    params, tau, t_grid, u1, u2, kmax = args
    k = jnp.clip(jnp.searchsorted(t_grid, t, side="right") - 1, 0, kmax)
    th_d, th_dd, _, _ = plant_vector_field(y[0], y[1], y[2], y[3], params)
    return jnp.stack([th_d, th_dd, (u1[k] - y[2]) / tau, (u2[k] - y[3]) / tau])


def replay_plant(params: Params, tau, y0, t_grid, u1, u2, ts, *, dt=None):
    """Integrate the plant from y0 = (theta, theta', P1, P2) at ts[0] over ts, driven by the set-points
    u1, u2 (Pa) held per sample: u(t) = u[k] on [t_grid[k], t_grid[k+1]).

    The solver (Tsit5) steps to every sample time (diffrax ``jump_ts``: to just before it, then on from
    just after it), with steps of at most ``dt`` (default: the median sample interval) in between, so no
    stage of a step sees the next sample's set-point. (A constant half-sample step evaluated its last
    stages at t_k+1 itself, where Tsit5 weights them by 2.3: the next set-point leaked in about one
    sample early, which a fitted lag absorbed as ~14 ms of extra lag.)
    """
    import diffrax as dfx

    t_grid, ts = jnp.asarray(t_grid), jnp.asarray(ts)
    if dt is None:
        dt = float(np.median(np.diff(np.asarray(t_grid))))
    kmax = jnp.maximum(jnp.searchsorted(t_grid, ts[-1], side="left") - 1, 0)
    # Tolerances this loose accept every step: the step is dtmax except where clipped at a sample time.
    ctrl = dfx.ClipStepSizeController(dfx.PIDController(rtol=1e6, atol=1e6, dtmax=dt), jump_ts=t_grid)
    sol = dfx.diffeqsolve(dfx.ODETerm(_plant_rhs), dfx.Tsit5(), ts[0], ts[-1], dt, y0,
                          args=(params, tau, t_grid, u1, u2, kmax), saveat=dfx.SaveAt(ts=ts),
                          stepsize_controller=ctrl, max_steps=100_000, throw=False,
                          adjoint=dfx.ForwardMode())  # LM takes Jacobians by forward mode
    return sol.ys


def _lag_pieces(w, kk, d):
    """Set-points per sample ``w`` delayed by d samples (fractional, either sign): over interval k (from
    t_k to t_k+1) the drive is w[k - n - 1] for the first fraction c of the interval and w[k - n] after,
    n = floor(d), c = d - n. Returns (before, after, c) for the intervals kk."""
    n = jnp.floor(d)
    i = kk - n.astype(int)
    N = w.shape[-1]
    return w[jnp.clip(i - 1, 0, N - 1)], w[jnp.clip(i, 0, N - 1)], d - n


def _lag_at(P, ub, ua, s, sw, tau):
    """First-order lag from P over a time s into an interval whose drive switches from ub to ua at sw."""
    Psw = ub + (P - ub) * jnp.exp(-jnp.minimum(s, sw) / tau)
    return jnp.where(s < sw, Psw, ua + (Psw - ua) * jnp.exp(-jnp.maximum(s - sw, 0.0) / tau))


def _mech_rhs(t, y, args):
    from ._dynamics import plant_vector_field

    params, tau, sw, tseg, P, ub, ua = args
    k = jnp.clip(jnp.searchsorted(tseg, t, side="right") - 1, 0, ub.shape[0] - 1)
    Pt = _lag_at(P[k], ub[k], ua[k], t - tseg[k], sw[k], tau)  # (2,): both regulators
    th_d, th_dd, _, _ = plant_vector_field(y[0], y[1], Pt[0], Pt[1], params)
    return jnp.stack([th_d, th_dd])


def _replay_exact(params, tau, d, y0, tseg, kk, w1, w2, jumps):
    """(theta, theta') and (P1, P2) at the samples tseg of the plant from y0 = (theta, theta', P1, P2)
    at tseg[0], driven by w1, w2 (Pa per sample, the whole log) delayed by d samples (``_lag_pieces``;
    kk: the global indices of tseg's intervals).

    The lag is solved exactly per interval, switch included, and the pressures between samples are its
    closed form, so only the mechanics (theta, theta') go to the solver: Tsit5, stepping from one of
    ``jumps`` to the next (``_jump_times``: each sample time, then the interval's switch, where the
    pressures have kinks). P(t) is continuous, so a stage at a step's end sees the right pressure (with
    a set-point held per sample and looked up by time, it would see the next one)."""
    import diffrax as dfx

    b1, a1, c = _lag_pieces(w1, kk, d)
    b2, a2, _ = _lag_pieces(w2, kk, d)
    ub, ua = jnp.stack([b1, b2], -1), jnp.stack([a1, a2], -1)
    h = jnp.diff(tseg)
    sw = c * h  # the switch, into each interval, s

    def step(P, x):
        ubk, uak, hk, swk = x
        P = _lag_at(P, ubk, uak, hk, swk, tau)
        return P, P

    _, Ps = jax.lax.scan(step, y0[2:], (ub, ua, h, sw))
    P = jnp.concatenate([y0[2:][None], Ps])
    sol = dfx.diffeqsolve(dfx.ODETerm(_mech_rhs), dfx.Tsit5(), tseg[0], tseg[-1], None, y0[:2],
                          args=(params, tau, sw, tseg, P, ub, ua), saveat=dfx.SaveAt(steps=True),
                          stepsize_controller=dfx.StepTo(ts=jumps), max_steps=jumps.shape[-1] - 1,
                          throw=False, adjoint=dfx.ForwardMode())
    return jnp.concatenate([y0[None, :2], sol.ys[1::2]]), P  # every second step ends on a sample


def _jump_times(tseg, c0):
    """The solver's step ends: each sample time, then c0 of the way into its interval (the drive's
    switch; mid-interval where c0 is about 0)."""
    tseg = np.asarray(tseg, float)
    c0 = c0 - math.floor(c0)
    c0 = 0.5 if min(c0, 1.0 - c0) < 1e-3 else c0
    out = np.empty(2 * tseg.size - 1)
    out[0::2], out[1::2] = tseg, tseg[:-1] + c0 * np.diff(tseg)
    return out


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
    return 100.0 * g[0], jnp.exp(g[1]), g[2], g[3]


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


def _dyn_blocks(gz, S, args):
    """Every segment's outputs (``_segment_out``) and their Jacobian with respect to (fitted globals, z,
    that segment's start): the multiple-shooting Jacobian is block sparse, so each segment needs only
    those tangents, not one per unknown of the whole fit."""
    nf = len(args["free"])
    seg = (args["ts"], args["kk"], args["jumps"], args["theta"], args["p1"], args["p2"], args["mask"])

    def one(s, sg):
        def f(v):
            out = _segment_out(v, nf, sg, args)
            return out, out

        J, out = jax.jacfwd(f, has_aux=True)(jnp.concatenate([gz, s]))
        return out, J

    return jax.vmap(one)(S, seg)


# Module level, jitted once: logs of the same length with the same segments, fitted unknowns and tension
# model share one compile (the data, weights and parameter values are arguments).
_dyn_blocks_jit = eqx.filter_jit(_dyn_blocks)
_replay_exact_jit = eqx.filter_jit(_replay_exact)


def _log_parts(data):
    return (data.data, data) if hasattr(data, "data") else (data, data)


def _lm(evaluate, x, *, max_iter: int = 100, ftol: float = 1e-10):
    """Levenberg-Marquardt (Marquardt's diagonal scaling) on ``evaluate(x) -> (r, J, aux)``, in NumPy: the
    Jacobian comes assembled from the per-segment blocks. Returns (x, r, J, aux, iterations)."""
    r, J, aux = evaluate(x)
    cost = float(r @ r)
    if not math.isfinite(cost):
        raise IdentificationError("the dynamic fit's start values give a non-finite residual")
    lam = 1e-3
    for it in range(1, max_iter + 1):
        A, g = J.T @ J, J.T @ r
        D = np.where(np.diag(A) > 0, np.diag(A), 1.0)
        while True:
            try:
                dx = -np.linalg.solve(A + lam * np.diag(D), g)
                rn, Jn, auxn = evaluate(x + dx)
                cn = float(rn @ rn)
            except np.linalg.LinAlgError:
                cn = math.inf
            if math.isfinite(cn) and cn <= cost:
                break
            lam *= 10.0
            if lam > 1e10:  # no step lowers the cost: a minimum to working precision
                return x, r, J, aux, it
        done = cost - cn <= ftol * cost or np.max(np.abs(dx)) <= 1e-12 * (1.0 + np.max(np.abs(x)))
        x, r, J, aux, cost = x + dx, rn, Jn, auxn, cn
        lam = max(lam / 10.0, 1e-9)
        if done:
            return x, r, J, aux, it
    raise IdentificationError(f"the dynamic fit did not converge in {max_iter} iterations")


def fit_dynamic(data, params: Params, *, segment: float = 1.0, tau0: float | None = None,
                gamma0: float | None = None, delay0: float | None = None, setpoints_pa=None, start: int = 0,
                stop: int | None = None, fit_delay: bool = True, fit_offset: bool = True,
                static: FitResult | None = None, init: FitResult | None = None) -> FitResult:
    """Fit gamma, the regulator lag tau, the set-points' delay and the angle-sensor offset to a log by
    multiple shooting through the open-loop plant (Eqs. 1-5 + a first-order regulator lag).

    ``data``: a LoadedLog (or its data dict) with t, theta, p{1,2}_meas and the set-points; samples
    [start, stop) are fitted. The plant is driven by ``setpoints_pa`` (u1, u2 in Pa per sample), default
    ``_sim2real.setpoints(data)``: the set-points in force as the firmware reports them (which show its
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
    """
    from ._sim2real import Sim2RealError, _explicit_S, _slope5, estimate_lag, setpoints

    d, log = _log_parts(data)
    sl = slice(start, stop)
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
    free = (0, 1) + ((2,) if fit_delay else ()) + ((3,) if fit_offset else ())
    nf = len(free)
    warm = (init is not None and init.model == "dynamic" and init.unknowns is not None
            and init.names[:nf] == tuple(DYNAMIC_NAMES[i] for i in free)
            and init.fixed.get("segments") == nseg and init.extra.get("samples") == n_used)
    if warm:
        v0 = {**init.fixed, **init.values}
        tau0, delay0 = (v0["tau"] if tau0 is None else tau0), (v0["delay"] if delay0 is None else delay0)
        gamma0 = v0["gamma"] if gamma0 is None else gamma0
    elif tau0 is None or delay0 is None:
        try:
            tau_e, d_e = estimate_lag({"t": t, "p1_meas": fill[1], "p2_meas": fill[2]}, setpoints_pa=(u1, u2))
        except Sim2RealError as e:
            raise IdentificationError(f"dynamic fit: {e}") from None
        tau0 = tau_e if tau0 is None else tau0
        delay0 = d_e * dt if delay0 is None else delay0
    g0 = float(params.mpa.gamma) if gamma0 is None else float(gamma0)
    off0 = float({**init.fixed, **init.values}.get("theta_offset", 0.0)) if warm else 0.0
    gvec = np.array([g0 / 100.0, math.log(tau0), delay0 / dt, off0])
    idx = np.arange(nseg)[:, None] * per + np.arange(per + 1)[None, :]  # segment samples, ends shared
    mask = np.stack([f.astype(float)[idx] for f in finite], 1)  # (nseg, 3, per + 1)
    mask[:-1, :, -1] = 0.0  # a shared end sample counts once, in the later segment
    pa = _explicit_S(params)
    model = pa.mpa.tension_model
    z_hat, nz = _static_values(pa), len(STATIC_NAMES[model])
    joint = static is not None
    if joint:  # the static fit as a prior on the tension parameters: its values and (marginal) covariance
        znames = STATIC_NAMES[model]
        if static.cov is None or static.model != model or not set(znames) <= set(static.names):
            raise IdentificationError(f"static = a {static.model} fit without its covariance: pass the {model} "
                                      "fit that gave params")
        iz = [static.names.index(nm) for nm in znames]
        z_hat = np.array([static.values[nm] for nm in znames])
        z_se = np.array([static.stderr[nm] for nm in znames])
        W = np.linalg.inv(np.linalg.cholesky(np.asarray(static.cov)[np.ix_(iz, iz)] / np.outer(z_se, z_se)))
        # C1, C2 stay positive, as in the static fit (fitted in logs, its errors through the delta method):
        # log z = log z_hat + s zeta with s = se / z_hat, at most 1 (a factor e per error)
        pos = np.array([nm in POSITIVE for nm in znames])
        z_slog = np.where(pos, np.minimum(z_se / np.where(pos, z_hat, 1.0), 1.0), 0.0)
        if np.any(pos & (z_se > z_hat)):
            notes.append("prior of " + ", ".join(nm for nm, p, a, b in zip(znames, pos, z_se, z_hat, strict=True)
                                                 if p and a > b)
                         + ": the static fit's error exceeds the value, so it is narrowed to a factor e")
    nzf = nz if joint else 0
    n_x = nf + nzf + 4 * nseg
    if warm and init.unknowns.size == n_x:
        x = np.asarray(init.unknowns, float).copy()
        sigma = np.asarray([init.extra["sigma_theta"], init.extra["sigma_p"]])
        if joint and all(nm in init.values for nm in znames):  # in units of this prior
            zp = np.array([init.values[nm] for nm in znames])
            ratio = np.where(pos, np.maximum(zp, 1e-300) / np.where(pos, z_hat, 1.0), 1.0)
            x[nf: nf + nz] = np.where(pos, np.log(ratio) / np.where(pos, z_slog, 1.0), (zp - z_hat) / z_se)
    else:
        thd = _slope5(t, fill[0])
        x = np.concatenate([gvec[list(free)], np.zeros(nzf), (np.stack([fill[0], thd, fill[1], fill[2]], 1)[idx[:, 0]]
                                                               / _STATE_SCALE).ravel()])
        sigma = np.array([1e-3, 1e3])
    args = {"free": free, "g0": jnp.asarray(gvec), "params": pa, "u1": jnp.asarray(u1),
            "u2": jnp.asarray(u2), "ts": jnp.asarray(t[idx]), "kk": jnp.asarray(idx[:, :-1]),
            "theta": jnp.asarray(fill[0][idx]), "p1": jnp.asarray(fill[1][idx]), "p2": jnp.asarray(fill[2][idx]),
            "mask": jnp.asarray(mask)}
    R = 3 * (per + 1)
    n_data = int(mask.sum())

    def z_of(xv):  # the tension parameters: fitted in units of their static errors, or held
        if not joint:
            return z_hat
        zeta = xv[nf: nf + nz]
        return np.where(pos, z_hat * np.exp(np.clip(z_slog * zeta, -50.0, 50.0)), z_hat + z_se * zeta)

    def dz(xv):  # d z / d zeta
        return np.where(pos, z_of(xv) * z_slog, z_se)

    def evaluate(xv, sig, jumps):
        """(weighted residuals, Jacobian, None) with the segments' Jacobians put in place."""
        a = args | {"sigma": jnp.asarray(sig), "jumps": jumps}
        out, Jb = _dyn_blocks_jit(jnp.asarray(np.concatenate([xv[:nf], z_of(xv)])),
                                  jnp.asarray(xv[nf + nzf:].reshape(nseg, 4)), a)
        out, Jb = np.asarray(out), np.array(Jb)
        if joint:
            Jb[:, :, nf: nf + nz] *= dz(xv)
        w4 = GAP_WEIGHT * np.array([1 / sig[0], 0.1 / sig[0], 1 / sig[1], 1 / sig[1]])
        rows = nseg * R + 4 * (nseg - 1) + nzf
        r, J = np.zeros(rows), np.zeros((rows, n_x))
        for j in range(nseg):
            rs, c = slice(j * R, (j + 1) * R), nf + nzf + 4 * j
            r[rs], J[rs, : nf + nzf], J[rs, c: c + 4] = out[j, :R], Jb[j, :R, : nf + nzf], Jb[j, :R, nf + nz:]
            if j < nseg - 1:  # continuity: the end of segment j is the start of segment j + 1
                gs = slice(nseg * R + 4 * j, nseg * R + 4 * j + 4)
                r[gs] = w4 * (out[j, R:] - xv[c + 4: c + 8] * _STATE_SCALE)
                J[gs, : nf + nzf] = w4[:, None] * Jb[j, R:, : nf + nzf]
                J[gs, c: c + 4] = w4[:, None] * Jb[j, R:, nf + nz:]
                J[gs, c + 4: c + 8] = -np.diag(w4 * _STATE_SCALE)
        if joint:  # the prior: the static fit's estimate, whitened by its covariance
            r[-nz:], J[-nz:, nf: nf + nz] = W @ xv[nf: nf + nz], W
        return r, J, None

    def jumps_for(xv):  # the solver steps to every sample time and to the drive's switch inside each interval
        dl = float(args["g0"][2]) if 2 not in free else float(xv[free.index(2)])
        return jnp.asarray(np.stack([_jump_times(t[i], dl) for i in idx]))

    def noise(r, sig):  # residual RMS per channel (rad, Pa)
        rr = (r[: nseg * R].reshape(nseg, 3, per + 1) ** 2).sum(axis=(0, 2))
        n_ch = mask.sum(axis=(0, 2))
        return np.array([math.sqrt(rr[0] / n_ch[0]) * sig[0],
                         math.sqrt((rr[1] + rr[2]) / (n_ch[1] + n_ch[2])) * sig[1]])

    iterations = 0
    for _ in range(4):
        jumps = jumps_for(x)
        x, r, J, _, it = _lm(lambda xv, s=sigma, jm=jumps: evaluate(xv, s, jm), x)
        iterations += it
        new = noise(r, sigma)
        if not np.all(np.isfinite(new) & (new > 0)):
            raise IdentificationError(f"the dynamic fit's residuals are degenerate (angle {new[0]:g} rad, "
                                      f"pressure {new[1]:g} Pa)")
        change = np.max(np.abs(new / sigma - 1.0))
        sigma = new
        if change < 0.1:
            break
    r, J, _ = evaluate(x, sigma, jumps_for(x))  # in the final noise units
    names = tuple(DYNAMIC_NAMES[i] for i in free)
    znames_fit = STATIC_NAMES[model] if joint else ()
    names_all = names + znames_fit + tuple(
        f"seg{j}_{k}" for j in range(nseg) for k in ("theta", "theta_dot", "P1", "P2"))
    cond = _check_identifiable(J, names_all, n_data)
    s2 = float(r[: nseg * R] @ r[: nseg * R]) / max(n_data + nzf - n_x, 1)
    cov = s2 * np.linalg.inv(J.T @ J)
    gamma, tau, dl, off = (float(v) for v in _dyn_globals(jnp.asarray(x[:nf]), args))
    full = {"gamma": gamma, "tau": tau, "delay": dl * dt, "theta_offset": off}
    if joint:
        full |= dict(zip(znames_fit, z_of(x).tolist(), strict=True))
    scale = np.array([{"gamma": 100.0, "tau": tau, "delay": dt, "theta_offset": 1.0}[nm] for nm in names]
                     + (dz(x).tolist() if joint else []))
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
    notes.append(f"multiple shooting over {nseg} segments of {per * dt:.3g} s ({n_used} samples), driven by the "
                 + {"fw_sp": "set-points the firmware reports", "p_cmd": "commanded set-points",
                    "given": "given set-points"}[drive])
    prior_chi2 = None
    if joint:
        notes.append(f"{', '.join(znames_fit)} refitted jointly, with the {model} static fit as their prior")
        from scipy.stats import chi2

        prior_chi2 = float(r[-nz:] @ r[-nz:])  # how far the dynamics moved them, in the static fit's errors
        if chi2.sf(prior_chi2, nz) < 1e-3:
            notes.append(f"the log's dynamics disagree with the static fit (chi-square {prior_chi2:.3g} for {nz} "
                         f"values, p < 0.001): a model error, which the refitted values compensate for")
    names_out = names + znames_fit
    return FitResult("dynamic", names_out, {nm: full[nm] for nm in names_out}, se, cond, float(sigma[0]), n_data, r,
                     fixed={"segment": float(per * dt), "segments": nseg, **held}, notes=notes,
                     extra={"sigma_theta": float(sigma[0]), "sigma_p": float(sigma[1]), "s2": s2, "drive": drive,
                            "samples": n_used, "iterations": iterations, "residual_autocorr": rho,
                            "prior_chi2": prior_chi2, "tau_start": float(tau0), "delay_start": float(delay0),
                            "gamma_start": g0, "stderr_given_static": se_given},
                     cov=cov_r, unknowns=x)


def dynamic_params(params: Params, dyn: FitResult) -> Params:
    """``params`` with a dynamic fit's gamma, and its tension parameters where it refitted them."""
    v = dyn.values
    out = params.replace(gamma=min(v["gamma"], 0.0))
    if all(k in v for k in STATIC_NAMES["linear"]):
        return out.replace(S_fit=[v[k] for k in STATIC_NAMES["linear"]])
    if all(k in v for k in STATIC_NAMES["conservation"]):
        return out.replace(braid_angle=v["braid_angle"], C1=max(v["C1"], 0.0), C2=max(v["C2"], 0.0))
    return out


def fit_static_dynamic(data, base: Params, *, model: str = "linear", stop: int | None = None,
                       dyn_stop: int | None = None, pressure: str = "meas", rounds: int = 4,
                       first: FitResult | None = None, **dynamic_kw):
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
    d, _ = _log_parts(data)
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
        if "theta_offset" not in dyn.values:
            break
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


def replay_error(data, params: Params, tau: float, theta_offset: float = 0.0, *, start: int = 0,
                 stop: int | None = None, delay: float = 0.0, setpoints_pa=None) -> float:
    """RMS angle error (rad) of the open-loop plant replayed over samples [start, stop) of a log.

    Starts 2 samples in, from the measured state there (theta less ``theta_offset``, theta' as the slope
    of the first 5 samples, the monitored pressures), and is driven by ``setpoints_pa`` (default
    ``_sim2real.setpoints(data)``: the firmware's set-points in force, or the commands) delayed by
    ``delay`` s through the lag ``tau``: the sim-to-real error a parameter set leaves on that stretch.
    NaN where the stretch holds NaN.
    """
    from ._sim2real import _explicit_S, _slope5, setpoints

    d, log = _log_parts(data)
    t = np.asarray(d["t"], float)
    stop = t.size if stop is None else stop
    u1, u2 = setpoints(log)[:2] if setpoints_pa is None else setpoints_pa
    dt = float(np.median(np.diff(t)))
    theta = np.asarray(d["theta"], float) - theta_offset
    k = start + 2  # the replay starts here, theta' the centred 5-sample slope inside [start, stop)
    if stop - start < 6:
        return math.nan
    thd = _slope5(t[start: start + 5], theta[start: start + 5])[2]
    y0 = np.asarray([theta[k], thd, d["p1_meas"][k], d["p2_meas"][k]], dtype=float)
    if not np.all(np.isfinite(y0)):
        return math.nan
    ys, _ = _replay_exact_jit(_explicit_S(params), jnp.asarray(tau, dtype=float), jnp.asarray(delay / dt),
                              jnp.asarray(y0), jnp.asarray(t[k:stop]), jnp.arange(k, stop - 1),
                              jnp.asarray(u1, dtype=float), jnp.asarray(u2, dtype=float),
                              jnp.asarray(_jump_times(t[k:stop], delay / dt)))
    return float(np.sqrt(np.mean((np.asarray(ys[:, 0]) - theta[k:stop]) ** 2)))


def prediction_error(data, params: Params, tau: float, delay: float = 0.0, theta_offset: float = 0.0, *,
                     start: int = 0, stop: int | None = None, segment: float = 1.0, segments: int = 3,
                     setpoints_pa=None) -> float:
    """RMS angle error (rad) of ``segment``-s-ahead open-loop predictions over samples [start, stop).

    From 2 samples after ``start``, every ``segment`` s, the plant starts from the measured state (theta
    less ``theta_offset``, theta' the centred 5-sample slope, the monitored pressures) and runs for
    ``segment`` s, driven as in ``fit_dynamic`` (the set-points delayed by ``delay`` s, lag ``tau``); the
    samples after each start are scored (a last, partial segment too). The predictions go through the
    dynamic fit's compiled kernel, ``segments`` at a time: with the fit's segment length and count, no
    new compile. NaN where the stretch holds NaN.
    """
    from ._sim2real import _explicit_S, _slope5, setpoints

    d, log = _log_parts(data)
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
    thd[a0 - 2: N] = _slope5(t[a0 - 2: N], th[a0 - 2: N])
    pa = _explicit_S(params)
    g = np.array([float(params.mpa.gamma) / 100.0, math.log(tau), delay / dt, 0.0])
    idx = np.arange(segments)[:, None] * per + np.arange(per + 1)[None, :]
    sq, n = 0.0, 0
    for c in range(nchunk):
        b = a0 + c * segments * per
        k0 = b + idx[:, 0]
        S = np.stack([th[k0], np.where(k0 < N, thd[np.minimum(k0, N - 1)], 0.0), p1[k0], p2[k0]], 1)
        m = ((b + idx) < N) & (idx % per != 0)  # scored: inside the log, after each start
        args = {"free": (0, 1, 2, 3), "g0": jnp.asarray(g), "params": pa, "u1": jnp.asarray(w1[b: b + n_win]),
                "u2": jnp.asarray(w2[b: b + n_win]), "ts": jnp.asarray(tt[b + idx]), "kk": jnp.asarray(idx[:, :-1]),
                "theta": jnp.asarray(th[b + idx]), "p1": jnp.asarray(p1[b + idx]), "p2": jnp.asarray(p2[b + idx]),
                "mask": jnp.ones((segments, 3, per + 1)), "sigma": jnp.ones(2),
                "jumps": jnp.asarray(np.stack([_jump_times(tt[b + i], delay / dt) for i in idx]))}
        out, _ = _dyn_blocks_jit(jnp.asarray(np.concatenate([g, _static_values(pa)])),
                                 jnp.asarray(np.nan_to_num(S) / _STATE_SCALE), args)
        e = np.asarray(out)[:, : per + 1]  # model - (measured - offset), rad
        sq, n = sq + float(np.sum(e[m] ** 2)), n + int(m.sum())
    return math.sqrt(sq / n) if n else math.nan
