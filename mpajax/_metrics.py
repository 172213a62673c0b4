"""Steady-state metrics of a trajectory window (paper Sec. 3.2; definitions in docs/model.md).

Pure jax.numpy on a sampled window, so the sweep computes exactly what ``simulate`` + these
functions give for the same samples.
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = ["window_metrics", "circular_mean"]

TWO_PI = 2.0 * jnp.pi


def circular_mean(phi, mask=None):
    """Circular mean in [0, 2 pi) and resultant length R in [0, 1] (R = 1: perfectly locked)."""
    w = jnp.ones_like(phi) if mask is None else mask.astype(phi.dtype)
    n = jnp.maximum(w.sum(-1), 1.0)
    c = (w * jnp.cos(phi)).sum(-1) / n
    s = (w * jnp.sin(phi)).sum(-1) / n
    return jnp.mod(jnp.arctan2(s, c), TWO_PI), jnp.hypot(c, s)


def window_metrics(t, y, window=(70.0, 80.0)):
    """Metrics of the samples with window[0] <= t <= window[1].

    phi_bar   circular mean of phi1 - phi2, [0, 2 pi) rad
    phi_R     resultant length of phi (1 locked, ~0 drifting)
    amplitude mean of the local maxima of theta; a window with none (at rest, monotone) takes its max, rad
    n_peaks   number of those local maxima
    swing     (max - min) / 2 of theta, rad
    posture   mean theta, rad
    speed1/2  mean oscillator speeds (phi_i(end) - phi_i(start)) / duration, rad/s
    """
    theta, phi1, phi2 = y[..., 0], y[..., 2], y[..., 3]
    inw = (t >= window[0]) & (t <= window[1]) & jnp.isfinite(theta)
    phi_bar, phi_R = circular_mean(phi1 - phi2, inw)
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

    out = {"phi_bar": phi_bar, "phi_R": phi_R, "amplitude": amp, "swing": 0.5 * (tmax - tmin),
           "posture": posture, "speed1": speed(phi1), "speed2": speed(phi2)}
    out = {k: jnp.where(empty, nan, v) for k, v in out.items()}
    out["n_peaks"] = n_peaks
    return out
