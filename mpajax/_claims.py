"""The paper's claims C1-C9 (docs/claims.md) and every measurement that judges them.

C1-C4 from single runs (``run_features``, ``claims_c1_c4``), C5-C8 from the sweep maps (``sweep_claims``),
C9 from the four rig cases simulated (``claim_c9``), and the report's table of both measures
(``claims_table``). ``_reproduce`` only makes the runs and maps these read.

Each claim is a set of inequalities on measured quantities; the thresholds come from
mpajax/_metrics.py, where every one is written once, and are documented in docs/model.md. Calibration
and reports use these, never a looser copy.
"""

from __future__ import annotations

import warnings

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
from ._modes import motion_of_irregular
from ._params import Params
from ._settings import DEFAULT_WINDOW

__all__ = ["CLAIMS", "run_features", "claim_checks", "claim_conditions", "claims_c1_c4", "sweep_claims", "claim_c9",
           "claims_table", "RIG_CASES", "THRESHOLDS", "MEASURES"]

CLAIMS = {  # docs/claims.md, the paper's statements
    "C1": "omega 0.2pi, sigma -0.075, phi0 pi/2: phi moves from pi/2 to near pi; pressures periodic, roughly "
          "anti-phase; pendulum periodic by 67-70 s (Figs. 4-5)",
    "C2": "sigma -0.170: phi_mean near pi (the phase itself swings widely, Fig. 8b), stable periodic, amplitude "
          "larger than C1's (Fig. 7)",
    "C3": "at -0.075 both oscillator speeds stay nearly constant; at -0.170 they alternate (Fig. 8)",
    "C4": "sigma 0.050: oscillators stop, pressures constant and non-zero, pendulum at rest, Eq. 9 holds (Fig. 9)",
    "C5": "phi0 = 0: phi stays 0 for every (omega, sigma) (Fig. 10a)",
    "C6": "phi0 pi/2: region II (phi_mean stays pi/2) where feedback is weak; region III (phi_mean near pi) in two "
          "disconnected parts IIIa, IIIb with a chaotic band between; region I (phi_mean 0 or 2pi) (Fig. 6a)",
    "C7": "omega > 0, sigma decreasing: amplitude about pi/3, then 0 (region I), then about pi/6 (region II), "
          "then a diverging band, then steady again (Fig. 6b)",
    "C8": "phi0 = pi: the phi_mean = 0/2pi region is smaller than with phi0 = pi/2 (Fig. 10b)",
    "C9": "omega 0.8pi: phi0 0 (A 0.05 MPa, sigma +-0.01): amplitude ~0, phi stays 0; phi0 pi/2 (A 0.075 MPa): "
          "sigma +0.01 -> phi decreases, small swing; sigma -0.01 -> phi increases, alternating, periodic swing",
}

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


# C1: the pendulum is periodic "by 67-70 s" (Fig. 5): self-recurrence is measured from 67 s to the end.
C1_PERIODIC_WINDOW = (67.0, 80.0)


def _recurrence(t, x, lags=(0.3, 10.0), window=C1_PERIODIC_WINDOW):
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


_LINEAR_COEFFS = None


def _linear_coefficients(mpa):
    """linear_coefficients (Eq. 18's S1..S4) under jit: one compile for every MPA of the same structure."""
    global _LINEAR_COEFFS
    if _LINEAR_COEFFS is None:
        import jax

        from ._tension import linear_coefficients

        _LINEAR_COEFFS = jax.jit(linear_coefficients)
    return _LINEAR_COEFFS(mpa)


def run_features(t, y, params, window=DEFAULT_WINDOW) -> dict:
    """Measured quantities of one run (samples t, y on a uniform grid reaching at least window[1])."""
    t, y = np.asarray(t), np.asarray(y)
    ok = np.isfinite(y[:, 0])
    if not ok.all() or t[-1] < window[1] - 1e-9:
        return {"diverged": True}
    m = {k: float(v) for k, v in window_metrics(t, y, window).items()}
    # S1..S4 once (compiled), not by an eager jax.grad at each of the four tension evaluations: that
    # took ~1 s of every run's features, 20x the rest
    coeffs = _linear_coefficients(params.mpa) if params.mpa.tension_model == "linear" else None
    s = signals(y, params, coeffs)
    dy = np.asarray(vector_field(0.0, y, params, coeffs))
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


