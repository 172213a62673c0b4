"""The written mode rule of a sweep cell (docs/sweep.md, "Mode rule").

A pure NumPy function of the stored per-cell metrics, applied in this order; the first rule that
matches labels the cell. Thresholds are fixed here, once, and were not tuned to the paper's maps.
"""

from __future__ import annotations

import numpy as np

# the thresholds live in _metrics, once (REST_SWING: below it the peak test is noise)
from ._metrics import ALTERNATING, DRIFT, LOCKED_R, PEAK_SPREAD, REST_SWING

__all__ = ["MODE_NAMES", "MODE_RULE", "MOTION_NAMES", "MOTION_RULE", "classify_mode", "classify_motion", "mode_code",
           "motion_of_irregular", "REGION_NAMES", "REGION_RULE", "AMP_REGION_NAMES", "AMP_REGION_RULE",
           "classify_region", "classify_amp_region"]

# A name's code is its index (files store both); names are only ever appended.
MODE_NAMES = ("diverged", "stopped", "irregular", "I", "II", "IIIa", "IIIb", "max_steps")
# The stored ``result`` code of a solve that ran out of steps (_results.MAX_STEPS_RESULT; checked by
# tests/test_results.py): written here so that labelling a file needs no solver import.
MAX_STEPS_RESULT = 1


MODE_RULE = (
    ("max_steps", "the solver ran out of steps (result max_steps_reached) before t_final: not a divergence; "
                  "rerun with a larger --max-steps"),
    ("diverged", "divergence cause != none, or the solver failed, or a window metric is not finite"),
    ("stopped", "Eq. 9 over the whole window: max |phi_i'| < 1e-2 rad/s and theta swing < 1e-3 rad"),
    ("irregular", f"phi not locked (phi_R < {LOCKED_R}) or theta peaks not period-1 "
                  f"(peak_spread > {PEAK_SPREAD} with swing >= {REST_SWING} rad)"),
    ("I", "locked, phi_bar within pi/4 of 0 (or 2 pi)"),
    ("II", "locked, phi_bar within pi/4 of pi/2 or of 3 pi/2"),
    ("IIIa", f"locked, phi_bar within pi/4 of pi, alternation < {ALTERNATING} (steady speeds, Fig. 8a)"),
    ("IIIb", f"locked, phi_bar within pi/4 of pi, alternation >= {ALTERNATING} (alternating, Fig. 8b)"),
)


# A second, independent label of the same cells, added after the maps were seen: it splits the mode
# rule's "irregular" (which stays as it was fixed) by what the phase difference does, so that no claim
# check reads it. docs/sweep.md, "Motion label".
MOTION_NAMES = ("diverged", "stopped", "locked", "drifting", "multi-peak", "bounded", "max_steps")


MOTION_RULE = (
    ("max_steps", "as the mode rule"),
    ("diverged", "as the mode rule"),
    ("stopped", "as the mode rule"),
    ("locked", "the mode rule's I, II, IIIa or IIIb (phi_R >= 0.8, theta period-1)"),
    ("drifting", "|phi(end) - phi(start)| = |speed1 - speed2| x window length >= 2 pi: phi slips a full turn"),
    ("multi-peak", f"theta peaks not period-1 (peak_spread > {PEAK_SPREAD}, swing >= {REST_SWING} rad): "
                   "period-n, quasi-periodic or chaotic (the Lyapunov map tells which)"),
    ("bounded", f"phi_R < {LOCKED_R} with less than a full turn of slip and theta period-1: a periodic motion "
                "whose phase difference swings widely about its mean"),
)


def mode_code(name: str) -> int:
    return MODE_NAMES.index(name)


def out_of_steps_mask(m: dict) -> np.ndarray:
    """Cells whose solve ran out of steps (in files written before this label, stored with divergence
    solver_failure)."""
    return np.asarray(m["result"]) == MAX_STEPS_RESULT


