"""Linear stability of the synchronous (phi = 0) solution in the full 4-D state.

On the synchronous manifold theta = theta_dot = 0, phi1 = phi2 = psi the torque vanishes bit for bit
(docs/model.md, Eq. 1) and both oscillators obey one scalar ODE (Eq. 6 with theta = 0, Eq. 7):

    psi' = g(psi) = omega - sigma f(P(psi), L0_geom, 0),   P(psi) = A (1 - sin psi).

Where g has a root the oscillators stop (Eq. 9): an equilibrium, classified by the eigenvalues of
``jax.jacfwd`` of the vector field. Otherwise psi runs round: a periodic orbit of period
T = integral_0^{2pi} dpsi / |g(psi)|, classified by the Floquet multipliers of the monodromy matrix,
``jax.jacfwd`` of the diffrax flow map over one period.

Coordinates u = Q y = (theta, theta_dot, (phi1 - phi2)/sqrt 2, (phi1 + phi2)/sqrt 2) split the state into
the three directions transverse to the manifold and the one along it. The manifold is invariant, so
the Jacobian and the monodromy are block lower-triangular in u: the along-manifold entry is the
trivial multiplier (= 1 for an orbit: the phase direction) or the phase eigenvalue g'(psi*) of an
equilibrium, and the 3 x 3 transverse block carries the rest.

Everything is gradient-safe (``jnp.where``, fixed-length loops) and vmappable over Params leaves.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._dynamics import vector_field
from ._limits import padded_cells
from ._params import Params
from ._results import SUCCESSFUL, result_code
from ._simulate import make_solver
from ._variational import variational_rhs

if TYPE_CHECKING:
    from typing import Any

    from jax.typing import ArrayLike

__all__ = ["Stability", "synchronous_rate", "has_equilibrium", "equilibrium_phase", "synchronous_period",
           "flow", "monodromy", "jacobian", "stability", "stability_grid", "stability_summary", "KINDS", "Q", "NEUTRAL"]

KINDS = ("equilibrium", "periodic")
_S = 1.0 / math.sqrt(2.0)
# y -> u: rows (theta, theta_dot, transverse phase difference, along-manifold phase sum). Orthogonal.
Q = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, _S, -_S], [0, 0, _S, _S]])
_N_QUAD = 4096  # trapezoid nodes for the period (spectrally accurate for a smooth periodic integrand)
_N_BISECT = 64  # halvings of [-pi/2, pi/2]: below float64 resolution
# Margin for "stable": a multiplier within 1e-9 of the unit circle (or an eigenvalue within 1e-9 1/s of
# the imaginary axis) is neutral, not decaying; at sigma = 0 the phase difference is exactly neutral.
NEUTRAL = 1e-9


class Stability(eqx.Module):
    """The phi = 0 solution at one parameter point (leaves gain leading axes under vmap)."""

    kind: jax.Array  # int index into KINDS
    period: jax.Array  # s; NaN for an equilibrium
    phase: jax.Array  # psi* of the equilibrium, or the orbit's start point (pi/2), rad
    trivial: jax.Array  # complex: trivial multiplier (orbit) or phase eigenvalue g'(psi*) (equilibrium)
    transverse: jax.Array  # (3,) complex: transverse Floquet multipliers or eigenvalues
    rate: jax.Array  # largest transverse growth rate, 1/s: max Re(eig), or max log|mu| / T
    stable: jax.Array  # bool: phi = 0 attracts every nearby state
    coupling: jax.Array  # max |upper-right block| of Q M Q^T: 0 if the manifold is invariant (a check)
    result: jax.Array  # diffrax RESULTS code of the period solve (SUCCESSFUL for an equilibrium)

    @property
    def multipliers(self) -> jax.Array:
        """(4,) complex: trivial (or phase) entry first, then the transverse ones."""
        return jnp.concatenate([self.trivial[..., None], self.transverse], axis=-1)


def _sync_state(psi):
    z = jnp.zeros_like(psi)
    return jnp.stack([z, z, psi, psi], axis=-1)


def synchronous_rate(params: Params, psi):
    """Eq. 6 on the synchronous manifold: g(psi) = omega - sigma f(A (1 - sin psi), L0_geom, 0), rad/s.

    Evaluated through the 4-D vector field itself, so it is the same floating-point function.
    """
    return vector_field(0.0, _sync_state(jnp.asarray(psi, dtype=float)), params)[..., 2]


def _rate_bounds(params: Params):
    """g at psi = pi/2 (P = 0) and -pi/2 (P = 2A): its extremes, since the tension is monotone in P at
    fixed L and v (affine for Eqs. 14 and 18; the slack clamp keeps it monotone) and P in sin psi."""
    return synchronous_rate(params, math.pi / 2), synchronous_rate(params, -math.pi / 2)


def has_equilibrium(params: Params):
    """Eq. 9 has a solution on the manifold: g changes sign (or touches 0) over a turn."""
    hi, lo = _rate_bounds(params)
    return hi * lo <= 0.0


def _bisect(fun, a, b, n: int = _N_BISECT):
    """Root of a monotone ``fun`` on [a, b] by fixed-count bisection (no data-dependent control flow)."""
    fa = fun(a)

    def step(_, ab):
        lo, hi = ab
        mid = 0.5 * (lo + hi)
        same = jnp.sign(fun(mid)) == jnp.sign(fa)
        return jnp.where(same, mid, lo), jnp.where(same, hi, mid)

    lo, hi = jax.lax.fori_loop(0, n, step, (a, b))
    return 0.5 * (lo + hi)


def equilibrium_phase(params: Params):
    """Eq. 9 on the manifold: the root psi* of g with g'(psi*) <= 0 (the one stable along the manifold).

    g is monotone in sin psi, so it has one root a in [-pi/2, pi/2] and its mirror pi - a; g' has
    opposite signs at the two. The bisection is held constant for autodiff and one Newton step on top
    gives the implicit-function derivative d psi* / d params. Meaningless where there is no root.
    """
    g = lambda psi: synchronous_rate(params, psi)  # noqa: E731
    a0 = jax.lax.stop_gradient(_bisect(g, jnp.asarray(-math.pi / 2), jnp.asarray(math.pi / 2)))
    dg = jax.grad(g)(a0)
    a = a0 - g(a0) / jnp.where(dg == 0.0, 1.0, dg)  # value unchanged (g(a0) ~ 0), derivative implicit
    b = math.pi - a
    return jnp.where(jax.grad(g)(a) <= 0.0, a, b)


def synchronous_period(params: Params, n: int = _N_QUAD):
    """Period of the synchronous orbit, T = integral over one turn of dpsi / |g(psi)|, s (trapezoid rule).

    inf where g has a root (no orbit)."""
    psi = jnp.linspace(0.0, 2 * math.pi, n, endpoint=False)
    g = synchronous_rate(params, psi)
    eq = has_equilibrium(params)
    T = (2 * math.pi / n) * jnp.sum(1.0 / jnp.abs(jnp.where(eq, 1.0, g)))
    return jnp.where(eq, jnp.inf, T)


def jacobian(params: Params, y):
    """d(vector field)/dy at y (Eqs. 1-8) by forward-mode autodiff, (4, 4)."""
    return jax.jacfwd(lambda x: vector_field(0.0, x, params))(y)


def flow(params: Params, y0, T, *, rtol=1e-12, atol=1e-12, solver="dopri8", max_steps=2**16):
    """The flow map y0 -> y(T) of Eqs. 1-8 (diffrax, PID step control); returns (y(T), RESULTS code)."""
    sol = dfx.diffeqsolve(
        dfx.ODETerm(vector_field), make_solver(solver), t0=0.0, t1=T, dt0=None, y0=y0, args=params,
        stepsize_controller=dfx.PIDController(rtol=rtol, atol=atol), max_steps=max_steps, throw=False)
    return sol.ys[-1], result_code(sol.result)


def _variational_field(t, state, params):
    """(y, Phi)' = (F(y), dF/dy Phi): the flow and its derivative d y(t) / d y0."""
    return variational_rhs(vector_field, t, *state, params)


