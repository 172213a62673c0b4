"""The open-loop plant replayed against a log: Eqs. 1-5 driven by the set-points through a first-order
regulator lag (P_i' = (u_i - P_i) / tau), from a measured state (theta, theta', P1, P2).

:func:`replay_plant` holds the set-points per sample and lets Tsit5 step to every sample time;
:func:`_replay_exact` (the dynamic fit's, and its scores') solves the lag exactly per interval, a delay of a
fraction of a sample included, and integrates only the mechanics.
"""

from __future__ import annotations

import math

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._dynamics import plant_vector_field
from .._params import Params
from .._tension import linear_coefficients

__all__ = ["replay_plant"]


def _explicit_S(p: Params) -> Params:
    """``p`` for the solves: a linear-model set gets S1..S4 written out as ``S_fit`` (the same tension), and
    every leaf becomes an array, so every linear set has one PyTree structure and the solves compile once
    for before, after and every log of the same length."""
    if p.mpa.tension_model == "linear" and p.mpa.S_fit is None:
        p = p.replace(S_fit=[float(s) for s in linear_coefficients(p.mpa)])
    # Python floats are static to equinox's jit (a compile per value): make every leaf an array.
    return jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype=float), p)

def _plant_rhs(t, y, args):
    """Eqs. 1-5 with the regulator lag P_i' = (u_i - P_i) / tau; u_i held over each sample interval
    [t_k, t_k+1), k at most kmax (the last interval the solve needs)."""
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
    ``jumps`` to the next (``_jump_times``: each sample time, then either side of the interval's switch,
    where the pressures have kinks). P(t) is continuous, so a stage at a step's end sees the right pressure (with
    a set-point held per sample and looked up by time, it would see the next one)."""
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
    return jnp.concatenate([y0[None, :2], sol.ys[2::3]]), P  # every third step ends on a sample

def _jump_times(tseg, c0):
    """The solver's step ends: each sample time, then the floats just before and just after c0 of the
    way into its interval (the drive's switch; mid-interval where c0 is about 0). Three steps per
    interval, the middle one two ulps long: no stage is evaluated at the switch itself, where the
    pressure is continuous but its derivative with respect to the switch time (the delay) is one-sided,
    so a stage there would give the delay's tangent a branch chosen by the last bit of t - t_k (seen as
    a 5 % change of the standard errors between fits 1e-8 apart)."""
    tseg = np.asarray(tseg, float)
    c0 = c0 - math.floor(c0)
    c0 = 0.5 if min(c0, 1.0 - c0) < 1e-3 else c0
    sw = tseg[:-1] + c0 * np.diff(tseg)
    out = np.empty(3 * tseg.size - 2)
    out[0::3], out[1::3], out[2::3] = tseg, np.nextafter(sw, -np.inf), np.nextafter(sw, np.inf)
    return out


_replay_exact_jit = eqx.filter_jit(_replay_exact)
