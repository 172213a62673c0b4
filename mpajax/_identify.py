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

__all__ = ["FitResult", "IdentificationError", "fit_linear", "fit_conservation", "samples_from_log",
           "identified_params"]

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
