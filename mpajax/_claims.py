"""Quantitative tests of the paper's single-run claims C1-C4 (docs/claims.md).

Each claim is a set of inequalities on measured quantities of a trajectory; the thresholds come from
mpajax/_metrics.py, where every one is written once, and are documented in docs/model.md. Calibration
and reports use these, never a looser copy.
"""

from __future__ import annotations

import numpy as np

from ._dynamics import signals, vector_field
from ._metrics import (
    ALTERNATING,
    LOCKED_R,
    NEAR,
    PERIODIC_REL,
    REST_SWING,
    STEADY_SPEED_CV,
    STOP_SPEED,
    window_metrics,
)

__all__ = ["run_features", "claim_checks", "claim_conditions", "THRESHOLDS", "MEASURES"]

THRESHOLDS = {  # the values are _metrics' (one home for every threshold); the keys name their use here
    "anti_phase": NEAR,  # |phi_mean - pi| (paper's measure) or |phi_bar - pi| (circular) below this: "near pi"
    "locked_R": LOCKED_R,  # phase difference locked (resultant length)
    "periodic_rel": PERIODIC_REL,  # best self-recurrence error, relative to the signal's spread
    "steady_speed_cv": STEADY_SPEED_CV,  # C3 at -0.075: std/|mean| of each oscillator speed
    "alternation": ALTERNATING,  # C3 at -0.170: fraction of time one runs while the other nearly stops
    "stop_speed": STOP_SPEED,  # C4: |mean oscillator speed| below this, rad/s
    "rest_swing": REST_SWING,  # C4: pendulum swing below this, rad
    "eq9": STOP_SPEED,  # C4: |omega - sigma f cos(theta)| (= |phi_i'|, Eq. 9) below this, rad/s
}


def _recurrence(t, x, lags=(0.3, 10.0), window=(67.0, 80.0)):
    """min over lag tau of RMS(x(t) - x(t - tau)) / spread(x), over the window; 0 = exactly periodic."""
    dt = float(t[1] - t[0])
    sel = (t >= window[0]) & (t <= window[1])
    xs = x[sel]
    spread = np.maximum(np.std(xs, axis=0), 1e-12)
    best = np.inf
    i0 = int(np.argmax(sel))
    for k in range(int(lags[0] / dt), int(lags[1] / dt) + 1):
        if i0 - k < 0:
            break
        d = (x[i0:i0 + xs.shape[0]] - x[i0 - k:i0 - k + xs.shape[0]]) / spread
        best = min(best, float(np.sqrt(np.mean(d**2))))
    return best


def run_features(t, y, params, window=(70.0, 80.0)) -> dict:
    """Measured quantities of one run (samples t, y on a uniform grid reaching at least window[1])."""
    t, y = np.asarray(t), np.asarray(y)
    ok = np.isfinite(y[:, 0])
    if not ok.all() or t[-1] < window[1] - 1e-9:
        return {"diverged": True}
    m = {k: float(v) for k, v in window_metrics(t, y, window).items()}
    s = signals(y, params)
    dy = np.asarray(vector_field(0.0, y, params))
    sel = (t >= window[0]) & (t <= window[1])
    sp1, sp2 = dy[sel, 2], dy[sel, 3]
    fast, slow = np.maximum(np.abs(sp1), np.abs(sp2)), np.minimum(np.abs(sp1), np.abs(sp2))
    A = float(params.controller.A)
    x = np.stack([np.asarray(y[:, 0]), np.asarray(s["p1"]) / max(A, 1e-9), np.asarray(s["p2"]) / max(A, 1e-9)], 1)
    f1, f2 = np.asarray(s["f1"])[sel], np.asarray(s["f2"])[sel]
    eq9 = np.abs(float(params.controller.omega) - float(params.controller.sigma) * np.stack([f1, f2])
                 * np.cos(np.asarray(y[sel, 0])))
    return {
        "diverged": False, **m,
        "speed_cv": float(max(np.std(sp1) / max(abs(np.mean(sp1)), 1e-12),
                              np.std(sp2) / max(abs(np.mean(sp2)), 1e-12))),
        "alternation": float(np.mean((slow < 0.2 * fast) & (fast > 0.5 * abs(float(params.controller.omega))))),
        "alternation_both": bool(np.any((np.abs(sp1) < 0.2 * fast) & (fast > 0)) and
                                 np.any((np.abs(sp2) < 0.2 * fast) & (fast > 0))),
        "recurrence": _recurrence(t, x),
        "p_min": float(min(np.min(np.asarray(s["p1"])[sel]), np.min(np.asarray(s["p2"])[sel]))),
        "p_std": float(max(np.std(np.asarray(s["p1"])[sel]), np.std(np.asarray(s["p2"])[sel]))),
        "eq9_residual": float(np.max(eq9)),
    }