def claims_c1_c4(feats: dict, measure: str = "paper") -> dict:
    """C1-C4 from the features (``run_features``) of the fig5, fig7 and fig9 runs, ``feats[name]``:
    {claim: (holds, measured, why not)} (``measure``: see claim_conditions)."""
    A = float(Params().controller.A)
    got = claim_checks(feats["fig5"], feats["fig7"], feats["fig9"], A, measure)
    f5, f7, f9 = feats["fig5"], feats["fig7"], feats["fig9"]

    def g(f, k):
        return f.get(k, float("nan"))

    def phase(f):
        return (f"phi_mean {g(f, 'phi_mean'):.3f} rad" if measure == "paper" else
                f"phi_bar {g(f, 'phi_bar'):.3f} rad, phi_R {g(f, 'phi_R'):.2f}")

    why = {
        "C1": f"{phase(f5)}, recurrence {g(f5, 'recurrence'):.3f}, amplitude {g(f5, 'amplitude'):.3f} rad",
        "C2": f"{phase(f7)}, recurrence {g(f7, 'recurrence'):.3f}, "
              f"amplitude {g(f7, 'amplitude'):.3f} rad vs C1's {g(f5, 'amplitude'):.3f}",
        "C3": f"speed std/mean at -0.075: {g(f5, 'speed_cv'):.2f}; alternation at -0.170: "
              f"{g(f7, 'alternation'):.2f} of the window",
        "C4": f"mean speeds {g(f9, 'speed1'):.2g}, {g(f9, 'speed2'):.2g} rad/s; swing {g(f9, 'swing'):.2g} rad; "
              f"min pressure {g(f9, 'p_min') / 1e3:.1f} kPa; Eq. 9 residual {g(f9, 'eq9_residual'):.2g} rad/s",
    }
    conds = claim_conditions(f5, f7, f9, A, measure)
    return {k: (got[k], why[k], "; ".join(f"not {c}" for c, ok in conds[k].items() if not ok)) for k in got}


def _near(x, c, tol=np.pi / 4):
    return np.abs(np.angle(np.exp(1j * (x - c)))) < tol


def _motion_of_irregular(res: dict, k: int = 0) -> str:
    """What the motion label (not part of any claim check) makes of the mode rule's irregular cells."""
    if "motion" not in res:
        return ""
    counts = motion_of_irregular(res["mode"][k], res["motion"][k])
    return "; motion of the irregular cells: " + ", ".join(f"{n} {c}" for n, c in counts.items())


def _with_regions(res: dict) -> dict:
    """The result with the paper's region labels, derived from its metrics when it has none (e.g. a result
    assembled from ``sweep_cells``, as experiments/calibrate_maps.py does)."""
    if "region" in res:
        return res
    from ._modes import add_regions

    return add_regions(dict(res))


def _labels(res: dict, measure: str) -> tuple[str, list[str]]:
    """The label array a map claim reads: the paper's regions (phi_mean) or the mode rule (phi_bar, phi_R)."""
    key = "region" if measure == "paper" else "mode"
    return key, [str(x) for x in res[f"{key}_names"]]


def _near0(res: dict, k: int, measure: str) -> np.ndarray:
    """Cells whose average phase difference reads 0 / 2 pi (within pi/4), not diverged."""
    x = res["phi_mean"][k] if measure == "paper" else res["phi_bar"][k]
    return _near(x, 0.0) & ~res["diverged"][k]


def _between_iii(label: np.ndarray, names: list[str], motion: np.ndarray | None, mnames: list[str]) -> str:
    """What lies between IIIa and IIIb on the omega rows holding both (where the paper puts its chaotic band)."""
    a, b = names.index("IIIa"), names.index("IIIb")
    between = np.zeros(label.shape, bool)
    rows = touching = 0
    for i in range(label.shape[0]):
        ja, jb = np.flatnonzero(label[i] == a), np.flatnonzero(label[i] == b)
        if ja.size and jb.size:  # the cells between the nearest IIIa and IIIb cells of the row
            rows += 1
            d = np.abs(ja[:, None] - jb[None, :])
            x, y = np.unravel_index(np.argmin(d), d.shape)
            lo, hi = sorted((ja[x], jb[y]))
            between[i, lo + 1:hi] = True
            touching += int(hi - lo == 1)
    if not rows:
        return "; no omega row holds both IIIa and IIIb"
    txt = (f"; {rows} omega rows hold both IIIa and IIIb, on {touching} of them the two touch; between them on "
           f"the others: {int(between.sum())} cells")
    if motion is not None and between.any():
        txt += " (motion " + ", ".join(f"{n} {int((motion[between] == c).sum())}" for c, n in enumerate(mnames)
                                       if (motion[between] == c).any()) + ")"
    return txt