def monodromy(params: Params, y0, T, *, rtol=1e-12, atol=1e-12, solver="dopri8", max_steps=2**16):
    """Monodromy matrix d y(T) / d y0, (4, 4), and the RESULTS code of the solve.

    Forward-mode autodiff of the flow map, integrated with the flow (the variational equation) so the
    step controller sees the tangents. Differentiating *through* the adaptive solve of the bare flow
    is wrong here: on the invariant manifold theta stays exactly 0 and psi is smooth, so the error
    estimate sees almost nothing and the controller takes steps far too long for the transverse
    dynamics (omega 2pi, sigma 0: 4 steps per period, an entry of 2e4 against 0.36; docs/stability.md).
    """
    sol = dfx.diffeqsolve(
        dfx.ODETerm(_variational_field), make_solver(solver), t0=0.0, t1=T, dt0=None, y0=(y0, jnp.eye(4)),
        args=params, stepsize_controller=dfx.PIDController(rtol=rtol, atol=atol), max_steps=max_steps,
        throw=False)
    return sol.ys[1][-1], result_code(sol.result)


def _split(M):
    """Along-manifold entry, transverse 3 x 3 block and coupling check of a matrix in u coordinates."""
    Mu = jnp.asarray(Q) @ M @ jnp.asarray(Q).T
    return Mu[3, 3], Mu[:3, :3], jnp.max(jnp.abs(Mu[:3, 3]))


