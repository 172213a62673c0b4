"""Identification of the MPA tension model from measured (P, L, v, f) samples (static fit).

Linear approximation, Eq. 18:     f = S1 P + S2 P L + S3 L + S4 + gamma v
Conservation-law model, Eq. 14:   f = -P G1(L) + G2(L) + gamma v, over (braid_angle, C1, C2, gamma)

Both by Levenberg-Marquardt (optimistix) on the residuals, with standard errors from the Jacobian at the
optimum, cov = s^2 (J^T J)^-1, s^2 = RSS / (N - p). Parameters the data cannot separate are found from the
column-scaled Jacobian's singular values and named in the error; the rubber volume V_r (wall) only ever
appears multiplied by C1 and C2 in Eq. 16, so it is held at its given value and C1, C2 are fitted.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .._params import MPA, Params
from .._results import FitOutcome, fit_outcome_name
from .._tension import conservation_tension
from .logdata import IdentificationError, log_data, samples_from_log, split_index

if TYPE_CHECKING:
    from jax.typing import ArrayLike

    from .logdata import LogLike

__all__ = ["FitResult", "fit_linear", "fit_conservation", "fit_static", "identified_params", "identify_split"]

COND_LIMIT = 1e8  # column-scaled condition number above which a fit is refused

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
    # how the fit ended, a FitOutcome item (converged, or max_evaluations: its values are the last point's)
    outcome: Any = field(default_factory=lambda: FitOutcome.converged)

    @property
    def converged(self) -> bool:
        return bool(self.outcome == FitOutcome.converged)

    def to_dict(self) -> dict:
        out = {"model": self.model, "outcome": fit_outcome_name(self.outcome), "values": self.values,
               "stderr": self.stderr, "cond": self.cond, "rms": self.rms, "n": self.n, "fixed": self.fixed,
               "notes": self.notes}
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
        raise IdentificationError(f"{n} usable samples for {p} parameters ({', '.join(names)}): need >= {2 * p}",
                                  FitOutcome.not_identifiable)
    scale = np.linalg.norm(J, axis=0)
    dead = [nm for nm, s in zip(names, scale, strict=True) if not s > 0]
    if dead:
        raise IdentificationError(f"unidentifiable: {', '.join(dead)} (the data never excite them)",
                                  FitOutcome.not_identifiable)
    Js = J / scale
    _, sv, Vt = np.linalg.svd(Js, full_matrices=False)
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf
    if cond > COND_LIMIT:
        weak = Vt[sv < sv[0] / COND_LIMIT]
        involved = sorted({names[i] for row in weak for i in np.flatnonzero(np.abs(row) > 0.1)},
                          key=names.index)
        raise IdentificationError(
            f"unidentifiable from these data: {', '.join(involved)} are collinear (condition number "
            f"{cond:.2g} > {COND_LIMIT:g}); vary the pressure and the length over the log", FitOutcome.not_identifiable)
    return cond

# The residuals and transforms are module-level and the data travel in ``args`` as arrays, padded to a
# power of two (``_padded``), so the jitted solve below is traced once per model and size class.
GAMMA_SCALE = 100.0  # N s/m: every fit works on gamma / GAMMA_SCALE, an O(1) unknown like the others
_LINEAR_SCALE = np.array([1e-3, 1e-2, 1e4, 1e3, GAMMA_SCALE])  # typical S1..S4, gamma: LM works on O(1) unknowns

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
                       (y[0], jnp.exp(y[1]), jnp.exp(y[2]), GAMMA_SCALE * y[3]))

def _conservation_residual(y, args):
    Pa, La, va, fa, w, mpa = args
    return w * ((conservation_tension(_conservation_mpa(mpa, y), Pa, La, va) - fa) / 10.0)

def _conservation_transform(y):
    return jnp.stack([y[0], jnp.exp(y[1]), jnp.exp(y[2]), GAMMA_SCALE * y[3]])

@eqx.filter_jit
def _jacobian(residual, y, args):
    return jax.jacfwd(residual)(y, args)

@eqx.filter_jit
def _least_squares(residual, transform, y0, args, max_steps):
    sol = optx.least_squares(residual, optx.LevenbergMarquardt(rtol=1e-10, atol=1e-10), y0, args,
                             max_steps=max_steps, throw=False)
    y = sol.value
    return (sol.result, residual(y, args), jax.jacfwd(residual)(y, args), transform(y),
            jax.jacfwd(transform)(y))

def _solve(residual, y0, args, names, n, transform, max_steps):
    """LM fit, then standard errors of the reported parameters (delta method through ``transform``), and the
    FitOutcome: converged, or max_evaluations (stopped at ``max_steps``: the last point's values); a solver
    failure raises."""
    result, r, J, vals, T = _least_squares(residual, transform, y0, args, int(max_steps))
    if result == optx.RESULTS.successful:
        outcome = FitOutcome.converged
    elif result == optx.RESULTS.nonlinear_max_steps_reached:
        outcome = FitOutcome.max_evaluations
    else:
        raise IdentificationError(f"the least-squares fit failed: {optx.RESULTS[result]}", FitOutcome.failed)
    r, J, vals, T = np.asarray(r)[:n], np.asarray(J)[:n], np.asarray(vals), np.asarray(T)  # less the padding
    cond = _check_identifiable(J, names, n)
    dof = max(n - len(names), 1)
    s2 = float(r @ r) / dof
    cov = s2 * np.linalg.inv(J.T @ J)
    cov = T @ cov @ T.T
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    return vals, se, cond, r, cov, outcome


def _outcome_notes(outcome, steps) -> list[str]:
    return [] if outcome == FitOutcome.converged else [f"stopped after {steps} step(s): {FitOutcome[outcome]}"]

def fit_linear(P: ArrayLike, L: ArrayLike, v: ArrayLike, f: ArrayLike, *, L_tilde: float = 0.3,
               max_steps: int = 2000) -> FitResult:
    """Fit S1..S4 and gamma of Eq. 18 to samples (Pa, m, m/s, N). ``L_tilde`` is recorded only.
    ``max_steps``: Levenberg-Marquardt steps at most (then ``outcome`` is ``FitOutcome.max_evaluations``)."""
    P, L, v, f = _clean(P, L, v, f)
    names = ("S1", "S2", "S3", "S4", "gamma")
    args = _padded(P, L, v, f)
    y0 = jnp.zeros(5)
    _check_identifiable(np.asarray(_jacobian(_linear_residual, y0, args))[: P.size], names, P.size)
    vals, se, cond, r, cov, outcome = _solve(_linear_residual, y0, args, names, P.size, _linear_transform, max_steps)
    return FitResult("linear", names, dict(zip(names, vals.tolist(), strict=True)),
                     dict(zip(names, se.tolist(), strict=True)), cond, float(np.sqrt(np.mean((r * 10) ** 2))),
                     int(P.size), r * 10.0, fixed={"L_tilde": float(L_tilde)},
                     notes=_outcome_notes(outcome, max_steps), cov=cov, outcome=outcome)

def fit_conservation(P: ArrayLike, L: ArrayLike, v: ArrayLike, f: ArrayLike, mpa: MPA | None = None, *,
                     max_steps: int = 2000) -> FitResult:
    """Fit braid_angle, C1, C2, gamma of Eq. 14 (wall, hence V_r, held: only V_r C1, V_r C2 are identifiable).
    ``max_steps``: as in :func:`fit_linear`."""
    mpa = MPA(tension_model="conservation") if mpa is None else mpa
    P, L, v, f = _clean(P, L, v, f)
    names = ("braid_angle", "C1", "C2", "gamma")
    y0 = jnp.asarray([float(mpa.braid_angle), math.log(max(float(mpa.C1), 1.0)), math.log(max(float(mpa.C2), 1.0)),
                      float(mpa.gamma) / GAMMA_SCALE])
    # Eq. 14 reads neither S_fit, tension_model nor slack: dropped, and the geometry as arrays, so that
    # MPAs differing in those or in their values share one compiled fit.
    geom = jax.tree.map(lambda a: jnp.asarray(a, dtype=float),
                        dataclasses.replace(mpa, S_fit=None, tension_model="conservation", slack=False))
    args = (*_padded(P, L, v, f), geom)
    _check_identifiable(np.asarray(_jacobian(_conservation_residual, y0, args))[: P.size], names, P.size)
    vals, se, cond, r, cov, outcome = _solve(_conservation_residual, y0, args, names, P.size,
                                             _conservation_transform, max_steps)
    return FitResult("conservation", names, dict(zip(names, vals.tolist(), strict=True)),
                     dict(zip(names, se.tolist(), strict=True)), cond, float(np.sqrt(np.mean((r * 10) ** 2))),
                     int(P.size), r * 10.0, fixed={"wall": float(mpa.wall)},
                     notes=["V_r enters Eq. 16 only as V_r C1 and V_r C2: wall held at its given value",
                            *_outcome_notes(outcome, max_steps)], cov=cov, outcome=outcome)

def fit_static(P: ArrayLike, L: ArrayLike, v: ArrayLike, f: ArrayLike, base: Params,
               model: str = "linear") -> FitResult:
    """The static fit of ``model``: :func:`fit_linear` (Eq. 18) or :func:`fit_conservation` (Eq. 14), from
    ``base``'s geometry."""
    if model == "linear":
        return fit_linear(P, L, v, f, L_tilde=float(base.mpa.L_tilde))
    if model == "conservation":
        return fit_conservation(P, L, v, f, base.mpa)
    raise IdentificationError(f"model = {model!r}: allowed linear, conservation")

def identified_params(base: Params, fit: FitResult) -> Params:
    """``base`` with the fitted values in place (linear: S_fit and gamma; conservation: the physical ones)."""
    v = fit.values
    if fit.model == "linear":
        return base.replace(S_fit=[v["S1"], v["S2"], v["S3"], v["S4"]], gamma=min(v["gamma"], 0.0),
                            tension_model="linear")
    return base.replace(braid_angle=v["braid_angle"], C1=max(v["C1"], 0.0), C2=max(v["C2"], 0.0),
                        gamma=min(v["gamma"], 0.0), tension_model="conservation")

def identify_split(log: LogLike, before: Params, *, model: str = "linear", split: float = 0.5, pressure: str = "meas"):
    """Static fit (``fit_linear`` or ``fit_conservation``) of the identification part only.

    Returns (params_after, fit, n_id): ``before`` with the fitted values in place, the FitResult, and the
    number of samples used from the start of the log (the held-out part starts at index n_id).
    Warnings of the fit (dropped NaN rows) propagate to the caller.
    """
    d = log_data(log)
    n_id = split_index(d["t"], split)
    head = {k: np.asarray(v)[:n_id] for k, v in d.items()}  # the fit never sees a held-out sample
    P, L, v, f = samples_from_log(head, before, pressure=pressure)
    fit = fit_static(P, L, v, f, before, model)
    return identified_params(before, fit), fit, n_id