def sweep_claims(fig6: dict, fig10: dict, measure: str = "paper") -> dict:
    """C5-C8 measured on the sweep arrays: {claim: (holds, measured, why not)}.

    ``measure`` "paper": through phi_mean and the paper's regions (``region``, docs/sweep.md "The paper's
    regions"); "circular": through phi_bar / phi_R and the mode rule, as before the paper's measure was read."""
    if measure not in ("paper", "circular"):
        raise ValueError(f"measure {measure!r}: must be paper or circular")
    fig6, fig10 = _with_regions(fig6), _with_regions(fig10)
    key, names = _labels(fig6, measure)
    phase = "phi_mean" if measure == "paper" else "phi_bar"
    out = {}
    k0 = int(np.argmin(np.abs(fig10["phi0"])))
    kpi = int(np.argmin(np.abs(fig10["phi0"] - np.pi)))
    ok = ~fig10["diverged"][k0]
    dev = float(np.nanmax(np.abs(np.angle(np.exp(1j * fig10[phase][k0][ok])))))
    amp = float(np.nanmax(np.abs(fig10["amplitude"][k0][ok])))
    c5 = dev < 1e-9 and amp < 1e-9 and not fig10["diverged"][k0].any()
    out["C5"] = (c5, f"phi0 = 0, {ok.size} cells: max abs({phase}) = {dev:.2g} rad, max amplitude = {amp:.2g} rad, "
                 f"{int((~ok).sum())} diverged", "" if c5 else "phi left 0 or the pendulum moved in some cells")
    mode = fig6[key][0]
    counts = {nm: int((mode == i).sum()) for i, nm in enumerate(names)}
    from scipy import ndimage

    iii = np.isin(mode, [names.index("IIIa"), names.index("IIIb")])
    lab, ncomp = ndimage.label(iii)
    a_comp = set(np.unique(lab[mode == names.index("IIIa")])) - {0}
    b_comp = set(np.unique(lab[mode == names.index("IIIb")])) - {0}
    separate = bool(a_comp) and bool(b_comp) and not (a_comp & b_comp)
    need = ["I", "II", "IIIa", "IIIb"] + (["irregular"] if measure == "circular" else [])
    missing = [m for m in need if counts[m] == 0]
    c6 = not missing and separate
    mnames = [str(x) for x in fig6["motion_names"]] if "motion" in fig6 else []
    extra = (_motion_of_irregular(fig6) if measure == "circular" else
             _between_iii(mode, names, fig6["motion"][0] if "motion" in fig6 else None, mnames)
             + "; the paper's measure has no test for chaos (docs/lyapunov.md, 'The chaotic band')")
    out["C6"] = (c6, f"phi0 = pi/2 {key} counts " + ", ".join(f"{k} {v}" for k, v in counts.items())
                 + f"; IIIa and IIIb {'in separate' if separate else 'not in separate'} regions" + extra,
                 "; ".join([f"no {m} cells" for m in missing] + ([] if separate else ["IIIa/IIIb not two regions"])))
    # C7 on every omega > 0 row, sigma decreasing: the paper's sequence as an ordered subsequence of the
    # row's runs of equal label (amplitudes within 30 % of pi/3 and pi/6). Reported: the best row. Region I
    # is the paper's "0" region: under the mode rule it shows as I or stopped.
    zero = ("I",) if measure == "paper" else ("I", "stopped")
    want = [lambda r: abs(r[1] - np.pi / 3) < 0.3 * np.pi / 3, lambda r: r[0] in zero and r[1] < 0.02,
            lambda r: r[0] == "II" and abs(r[1] - np.pi / 6) < 0.3 * np.pi / 6, lambda r: r[0] == "diverged",
            lambda r: r[0] != "diverged"]
    steps = ["amplitude ~pi/3", "amplitude 0 (I)", "amplitude ~pi/6 (II)", "a diverging band", "steady again"]
    best = (-1, 0, [])
    for i in np.flatnonzero(fig6["omega"] > 0):
        runs, j0 = [], len(fig6["sigma"]) - 1
        for j in range(len(fig6["sigma"]) - 1, -1, -1):
            if j == 0 or mode[i, j - 1] != mode[i, j]:
                with warnings.catch_warnings():  # a diverged run has no amplitude: NaN, not a warning
                    warnings.simplefilter("ignore", RuntimeWarning)
                    amp = float(np.nanmedian(fig6["amplitude"][0, i, j:j0 + 1]))
                runs.append((names[mode[i, j]], amp))
                j0 = j - 1
        it, found = iter(runs), 0
        for w in want:
            if not any(w(r) for r in it):
                break
            found += 1
        if found > best[0]:
            best = (found, i, runs)
    found, i, runs = best
    c7 = found == len(want)
    shown = "; ".join(f"{m} (amp {a:.2f})" for m, a in runs[:12]) + (" ..." if len(runs) > 12 else "")
    levels = ""
    if measure == "paper" and "amp_region" in fig6:
        an = [str(x) for x in fig6["amp_region_names"]]
        parts = []
        for r in ("i", "ii", "iii", "iv"):
            sel = fig6["amp_region"][0] == an.index(r)
            parts.append(f"{r} {int(sel.sum())} cells" + (f" (median amp {np.median(fig6['amplitude'][0][sel]):.2f})"
                                                            if sel.any() else ""))
        levels = "; amp_region over omega > 0: " + ", ".join(parts) + " (paper: i ~1.05, iii ~0.52)"
    out["C7"] = (c7, f"best omega > 0 row, omega = {fig6['omega'][i] / np.pi:.2f}pi, sigma decreasing: {shown}"
                 + levels,
                 "" if c7 else f"no omega > 0 row has the sequence past step {found} of 5; missing: {steps[found]}")
    f_half = float(_near0(fig6, 0, measure).mean())
    f_pi = float(_near0(fig10, kpi, measure).mean())
    out["C8"] = (f_pi < f_half, f"{phase} within pi/4 of 0: {100 * f_pi:.1f} % of cells with phi0 = pi, "
                 f"{100 * f_half:.1f} % with phi0 = pi/2", "" if f_pi < f_half else "the region is not smaller")
    return out