def _eigvals(B):
    return jnp.linalg.eigvals(B).astype(jnp.complex128)


def _equilibrium(params: Params):
    psi = equilibrium_phase(params)
    along, B, coupling = _split(jacobian(params, _sync_state(psi)))
    ev = _eigvals(B)
    rate = jnp.max(ev.real)
    stable = (rate < -NEUTRAL) & (along < -NEUTRAL)
    return psi, along.astype(jnp.complex128), ev, rate, stable, coupling


def _periodic(params: Params, T, **kw):
    # Start where g' = 0 (psi = pi/2, P = 0): a period error dT then moves the trivial multiplier only
    # at second order, since it equals g(psi(T)) / g(psi(0)).
    psi0 = jnp.asarray(math.pi / 2)
    M, res = monodromy(params, _sync_state(psi0), T, **kw)
    along, B, coupling = _split(M)
    mu = _eigvals(B)
    rate = jnp.max(jnp.log(jnp.abs(mu))) / T
    stable = jnp.max(jnp.abs(mu)) < 1.0 - NEUTRAL
    return psi0, along.astype(jnp.complex128), mu, rate, stable, coupling, res


def stability(params: Params, **kw: Any) -> Stability:
    """Kind, period and linear stability of the phi = 0 solution at ``params`` (vmappable).

    Keywords go to :func:`flow` (rtol, atol, max_steps). Both branches are evaluated and selected with
    ``jnp.where`` so the function vmaps over (omega, sigma); an equilibrium runs a dummy 1 s solve.
    """
    eq = has_equilibrium(params)
    T = synchronous_period(params)
    T_run = jnp.where(eq, 1.0, T)
    e = _equilibrium(params)
    o = _periodic(params, T_run, **kw)
    pick = lambda a, b: jnp.where(eq, a, b)  # noqa: E731
    return Stability(
        kind=jnp.where(eq, 0, 1), period=jnp.where(eq, jnp.nan, T), phase=pick(e[0], o[0]),
        trivial=pick(e[1], o[1]), transverse=pick(e[2], o[2]), rate=pick(e[3], o[3]),
        stable=pick(e[4], o[4]) & pick(True, o[6] == SUCCESSFUL), coupling=pick(e[5], o[5]),
        result=jnp.where(eq, SUCCESSFUL, o[6]))


@eqx.filter_jit
def _grid(params: Params, omega, sigma, batch_size, kw):
    def cell(os):
        return stability(params.replace(omega=os[0], sigma=os[1]), **kw)

    return jax.lax.map(cell, jnp.stack([omega, sigma], axis=-1), batch_size=batch_size)


def stability_grid(omega: ArrayLike, sigma: ArrayLike, params: Params | None = None, *, batch_size: int = 1,
                   **kw: Any) -> Stability:
    """:func:`stability` over the grid omega x sigma; leaves shaped (len(omega), len(sigma), ...).

    One compiled call: ``lax.map`` over the cells, ``batch_size`` of them vmapped together (1 on the
    CPU is fastest: a vmapped adaptive solve steps every lane until the slowest is done).
    The cells are padded (``_limits.padded_cells``) so that grids of nearby sizes share one compiled map.
    """
    params = Params() if params is None else params
    O, S = np.meshgrid(np.asarray(omega, float), np.asarray(sigma, float), indexing="ij")
    (o, s), n = padded_cells(O.ravel(), S.ravel())
    out = _grid(params, jnp.asarray(o), jnp.asarray(s), batch_size, kw)
    return jax.tree_util.tree_map(lambda a: a[:n].reshape(O.shape + a.shape[1:]), out)


def _pair(z) -> list[float]:
    return [float(z.real), float(z.imag)]


def stability_summary(params: Params) -> dict:
    """:func:`stability` at ``params`` as a JSON-ready dict (what ``mpajax stability --json`` prints)."""
    r = jax.jit(stability)(params)  # leaves traced: one compile per tension model, not per value
    kind = KINDS[int(r.kind)]
    mult = np.asarray(r.multipliers)
    periodic = kind == "periodic"
    return {
        "kind": kind,
        "period": float(r.period) if periodic else None,
        "multipliers": [_pair(z) for z in mult],
        "stable": bool(r.stable),
        "trivial": _pair(mult[0]),
        "transverse": [_pair(z) for z in mult[1:]],
        "rate": float(r.rate),
        "phase": float(r.phase),
        "meaning": ("Floquet multipliers: trivial (phase direction) first, then transverse" if periodic
                    else "Jacobian eigenvalues, 1/s: along the manifold first, then transverse"),
        "solver_ok": int(r.result) == SUCCESSFUL,
        "omega": float(params.controller.omega), "sigma": float(params.controller.sigma),
        "A": float(params.controller.A), "tension_model": params.mpa.tension_model,
    }
