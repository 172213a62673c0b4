"""The open-loop plant replayed against a log: Eqs. 1-5 driven by the set-points through a first-order
regulator lag (P_i' = (u_i - P_i) / tau), from a measured state (theta, theta', P1, P2).

One replay model serves the dynamic fit, its errors (``replay_error``, ``prediction_error``) and the
sim-to-real scores (``scoring``): the set-points per sample, delayed by d samples (fractional, either sign:
the drive switches inside the interval; d = 0 holds each sample's set-point over its interval), the lag
solved exactly per interval, switch included, and only the mechanics (theta, theta') integrated, by Tsit5
(``_replay_exact``). :func:`replay_plant` is its public form.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._dynamics import plant_vector_field
from .._params import Params
from .._tension import linear_coefficients

if TYPE_CHECKING:
    from jax.typing import ArrayLike

__all__ = ["replay_plant"]


def _explicit_S(p: Params) -> Params:
    """``p`` for the solves: a linear-model set gets S1..S4 written out as ``S_fit`` (the same tension), and
    every leaf becomes an array, so every linear set has one PyTree structure and the solves compile once
    for before, after and every log of the same length."""
    if p.mpa.tension_model == "linear" and p.mpa.S_fit is None:
        p = p.replace(S_fit=[float(s) for s in linear_coefficients(p.mpa)])
    # Python floats are static to equinox's jit (a compile per value): make every leaf an array.
    return jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype=float), p)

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


def replay_plant(params: Params, tau: float, y0: ArrayLike, t: ArrayLike, u1: ArrayLike, u2: ArrayLike, *,
                 delay: float = 0.0, start: int = 0):
    """The open-loop plant from y0 = (theta, theta', P1, P2) at t[0]: (theta, theta', P1, P2) at the
    sample times ``t``, shape (len(t), 4).

    ``u1``, ``u2``: the set-points (Pa) per sample of the log whose sample ``start`` is t[0] (default 0:
    one per sample of ``t``); indices past either end of them hold the end value. With ``delay`` 0 the
    interval [t_k, t_k+1) is driven by u[k]; ``delay`` (s, either sign, a number: the step grid follows it)
    shifts the drive by delay / dt samples, dt the median interval of ``t``, switching inside an interval
    where that is fractional. The lag ``tau`` (s) is solved exactly per interval and only the mechanics
    go to Tsit5, stepping to every sample time and either side of each switch (the dynamic fit's model,
    ``_replay_exact``). Forward-mode derivatives (``jax.jacfwd``) with respect to ``params``, ``tau`` and
    ``y0``; one compile per length of ``t`` and parameter structure (a linear set gets S1..S4 written out,
    ``_explicit_S``, so every linear set shares one).
    """
    t = np.asarray(t, float)
    if t.ndim != 1 or t.size < 2 or not np.all(np.diff(t) > 0):
        raise ValueError(f"t: must be at least 2 increasing sample times, got shape {t.shape}")
    d = float(delay) / float(np.median(np.diff(t)))
    ys, P = _replay_exact_jit(_explicit_S(params), jnp.asarray(tau, dtype=float), jnp.asarray(d),
                              jnp.asarray(y0, dtype=float), jnp.asarray(t), jnp.arange(start, start + t.size - 1),
                              jnp.asarray(u1, dtype=float), jnp.asarray(u2, dtype=float),
                              jnp.asarray(_jump_times(t, d)))
    return jnp.concatenate([ys, P], axis=1)
