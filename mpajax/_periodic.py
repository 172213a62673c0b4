"""Periodic orbits of the full 4-D closed loop: shooting, pseudo-arclength continuation, Floquet multipliers.

A periodic orbit of y = (theta, theta_dot, phi1, phi2) returns to its start with the phases wound on:

    y(T; y0, p) = y0 + 2 pi (0, 0, k1, k2)          (k = winding; 1:1 locking: k1 = k2 = sign of the speeds)

Unknowns X = (y0, T, p) (6 numbers; p = the continued parameter, sigma by default). Equations:

    R(X) = y(T; y0, p) - y0 - 2 pi k = 0            (4, periodicity)
    y0[section] - c = 0                             (1, phase condition: the Poincare section phi1(0) = c)
    a . X - b = 0                                   (1, fixes p (a = e_p) or the pseudo-arclength)

solved by Newton's method (``optimistix.Newton``). The 6 x 6 Jacobian comes from the variational equations
integrated with the flow (state (y, Phi), Phi = d y / d (y0, p), 4 x 5, each column a ``jax.jvp`` of the
vector field), as in :func:`mpajax._stability.monodromy`: differentiating through the adaptive solve of the
bare flow lets the step controller ignore the tangents, which is wrong near the phi = 0 manifold
(docs/stability.md). The shooting map is a ``jax.custom_jvp`` whose tangent rule is that Jacobian, so Newton
gets it: dR/dy0 = M - I (M the monodromy), dR/dT = F(y(T)), dR/dp = d y(T) / dp.

Swap symmetry. The loop is equivariant under S y = (-theta, -theta_dot, phi2, phi1) (identical actuators,
symmetric geometry). An anti-phase orbit can be S-symmetric: y(T/2) = S y0 + 2 pi (0, 0, a, b). Such an
orbit is solved and continued on the half period, R_half = y(T/2) - S y0 - 2 pi (0, 0, a, b), whose
Jacobian (d y(T/2)/d y0 - S, F(y(T/2)) / 2, d y(T/2)/dp) stays regular where the symmetry breaks (a
pitchfork, which makes the full-period system singular). Half-period map H = S d y(T/2)/d y0: M = H^2, so
each multiplier mu = lambda^2 of an eigenvalue lambda of H.

Multipliers: the eigenvalues of M; the trivial one (time shift) is the one closest to 1. The other three
(``floquet``) are computed without it, as the eigenvalues of the map induced on R^4 / span F(y0), i.e. the
Poincare map of the section, DP = (I - F e^T / F_section) M restricted to the section: det(M - mu) =
(mu - 1) det(DP - mu), so they stay well defined where a nontrivial multiplier meets the trivial one.

Continuation (:func:`continue_orbit`): a Python loop of jitted corrector calls (one compiled program per
(full/half) system, shared with :func:`find_orbit`). Tangent = null vector of the 5 x 6 Jacobian of
(R, section) in scaled variables, predictor X + ds t, Newton on (R, section, t . (X - X_pred) = 0).
Test functions between consecutive points (types in POINT_TYPES):

    full system, mu = floquet:        prod (mu - 1)   fold (dp/ds changes sign too) or branch point
                                      prod (mu + 1)   period doubling
                                      prod_{i<j} (mu_i mu_j - 1), a complex pair: Neimark-Sacker (torus)
    half system, lambda = eig H / F:  prod (lambda - 1)    fold of the symmetric orbit (mu = +1)
                                      prod (lambda + 1)    symmetry-breaking pitchfork (mu = +1)
                                      prod (lambda^2 + 1)  period doubling (mu = -1)
                                      prod_{i<j} (lambda_i lambda_j - 1), a complex pair: Neimark-Sacker

Each sign change is located by the Illinois (regula falsi) method on the arclength between the two
bracketing points. Failures are data: rejected steps with their reason, and the reason the loop stopped.
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx

from ._domain import traced as _traced
from ._dynamics import vector_field
from ._params import Params, host_params
from ._results import SUCCESSFUL, result_code
from ._simulate import make_solver
from ._stability import NEUTRAL
from ._variational import variational_rhs

if TYPE_CHECKING:
    from collections.abc import Callable

    from jax.typing import ArrayLike

__all__ = ["Orbit", "Branch", "find_orbit", "orbit_guess", "continue_orbit", "shooting_residual", "return_factor",
           "sweep_metrics", "POINT_TYPES", "N_SAMPLES"]

TWO_PI = 2.0 * math.pi
N_SAMPLES = 256  # the orbit is sampled at k T / N_SAMPLES, k = 0..N_SAMPLES (k = N_SAMPLES / 2: T / 2)
SYMMETRIC = 1e-6  # symmetry_defect below this: a swap-symmetric orbit
NEWTON_STEPS = 40  # Newton's iteration cap of find_orbit, of continuation steps (which accept fewer) and of the
#                    location of points: a static argument, so one cap is one compiled program
POINT_TYPES = ("fold", "branch point", "symmetry-breaking pitchfork", "period doubling", "Neimark-Sacker")
# S y = (-theta, -theta_dot, phi2, phi1): the mirror that swaps the two actuators
_SWAP = np.array([[-1.0, 0, 0, 0], [0, -1.0, 0, 0], [0, 0, 0, 1.0], [0, 0, 1.0, 0]])


def _field(params: Params, pname: str):
    def F(t, y, p):
        return vector_field(t, y, params.replace(**{pname: p}))
    return F


def _variational_flow(params, pname, y0, t1, p, ts, rtol, atol, solver, max_steps):
    """Integrate (y, Phi), Phi = d y / d (y0, p) (4 x 5), over [0, t1]. Returns the diffrax solution (ys at
    ``ts`` then t1, or at t1 only)."""
    F = _field(params, pname)
    dp = jnp.eye(5, dtype=y0.dtype)[4]  # the parameter tangent of each column: only the last one is d/dp

    def rhs(t, state, p):
        return variational_rhs(F, t, *state, p, dp)

    Phi0 = jnp.concatenate([jnp.eye(4, dtype=y0.dtype), jnp.zeros((4, 1), y0.dtype)], axis=1)
    saveat = dfx.SaveAt(t1=True) if ts is None else dfx.SaveAt(ts=ts, t1=True)
    return dfx.diffeqsolve(
        dfx.ODETerm(rhs), make_solver(solver), t0=0.0, t1=t1, dt0=None, y0=(y0, Phi0), args=p, saveat=saveat,
        stepsize_controller=dfx.PIDController(rtol=rtol, atol=atol), max_steps=max_steps, throw=False)


def _wind(w, dtype):
    return jnp.asarray([0.0, 0.0, TWO_PI * w[0], TWO_PI * w[1]], dtype=dtype)


# cfg = (pname, section, winding, symmetric, rtol, atol, solver, max_steps); winding = (k1, k2) for the full
# system, the half winding (a, b) for the symmetric one.
def _rows(y0, yE, PhiE, fE, frac, symmetric, winding):
    """Residual (4,) and its Jacobian d/d(y0, T, p) (4, 6) of the full (frac 1) or half (frac 1/2) system."""
    P = jnp.asarray(_SWAP if symmetric else np.eye(4), dtype=y0.dtype)
    R = yE - P @ y0 - _wind(winding, y0.dtype)
    JR = jnp.concatenate([PhiE[:, :4] - P, frac * fE[:, None], PhiE[:, 4:5]], axis=1)
    return R, JR


def _system(X, a, b, params, cfg):
    """G(X) (6,) and its Jacobian (6, 6) from one variational solve over T (or T/2 when symmetric)."""
    pname, section, winding, symmetric, rtol, atol, solver, max_steps = cfg
    y0, T, p = X[:4], X[4], X[5]
    frac = 0.5 if symmetric else 1.0
    sol = _variational_flow(params, pname, y0, frac * T, p, None, rtol, atol, solver, max_steps)
    yE, PhiE = sol.ys[0][-1], sol.ys[1][-1]
    R, JR = _rows(y0, yE, PhiE, _field(params, pname)(0.0, yE, p), frac, symmetric, winding)
    e = jnp.eye(6, dtype=X.dtype)[section]
    return jnp.concatenate([R, (y0[section] - b[0])[None], (a @ X - b[1])[None]]), jnp.concatenate(
        [JR, e[None], a[None]], axis=0)


def _make_shooting(a, b, params, cfg):
    """G as a custom_jvp function of X whose tangent is J dX with J from the variational equations."""
    @jax.custom_jvp
    def G(X):
        return _system(X, a, b, params, cfg)[0]

    @G.defjvp
    def G_jvp(primals, tangents):
        (X,), (dX,) = primals, tangents
        g, J = _system(X, a, b, params, cfg)
        return g, J @ dX

    return G


class _Corrected(eqx.Module):
    X: jax.Array
    J: jax.Array  # (6, 6) Jacobian of the solved system at X (from the final full-period evaluation)
    ys: jax.Array  # (N_SAMPLES + 1, 4) the orbit at k T / N_SAMPLES
    Phi_half: jax.Array  # (4, 5) at T/2
    Phi_T: jax.Array  # (4, 5) at T
    f0: jax.Array  # F(y0)
    result: jax.Array  # optimistix RESULTS as its stored code (_results.SOLVER_RESULTS; SUCCESSFUL)
    ode_result: jax.Array  # diffrax RESULTS code (_results.SOLVER_RESULTS) of the final evaluation
    steps: jax.Array  # Newton iterations


@eqx.filter_jit
def _correct(X0, a, b, params, cfg, newton_tol, newton_steps):
    """Newton on G(X) = (R, y0[section] - b0, a . X - b1) = 0 from X0, then one full-period variational
    solve at the root, sampled, giving the Jacobian, the monodromy and the half-period map."""
    pname, section, winding, symmetric = cfg[:4]
    G = _make_shooting(a, b, params, cfg)
    solver = optx.Newton(rtol=newton_tol, atol=newton_tol, linear_solver=lx.LU())
    sol = optx.root_find(lambda X, _: G(X), solver, X0, max_steps=newton_steps, throw=False)
    X = sol.value
    y0, T, p = X[:4], X[4], X[5]
    F = _field(params, pname)
    ode = _variational_flow(params, pname, y0, T, p, T * jnp.linspace(0.0, 1.0, N_SAMPLES + 1), *cfg[4:])
    ys, Phis = ode.ys[0][:-1], ode.ys[1][:-1]
    Phi_h, Phi_T = Phis[N_SAMPLES // 2], ode.ys[1][-1]
    yE, PhiE, frac = (ys[N_SAMPLES // 2], Phi_h, 0.5) if symmetric else (ode.ys[0][-1], Phi_T, 1.0)
    _, JR = _rows(y0, yE, PhiE, F(0.0, yE, p), frac, symmetric, winding)
    J = jnp.concatenate([JR, jnp.eye(6, dtype=X.dtype)[section][None], a[None]], axis=0)
    return _Corrected(X, J, ys, Phi_h, Phi_T, F(0.0, y0, p), result_code(sol.result), result_code(ode.result),
                      sol.stats["num_steps"])


def shooting_residual(params: Params, y0, T, *, param: str = "sigma", winding=(1, 1), section: int = 2,
                      symmetric: bool = False, rtol: float = 1e-11, atol: float = 1e-11, solver: str = "dopri8",
                      max_steps: int = 2**14):
    """The shooting residual R(y0, T, p) and the Jacobian the Newton solver is given, d R / d (y0, T, p)
    (4, 6), from the variational equations; p = the current value of ``param``. R = y(T) - y0 - 2 pi k,
    or (``symmetric``, winding = (a, b)) y(T/2) - S y0 - 2 pi (0, 0, a, b)."""
    cfg = _cfg(param, section, winding, symmetric, rtol, atol, solver, max_steps)
    X = jnp.concatenate([jnp.asarray(y0, float), jnp.asarray([T, _get(params, param)], float)])
    G, J = eqx.filter_jit(_system)(X, jnp.zeros(6).at[5].set(1.0), jnp.zeros(2), _traced(params), cfg)
    return G[:4], J[:4]


def _get(params: Params, name: str):
    for sub in (params.controller, params.mpa, params.pendulum):
        if name in sub.__dataclass_fields__:
            return getattr(sub, name)
    raise ValueError(f"unknown parameter {name!r}")


def _eig(A):
    A = np.asarray(A, dtype=float)
    if not np.all(np.isfinite(A)):
        return np.full(A.shape[0], np.nan + 0j)
    return np.linalg.eigvals(A).astype(complex)


def _quotient_eig(A, f, section):
    """Eigenvalues of the map induced by A on R^4 / span f (A f = f): (I - f e^T / f_s) A on e^T x = 0."""
    e = np.eye(4)[section]
    P = (np.eye(4) - np.outer(f, e) / f[section]) @ np.asarray(A)
    keep = [i for i in range(4) if i != section]
    ev = _eig(P[np.ix_(keep, keep)])
    return ev[np.argsort(-np.abs(ev), kind="stable")]


class Orbit(eqx.Module):
    """A periodic orbit of the 4-D closed loop (concrete host values)."""

    params: Params  # with ``param`` set to the orbit's value
    y0: np.ndarray  # (4,) a point of the orbit, on the section y[section] = y0[section]
    T: float  # period, s
    residual: float  # max |y(T) - y0 - 2 pi k| over the full period (rad, rad/s), whichever system was solved
    multipliers: np.ndarray  # (4,) complex eigenvalues of the monodromy, the trivial one (closest to 1) first
    floquet: np.ndarray  # (3,) complex nontrivial multipliers (quotient by the flow direction), largest first
    half_multipliers: np.ndarray  # (3,) nontrivial eigenvalues of H = S d y(T/2)/d y0 (lambda, mu = lambda^2
    #                               on a symmetric orbit; meaningless otherwise)
    symmetry_defect: float  # max |y(T/2) - S y0 - 2 pi (0, 0, a, b)|, nearest integers a, b: 0 if symmetric
    monodromy: np.ndarray  # (4, 4)
    samples: np.ndarray  # (N_SAMPLES + 1, 4) the orbit at k T / N_SAMPLES
    result: int  # optimistix RESULTS code of the Newton solve (_results.SUCCESSFUL: it converged)
    ode_result: int  # diffrax RESULTS code of the final evaluation
    newton_steps: int
    jacobian: np.ndarray  # (6, 6) of the solved system at the solution (rows: R, section, fixing row)
    param: str = eqx.field(static=True)
    winding: tuple = eqx.field(static=True)  # (k1, k2) over the full period
    half_winding: tuple = eqx.field(static=True)  # (a, b): y(T/2) = S y0 + 2 pi (0, 0, a, b) if symmetric
    section: int = eqx.field(static=True)
    symmetric: bool = eqx.field(static=True)  # solved (and continued) as a swap-symmetric orbit
    tol: float = eqx.field(static=True)
    ode: tuple = eqx.field(static=True)  # (rtol, atol, solver, max_steps) of the shooting solves

    @property
    def p(self) -> float:
        return float(_get(self.params, self.param))

    @property
    def trivial(self) -> complex:
        return complex(self.multipliers[0])

    @property
    def max_floquet(self) -> float:
        return float(np.max(np.abs(self.floquet)))

    @property
    def stable(self) -> bool:
        return self.max_floquet < 1.0 - NEUTRAL

    @property
    def converged(self) -> bool:
        return (self.result == SUCCESSFUL and self.ode_result == SUCCESSFUL and bool(np.isfinite(self.residual))
                and self.residual < self.tol and self.T > 0)

    @property
    def amplitude(self) -> float:
        """max theta over the orbit, rad."""
        return float(np.max(self.samples[:, 0]))

    @property
    def X(self) -> np.ndarray:
        return np.concatenate([self.y0, [self.T, self.p]])

    def tests(self) -> np.ndarray:
        """The four test functions of the module docstring, in this order: a multiplier through +1 (fold or
        branch point; on the half map lambda = +1), the symmetry-breaking pitchfork (half map lambda = -1;
        NaN on the full system), period doubling, Neimark-Sacker."""
        if self.symmetric:
            lam = self.half_multipliers
            pairs = [lam[i] * lam[j] - 1.0 for i in range(3) for j in range(i + 1, 3)]
            return np.array([np.prod(lam - 1.0).real, np.prod(lam + 1.0).real, np.prod(lam**2 + 1.0).real,
                             np.prod(pairs).real])
        mu = self.floquet
        pairs = [mu[i] * mu[j] - 1.0 for i in range(3) for j in range(i + 1, 3)]
        return np.array([np.prod(mu - 1.0).real, np.nan, np.prod(mu + 1.0).real, np.prod(pairs).real])


def _cfg(param, section, winding, symmetric, rtol, atol, solver, max_steps):
    if section not in (2, 3):
        raise ValueError(f"section = {section!r}: the phase condition fixes phi1 (2) or phi2 (3)")
    return (param, int(section), tuple(int(k) for k in winding), bool(symmetric), float(rtol), float(atol), solver,
            int(max_steps))


def _orbit_from(c: _Corrected, params, cfg, tol) -> Orbit:
    with np.errstate(all="ignore"):  # a failed solve carries inf/NaN through: reported, not warned
        return _orbit_from_(c, params, cfg, tol)


def _orbit_from_(c: _Corrected, params, cfg, tol) -> Orbit:
    pname, section, winding, symmetric = cfg[:4]
    X = np.asarray(c.X)
    y0, ys = X[:4], np.asarray(c.ys)
    k = (winding[0] + winding[1],) * 2 if symmetric else winding
    R = np.asarray(c.ys)[-1] - y0 - np.array([0.0, 0.0, TWO_PI * k[0], TWO_PI * k[1]])
    d = ys[N_SAMPLES // 2] - _SWAP @ y0
    ab = tuple(int(v) for v in np.rint(d[2:] / TWO_PI)) if np.all(np.isfinite(d)) else (0, 0)
    d[2:] -= TWO_PI * np.array(ab)
    M = np.asarray(c.Phi_T)[:, :4]
    ev = _eig(M)
    i = int(np.argmin(np.abs(ev - 1.0))) if np.all(np.isfinite(ev)) else 0
    f0 = np.asarray(c.f0)
    H = _SWAP @ np.asarray(c.Phi_half)[:, :4]
    bad = not (np.all(np.isfinite(f0)) and f0[section] != 0.0)
    nan3 = np.full(3, np.nan + 0j)
    return Orbit(params=params.replace(**{pname: float(X[5])}), y0=y0, T=float(X[4]),
                 residual=float(np.max(np.abs(R))), multipliers=np.concatenate([ev[i:i + 1], np.delete(ev, i)]),
                 floquet=nan3 if bad else _quotient_eig(M, f0, section),
                 half_multipliers=nan3 if bad else _quotient_eig(H, f0, section),
                 symmetry_defect=float(np.max(np.abs(d))), monodromy=M, samples=ys, result=int(c.result),
                 ode_result=int(c.ode_result), newton_steps=int(c.steps), jacobian=np.asarray(c.J), param=pname,
                 winding=tuple(int(v) for v in k), half_winding=tuple(winding) if symmetric else ab, section=section,
                 symmetric=symmetric, tol=tol, ode=tuple(cfg[4:]))


def _run(X0, a, b, params, cfg, newton_tol, tol, newton_steps=NEWTON_STEPS) -> Orbit:
    c = _correct(jnp.asarray(X0, float), jnp.asarray(a, float), jnp.asarray(b, float), _traced(params), cfg,
                 float(newton_tol), int(newton_steps))
    return _orbit_from(c, params, cfg, tol)


def find_orbit(params: Params, y_guess: ArrayLike, T_guess: float, *, winding: tuple[int, int] = (1, 1),
               param: str = "sigma", section: int = 2, symmetric: bool | str = "auto",
               half_winding: tuple[int, int] | None = None, rtol: float = 1e-11, atol: float = 1e-11,
               solver: str = "dopri8", max_steps: int = 2**14, newton_tol: float = 1e-10, tol: float = 1e-8) -> Orbit:
    """Newton shooting for the periodic orbit through the section y[section] = y_guess[section].

    Solves the full-period system with winding (k1, k2); then, with ``symmetric`` "auto" (or True) and an
    orbit found swap-symmetric (symmetry_defect < SYMMETRIC), solves it again as a symmetric orbit on the
    half period, the form :func:`continue_orbit` then continues. ``symmetric=True`` with ``half_winding``
    (a, b) solves the half-period system y(T/2) = S y0 + 2 pi (0, 0, a, b) directly (needed where the
    full system is singular, e.g. at sigma = 0 where every phase difference gives an orbit).
    ``rtol``/``atol``: ODE tolerances (Dopri8, PID); ``newton_tol``: Newton's step and residual tolerance
    (at most NEWTON_STEPS iterations); ``tol``: the periodicity residual
    below which ``Orbit.converged`` holds. ``param`` names the parameter whose derivative is carried (the
    continuation parameter), held at its value here. Nothing raises on failure: check ``converged``.
    """
    p = float(_get(params, param))
    X0 = np.concatenate([np.asarray(y_guess, float), [float(T_guess), p]])
    a = np.zeros(6)
    a[5] = 1.0
    b = np.array([X0[section], p])
    if symmetric is True and half_winding is not None:
        cfg = _cfg(param, section, half_winding, True, rtol, atol, solver, max_steps)
        return _run(X0, a, b, params, cfg, newton_tol, tol)
    cfg = _cfg(param, section, winding, False, rtol, atol, solver, max_steps)
    orb = _run(X0, a, b, params, cfg, newton_tol, tol)
    if symmetric in ("auto", True) and orb.converged and orb.symmetry_defect < SYMMETRIC:
        cfg = _cfg(param, section, orb.half_winding, True, rtol, atol, solver, max_steps)
        sym = _run(orb.X, a, b, params, cfg, newton_tol, tol)
        if sym.converged:
            return sym
    return orb


def orbit_guess(params: Params, *, t_transient: float = 100.0, t_window: float = 40.0, n_periods: int = 4,
                y0: ArrayLike | None = None, section: int = 2, level: float = 0.0,
                dt: float = 2e-3) -> tuple[np.ndarray, float, tuple[int, int]]:
    """Initial guess for :func:`find_orbit` from a direct simulation (``mpajax.simulate``).

    Integrates to t_transient + t_window s and takes the states where y[section] crosses level + 2 pi m
    after ``t_transient`` (linear interpolation between samples). Returns (y_guess, T_guess, winding): the
    state at the last crossing (both phases shifted by a multiple of 2 pi so that y[section] is near
    ``level``), the mean time between the last ``n_periods`` + 1 crossings, and (k1, k2) over the last one.
    Raises ValueError when the simulation diverges or the phase crosses fewer than n_periods + 1 times.
    """
    from ._simulate import simulate

    sol = simulate(params, t_transient + t_window, dt=dt, y0=y0)
    if sol.diverged:
        raise ValueError(f"simulation diverged ({sol.cause}) at t = {float(sol.t_end):.2f} s")
    t, y = np.asarray(sol.t), np.asarray(sol.y)
    w = t >= t_transient
    t, y = t[w], y[w]
    u = (y[:, section] - level) / TWO_PI
    k = np.floor(u)
    idx = np.nonzero(k[1:] != k[:-1])[0]
    if idx.size < n_periods + 1:
        raise ValueError(f"y[{section}] crossed level + 2 pi m only {idx.size} times in "
                         f"[{t_transient}, {t_transient + t_window}] s: not a winding orbit")
    idx = idx[-(n_periods + 1):]
    m = np.maximum(k[idx], k[idx + 1])  # the integer crossed
    frac = (m - u[idx]) / (u[idx + 1] - u[idx])
    tc = t[idx] + frac * (t[idx + 1] - t[idx])
    yc = y[idx] + frac[:, None] * (y[idx + 1] - y[idx])
    wind = tuple(int(v) for v in np.rint((yc[-1, 2:] - yc[-2, 2:]) / TWO_PI))
    yg = yc[-1].copy()
    yg[2:] -= TWO_PI * np.floor((yg[section] - level) / TWO_PI + 0.5)
    return yg, float(np.mean(np.diff(tc))), wind


def sweep_metrics(orbit: Orbit) -> dict:
    """What the sweep's window metrics and mode rule (mpajax._modes) give for a trajectory on this orbit,
    from the samples over one period (a 10 s window holds many periods; the orbit is period-1, so
    peak_spread = 0). Keys phi_bar, phi_R, amplitude, swing, alternation, mode (a MODE_NAMES code)."""
    from ._metrics import ALTERNATION_FAST, ALTERNATION_SLOW
    from ._modes import classify_mode

    y = orbit.samples[:-1]
    d = y[:, 2] - y[:, 3]
    c, s = np.mean(np.cos(d)), np.mean(np.sin(d))
    # in NumPy (``host_params``): op-by-op JAX on the orbit's parameters dispatches every operation
    w = np.abs(np.asarray(vector_field(0.0, y, *host_params(orbit.params))))
    fast, slow = np.maximum(w[:, 2], w[:, 3]), np.minimum(w[:, 2], w[:, 3])
    omega = abs(float(orbit.params.controller.omega))
    m = {"phi_bar": float(np.mod(np.arctan2(s, c), TWO_PI)), "phi_R": float(np.hypot(c, s)),
         "amplitude": orbit.amplitude, "swing": 0.5 * float(np.ptp(y[:, 0])),
         "alternation": float(np.mean((slow < ALTERNATION_SLOW * fast) & (fast > ALTERNATION_FAST * omega))),
         "peak_spread": 0.0}
    m["mode"] = int(classify_mode({**m, "divergence": 0, "result": 0, "stopped": False}))
    return m


@dataclasses.dataclass
class Branch:
    """A continued branch of periodic orbits: numpy arrays along the branch (index = accepted point)."""

    param: str
    symmetric: bool
    p: np.ndarray  # (n,) parameter value
    T: np.ndarray  # (n,) period, s
    y0: np.ndarray  # (n, 4)
    amplitude: np.ndarray  # (n,) max theta over the orbit, rad
    theta_min: np.ndarray  # (n,) min theta, rad
    residual: np.ndarray  # (n,) full-period periodicity residual
    multipliers: np.ndarray  # (n, 4) complex, trivial first
    floquet: np.ndarray  # (n, 3) complex, largest first
    half_multipliers: np.ndarray  # (n, 3) complex (symmetric branch)
    stable: np.ndarray  # (n,) bool
    symmetry_defect: np.ndarray  # (n,)
    s: np.ndarray  # (n,) arclength (scaled variables)
    tangent_p: np.ndarray  # (n,) d p / d s (scaled)
    newton_steps: np.ndarray  # (n,)
    points: list  # detected points: dicts (type, p, T, s, index, bracket_p, tol_p, floquet, ...)
    failures: list  # dicts (index, ds, reason): rejected steps, failed location evaluations
    stop_reason: str
    orbits: list = dataclasses.field(default_factory=list, repr=False)  # Orbit per point (keep_orbits)

    def arrays(self, prefix: str = "") -> dict:
        """Plain arrays for np.savez (points flattened into columns), keys prefixed."""
        pt = self.points
        out = {"p": self.p, "T": self.T, "y0": self.y0, "amplitude": self.amplitude, "theta_min": self.theta_min,
               "residual": self.residual, "multipliers": self.multipliers, "floquet": self.floquet,
               "half_multipliers": self.half_multipliers, "stable": self.stable,
               "symmetry_defect": self.symmetry_defect, "s": self.s, "tangent_p": self.tangent_p,
               "newton_steps": self.newton_steps, "symmetric": np.array(self.symmetric),
               "point_type": np.array([q["type"] for q in pt], dtype=str),
               "point_p": np.array([q["p"] for q in pt], dtype=float),
               "point_tol_p": np.array([q["tol_p"] for q in pt], dtype=float),
               "point_T": np.array([q["T"] for q in pt], dtype=float),
               "point_amplitude": np.array([q["amplitude"] for q in pt], dtype=float),
               "point_s": np.array([q["s"] for q in pt], dtype=float),
               "point_index": np.array([q["index"] for q in pt], dtype=int),
               "point_floquet": np.array([q["floquet"] for q in pt], dtype=complex).reshape(len(pt), 3),
               "stop_reason": np.array(self.stop_reason),
               "failure_reason": np.array([f["reason"] for f in self.failures], dtype=str)}
        return {prefix + k: v for k, v in out.items()}


def _null_vector(J5, D, prev=None, direction=1.0):
    """Unit null vector, in scaled variables u = X / D, of the 5 x 6 Jacobian J5 (d/dX); oriented along
    ``prev`` or, without one, with sign(dp) = direction."""
    t = np.linalg.svd(J5 * D[None, :])[2][-1]
    if prev is not None:
        return t if t @ prev >= 0 else -t
    return t if t[5] * direction >= 0 else -t


def continue_orbit(orbit: Orbit, *, ds: float = 0.02, n_steps: int = 200, bounds: tuple[float, float] = (-0.2, 0.2),
                   direction: float = 1.0, ds_min: float = 1e-5, ds_max: float = 0.5, p_scale: float = 0.01,
                   T_max: float = 60.0, max_newton: int = 8, locate_tol: float = 1e-8, locate_iters: int = 40,
                   keep_orbits: bool = False, progress: Callable[[str], None] | None = None) -> Branch:
    """Pseudo-arclength continuation of ``orbit`` in its parameter (``orbit.param``) within ``bounds``.

    Arclength is measured in scaled variables u = (y0, T, p / p_scale). A step whose corrector fails (Newton
    not converged within ``max_newton`` iterations, residual above ``orbit.tol``, the tangent turning by
    more than 60 degrees, or a symmetric branch's orbit losing its symmetry) is retried with ds halved; below
    ``ds_min`` the loop stops. After an easy step (<= 4 Newton iterations) ds grows by 1.5 up to ``ds_max``.
    Stops also when p leaves ``bounds`` or T exceeds ``T_max`` (a period running away: a homoclinic or
    saddle-node-on-invariant-circle end of the branch, not a local bifurcation). Each sign change of a test
    function between accepted points is located to ``locate_tol`` in arclength and classified
    (POINT_TYPES). ``progress``: callable(str), one line per step and per detected point.
    """
    cfg = _cfg(orbit.param, orbit.section, orbit.half_winding if orbit.symmetric else orbit.winding,
               orbit.symmetric, *orbit.ode)
    params, c_sec, tol = orbit.params, float(orbit.y0[orbit.section]), orbit.tol
    D = np.array([1.0, 1.0, 1.0, 1.0, 1.0, p_scale])
    say = progress or (lambda s: None)

    # The corrector runs with the iteration cap of find_orbit and _locate (a static argument: one compiled
    # program for all three); a step is accepted only below max_newton iterations, as with that cap.
    cap = max(int(max_newton), NEWTON_STEPS)

    def solve(X_pred, t, newton_steps=cap):
        a = t / D  # t . (X - X_pred) / D = 0: the hyperplane through the predictor, normal to the tangent
        return _run(X_pred, a, np.array([c_sec, a @ X_pred]), params, cfg, 1e-10, tol, newton_steps)

    pts, fails = [], []
    cur = orbit
    t = _null_vector(cur.jacobian[:5], D, direction=direction)
    rec = [(cur, t, 0.0)]
    stop = "n_steps reached"
    for step in range(n_steps):
        while True:
            new = solve(cur.X + ds * D * t, t)
            reason, t_new = None, None
            if not (new.converged and new.newton_steps < max_newton):  # the cap reached: not converged
                reason = (f"corrector: result {new.result}, ode {new.ode_result}, residual {new.residual:.1e}, "
                          f"{new.newton_steps} Newton steps")
            elif orbit.symmetric and new.symmetry_defect > SYMMETRIC:
                reason = f"symmetry lost (defect {new.symmetry_defect:.1e})"
            else:
                t_new = _null_vector(new.jacobian[:5], D, prev=t)
                if t_new @ t < 0.5:
                    reason = f"tangent turned by {math.degrees(math.acos(max(-1.0, min(1.0, t_new @ t)))):.0f} deg"
            if reason is None:
                break
            fails.append({"index": len(rec) - 1, "ds": ds, "reason": reason})
            ds *= 0.5
            if ds < ds_min:
                break
        if ds < ds_min:
            stop = f"step size below ds_min at {orbit.param} = {cur.p:.6g} ({fails[-1]['reason']})"
            break
        s_prev = rec[-1][2]
        for typ, q in _crossings(cur, new, t[5], t_new[5]):
            loc = _locate(cur, new, t, ds, solve, q, typ, locate_tol, locate_iters, D)
            if "failed" in loc:
                fails.append({"index": len(rec) - 1, "ds": ds, "reason": loc["failed"]})
            loc.update(index=len(rec) - 1, s=s_prev + loc["ds"])
            pts.append(loc)
            say(f"  detected {loc['type']} at {orbit.param} = {loc['p']:.8g} (+- {loc['tol_p']:.1e}), "
                f"T = {loc['T']:.6g} s")
        rec.append((new, t_new, s_prev + ds))
        cur, t = new, t_new
        say(f"step {step + 1}: {orbit.param} = {cur.p:.6f}, T = {cur.T:.5f} s, amp = {cur.amplitude:.4f} rad, "
            f"max|mu| = {cur.max_floquet:.5f}, residual {cur.residual:.1e}, ds = {ds:.3g}, {cur.newton_steps} it")
        if not (bounds[0] <= cur.p <= bounds[1]):
            stop = f"{orbit.param} left bounds {tuple(bounds)}"
            break
        if cur.T > T_max:
            stop = f"period above T_max = {T_max} s"
            break
        if cur.newton_steps <= 4:
            ds = min(ds * 1.5, ds_max)
    orbits = [r[0] for r in rec]

    def col(f, dtype=float):
        return np.array([f(o) for o in orbits], dtype=dtype)

    return Branch(
        param=orbit.param, symmetric=orbit.symmetric, p=col(lambda o: o.p), T=col(lambda o: o.T),
        y0=col(lambda o: o.y0), amplitude=col(lambda o: o.amplitude),
        theta_min=col(lambda o: np.min(o.samples[:, 0])), residual=col(lambda o: o.residual),
        multipliers=col(lambda o: o.multipliers, complex), floquet=col(lambda o: o.floquet, complex),
        half_multipliers=col(lambda o: o.half_multipliers, complex), stable=col(lambda o: o.stable, bool),
        symmetry_defect=col(lambda o: o.symmetry_defect), s=np.array([r[2] for r in rec]),
        tangent_p=np.array([r[1][5] for r in rec]), newton_steps=col(lambda o: o.newton_steps, int),
        points=pts, failures=fails, stop_reason=stop, orbits=orbits if keep_orbits else [])


def _crossings(a: Orbit, b: Orbit, tpa, tpb):
    """(POINT_TYPES index, test index) for each test function that changes sign from a to b."""
    ga, gb = a.tests(), b.tests()
    out = []
    for q in range(4):
        if not (ga[q] * gb[q] < 0):
            continue
        if q == 0:
            typ = 0 if (tpa * tpb < 0 or a.symmetric) else 1  # on the symmetric branch: lambda = +1, a fold
        elif q == 3:
            lam = a.half_multipliers if a.symmetric else a.floquet
            lbm = b.half_multipliers if b.symmetric else b.floquet
            # a complex pair through the circle, not two reals with mu_i mu_j = 1 (a neutral saddle)
            if not (np.any(np.abs(lam.imag) > 1e-9) and np.any(np.abs(lbm.imag) > 1e-9)):
                continue
            typ = 4
        else:
            typ = {1: 2, 2: 3}[q]
        out.append((typ, q))
    return out


def _locate(start: Orbit, end: Orbit, t, ds, solve, q, typ, tol, iters, D):
    """Illinois (modified regula falsi) on s in (0, ds) along the tangent t from ``start`` (``end`` = the
    accepted point at ds) for a root of test function q, to ``tol`` in scaled arclength. Each evaluation
    corrects on the hyperplane t . (X - X_start) = s from the linear interpolation of the bracket ends."""
    def g_at(s, oa, sa, ob, sb):
        X_pred = oa.X + (s - sa) / (sb - sa) * (ob.X - oa.X)
        X_pred = X_pred + (s - (t / D) @ (X_pred - start.X)) * D * t  # onto the hyperplane (round-off)
        # Near a singular point Newton's step test may fail with the residual at round-off: the residual decides.
        o = solve(X_pred, t, NEWTON_STEPS)
        good = (o.ode_result == SUCCESSFUL and np.isfinite(o.residual) and o.residual < o.tol and o.T > 0
                and (not start.symmetric or o.symmetry_defect < SYMMETRIC))
        return o, (o.tests()[q] if good else np.nan)

    a, fa, oa = 0.0, start.tests()[q], start
    b, fb, ob = ds, end.tests()[q], end
    fa_w = fa  # the Illinois-weighted copy of fa
    failed = None
    n = 0
    while abs(b - a) > tol and n < iters:
        n += 1
        c = b - fb * (b - a) / (fb - fa_w)
        if not (min(a, b) < c < max(a, b)):
            c = 0.5 * (a + b)
        oc, fc = g_at(c, oa, a, ob, b)
        if not np.isfinite(fc):
            failed = f"corrector failed while locating at s = {c:.4g}"
            break
        if fc * fb < 0:
            a, fa, oa, fa_w = b, fb, ob, fb
        else:
            fa_w *= 0.5
        b, fb, ob = c, fc, oc
    # The point: secant between the bracket ends (their test values are exact, not Illinois-weighted).
    w = fa / (fa - fb) if fa != fb else 0.5
    out = {"type": POINT_TYPES[typ], "p": float(oa.p + w * (ob.p - oa.p)), "T": float(oa.T + w * (ob.T - oa.T)),
           "ds": float(a + w * (b - a)), "bracket_p": (min(oa.p, ob.p), max(oa.p, ob.p)), "tol_p": abs(ob.p - oa.p),
           "floquet": ob.floquet, "half_multipliers": ob.half_multipliers, "amplitude": ob.amplitude,
           "symmetry_defect": ob.symmetry_defect, "iterations": n, "orbit": ob}
    if failed:
        out["failed"] = failed
    return out


def return_factor(orb: Orbit, eps: float = 1e-3, n_returns: int = 40, n_samples: int = 40001) -> tuple[float, int]:
    """Per-return growth factor of a small kick, from a direct simulation (no linearisation): the check of a
    Floquet prediction.

    The phase difference of ``orb.y0`` is changed by 2 ``eps``; ``mpajax.simulate`` (Tsit5, 1e-10) runs
    ``n_returns`` periods on a fixed grid of ``n_samples`` (one compiled solve for every call); the distance to
    y0 at each return to the section phi1 = phi1(0) mod 2 pi is fitted log-linearly after the first 5 returns.
    Returns (factor, number of returns); compare the factor with the orbit's largest |mu|.
    """
    from ._simulate import simulate

    y0 = np.asarray(orb.y0) + eps * np.array([0.0, 0.0, 1.0, -1.0])
    t_final = n_returns * float(orb.T) * 1.02
    sol = simulate(orb.params, t_final, ts=np.linspace(0.0, t_final, n_samples), y0=y0, rtol=1e-10, atol=1e-11)
    y = np.asarray(sol.y)
    u = (y[:, 2] - float(orb.y0[2])) / (2 * np.pi)
    k = np.floor(u)
    idx = np.nonzero(k[1:] != k[:-1])[0]
    frac = (np.maximum(k[idx], k[idx + 1]) - u[idx]) / (u[idx + 1] - u[idx])
    d = y[idx] + frac[:, None] * (y[idx + 1] - y[idx]) - np.asarray(orb.y0)
    d[:, 2:] = np.angle(np.exp(1j * d[:, 2:]))
    dist = np.linalg.norm(d, axis=1)
    return float(np.exp(np.polyfit(np.arange(5, len(dist)), np.log(dist[5:]), 1)[0])), len(dist)
