"""Largest Lyapunov exponent (LLE) of the steady state of one (omega, sigma) cell: tangent dynamics.

The closed loop is Eqs. 1-8 of the paper, ``vector_field(t, y, params)`` on y = (theta, theta_dot,
phi1, phi2): the pendulum (Eqs. 1-4), the MPA tension (Eq. 5 as Eq. 14 or Eq. 18) and the phase
oscillators (Eqs. 6-7). Along a trajectory y(t) a tangent vector obeys the variational equation

    v' = dF/dy (y(t)) v,

evaluated as one ``jax.jvp`` of the vector field, and (y, v) are integrated *together* by diffrax so the
step controller sees the tangent (see ``_stability._variational_field``: differentiating through an
adaptive solve of the bare flow is wrong near the invariant phi = 0 manifold, where the state is smooth
but the transverse tangent is not). Every ``renorm`` seconds v is rescaled to unit norm and the log of
its norm is added to L(t) = log |v(t)| (Benettin et al. 1980); L is also sampled ``n_sub`` times per
interval, and the LLE is the least-squares slope of L over [t_transient, t_total]. The intervals are a
``lax.scan`` of fixed length, one adaptive diffrax solve each, so there is no data-dependent Python
control flow and the function jits and vmaps over Params leaves. A failure (divergence event, solver
failure, non-finite tangent) is returned as data: NaN exponent and the code, never an exception.

Tangent norm. The state mixes rad and rad/s, so v is measured as

    |v|^2 = v_theta^2 + (tau v_theta_dot)^2 + v_phi1^2 + v_phi2^2,   tau = sqrt(I / (m g l0 / 2)),

tau being the gravity time scale of the rod (1 / its small-swing angular frequency without the MPAs;
0.19 s for Table 1): a rate error of 1/tau rad/s weighs as much as an angle error of 1 rad. Any fixed
norm gives the same exponent in the limit; the weight only changes the bounded wobble of L, which the
slope averages out (docs/lyapunov.md: the exponent for other weights).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._domain import diverging as _diverging
from ._dynamics import initial_state, vector_field
from ._limits import padded_cells
from ._params import Params
from ._results import NO_DIVERGENCE, NON_FINITE, SUCCESSFUL, divergence_code, result_code
from ._settings import Settings
from ._simulate import _classify, make_solver
from ._variational import variational_rhs

if TYPE_CHECKING:
    from typing import Any

    from jax.typing import ArrayLike

__all__ = ["Lyapunov", "lyapunov", "lyapunov_grid", "tangent_scale", "T_TRANSIENT", "T_TOTAL", "RENORM", "N_SUB"]

# Defaults (docs/lyapunov.md). The paper (and the sweep) read the steady state at 70-80 s, and its Fig. 5
# run at omega 0.2 pi, sigma -0.075 only becomes periodic by 67-70 s, so the transient is the paper's
# 70 s; the average runs 40 s past it (70-110 s, containing the sweep's window) because on a regular state
# log|v| = lambda t + (a bounded wobble): the end-point estimate errs by O(1/T), the slope by O(1/T^2).
T_TRANSIENT = 70.0  # s
T_TOTAL = 110.0  # s
RENORM = 0.5  # s: growth over one interval stays well inside float64 for rates up to ~ 1000 1/s
N_SUB = 10  # log|v| samples per interval (every 0.05 s): resolves the rod's ~0.5 s swing period
MAX_STEPS_PER_INTERVAL = 2**14  # steps of one renormalisation interval's solve
# Initial tangent, in the scaled coordinates (theta, tau theta_dot, phi1, phi2): all components non-zero,
# with a transverse phase part (phi1 - phi2) and an along-manifold part (phi1 + phi2).
_V0 = np.array([0.3, 0.5, 0.7, -0.4])
_INT = np.int32


class Lyapunov(eqx.Module):
    """LLE of one cell (leaves gain leading axes under vmap / the grid)."""

    lle: jax.Array  # 1/s: least-squares slope of log|v| over [t_transient, t_total]; NaN on failure
    lle_mean: jax.Array  # 1/s: (log|v(t_total)| - log|v(t_transient)|) / (t_total - t_transient) (Benettin)
    spread: jax.Array  # 1/s: |slope over the first half of the window - slope over the second half|
    history: jax.Array  # (n_intervals,) running lle_mean over [t_transient, t_k], 1/s; NaN before t_transient
    result: jax.Array  # stored RESULTS code (_results.SOLVER_RESULTS) of the first failing interval, else SUCCESSFUL
    divergence: jax.Array  # stored cause code (_results.DIVERGENCE_CAUSES; NO_DIVERGENCE)
    t_end: jax.Array  # s: time reached (t_total unless it failed)
    y_end: jax.Array  # (4,) state at t_end
    num_steps: jax.Array  # accepted + rejected steps over all intervals

    @property
    def ok(self) -> jax.Array:
        return (self.result == SUCCESSFUL) & (self.divergence == NO_DIVERGENCE) & jnp.isfinite(self.lle)


def tangent_scale(params: Params):
    """tau = sqrt(2 I / (m g l0)), s: weight of theta_dot in the tangent norm (module docstring)."""
    p = params.pendulum
    return jnp.sqrt(2.0 * p.I / (p.m * p.g * p.l0))


def _tangent_field(t, state, params):
    """(y, v)' = (F(y), dF/dy v): Eqs. 1-8 and their linearisation, one forward-mode jvp."""
    return variational_rhs(vector_field, t, *state, params)


