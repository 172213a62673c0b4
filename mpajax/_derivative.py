"""theta' from a sampled angle: the one estimator that the fits, the sim-to-real scores and the rig replay
use (a least-squares slope, which averages the sensor's quantisation and noise over its samples)."""

from __future__ import annotations

import numpy as np

__all__ = ["slope", "centred_slopes"]


def slope(t, y) -> float:
    """Least-squares slope of y(t) over the given samples (np.polyfit's degree-1 coefficient)."""
    t, y = np.asarray(t, float), np.asarray(y, float)
    tt = t - t.mean()
    return float(tt @ (y - y.mean()) / (tt @ tt))


def centred_slopes(t, y, half: int = 2) -> np.ndarray:
    """Per sample, :func:`slope` over the 2 half + 1 samples centred on it (one-sided at the ends)."""
    t, y = np.asarray(t, float), np.asarray(y, float)
    n = y.size
    return np.array([slope(t[max(0, k - half): min(n, k + half + 1)], y[max(0, k - half): min(n, k + half + 1)])
                     for k in range(n)])