def classify_mode(m: dict) -> np.ndarray:
    """int8 codes into MODE_NAMES from arrays of per-cell metrics (any common shape)."""
    phi_bar = np.asarray(m["phi_bar"], dtype=float)
    keys = ("phi_bar", "phi_R", "amplitude", "swing", "alternation", "peak_spread")
    finite = np.all([np.isfinite(np.asarray(m[k], dtype=float)) for k in keys], axis=0)
    out_of_steps = out_of_steps_mask(m)
    diverged = ~out_of_steps & ((np.asarray(m["divergence"]) != 0) | (np.asarray(m["result"]) != 0) | ~finite)
    with np.errstate(invalid="ignore"):
        irregular = (np.asarray(m["phi_R"]) < LOCKED_R) | (
            (np.asarray(m["peak_spread"]) > PEAK_SPREAD) & (np.asarray(m["swing"]) >= REST_SWING))
        quarter = np.mod(np.rint(np.nan_to_num(phi_bar) / (np.pi / 2)), 4).astype(int)  # nearest k pi/2
        alternating = np.asarray(m["alternation"]) >= ALTERNATING
    code = np.select(
        [out_of_steps, diverged, np.asarray(m["stopped"], dtype=bool), irregular, quarter == 0,
         (quarter == 1) | (quarter == 3), alternating],
        [mode_code(n) for n in ("max_steps", "diverged", "stopped", "irregular", "I", "II", "IIIb")],
        default=mode_code("IIIa"))
    return code.astype(np.int8)


def classify_motion(m: dict, window_s: float) -> np.ndarray:
    """int8 codes into MOTION_NAMES from the per-cell metrics and the window length (s).

    Cells the mode rule calls irregular become drifting, multi-peak or bounded; every other cell keeps
    its mode (I..IIIb -> locked).
    """
    if not (np.isfinite(window_s) and window_s > 0):
        raise ValueError(f"window length {window_s!r} s must be a finite number > 0")
    mode = classify_mode(m)
    names = MOTION_NAMES
    with np.errstate(invalid="ignore"):
        slip = np.abs(np.asarray(m["speed1"], dtype=float) - np.asarray(m["speed2"], dtype=float)) * window_s
        multi = (np.asarray(m["peak_spread"]) > PEAK_SPREAD) & (np.asarray(m["swing"]) >= REST_SWING)
    irregular = mode == mode_code("irregular")
    code = np.select(
        [mode == mode_code("max_steps"), mode == mode_code("diverged"), mode == mode_code("stopped"), ~irregular,
         slip >= DRIFT, multi],
        [names.index(n) for n in ("max_steps", "diverged", "stopped", "locked", "drifting", "multi-peak")],
        default=names.index("bounded"))
    return code.astype(np.int8)


def motion_of_irregular(mode, motion) -> dict[str, int]:
    """How many of the mode rule's irregular cells the motion label calls bounded, multi-peak, drifting."""
    irr = np.asarray(mode) == mode_code("irregular")
    return {n: int((np.asarray(motion)[irr] == MOTION_NAMES.index(n)).sum()) for n in ("bounded", "multi-peak",
                                                                                         "drifting")}


# The paper's own regions (Sec. 3.2-3.3, Fig. 6), read through its own measure, the plain mean phi_mean.
# A third label beside the mode rule and the motion label (both stay as they are). Written down in
# docs/sweep.md ("The paper's regions") before any map was drawn with it.
REGION_NAMES = ("diverged", "I", "II", "IIIa", "IIIb", "other", "max_steps")

REGION_RULE = (
    ("max_steps", "as the mode rule"),
    ("diverged", "as the mode rule"),
    ("I", "phi_mean within pi/4 of 0 or of 2 pi ('0 rad or 2 pi rad'; a phase pinned at 0 reads 0)"),
    ("II", "phi_mean within pi/4 of pi/2 (stays at the initial pi/2)"),
    ("IIIa", f"phi_mean within pi/4 of pi, alternation < {ALTERNATING}: steady oscillator speeds (Fig. 8a)"),
    ("IIIb", f"phi_mean within pi/4 of pi, alternation >= {ALTERNATING}: the oscillators alternate (Fig. 8b)"),
    ("other", "phi_mean within pi/4 of 3 pi/2 (a value the paper names no region for)"),
)

AMP_REGION_NAMES = ("diverged", "i", "ii", "iii", "iv", "none", "max_steps")
AMP_REST = 0.02  # rad: |amplitude| below this reads as the paper's "0 rad" (region ii)

AMP_REGION_RULE = (
    ("max_steps", "as the mode rule"),
    ("diverged", "as the mode rule (the paper's hatched band)"),
    ("none", "omega <= 0: the paper describes regions i-iv for omega > 0 only"),
    ("ii", f"|amplitude| < {AMP_REST} rad: the pendulum at rest ('0 rad')"),
    ("iv", "moving, and a diverged cell lies at larger sigma on the same omega row: 'beyond the region where "
           "the pendulum motion diverges' as sigma decreases"),
    ("iii", "moving, a ii cell at larger sigma on the row and no diverged cell there: after ii as sigma decreases"),
    ("i", "moving, neither a ii nor a diverged cell at larger sigma: before ii as sigma decreases"),
)


