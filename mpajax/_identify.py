"""Identification of the MPA tension model from measured (P, L, v, f) samples (static fit).

Linear approximation, Eq. 18:     f = S1 P + S2 P L + S3 L + S4 + gamma v
Conservation-law model, Eq. 14:   f = -P G1(L) + G2(L) + gamma v, over (braid_angle, C1, C2, gamma)

Both by Levenberg-Marquardt (optimistix) on the residuals, with standard errors from the Jacobian at the
optimum, cov = s^2 (J^T J)^-1, s^2 = RSS / (N - p). Parameters the data cannot separate are found from the
column-scaled Jacobian's singular values and named in the error; the rubber volume V_r (wall) only ever
appears multiplied by C1 and C2 in Eq. 16, so it is held at its given value and C1, C2 are fitted.
"""

from __future__ import annotations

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

__all__ = ["FitResult", "IdentificationError", "fit_linear", "fit_conservation", "fit_dynamic", "samples_from_log",
           "identified_params", "replay_plant", "replay_error"]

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

    def to_dict(self) -> dict:
        return {"model": self.model, "values": self.values, "stderr": self.stderr, "cond": self.cond,
                "rms": self.rms, "n": self.n, "fixed": self.fixed, "notes": self.notes}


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


def _solve(residual, y0, args, names, n, transform):
    """LM fit, then standard errors of the reported parameters (delta method through ``transform``)."""
    sol = optx.least_squares(residual, optx.LevenbergMarquardt(rtol=1e-10, atol=1e-10), y0, args,
                             max_steps=2000, throw=False)
    if sol.result != optx.RESULTS.successful:
        raise IdentificationError(f"the least-squares fit did not converge ({sol.result})")
    y = sol.value
    r = np.asarray(residual(y, args))
    J = np.asarray(jax.jacfwd(residual)(y, args))
    cond = _check_identifiable(J, names, n)
    dof = max(n - len(names), 1)
    s2 = float(r @ r) / dof
    cov = s2 * np.linalg.inv(J.T @ J)
    T = np.asarray(jax.jacfwd(transform)(y))  # reported = transform(fitted)
    vals = np.asarray(transform(y))
    se = np.sqrt(np.maximum(np.diag(T @ cov @ T.T), 0.0))
    return vals, se, cond, r


def fit_linear(P, L, v, f, *, L_tilde: float = 0.3) -> FitResult:
    """Fit S1..S4 and gamma of Eq. 18 to samples (Pa, m, m/s, N). ``L_tilde`` is recorded only."""
    P, L, v, f = _clean(P, L, v, f)
    names = ("S1", "S2", "S3", "S4", "gamma")
    # Typical magnitudes of S1..S4, gamma: LM then works on O(1) unknowns.
    sc = np.array([1e-3, 1e-2, 1e4, 1e3, 1e2])

    def residual(y, args):
        Pa, La, va, fa = args
        S = y * sc
        return (S[0] * Pa + S[1] * Pa * La + S[2] * La + S[3] + S[4] * va - fa) / 10.0

    args = tuple(jnp.asarray(a) for a in (P, L, v, f))
    J0 = np.asarray(jax.jacfwd(residual)(jnp.zeros(5), args))
    _check_identifiable(J0, names, P.size)
    vals, se, cond, r = _solve(residual, jnp.zeros(5), args, names, P.size, lambda y: y * sc)
    return FitResult("linear", names, dict(zip(names, vals.tolist(), strict=True)),
                     dict(zip(names, se.tolist(), strict=True)), cond, float(np.sqrt(np.mean((r * 10) ** 2))),
                     int(P.size), r * 10.0, fixed={"L_tilde": float(L_tilde)})