def _event(t, state, args, **kw):
    return _diverging(t, state[0], args)


def _intervals(t_transient: float, t_total: float, renorm: float) -> tuple[int, int]:
    for name, x in (("t_transient", t_transient), ("t_total", t_total), ("renorm", renorm)):
        if not (isinstance(x, int | float) and math.isfinite(x) and x >= 0):
            raise ValueError(f"{name} = {x!r} must be a finite number of seconds >= 0 (a Python number: it "
                             "fixes the loop length)")
    if renorm <= 0:
        raise ValueError(f"renorm = {renorm!r} must be > 0 s")
    n_tr, n_all = t_transient / renorm, t_total / renorm
    if abs(n_tr - round(n_tr)) > 1e-9 or abs(n_all - round(n_all)) > 1e-9:
        raise ValueError(f"t_transient = {t_transient:g} and t_total = {t_total:g} s must be multiples of "
                         f"renorm = {renorm:g} s")
    n_tr, n_all = round(n_tr), round(n_all)
    if n_all - n_tr < 2:
        raise ValueError(f"t_total = {t_total:g} s must exceed t_transient = {t_transient:g} s by at least "
                         f"2 renorm intervals ({2 * renorm:g} s)")
    return n_tr, n_all


def lyapunov(params: Params, *, settings: Settings | None = None, t_transient: float = T_TRANSIENT,
             t_total: float = T_TOTAL, renorm: float = RENORM, n_sub: int = N_SUB, y0: ArrayLike | None = None,
             max_steps: int = MAX_STEPS_PER_INTERVAL, **options: Any) -> Lyapunov:
    """LLE of Eqs. 1-8 (``vector_field``) along the trajectory from ``y0``, 1/s (pure; jit/vmap-able).

    ``y0`` defaults to the paper's initial state for ``params.phi0`` (``initial_state``: theta = theta_dot
    = 0, phi1 = phi0, phi2 = 0). The state and one tangent are integrated from t = 0 to ``t_total`` in
    ``t_total / renorm`` adaptive solves (PID; ``settings``, a :class:`~mpajax.Settings` with keyword
    ``options`` replacing its values, gives solver, rtol, atol and the first step dt0 on state and tangent
    alike, as in ``simulate``; ``max_steps`` bounds each interval's solve), the tangent renormalised after
    each. L(t) = log |v(t)| (with the renormalisations added back) is sampled ``n_sub`` times per
    interval; ``lle`` is the least-squares slope of L over [t_transient, t_total]. On a regular state
    L = lambda t + (a bounded, periodic wobble), and the slope's error then falls as 1/T^2 against
    1/T for the end-point difference ``lle_mean`` (Benettin's average); sampling much faster than the
    wobble keeps it from aliasing into a slow drift (docs/lyapunov.md, "Method": sampling at the
    renormalisations alone biases both estimates).

    ``t_transient``, ``t_total``, ``renorm`` and ``n_sub`` are Python numbers (they fix the loop
    lengths); the times are multiples of ``renorm``. A state that leaves the model's domain (over the
    top, an MPA stretched to its braid length, non-finite: the ``simulate`` event) or a failed solve
    stops the accumulation: the exponents are NaN and ``result`` / ``divergence`` say why.
    """
    s = Settings.build(settings, **options)
    n_tr, n_all = _intervals(t_transient, t_total, renorm)
    if not (isinstance(n_sub, int) and n_sub >= 1):
        raise ValueError(f"n_sub = {n_sub!r} must be an int >= 1")
    solver = make_solver(s.solver)
    y_init = initial_state(params, jnp) if y0 is None else jnp.asarray(y0, dtype=float)
    tau = tangent_scale(params)
    one = jnp.ones_like(tau)
    w = jnp.stack([one, tau, one, one])  # scaled tangent = w * v

    def norm(v):
        return jnp.sqrt(jnp.sum((jnp.broadcast_to(w, v.shape) * v) ** 2, axis=-1))  # v: (4,) or (n, 4)

    v_init = jnp.asarray(_V0) / w
    v_init = v_init / norm(v_init)
    term = dfx.ODETerm(_tangent_field)
    ctrl = dfx.PIDController(rtol=s.rtol, atol=s.atol)
    event = dfx.Event(_event)
    frac = jnp.arange(1, n_sub + 1, dtype=float) / n_sub

    def interval(carry, k):
        y, v, dt, ok, res, div, t_end, steps = carry
        # After a failure the solve restarts from y0 (benign) and its output is discarded; under vmap a
        # branch would run anyway, so this is a select, not a cond.
        y_in, v_in = jnp.where(ok, y, y_init), jnp.where(ok, v, v_init)
        t0 = k * renorm
        t1 = t0 + renorm
        ts = jnp.minimum(t0 + renorm * frac, t1)
        sol = dfx.diffeqsolve(term, solver, t0=t0, t1=t1, dt0=dt, y0=(y_in, v_in), args=params,
                              saveat=dfx.SaveAt(ts=ts, t1=True), stepsize_controller=ctrl, event=event,
                              max_steps=max_steps, throw=False)
        # diffrax compacts the output after an event: the final state sits after the last time reached.
        last = jnp.sum(jnp.isfinite(sol.ts)) - 1
        y1, v1 = sol.ys[0][last], sol.ys[1][last]
        logs = jnp.log(norm(sol.ys[1][:n_sub]))  # log |v| at the sub-samples; v(t0) has norm 1
        n = norm(v1)
        code = result_code(sol.result)
        good = ok & (code == SUCCESSFUL) & jnp.all(jnp.isfinite(logs)) & jnp.all(jnp.isfinite(y1)) & (n > 0)
        first_fail = ok & ~good
        res = jnp.where(first_fail, code, res).astype(_INT)
        # A successful solve with a finite state but a non-finite tangent counts as non-finite.
        div = jnp.where(first_fail, jnp.where((code == SUCCESSFUL) & jnp.all(jnp.isfinite(y1)), NON_FINITE,
                                              divergence_code(_classify(y1, sol.result, params))), div).astype(_INT)
        t_end = jnp.where(good, t1, jnp.where(first_fail, sol.ts[last], t_end))
        steps = steps + jnp.where(ok, sol.stats["num_steps"], 0).astype(_INT)
        # Next interval's first step: this interval's mean step (the controller corrects it).
        dt_next = jnp.where(good, renorm / jnp.maximum(sol.stats["num_accepted_steps"], 1).astype(float), dt)
        y_out = jnp.where(good | (first_fail & jnp.all(jnp.isfinite(y1))), y1, y)
        v_out = jnp.where(good, v1 / n, v)
        return (y_out, v_out, dt_next, good, res, div, t_end, steps), jnp.where(good, logs, jnp.nan)

    carry0 = (y_init, v_init, jnp.asarray(min(s.dt0, renorm), dtype=float), jnp.asarray(True),
              jnp.asarray(SUCCESSFUL, dtype=_INT), jnp.asarray(NO_DIVERGENCE, dtype=_INT), jnp.zeros((), dtype=float),
              jnp.zeros((), dtype=_INT))
    (y_end, _, _, ok, res, div, t_end, steps), logs = jax.lax.scan(
        interval, carry0, jnp.arange(n_all, dtype=float))

    # L at every sub-sample of the window, relative to L(t_transient) = 0.
    logs = logs[n_tr:]  # (n_avg, n_sub)
    n_avg = n_all - n_tr
    before = jnp.concatenate([jnp.zeros((1,)), jnp.cumsum(logs[:, -1])[:-1]])  # growth of earlier intervals
    L = jnp.concatenate([jnp.zeros((1,)), (before[:, None] + logs).ravel()])
    t = renorm * jnp.concatenate([jnp.zeros((1,)), (jnp.arange(n_avg, dtype=float)[:, None] + frac[None, :]).ravel()])
    h = (n_avg // 2) * n_sub  # index of the window's mid point (an interval end)
    lle = _slope(t, L)
    spread = jnp.abs(_slope(t[:h + 1], L[:h + 1]) - _slope(t[h:], L[h:]))
    ends = L[n_sub::n_sub]  # L at the interval ends
    history = jnp.concatenate([jnp.full((n_tr,), jnp.nan), ends / (renorm * jnp.arange(1, n_avg + 1, dtype=float))])
    bad = ~ok
    return Lyapunov(lle=jnp.where(bad, jnp.nan, lle), lle_mean=jnp.where(bad, jnp.nan, ends[-1] / t[-1]),
                    spread=jnp.where(bad, jnp.nan, spread), history=history, result=res, divergence=div,
                    t_end=t_end, y_end=y_end, num_steps=steps)


def _slope(t, L):
    """Least-squares slope of L(t), intercept free."""
    tc = t - jnp.mean(t)
    return jnp.sum(tc * (L - jnp.mean(L))) / jnp.sum(tc * tc)


@eqx.filter_jit
def _grid(params: Params, omega, sigma, phi0, batch_size, kw):
    def cell(os):
        return lyapunov(params.replace(omega=os[0], sigma=os[1], phi0=phi0), **kw)

    return jax.lax.map(cell, jnp.stack([omega, sigma], axis=-1), batch_size=batch_size)


def lyapunov_grid(omega: ArrayLike, sigma: ArrayLike, phi0: float, params: Params | None = None, *, batch_size: int = 1,
                  **kw: Any) -> Lyapunov:
    """:func:`lyapunov` over the grid omega x sigma at one initial phase difference ``phi0``.

    Leaves shaped (len(omega), len(sigma), ...). One compiled call: ``lax.map`` over the cells,
    ``batch_size`` of them vmapped together (1 on the CPU: a vmapped adaptive solve steps every lane
    until the slowest is done). Keywords go to :func:`lyapunov` (static: t_transient, t_total, renorm,
    rtol, atol, solver, max_steps).
    The cells are padded (``_limits.padded_cells``) so that grids of nearby sizes share one compiled map.
    """
    params = Params() if params is None else params
    if "y0" in kw:
        raise ValueError("lyapunov_grid starts every cell from the model's initial state for phi0; no y0")
    _intervals(kw.get("t_transient", T_TRANSIENT), kw.get("t_total", T_TOTAL), kw.get("renorm", RENORM))
    O, S = np.meshgrid(np.asarray(omega, float), np.asarray(sigma, float), indexing="ij")
    (o, s), n = padded_cells(O.ravel(), S.ravel())
    out = _grid(params, jnp.asarray(o), jnp.asarray(s), jnp.asarray(float(phi0)), batch_size, kw)
    return jax.tree_util.tree_map(lambda a: a[:n].reshape(O.shape + a.shape[1:]), out)
