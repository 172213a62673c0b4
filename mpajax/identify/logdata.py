"""A rig log as the fits see it: its columns and metadata, the set-points in force, the watchdog's vents,
the regulator lag, the split into an identification and a held-out part, and theta' from the angle.

A log is a :class:`mpajax.rig.runlog.LoadedLog` or its ``data`` dict of columns: :func:`log_data` and
:func:`log_meta` are the one way to read either.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, TypeAlias

import numpy as np

from .._derivative import centred_slopes
from .._params import Params
from .._pendulum import contraction_velocities, mpa_lengths

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

    from ..rig.runlog import LoadedLog

    LogLike: TypeAlias = LoadedLog | Mapping[str, ArrayLike]  # a run log, or its dict of columns
else:
    LogLike = Any

__all__ = ["IdentificationError", "Sim2RealError", "log_data", "log_meta", "split_index", "with_log_controller",
           "setpoints", "vented", "estimate_lag", "delayed", "samples_from_log", "CONTROLLER_KEYS"]

CONTROLLER_KEYS = ("omega", "sigma", "A", "phi0")


class IdentificationError(ValueError):
    """The data cannot determine the model (too few samples, NaNs everywhere, collinear regressors).

    ``outcome``: the ``FitOutcome`` of a refused fit (``not_identifiable``, ``failed``), None where the input
    was refused before any fit."""

    def __init__(self, message: str, outcome=None):
        super().__init__(message)
        self.outcome = outcome


class Sim2RealError(ValueError):
    """Bad report input: a split outside (0, 1), a held-out part too short, a log without the columns."""


def log_data(log) -> dict:
    """The columns of a LoadedLog, or the dict itself."""
    return log.data if hasattr(log, "data") else log


def log_meta(log) -> dict:
    """The metadata of a LoadedLog ({} for a bare dict of columns)."""
    return getattr(log, "meta", None) or {}


def split_index(t: ArrayLike, split: float) -> int:
    """Index of the first held-out sample: the first with t >= t0 + split (t_end - t0)."""
    if not (isinstance(split, int | float) and math.isfinite(split) and 0.0 < split < 1.0):
        raise Sim2RealError(f"split = {split!r}: must be a fraction of the log's duration in (0, 1), e.g. 0.5")
    t = np.asarray(t, float)
    if t.size < 2 or not t[-1] > t[0]:
        raise Sim2RealError(f"the log spans no time ({t.size} samples): nothing to split")
    return int(np.searchsorted(t, t[0] + split * (t[-1] - t[0]), side="left"))

def with_log_controller(params: Params, log: LogLike) -> Params:
    """``params`` with the controller settings (omega, sigma, A, phi0) the log was run with."""
    p = log_meta(log).get("params", {})
    over = {k: float(p[k]) for k in CONTROLLER_KEYS if k in p}
    return params.replace(**over) if over else params

def setpoints(log: LogLike) -> tuple[np.ndarray, np.ndarray, str]:
    """The set-points (Pa) in force at each sample: the codes the firmware reports (``fw_sp1``, ``fw_sp2``,
    which show watchdog vents and clamping) through the log's DAC calibration; without a config in the
    log's metadata, the commanded ``p1_cmd``, ``p2_cmd``. Returns (u1, u2, which)."""
    d, meta = log_data(log), log_meta(log)
    if "fw_sp1" in d and "fw_sp2" in d and isinstance(meta.get("config"), dict):
        from ..rig.config import make_config

        cfg = make_config(meta["config"], "the log's config")
        return (np.asarray([cfg.pressure_for(int(c)) for c in d["fw_sp1"]]),
                np.asarray([cfg.pressure_for(int(c)) for c in d["fw_sp2"]]), "fw_sp")
    return np.asarray(d["p1_cmd"], float), np.asarray(d["p2_cmd"], float), "p_cmd"

def vented(log: LogLike) -> np.ndarray:
    """Samples at which the firmware reports its watchdog vent (0 set-points) after the run started."""
    from ..rig.protocol import FLAG_VENTED

    d = log_data(log)
    if "fw_flags" not in d:
        return np.zeros(np.asarray(d["t"]).size, bool)
    v = (np.asarray(d["fw_flags"]).astype(np.int64) & FLAG_VENTED) != 0
    v[:1] = False  # the boot frame: vented until the first command
    return v