def fit_conservation(P, L, v, f, mpa: MPA | None = None) -> FitResult:
    """Fit braid_angle, C1, C2, gamma of Eq. 14 (wall, hence V_r, held: only V_r C1, V_r C2 are identifiable)."""
    mpa = MPA(tension_model="conservation") if mpa is None else mpa
    P, L, v, f = _clean(P, L, v, f)
    names = ("braid_angle", "C1", "C2", "gamma")
    y0 = jnp.asarray([float(mpa.braid_angle), math.log(max(float(mpa.C1), 1.0)), math.log(max(float(mpa.C2), 1.0)),
                      float(mpa.gamma) / 100.0])

    def build(y):
        return eqx.tree_at(lambda m: (m.braid_angle, m.C1, m.C2, m.gamma), mpa,
                           (y[0], jnp.exp(y[1]), jnp.exp(y[2]), 100.0 * y[3]))

    def residual(y, args):
        Pa, La, va, fa = args
        return (conservation_tension(build(y), Pa, La, va) - fa) / 10.0

    def transform(y):
        return jnp.stack([y[0], jnp.exp(y[1]), jnp.exp(y[2]), 100.0 * y[3]])

    args = tuple(jnp.asarray(a) for a in (P, L, v, f))
    J0 = np.asarray(jax.jacfwd(residual)(y0, args))
    _check_identifiable(J0, names, P.size)
    vals, se, cond, r = _solve(residual, y0, args, names, P.size, transform)
    return FitResult("conservation", names, dict(zip(names, vals.tolist(), strict=True)),
                     dict(zip(names, se.tolist(), strict=True)), cond, float(np.sqrt(np.mean((r * 10) ** 2))),
                     int(P.size), r * 10.0, fixed={"wall": float(mpa.wall)},
                     notes=["V_r enters Eq. 16 only as V_r C1 and V_r C2: wall held at its given value"])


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

DYNAMIC_NAMES = ("gamma", "tau", "theta_offset")


def _plant_rhs(t, y, args):
    """Eqs. 1-5 with the regulator lag P_i' = (u_i - P_i) / tau; u_i the logged commands, held per sample."""
    from ._dynamics import plant_vector_field

    params, tau, t_grid, u1, u2 = args
    k = jnp.clip(jnp.searchsorted(t_grid, t, side="right") - 1, 0, t_grid.size - 1)
    th_d, th_dd, _, _ = plant_vector_field(y[0], y[1], y[2], y[3], params)
    return jnp.stack([th_d, th_dd, (u1[k] - y[2]) / tau, (u2[k] - y[3]) / tau])


def replay_plant(params: Params, tau, y0, t_grid, u1, u2, ts):
    """Integrate the plant from y0 = (theta, theta', P1, P2) at ts[0] over ts with the logged commands."""
    import diffrax as dfx

    dt = float(np.median(np.diff(np.asarray(t_grid)))) / 2
    sol = dfx.diffeqsolve(dfx.ODETerm(_plant_rhs), dfx.Tsit5(), ts[0], ts[-1], dt, y0,
                          args=(params, tau, t_grid, u1, u2), saveat=dfx.SaveAt(ts=ts),
                          stepsize_controller=dfx.ConstantStepSize(), max_steps=100_000, throw=False,
                          adjoint=dfx.ForwardMode())  # LM takes Jacobians by forward mode
    return sol.ys