def region_code(name: str) -> int:
    return REGION_NAMES.index(name)


def classify_region(m: dict) -> np.ndarray:
    """int8 codes into REGION_NAMES: the paper's Fig. 6a regions from phi_mean (any common shape).

    A cell that is not diverged needs a finite phi_mean (a file written before phi_mean has none: rerun it)."""
    pm = np.asarray(m["phi_mean"], dtype=float)
    mode = classify_mode(m)
    diverged, out_of_steps = mode == mode_code("diverged"), mode == mode_code("max_steps")
    if np.any(~diverged & ~out_of_steps & ~np.isfinite(pm)):
        raise ValueError("region: phi_mean is missing (NaN) on cells that did not diverge; a sweep written "
                         "before phi_mean existed has none: rerun it")
    with np.errstate(invalid="ignore"):
        quarter = np.mod(np.rint(np.nan_to_num(pm) / (np.pi / 2)), 4).astype(int)  # nearest k pi/2, 2 pi -> 0
        alternating = np.asarray(m["alternation"]) >= ALTERNATING
    code = np.select(
        [out_of_steps, diverged, quarter == 0, quarter == 1, (quarter == 2) & ~alternating, quarter == 2],
        [region_code("max_steps"), region_code("diverged"), region_code("I"), region_code("II"), region_code("IIIa"),
         region_code("IIIb")],
        default=region_code("other"))
    return code.astype(np.int8)


def classify_amp_region(m: dict, omega, sigma) -> np.ndarray:
    """int8 codes into AMP_REGION_NAMES: the paper's Fig. 6b regions i-iv on a (..., omega, sigma) grid.

    Each omega > 0 row is read as the paper reads it, with sigma decreasing: a moving cell is i before the
    row's first cell at rest (ii), iii after it, iv after a diverged cell."""
    omega, sigma = np.asarray(omega, dtype=float), np.asarray(sigma, dtype=float)
    amp = np.asarray(m["amplitude"], dtype=float)
    if amp.shape[-2:] != (omega.size, sigma.size):
        raise ValueError(f"amplitude shape {amp.shape} does not end in (omega, sigma) = ({omega.size}, {sigma.size})")
    mode = classify_mode(m)
    diverged, out_of_steps = mode == mode_code("diverged"), mode == mode_code("max_steps")
    with np.errstate(invalid="ignore"):
        rest = ~diverged & ~out_of_steps & (np.abs(amp) < AMP_REST)
    order = np.argsort(-sigma, kind="stable")  # sigma decreasing along the last axis
    inv = np.argsort(order, kind="stable")

    def seen_before(x):  # True where some cell at strictly larger sigma on the row has x
        xs = x[..., order].astype(int)
        before = np.cumsum(xs, axis=-1) - xs
        return (before > 0)[..., inv]

    names = AMP_REGION_NAMES
    code = np.select(
        [out_of_steps, diverged, np.broadcast_to(omega[:, None] <= 0, amp.shape), rest, seen_before(diverged),
         seen_before(rest)],
        [names.index(n) for n in ("max_steps", "diverged", "none", "ii", "iv", "iii")], default=names.index("i"))
    return code.astype(np.int8)


def add_regions(res: dict) -> dict:
    """The paper's region labels (region, amp_region and their names) from a sweep's metrics, in place."""
    res["region"] = classify_region(res)
    res["amp_region"] = classify_amp_region(res, res["omega"], res["sigma"])
    res["region_names"], res["amp_region_names"] = np.array(REGION_NAMES), np.array(AMP_REGION_NAMES)
    return res


def label_sweep(res: dict, window_s: float) -> dict:
    """Every label a sweep file holds, from its metrics, in place (returns ``res``): diverged, the mode rule,
    the motion label over a window of ``window_s`` s, the paper's regions, and the name lists. The one labelling
    that ``sweep``, the claims and the calibration scripts use."""
    res["diverged"] = (np.asarray(res["divergence"]) != 0) & ~out_of_steps_mask(res)
    res["mode"] = classify_mode(res)
    res["motion"] = classify_motion(res, window_s)
    res["mode_names"], res["motion_names"] = np.array(MODE_NAMES), np.array(MOTION_NAMES)
    return add_regions(res)