def estimate_lag(data: LogLike, stop: int | None = None, *, setpoints_pa: tuple[ArrayLike, ArrayLike] | None = None,
                 min_delay: float = -1.0, max_delay: float = 6.0) -> tuple[float, float]:
    """Regulator lag tau (s) and command delay d (samples, fractional) from the set-points to the monitored
    pressures, fitted on samples [0, stop) only.

    Output error: the first-order lag P[k+1] = P[k] + (1 - exp(-dt / tau)) (u_d[k] - P[k]), driven from the
    first measured pressure by the set-points (``setpoints_pa``, default ``setpoints(data)``) delayed by d
    samples (``delayed``), against the measured pressures of both regulators; (tau, d) by a grid search,
    then a finer grid around the best. With the firmware's set-points in force at each sample, d is in
    [-1, 0] (the new code takes over within the interval, at the command's latency); with the commands,
    it is >= 0. (A one-step regression of P[k+1] - P[k] is swamped by the monitor's noise and quantisation.)
    """
    from scipy.signal import lfilter

    d_ = log_data(data)
    t = np.asarray(d_["t"], float)[:stop]
    if t.size < 20:
        raise Sim2RealError(f"{t.size} samples: too few to estimate the regulator lag")
    dt = float(np.median(np.diff(t)))
    us = setpoints(data)[:2] if setpoints_pa is None else setpoints_pa
    chans = []
    for i, u in zip((1, 2), us, strict=True):
        P = np.asarray(d_[f"p{i}_meas"], float)[:stop]
        u = np.asarray(u, float)[:stop]
        if np.all(np.isfinite(P)) and np.all(np.isfinite(u)) and np.ptp(u) > 0:
            chans.append((P, u))
    if not chans:
        raise Sim2RealError("the identification part does not excite the regulators (no finite, varying "
                            "set-points)")

    def sse(tau, dl):
        a = 1.0 - math.exp(-dt / tau)
        out = 0.0
        for P, u in chans:
            y = P[0] + lfilter([0.0, a], [1.0, a - 1.0], delayed(u, dl) - P[0])
            out += float(np.sum((y - P) ** 2))
        return out

    taus, ds = np.geomspace(0.005, 0.5, 41), np.arange(min_delay, max_delay + 1e-9, 0.5)
    _, tau0, d0 = min((sse(tau, dl), tau, dl) for tau in taus for dl in ds)
    taus = tau0 * np.geomspace(0.89, 1.12, 11)
    ds = np.clip(d0 + np.arange(-0.5, 0.51, 0.1), min_delay, max_delay)
    _, tau, dl = min((sse(tau, dl), tau, dl) for tau in taus for dl in ds)
    return float(tau), float(dl)

def delayed(u: ArrayLike, d: float):
    """``u`` (held per sample) delayed by d samples, fractional and possibly negative: sample k gets the
    mean over its interval, (1 - c) u[k - n] + c u[k - n - 1] with n = floor(d), c = d - n (ends held)."""
    u = np.asarray(u, float)
    n, c = int(math.floor(d)), d - math.floor(d)
    k = np.arange(u.size)
    a = u[np.clip(k - n, 0, u.size - 1)]
    b = u[np.clip(k - n - 1, 0, u.size - 1)]
    return (1.0 - c) * a + c * b

def samples_from_log(data: dict, params: Params, *, pressure: str = "meas"):
    """(P, L, v, f) of both MPAs from a rig log's columns (t, theta, f1, f2, p{1,2}_{meas|cmd}).

    L and v come from the logged angle through Eqs. 3-4; theta' by the one estimator the dynamic fit and the
    sim-to-real scores use (``_derivative.centred_slopes``: the least-squares slope of 5 samples centred on
    each, one-sided at the ends).
    """
    t, theta = np.asarray(data["t"], float), np.asarray(data["theta"], float)
    if t.size < 3:
        raise IdentificationError(f"{t.size} samples in the log: need at least 3 to estimate theta'")
    theta_dot = centred_slopes(t, theta)
    L1, L2 = mpa_lengths(params.pendulum, theta)
    v1, v2 = contraction_velocities(params.pendulum, theta, theta_dot)
    P1, P2 = np.asarray(data[f"p1_{pressure}"], float), np.asarray(data[f"p2_{pressure}"], float)
    cat = np.concatenate
    return cat([P1, P2]), cat([L1, L2]), cat([v1, v2]), cat([np.asarray(data["f1"]), np.asarray(data["f2"])])