def fit_dynamic(data: dict, params: Params, *, segment: float = 1.0, tau0: float = 0.1,
                gamma0: float | None = None) -> FitResult:
    """Fit gamma, the regulator lag tau and the angle-sensor offset to a log by multiple shooting.

    The log's commanded pressures drive the plant (Eqs. 1-5 + lag); each ``segment`` s starts from its own
    fitted state, with continuity between segments as residuals. Residuals: the angle (rad) and the monitored
    pressures (weighted 1e-5 rad/Pa, so 10 kPa counts like 0.1 rad), so tau is seen directly in the
    regulators' monitor signal. tau is the effective lag from a logged command to the measured pressure: it
    includes the command's transport delay, which a first-order lag absorbs.
    """
    t = np.asarray(data["t"], float)
    theta_m = np.asarray(data["theta"], float)
    u1, u2 = np.asarray(data["p1_cmd"], float), np.asarray(data["p2_cmd"], float)
    pm1, pm2 = np.asarray(data["p1_meas"], float), np.asarray(data["p2_meas"], float)
    dt = float(np.median(np.diff(t)))
    per = max(int(round(segment / dt)), 4)
    nseg = (t.size - 1) // per
    if nseg < 1:
        raise IdentificationError(f"{t.size} samples: need at least {per + 1} for one {segment:g} s segment")
    idx = np.arange(nseg)[:, None] * per + np.arange(per + 1)[None, :]  # segment sample indices, overlapping ends
    ts = jnp.asarray(t[idx])
    th_seg, p1_seg, p2_seg = (jnp.asarray(a[idx]) for a in (theta_m, pm1, pm2))
    t_grid, U1, U2 = jnp.asarray(t), jnp.asarray(u1), jnp.asarray(u2)
    g0 = float(params.mpa.gamma) if gamma0 is None else gamma0
    # unknowns: [gamma/100, log tau, offset, then per segment theta, theta', P1/1e5, P2/1e5]
    thd0 = np.gradient(theta_m, t)[idx[:, 0]]
    starts = np.stack([theta_m[idx[:, 0]], thd0, pm1[idx[:, 0]] / 1e5, pm2[idx[:, 0]] / 1e5], 1)
    y0 = jnp.concatenate([jnp.asarray([g0 / 100.0, math.log(tau0), 0.0]), jnp.asarray(starts).ravel()])
    kP = 1e-5  # rad per Pa in the residual

    def residual(y, args):
        p = eqx.tree_at(lambda q: q.mpa.gamma, params, 100.0 * y[0])
        tau, off = jnp.exp(y[1]), y[2]
        s = y[3:].reshape(nseg, 4)
        s0 = jnp.stack([s[:, 0], s[:, 1], 1e5 * s[:, 2], 1e5 * s[:, 3]], 1)
        ys = jax.vmap(lambda a, b: replay_plant(p, tau, a, t_grid, U1, U2, b))(s0, ts)
        r_th = ys[..., 0] - (th_seg - off)
        r_p = kP * jnp.stack([ys[..., 2] - p1_seg, ys[..., 3] - p2_seg])
        gap = ys[:-1, -1] - s0[1:]  # continuity of the shooting segments
        r_gap = 10.0 * jnp.concatenate([gap[:, 0], 0.1 * gap[:, 1], kP * gap[:, 2], kP * gap[:, 3]])
        return jnp.concatenate([r_th.ravel(), r_p.ravel(), r_gap])

    names = DYNAMIC_NAMES + tuple(f"seg{j}_{k}" for j in range(nseg) for k in ("theta", "theta_dot", "P1", "P2"))

    def transform(y):
        return jnp.stack([100.0 * y[0], jnp.exp(y[1]), y[2]])

    vals, se, cond, r = _solve(residual, y0, None, names, int(r_size := residual(y0, None).size), transform)
    return FitResult("dynamic", DYNAMIC_NAMES, dict(zip(DYNAMIC_NAMES, vals.tolist(), strict=True)),
                     dict(zip(DYNAMIC_NAMES, se.tolist(), strict=True)), cond, float(np.sqrt(np.mean(r**2))),
                     int(r_size), r, fixed={"segment": segment, "segments": nseg},
                     notes=[f"multiple shooting over {nseg} segments of {per * dt:.3g} s"])


def replay_error(data: dict, params: Params, tau: float, theta_offset: float = 0.0, *, start: int = 0,
                 stop: int | None = None) -> float:
    """RMS angle error (rad) of the open-loop plant replayed over samples [start, stop) of a log.

    Starts from the measured state there (theta, theta' by central difference, the monitored pressures)
    and is driven by the logged commands: the sim-to-real error a parameter set leaves on that stretch.
    """
    t = np.asarray(data["t"], float)
    stop = t.size if stop is None else stop
    sl = slice(start, stop)
    theta = np.asarray(data["theta"], float) - theta_offset
    thd = np.gradient(theta, t)
    y0 = jnp.asarray([theta[start], thd[start], data["p1_meas"][start], data["p2_meas"][start]], dtype=float)
    ys = replay_plant(params, jnp.asarray(tau), y0, jnp.asarray(t), jnp.asarray(data["p1_cmd"], dtype=float),
                      jnp.asarray(data["p2_cmd"], dtype=float), jnp.asarray(t[sl]))
    return float(np.sqrt(np.mean((np.asarray(ys[:, 0]) - theta[sl]) ** 2)))
