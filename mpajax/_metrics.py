"""Steady-state metrics of a trajectory window (paper Sec. 3.2; definitions in docs/model.md).

Pure jax.numpy on a sampled window, so the sweep computes exactly what ``simulate`` + these
functions give for the same samples.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np

from ._settings import DEFAULT_WINDOW

if TYPE_CHECKING:
    from jax.typing import ArrayLike

    from ._params import Params

__all__ = ["window_metrics", "circular_mean", "plain_mean", "oscillator_metrics", "alternation_sides", "PIN_TOL",
           "window_sums_init", "window_sums_update", "window_sums_finish"]

TWO_PI = 2.0 * jnp.pi
# rad: a sample of phi within this of 0 (mod 2 pi) reads as exactly 0 in phi_mean. Far above the solver's
# noise on a phase pinned at 0, far below one colour step of a 256-colour 0..2 pi scale (0.025 rad);
# docs/model.md, "The paper's phase average".
PIN_TOL = 1e-3


def circular_mean(phi: ArrayLike, mask: ArrayLike | None = None) -> tuple[jax.Array, jax.Array]:
    """Circular mean in [0, 2 pi) and resultant length R in [0, 1] (R = 1: perfectly locked)."""
    mask = jnp.ones(jnp.shape(phi), bool) if mask is None else mask
    n = jnp.maximum(mask.sum(-1).astype(phi.dtype), 1.0)
    # where, not a 0/1 weight: a masked-out NaN (samples after a divergence) times 0 is still NaN
    c = jnp.where(mask, jnp.cos(phi), 0.0).sum(-1) / n
    s = jnp.where(mask, jnp.sin(phi), 0.0).sum(-1) / n
    return jnp.mod(jnp.arctan2(s, c), TWO_PI), jnp.hypot(c, s)


def plain_mean(phi: ArrayLike, mask: ArrayLike | None = None, pin_tol: float = PIN_TOL) -> tuple[jax.Array, jax.Array]:
    """The paper's average phase difference: the plain mean of phi mod 2 pi, and the same without the pin rule.

    Returns (phi_mean, phi_mean_raw). phi_mean_raw is the mean of phi wrapped into [0, 2 pi). In phi_mean a
    sample within ``pin_tol`` of 0 (mod 2 pi) counts as 0, so a phase pinned at 0 (samples at 1e-9 and at
    2 pi - 1e-9, whose raw mean can land anywhere in between) reads 0. Both lie in [0, 2 pi).
    """
    mask = jnp.ones(jnp.shape(phi), bool) if mask is None else mask
    n = jnp.maximum(mask.sum(-1).astype(phi.dtype), 1.0)
    w = jnp.mod(phi, TWO_PI)
    pinned = (w < pin_tol) | (w > TWO_PI - pin_tol)
    raw = jnp.where(mask, w, 0.0).sum(-1) / n
    return jnp.where(mask & ~pinned, w, 0.0).sum(-1) / n, raw


def window_metrics(t: ArrayLike, y: ArrayLike, window: tuple[float, float] = DEFAULT_WINDOW) -> dict[str, jax.Array]:
    """Metrics of the samples with window[0] <= t <= window[1].

    phi_mean  the paper's average phase difference: plain mean of phi = (phi1 - phi2) mod 2 pi, [0, 2 pi) rad,
              with a sample within PIN_TOL = 1e-3 rad of 0 (mod 2 pi) read as 0 (see ``plain_mean``)
    phi_mean_raw  the same without that rule (noise where phi sits at 0: samples at 0 and just under 2 pi)
    phi_bar   circular mean of phi1 - phi2, [0, 2 pi) rad
    phi_R     resultant length of phi (1 locked, ~0 spread over the circle: drifting or swinging widely)
    amplitude mean of the local maxima of theta; a window with none (at rest, monotone) takes its max, rad
    n_peaks   number of those local maxima
    swing     (max - min) / 2 of theta, rad
    posture   mean theta, rad
    speed1/2  mean oscillator speeds (phi_i(end) - phi_i(start)) / duration, rad/s
    """
    theta, phi1, phi2 = y[..., 0], y[..., 2], y[..., 3]
    inw = (t >= window[0]) & (t <= window[1]) & jnp.isfinite(theta)
    phi_bar, phi_R = circular_mean(phi1 - phi2, inw)
    phi_mean, phi_mean_raw = plain_mean(phi1 - phi2, inw)
    inner = inw[..., 1:-1] & inw[..., :-2] & inw[..., 2:]
    c, left, right = theta[..., 1:-1], theta[..., :-2], theta[..., 2:]
    peak = inner & (c > left) & (c >= right)
    n_peaks = peak.sum(-1).astype(theta.dtype)
    big = jnp.finfo(theta.dtype).max
    tmax = jnp.where(inw, theta, -big).max(-1)
    tmin = jnp.where(inw, theta, big).min(-1)
    amp = jnp.where(n_peaks > 0, jnp.where(peak, c, 0.0).sum(-1) / jnp.maximum(n_peaks, 1.0), tmax)
    empty = ~jnp.any(inw, axis=-1)  # window never reached (diverged earlier): every metric is NaN
    nan = jnp.nan
    nw = jnp.maximum(inw.sum(-1).astype(theta.dtype), 1.0)
    posture = jnp.where(inw, theta, 0.0).sum(-1) / nw
    first = jnp.argmax(inw, axis=-1)
    last = inw.shape[-1] - 1 - jnp.argmax(inw[..., ::-1], axis=-1)
    dur = jnp.maximum(jnp.take_along_axis(t, last[..., None], -1)[..., 0]
                      - jnp.take_along_axis(t, first[..., None], -1)[..., 0], 1e-300)

    def speed(p):
        return (jnp.take_along_axis(p, last[..., None], -1)[..., 0]
                - jnp.take_along_axis(p, first[..., None], -1)[..., 0]) / dur

    out = {"phi_mean": phi_mean, "phi_mean_raw": phi_mean_raw, "phi_bar": phi_bar, "phi_R": phi_R,
           "amplitude": amp, "swing": 0.5 * (tmax - tmin), "posture": posture, "speed1": speed(phi1),
           "speed2": speed(phi2)}
    out = {k: jnp.where(empty, nan, v) for k, v in out.items()}
    out["n_peaks"] = n_peaks
    return out


# Every threshold, written once: the metrics below, the labels (mpajax/_modes.py), the claim checks
# (mpajax/_claims.py THRESHOLDS) and the report import them, so a sweep cell and a claim check call the same
# thing "locked", "alternating" or "stopped".
ALTERNATION_SLOW = 0.2  # the slower oscillator runs below this fraction of the faster one
ALTERNATION_FAST = 0.5  # ... while the faster one runs above this fraction of |omega|
STOP_SPEED = 1e-2  # rad/s: Eq. 9, |phi_i'| below this counts as stopped
REST_SWING = 1e-3  # rad: pendulum swing below this counts as at rest
LOCKED_R = 0.8  # resultant length of phi over the window: locked at or above
ALTERNATING = 0.2  # alternation index at or above this: the oscillators alternate (Fig. 8b)
PEAK_SPREAD = 0.1  # theta peaks differing by more than this fraction of the swing: not period-1
DRIFT = 2.0 * math.pi  # rad: a net change of phi of a full turn over the window is a phase slip
NEAR = math.pi / 4  # rad: a phase within this of pi (or 0, pi/2) is "near" it
PERIODIC_REL = 0.05  # best self-recurrence error, relative to the signal's spread: periodic below
STEADY_SPEED_CV = 0.5  # std / |mean| of an oscillator's speed below this: a steady speed (Fig. 8a)
AMP_REST = 0.02  # rad: |amplitude| below this reads as the paper's "0 rad" (amplitude region ii, claim C7)
AMP_REL = 0.3  # an amplitude within this fraction of the paper's pi/3 or pi/6 is "about" it (claim C7)
PRESSURE_ON = 1e-2  # fraction of A: a pressure above this is "non-zero" (claim C4)
PRESSURE_STEADY = 1e-3  # fraction of A: a pressure whose std over the window is below this is "constant" (C4)
SYNC_TOL = 1e-9  # rad: |phi| and amplitude below this on every cell of a phi0 = 0 map: "phi stays 0" (C5)
RIG_REST = 1e-2  # rad: a rig case's mean phi within this of phi0, and its swing below it: "stays" (claim C9)
LLE_POSITIVE = 1e-2  # 1/s: a largest Lyapunov exponent above this is counted as positive in the summaries
LLE_RESOLUTION = 0.03  # 1/s: the 40 s fit window cannot tell |LLE| below this from 0 (docs/lyapunov.md)


def _phase_speeds(t, y, params, window) -> tuple[jax.Array, jax.Array]:
    """(the window mask, the vector field at the samples): Eq. 6's phase velocities are its last two columns.
    A sample outside the window (or non-finite, after a divergence) is evaluated at the state 0: its speeds are
    masked anyway, and stay finite."""
    from ._dynamics import vector_field

    inw = (t >= window[0]) & (t <= window[1]) & jnp.isfinite(y[..., 0])
    return inw, vector_field(0.0, jnp.where(inw[..., None], y, 0.0), params)


def alternation_sides(t: ArrayLike, y: ArrayLike, params: Params,
                      window: tuple[float, float] = DEFAULT_WINDOW) -> jax.Array:
    """Whether each oscillator is the slow one at some window sample: bool (..., 2), for oscillators 1 and 2.

    Slow as in ``oscillator_metrics``' alternation (below ALTERNATION_SLOW of the faster one, which is not at
    rest): both True when the oscillators take turns (Fig. 8b), one when the same one always lags."""
    inw, w = _phase_speeds(t, y, params, window)
    a = jnp.abs(w[..., 2:4])
    fast = a.max(-1, keepdims=True)
    return jnp.any(inw[..., None] & (a < ALTERNATION_SLOW * fast) & (fast > 0), axis=-2)


def oscillator_metrics(t: ArrayLike, y: ArrayLike, params: Params,
                       window: tuple[float, float] = DEFAULT_WINDOW) -> dict[str, jax.Array]:
    """Oscillator-speed metrics of the window samples (paper Sec. 3.3, Figs. 8-9).

    The phase velocities w_i = phi_i' are Eq. 6 evaluated at the samples (the vector field, not a
    finite difference), so they are exact for the sampled states.

    alternation   fraction of window samples where one oscillator nearly stops while the other runs:
                  min(|w1|, |w2|) < ALTERNATION_SLOW max(|w1|, |w2|) and max(|w1|, |w2|) > ALTERNATION_FAST
                  |omega| (Fig. 8b)
    speed_cv      max_i std(w_i) / |mean(w_i)|: 0 for constant speeds (Fig. 8a)
    eq9_residual  max over the window and i of |omega - sigma f_mi cos(theta)| = |w_i|, rad/s (Eq. 9)
    peak_spread   (max - min) of the theta peaks / (2 swing): 0 for a period-1 swing
    stopped       Eq. 9 holds over the whole window (eq9_residual < STOP_SPEED) and the pendulum is at
                  rest (swing < REST_SWING): the oscillators stopped at an equilibrium (Fig. 9)
    """
    theta = y[..., 0]
    inw, w = _phase_speeds(t, y, params, window)
    w1, w2 = jnp.abs(w[..., 2]), jnp.abs(w[..., 3])
    fast, slow = jnp.maximum(w1, w2), jnp.minimum(w1, w2)
    n = jnp.maximum(inw.sum(-1).astype(theta.dtype), 1.0)

    def mean(x):
        return jnp.where(inw, x, 0.0).sum(-1) / n

    alt = mean(((slow < ALTERNATION_SLOW * fast) & (fast > ALTERNATION_FAST * jnp.abs(params.controller.omega)))
               .astype(theta.dtype))

    def cv(x):
        m = mean(x)
        sd = jnp.sqrt(jnp.maximum(mean((x - m) ** 2), 0.0))
        return sd / jnp.maximum(jnp.abs(m), 1e-12)

    speed_cv = jnp.maximum(cv(w[..., 2]), cv(w[..., 3]))
    eq9 = jnp.where(inw, fast, 0.0).max(-1)
    big = jnp.finfo(theta.dtype).max
    tmax = jnp.where(inw, theta, -big).max(-1)
    tmin = jnp.where(inw, theta, big).min(-1)
    swing = 0.5 * (tmax - tmin)
    inner = inw[..., 1:-1] & inw[..., :-2] & inw[..., 2:]
    c = theta[..., 1:-1]
    peak = inner & (c > theta[..., :-2]) & (c >= theta[..., 2:])
    pmax = jnp.where(peak, c, -big).max(-1)
    pmin = jnp.where(peak, c, big).min(-1)
    spread = jnp.where(jnp.any(peak, -1), (pmax - pmin) / jnp.maximum(2.0 * swing, 1e-300), 0.0)
    stopped = (eq9 < STOP_SPEED) & (swing < REST_SWING)
    empty = ~jnp.any(inw, axis=-1)
    out = {"alternation": alt, "speed_cv": speed_cv, "eq9_residual": eq9, "peak_spread": spread}
    out = {k: jnp.where(empty, jnp.nan, v) for k, v in out.items()}
    out["stopped"] = stopped & ~empty
    return out


# -- the same metrics as running sums ----------------------------------------------------------------------------
#
# The fixed-step kernel (mpajax/_fixedstep.py) reduces its window samples as it makes them, a few at a time,
# instead of keeping them for window_metrics / oscillator_metrics: window_sums_init, then window_sums_update per
# block of consecutive samples in time order, then window_sums_finish. The result is theirs on the same samples
# (every key, the same thresholds, the same NaN and pin rules) to rounding: tests/test_window_sums.py. The sums
# are plain sums (of values bounded by 2 pi, rad/s or rad: 1,001 of them lose ~1e-13 relative), except the
# variances of speed_cv, which are taken about each oscillator's first sample so that their difference of
# squares keeps its digits.

# The sums are carried packed, a few arrays of rows (so that a step of the kernel updates them in a few fusions):
_SUMS = ("n", "c", "s", "wsum", "wpin", "th", "alt", "S11", "S12", "S21", "S22", "npk", "pk_sum")
_MAXS = ("tmax", "-tmin", "eq9", "pk_max", "-pk_min")  # maxima (a minimum as the maximum of the negated values)
_FIRST = ("t0", "a0", "b0", "K1", "K2")  # at the window's first sample: t, phi1, phi2, and the speeds' shifts
_LAST = ("t1", "a1", "b1")  # at its last sample so far
_BIG = float(np.finfo(np.float64).max)


def window_sums_init(shape, xp=jnp) -> dict[str, jax.Array]:
    """Empty running sums (float64) for cells of ``shape`` (no sample seen). ``xp``: jax.numpy or numpy."""
    shape = tuple(shape)
    return {"sums": xp.zeros((len(_SUMS), *shape)), "maxs": xp.full((len(_MAXS), *shape), -_BIG),
            "first": xp.zeros((len(_FIRST), *shape)), "last": xp.zeros((len(_LAST), *shape)),
            "prev": xp.zeros((2, *shape)), "vprev": xp.zeros((2, *shape), bool)}


def window_sums_update(acc, t, theta, phi1, phi2, w1, w2, valid, present, omega, cos_phi=None,
                       sin_phi=None, xp=jnp) -> dict[str, jax.Array]:
    """Add a block of R consecutive window samples (leading axis R, in time order; the cells' axes after it).

    ``t`` (R,): the sample times; theta, phi1, phi2 and the phase velocities w1, w2 (Eq. 6, signed) at them.
    ``present`` (R,): the slot holds a sample (absent slots must come last; they leave the sums as they were);
    ``valid``: the sample counts (window_metrics' mask: in the window, finite theta; a present, invalid sample
    still ends a peak triple, as a masked sample does there). ``cos_phi``/``sin_phi``: cos and sin of
    phi1 - phi2, when the caller has them (the kernel computes them with its vectorised sin/cos). ``xp``:
    jax.numpy or numpy."""
    present = xp.asarray(present, bool)
    R = theta.shape[0]
    cells = (1,) * (theta.ndim - 1)
    valid = valid & xp.broadcast_to(present.reshape((R, *cells)), theta.shape)
    zero = xp.zeros_like(theta)

    def first_of(x, mask):  # x (k, R, ...) at the first sample of the block where mask (R, ...) holds
        out = x[:, R - 1]
        for r in range(R - 2, -1, -1):
            out = xp.where(mask[r], x[:, r], out)
        return out

    def last_of(x, mask):
        out = x[:, 0]
        for r in range(1, R):
            out = xp.where(mask[r], x[:, r], out)
        return out

    tt = xp.broadcast_to(xp.asarray(t, theta.dtype).reshape((R, *cells)), theta.shape)
    phi = phi1 - phi2
    cos_phi = xp.cos(phi) if cos_phi is None else cos_phi
    sin_phi = xp.sin(phi) if sin_phi is None else sin_phi
    wrapped = xp.mod(phi, TWO_PI)
    pinned = (wrapped < PIN_TOL) | (wrapped > TWO_PI - PIN_TOL)
    a1, a2 = xp.abs(w1), xp.abs(w2)
    fast, slow = xp.maximum(a1, a2), xp.minimum(a1, a2)
    speed = xp.abs(xp.asarray(omega))
    speed = speed[None] if speed.ndim else speed  # |omega| per cell, against the block's (R, cells)
    any_valid = xp.any(valid, 0)
    first = any_valid & (acc["sums"][0] == 0)  # the block holds the window's first sample
    firsts = xp.where(first, first_of(xp.stack([tt, phi1, phi2, w1, w2]), valid), acc["first"])
    d1, d2 = w1 - firsts[3][None], w2 - firsts[4][None]
    # peaks: the last two samples before the block, then the block; sample m is a peak when it and both
    # neighbours count, theta[m] > theta[m - 1] and theta[m] >= theta[m + 1]
    seq = xp.concatenate([acc["prev"][::-1], theta])
    ok = xp.concatenate([acc["vprev"][::-1], valid])
    centre, left, right = seq[1:-1], seq[:-2], seq[2:]
    peak = ok[1:-1] & ok[:-2] & ok[2:] & (centre > left) & (centre >= right)
    # sums and maxima over the block's R slots written out slot by slot (elementwise: one fusion in XLA)
    per_sample = xp.stack([xp.ones_like(theta), cos_phi, sin_phi, wrapped, xp.where(pinned, zero, wrapped), theta,
                           xp.where((slow < ALTERNATION_SLOW * fast) & (fast > ALTERNATION_FAST * speed), 1.0, 0.0),
                           d1, d1 * d1, d2, d2 * d2])
    peaks = xp.stack([xp.ones_like(centre), centre])
    highs = xp.stack([xp.where(valid, theta, -_BIG), xp.where(valid, -theta, -_BIG), xp.where(valid, fast, 0.0),
                      xp.where(peak, centre, -_BIG), xp.where(peak, -centre, -_BIG)])
    sums, maxs = acc["sums"], acc["maxs"]
    for r in range(R):  # where, not a 0/1 weight: an invalid sample may hold inf or NaN
        sums = sums + xp.concatenate([xp.where(valid[r], per_sample[:, r], 0.0), xp.where(peak[r], peaks[:, r], 0.0)])
        maxs = xp.maximum(maxs, highs[:, r])
    count = xp.sum(present.astype(xp.int32))  # present slots are the first `count`
    prev, vprev = acc["prev"], acc["vprev"]
    for c in range(1, R + 1):  # the last two present samples (prev[0] the latest)
        prev = xp.where(count == c, xp.stack([seq[c + 1], seq[c]]), prev)
        vprev = xp.where(count == c, xp.stack([ok[c + 1], ok[c]]), vprev)
    return {"sums": sums, "maxs": maxs, "first": firsts,
            "last": xp.where(any_valid, last_of(xp.stack([tt, phi1, phi2]), valid), acc["last"]),
            "prev": prev, "vprev": vprev}


def window_sums_finish(acc, xp=jnp) -> dict[str, jax.Array]:
    """The metrics of window_metrics and oscillator_metrics (the same keys) from the running sums (jax.numpy or
    numpy arrays, ``xp``)."""
    a = {k: acc["sums"][i] for i, k in enumerate(_SUMS)} | {k: acc["first"][i] for i, k in enumerate(_FIRST)}
    a |= {k: acc["last"][i] for i, k in enumerate(_LAST)}
    a |= {k.lstrip("-"): (-1.0 if k[0] == "-" else 1.0) * acc["maxs"][i] for i, k in enumerate(_MAXS)}
    count = a["n"]
    n = xp.maximum(count, 1.0)
    c, s = a["c"] / n, a["s"] / n
    swing = 0.5 * (a["tmax"] - a["tmin"])
    npk = a["npk"]
    dur = xp.maximum(a["t1"] - a["t0"], 1e-300)

    def cv(K, S1, S2):
        m1 = S1 / n
        sd = xp.sqrt(xp.maximum(S2 / n - m1 * m1, 0.0))
        return sd / xp.maximum(xp.abs(K + m1), 1e-12)

    out = {"phi_mean": a["wpin"] / n, "phi_mean_raw": a["wsum"] / n,
           "phi_bar": xp.mod(xp.arctan2(s, c), TWO_PI), "phi_R": xp.hypot(c, s),
           "amplitude": xp.where(npk > 0, a["pk_sum"] / xp.maximum(npk, 1.0), a["tmax"]),
           "swing": swing, "posture": a["th"] / n,
           "speed1": (a["a1"] - a["a0"]) / dur, "speed2": (a["b1"] - a["b0"]) / dur,
           "alternation": a["alt"] / n,
           "speed_cv": xp.maximum(cv(a["K1"], a["S11"], a["S12"]), cv(a["K2"], a["S21"], a["S22"])),
           "eq9_residual": a["eq9"],
           "peak_spread": xp.where(npk > 0, (a["pk_max"] - a["pk_min"]) / xp.maximum(2.0 * swing, 1e-300), 0.0)}
    empty = count == 0  # window never reached (diverged earlier): every metric is NaN
    out = {k: xp.where(empty, xp.nan, v) for k, v in out.items()}
    out["n_peaks"] = npk
    out["stopped"] = (a["eq9"] < STOP_SPEED) & (swing < REST_SWING) & ~empty
    return out