MEASURES = ("paper", "circular")


def claim_conditions(f5: dict, f7: dict, f9: dict, A: float, measure: str = "paper") -> dict[str, dict[str, bool]]:
    """Each of C1-C4 as named conditions on the features of the fig5, fig7 and fig9 runs.

    A claim holds when all its conditions do; the names of those that fail are the reason it does not.
    ``measure``: "paper" reads "near pi" through the paper's average phase difference phi_mean (its plain
    mean of phi mod 2 pi; docs/model.md), "circular" through the circular mean phi_bar and requires the
    phase locked (phi_R > 0.8), as the project did before it read the paper's measure. C3 and C4 do not
    depend on the measure.
    """
    if measure not in MEASURES:
        raise ValueError(f"measure {measure!r}: must be one of {', '.join(MEASURES)}")
    T = THRESHOLDS
    runs = {"fig5": f5, "fig7": f7, "fig9": f9}

    def check(need, conds):
        for name in need:
            if runs[name]["diverged"]:
                return {f"the {name} run diverged": False}
        return {text: bool(test()) for text, test in conds}

    def anti(f):
        periodic = ("periodic (recurrence < 5 %)", lambda: f["recurrence"] < T["periodic_rel"])
        if measure == "paper":
            return [("phi_mean within pi/4 of pi", lambda: abs(f["phi_mean"] - np.pi) < T["anti_phase"]), periodic]
        return [("phi_bar within pi/4 of pi", lambda: abs(f["phi_bar"] - np.pi) < T["anti_phase"]),
                (f"phi locked (phi_R > {T['locked_R']})", lambda: f["phi_R"] > T["locked_R"]), periodic]

    return {
        "C1": check(["fig5"], anti(f5)),
        "C2": check(["fig5", "fig7"], anti(f7) + [("amplitude larger than C1's",
                                                   lambda: f7["amplitude"] > f5["amplitude"])]),
        "C3": check(["fig5", "fig7"], [
            ("steady speeds at -0.075", lambda: f5["speed_cv"] < T["steady_speed_cv"]),
            ("alternation at -0.170", lambda: f7["alternation"] > T["alternation"] and f7["alternation_both"])]),
        "C4": check(["fig9"], [
            ("oscillators stopped",
             lambda: abs(f9["speed1"]) < T["stop_speed"] and abs(f9["speed2"]) < T["stop_speed"]),
            ("pendulum at rest", lambda: f9["swing"] < T["rest_swing"]),
            ("pressures constant and non-zero", lambda: f9["p_min"] > 0.01 * A and f9["p_std"] < 1e-3 * A),
            ("Eq. 9 holds", lambda: f9["eq9_residual"] < T["eq9"])]),
    }


def claim_checks(f5: dict, f7: dict, f9: dict, A: float, measure: str = "paper") -> dict:
    """Booleans for C1-C4 from the features of the fig5, fig7 and fig9 runs (``measure``: see claim_conditions)."""
    return {k: all(v.values()) for k, v in claim_conditions(f5, f7, f9, A, measure).items()}