RIG_CASES = ("exp13", "exp14", "exp15", "exp16")


def claim_c9(runs: dict) -> tuple[bool, str, str]:
    """C9 on the model: the exp13-16 runs (``runs[name] = (t, y, params)``, sampled to at least 70 s), phase
    difference and swing over 60-70 s. Returns (holds, the measurements, why not where it fails)."""
    res = {}
    for name in RIG_CASES:
        t, y, params = runs[name]
        sel = (t >= 60) & (t <= 70)
        phi = y[sel, 2] - y[sel, 3]
        f = run_features(t, y, params, window=(60.0, 70.0))
        res[name] = (float(np.mean(phi)), float(f.get("swing", np.nan)), float(f.get("alternation", np.nan)),
                     float(f.get("phi_mean", np.nan)), float(f.get("phi_bar", np.nan)))
    h = np.pi / 2
    ok = (abs(res["exp13"][0]) < 0.01 and abs(res["exp14"][0]) < 0.01 and res["exp13"][1] < 0.01
          and res["exp14"][1] < 0.01 and res["exp15"][0] < h and res["exp16"][0] > h and res["exp16"][2] > 0.2)
    # "phi decreases / increases" is the direction phi moved (its unwrapped mean against phi0), the same under
    # either measure; phi_mean and phi_bar of the window are shown beside it.
    txt = "; ".join(f"{k}: mean phi (unwrapped) {v[0]:.3f} rad, phi_mean {v[3]:.3f}, phi_bar {v[4]:.3f} rad, "
                    f"swing {v[1]:.3f} rad, alternation {v[2]:.2f}" for k, v in res.items())
    why = ([] if res["exp15"][0] < h else ["exp15: phi did not decrease"]) \
        + ([] if res["exp16"][0] > h else ["exp16: phi back below pi/2 by 60-70 s"]) \
        + ([] if res["exp16"][2] > 0.2 else ["exp16: no alternation (feedback weak against omega: region II)"]) \
        + ([] if abs(res["exp13"][0]) < 0.01 and abs(res["exp14"][0]) < 0.01 else ["phi0 = 0 cases left 0"])
    return ok, txt + " (60-70 s)", "; ".join(why)


def claims_table(paper: dict, circular: dict) -> list[str]:
    """The report's claims table: each of C1-C9 measured and judged under the paper's measure (phi_mean, the
    paper's regions) and under the circular one (phi_bar, phi_R, the mode rule), side by side."""
    lines = ["| claim | paper | measured, paper's measure (phi_mean) | holds | measured, circular (phi_bar, phi_R) "
             "| holds | why not |", "| --- | --- | --- | --- | --- | --- | --- |"]
    for cid in sorted(CLAIMS):
        (hp, mp_, wp), (hc, mc, wc) = paper[cid], circular[cid]
        why = "; ".join(x for x in ((f"paper's measure: {wp}" if not hp else ""),
                                    (f"circular: {wc}" if not hc else "")) if x)
        lines.append(f"| {cid} | {CLAIMS[cid]} | {mp_} | {'yes' if hp else '**no**'} | "
                     f"{'as the paper' if mc == mp_ else mc} | {'yes' if hc else '**no**'} | {why} |")
    return lines
