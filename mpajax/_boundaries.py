"""Stability boundaries of the phi = 0 solution located by gradient (docs/stability.md, "Boundaries by gradient").

A boundary is a root of a smooth *indicator* of a parameter (sigma, omega or any other Params leaf),
found by a safeguarded Newton iteration (Newton steps inside a sign-change bracket, bisection when a
step leaves it or does not shrink it fast enough) whose derivative comes from reverse-mode autodiff:

* ``"floquet"``: the transverse Floquet exponent max log|mu| / T of the synchronous periodic orbit
  (:func:`mpajax._stability.stability`). Its derivative goes through the quadrature of the period and
  through the diffrax solve of the variational equations (Eqs. 1-8 and their tangent), differentiated
  with diffrax's default checkpointed adjoint (``RecursiveCheckpointAdjoint``), and through the
  eigenvalues of the transverse block. Zero where a multiplier leaves the unit circle.
* ``"eigen"``: max Re of the eigenvalues of the equilibrium (Eq. 9 on the manifold), transverse
  and along the manifold. Zero at a Hopf point or where a real eigenvalue crosses 0.
* ``"onset"``: g(pi/2) g(-pi/2), the product of the extreme values of the synchronous rate (Eq. 6
  with theta = 0); negative exactly where Eq. 9 has a root. Zero where the equilibrium is born on the
  invariant circle (a saddle-node on the circle: the oscillators stop).

The brackets come from neighbouring cells of a stability grid whose labels differ (kind, or stable).
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import _stability as st
from ._params import Params, _owner_of

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

__all__ = ["Boundary", "INDICATORS", "indicator", "indicator_fn", "locate", "slice_boundaries", "bracket_kind",
           "transverse_growth"]

INDICATORS = ("floquet", "eigen", "onset")


def indicator(params: Params, kind: str, **kw):
    """The smooth indicator ``kind`` (one of INDICATORS) at ``params``; scalar, differentiable.

    Keywords (rtol, atol, solver, max_steps) go to the variational solve of ``"floquet"``.
    """
    if kind == "floquet":
        return st._periodic(params, st.synchronous_period(params), **kw)[3]
    if kind == "eigen":
        psi = st.equilibrium_phase(params)
        along, B, _ = st._split(st.jacobian(params, st._sync_state(psi)))
        return jnp.maximum(jnp.max(jnp.linalg.eigvals(B).real), along)
    if kind == "onset":
        hi, lo = st._rate_bounds(params)
        return hi * lo
    raise ValueError(f"unknown indicator {kind!r}; allowed: {', '.join(INDICATORS)}")


@eqx.filter_jit
def _value_and_grad(params: Params, x, tols, kind: str, name: str, solver: str, max_steps: int):
    # One compiled function per (kind, name, solver): the tolerances are traced, so tightening them
    # for a convergence check does not recompile.
    def f(v):
        kw = {} if kind != "floquet" else {"rtol": tols[0], "atol": tols[1], "solver": solver, "max_steps": max_steps}
        return indicator(params.replace(**{name: v}), kind, **kw)

    return jax.value_and_grad(f)(x)


def indicator_fn(params: Params, kind: str, name: str = "sigma", *, rtol: float = 1e-10, atol: float = 1e-10,
                 solver: str = "dopri8", max_steps: int = 2**16):
    """x -> (indicator, d indicator / dx) as floats, with Params leaf ``name`` set to x.

    The derivative is reverse-mode autodiff (``jax.value_and_grad``): for ``"floquet"`` through the
    period quadrature, the checkpointed diffrax solve of the variational equations and the eigenvalues.
    """
    if kind not in INDICATORS:
        raise ValueError(f"unknown indicator {kind!r}; allowed: {', '.join(INDICATORS)}")
    params.replace(**{name: getattr(getattr(params, _owner_of(name)), name)})  # unknown name: clear error
    tols = jnp.asarray([rtol, atol], dtype=float)

    def fun(x):
        v, g = _value_and_grad(params, jnp.asarray(x, dtype=float), tols, kind, name, solver, max_steps)
        return float(v), float(g)

    return fun


@dataclasses.dataclass(frozen=True)
class Boundary:
    """A located root of an indicator: ``value`` lies in ``bracket`` to within ``tol``."""

    value: float
    bracket: tuple[float, float]  # the final sign-change bracket
    start: tuple[float, float]  # the bracket it was given (grid cells)
    kind: str
    residual: float  # indicator at value
    slope: float  # d indicator / dx at value (autodiff)
    iterations: int
    newton_steps: int
    converged: bool
    history: tuple[float, ...]

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def locate(fun, lo: float, hi: float, *, tol: float = 1e-9, ftol: float = 0.0, max_iter: int = 60,
           kind: str = "") -> Boundary:
    """Root of ``fun`` (x -> (f, df/dx)) in [lo, hi], where f changes sign, to ``tol`` in x.

    Safeguarded Newton (Numerical Recipes' rtsafe): a Newton step from the last iterate is taken when it
    stays inside the current bracket and the previous step shrank it by at least half; otherwise
    bisect. The bracket only ever shrinks around a sign change, so the result is always in it.
    """
    lo, hi = float(lo), float(hi)
    if not (np.isfinite(lo) and np.isfinite(hi)) or lo == hi:
        raise ValueError(f"bracket must be two distinct finite numbers, got [{lo}, {hi}]")
    lo, hi = min(lo, hi), max(lo, hi)
    start = (lo, hi)
    flo, _ = fun(lo)
    fhi, _ = fun(hi)
    if not (np.isfinite(flo) and np.isfinite(fhi)) or flo * fhi > 0:
        raise ValueError(f"indicator {kind or ''} does not change sign on [{lo}, {hi}]: f = {flo:.3g}, {fhi:.3g}")
    if flo == 0.0 or fhi == 0.0:
        x = lo if flo == 0.0 else hi
        return Boundary(x, (x, x), start, kind, 0.0, fun(x)[1], 0, 0, True, (x,))
    neg_at_lo = flo < 0
    x = 0.5 * (lo + hi)
    dx_old = hi - lo
    history, newton, it = [], 0, 0
    f, df = fun(x)
    while it < max_iter:
        it += 1
        history.append(x)
        if (f < 0) == neg_at_lo:
            lo = x
        else:
            hi = x
        if f == 0.0 or abs(f) <= ftol or hi - lo <= tol:
            break
        step = f / df if df != 0.0 and np.isfinite(df) else np.inf
        x_new = x - step
        if lo < x_new < hi and abs(step) <= 0.5 * dx_old:
            dx_old, x = abs(step), x_new
            newton += 1
            if abs(step) <= 0.5 * tol:  # converged by Newton: bracket it at +-tol to certify
                f, df = fun(x)
                history.append(x)
                a, b = fun(max(lo, x - tol))[0], fun(min(hi, x + tol))[0]
                if (a < 0) != (b < 0):
                    lo, hi = max(lo, x - tol), min(hi, x + tol)
                    break
                continue
        else:
            dx_old = 0.5 * (hi - lo)
            x = 0.5 * (lo + hi)
        f, df = fun(x)
    converged = hi - lo <= 2 * tol or f == 0.0 or abs(f) <= ftol
    return Boundary(x, (lo, hi), start, kind, float(f), float(df), it, newton, bool(converged), tuple(history))


def bracket_kind(kind_a: int, kind_b: int, stable_a: bool, stable_b: bool) -> str | None:
    """Which indicator separates two neighbouring stability-grid cells (None if they agree)."""
    if kind_a != kind_b:
        return "onset"
    if bool(stable_a) == bool(stable_b):
        return None
    return "floquet" if kind_a == 1 else "eigen"


def slice_boundaries(omega: float, sigma: ArrayLike, params: Params | None = None, *, tol: float = 1e-9,
                     grid: dict | None = None, rtol: float = 1e-10, atol: float = 1e-10) -> tuple[list[Boundary], dict]:
    """Every boundary of the phi = 0 solution along sigma at fixed omega.

    ``sigma``: increasing grid (the sweep's sigma axis). Neighbouring cells whose kind or stability
    differ bracket a boundary, located with :func:`locate` on the matching indicator. Stability
    brackets with a neutral end (sigma = 0: the oscillators decouple and every transverse multiplier
    is 1) are skipped. Returns (boundaries, grid arrays) where the grid holds kind, stable and rate.
    """
    sigma = np.asarray(sigma, dtype=float)
    if sigma.ndim != 1 or sigma.size < 2 or np.any(np.diff(sigma) <= 0):
        raise ValueError("sigma must be a 1-D increasing grid of at least 2 points")
    base = (Params() if params is None else params).replace(omega=float(omega))
    if grid is None:
        r = st.stability_grid([float(omega)], sigma, base, rtol=rtol, atol=atol)
        grid = {"kind": np.asarray(r.kind)[0], "stable": np.asarray(r.stable)[0], "rate": np.asarray(r.rate)[0]}
    fns = {}
    out = []
    for i in range(sigma.size - 1):
        kind = bracket_kind(grid["kind"][i], grid["kind"][i + 1], grid["stable"][i], grid["stable"][i + 1])
        if kind is None or (kind != "onset" and 0.0 in (sigma[i], sigma[i + 1])):
            continue  # sigma = 0: decoupled oscillators, every transverse multiplier exactly 1
        if kind not in fns:
            fns[kind] = indicator_fn(base, kind, "sigma", rtol=rtol, atol=atol)
        try:
            out.append(locate(fns[kind], sigma[i], sigma[i + 1], tol=tol, kind=kind))
        except ValueError:
            # The labels differ but this indicator keeps its sign (e.g. a neutral margin): not a root.
            continue
    return out, grid


def transverse_growth(params: Params, *, t_final: float = 300.0, phi0: float = 1e-3, rtol: float = 1e-10) -> dict:
    """Growth rate of a small phase difference in a direct simulation (Eqs. 1-8), 1/s: the check of a
    Floquet prediction that uses no linearisation.

    Starts at phi1 - phi2 = ``phi0`` beside the synchronous orbit and fits log(max |phi1 - phi2| over
    each period) against time over the second half of the run, when the perturbation has aligned
    with the leading Floquet direction.
    """
    from ._simulate import simulate

    T = float(st.synchronous_period(params))
    if not np.isfinite(T):
        raise ValueError("phi = 0 is an equilibrium here (Eq. 9 has a root): no orbit to perturb")
    sol = simulate(params.replace(phi0=phi0), t_final, dt=T / 200, rtol=rtol, atol=rtol)
    t, y = np.asarray(sol.t), np.asarray(sol.y)
    k = (t // T).astype(int)
    n = int(t_final // T)
    if n < 4:
        raise ValueError(f"t_final = {t_final} s covers {n} periods of T = {T:.3g} s; need >= 4")
    env = np.array([np.abs(y[k == j, 2] - y[k == j, 3]).max() for j in range(n)])
    tc = (np.arange(n) + 0.5) * T
    h = n // 2
    return {"growth": float(np.polyfit(tc[h:], np.log(env[h:]), 1)[0]), "periods": n, "period": T,
            "envelope_start": float(env[0]), "envelope_end": float(env[-1])}

