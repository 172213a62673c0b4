"""The labels of a sweep cell, pure NumPy functions of its stored metrics (docs/labels.md).

Three labellings of the same cells, each with its own names so that none can be read as another:

- the paper's regions (``region``: I, II, IIIa, IIIb from the paper's own measure, the plain mean phi_mean, as in
  Fig. 6a; ``amp_region``: i-iv of Fig. 6b). Every summary reports the paper's regions by these names.
- the mode rule (``mode``) on the circular mean phi_bar and the resultant length phi_R: diverged, stopped,
  irregular, and the locked states by the phase they lock to: in-phase (phi_bar near 0), quadrature (near
  pi/2 or 3 pi/2), anti-phase (near pi, steady speeds) and anti-phase-alternating (near pi, the oscillators
  alternate). The claims' circular-measure column reads it.
- the motion label (``motion``), which splits the mode rule's irregular cells by what phi does.

Each rule is applied in its order; the first that matches labels the cell. The thresholds are _metrics'.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ._metrics import ALTERNATING, AMP_REST, DRIFT, LOCKED_R, PEAK_SPREAD, REST_SWING, STOP_SPEED
from ._results import MAX_STEPS_RESULT, NO_DIVERGENCE, SUCCESSFUL

if TYPE_CHECKING:
    from collections.abc import Mapping

    from numpy.typing import ArrayLike

__all__ = ["MODE_NAMES", "LOCKED_MODES", "MODE_RULE", "MOTION_NAMES", "MOTION_RULE", "classify_mode",
           "classify_motion", "mode_code", "motion_of_irregular", "REGION_NAMES", "REGION_RULE", "AMP_REGION_NAMES",
           "AMP_REGION_RULE", "classify_region", "classify_amp_region", "mode_names_of", "MODE_OF_REGION",
           "label_counts", "out_of_steps_mask"]

LOCKED_MODES = ("in-phase", "quadrature", "anti-phase", "anti-phase-alternating")
# A name's code is its index (files store both); names are only ever appended.
MODE_NAMES = ("diverged", "stopped", "irregular", *LOCKED_MODES, "out-of-steps")

# The mode rule's label for each of the paper's regions read through the circular measure (the claims'
# circular column). Sweep files of mpajax 0.1.0 store these region names for the mode rule's codes, which are
# the same: such a file reads with MODE_NAMES (``mode_names_of``).
MODE_OF_REGION = {"I": "in-phase", "II": "quadrature", "IIIa": "anti-phase", "IIIb": "anti-phase-alternating"}


MODE_RULE = (
    ("diverged", "divergence cause != none, or the solver failed, or a window metric is not finite"),
    ("stopped", f"Eq. 9 over the whole window: max |phi_i'| < {STOP_SPEED:g} rad/s and theta swing < "
                f"{REST_SWING:g} rad"),
    ("irregular", f"phi not locked (phi_R < {LOCKED_R}) or theta peaks not period-1 "
                  f"(peak_spread > {PEAK_SPREAD} with swing >= {REST_SWING} rad)"),
    ("in-phase", "locked, phi_bar within pi/4 of 0 (or 2 pi)"),
    ("quadrature", "locked, phi_bar within pi/4 of pi/2 or of 3 pi/2"),
    ("anti-phase", f"locked, phi_bar within pi/4 of pi, alternation < {ALTERNATING} (steady speeds, Fig. 8a)"),
    ("anti-phase-alternating", f"locked, phi_bar within pi/4 of pi, alternation >= {ALTERNATING} "
                               "(alternating, Fig. 8b)"),
    ("out-of-steps", "the solver ran out of steps (result max_steps_reached) before t_final: not a divergence; "
                  "rerun with a larger --max-steps"),
)


# A label beside the mode rule that no claim check reads: it splits the mode rule's "irregular" by what the
# phase difference does (docs/labels.md, "Motion label").
MOTION_NAMES = ("diverged", "stopped", "locked", "drifting", "multi-peak", "bounded", "out-of-steps")


MOTION_RULE = (
    ("diverged", "as the mode rule"),
    ("stopped", "as the mode rule"),
    ("locked", f"the mode rule's {', '.join(LOCKED_MODES)} (phi_R >= {LOCKED_R}, theta period-1)"),
    ("drifting", "|phi(end) - phi(start)| = |speed1 - speed2| x window length >= 2 pi: phi slips a full turn"),
    ("multi-peak", f"theta peaks not period-1 (peak_spread > {PEAK_SPREAD}, swing >= {REST_SWING} rad): "
                   "period-n, quasi-periodic or chaotic (the Lyapunov map tells which)"),
    ("bounded", f"phi_R < {LOCKED_R} with less than a full turn of slip and theta period-1: a periodic motion "
                "whose phase difference swings widely about its mean"),
    ("out-of-steps", "as the mode rule"),
)


def mode_names_of(names) -> tuple[str, ...]:
    """The mode rule's names for a file's stored ``mode_names`` (those of mpajax 0.1.0 read as MODE_NAMES)."""
    return tuple(MODE_OF_REGION.get(str(n), str(n)) for n in np.asarray(names).ravel())


def mode_code(name: str) -> int:
    return MODE_NAMES.index(name)


def out_of_steps_mask(m: Mapping) -> np.ndarray:
    """Cells whose solve ran out of steps (in files of versions without this label, stored with divergence
    solver_failure)."""
    return np.asarray(m["result"]) == MAX_STEPS_RESULT


def classify_mode(m: dict) -> np.ndarray:
    """int8 codes into MODE_NAMES from arrays of per-cell metrics (any common shape)."""
    phi_bar = np.asarray(m["phi_bar"], dtype=float)
    keys = ("phi_bar", "phi_R", "amplitude", "swing", "alternation", "peak_spread")
    finite = np.all([np.isfinite(np.asarray(m[k], dtype=float)) for k in keys], axis=0)
    out_of_steps = out_of_steps_mask(m)
    diverged = ~out_of_steps & ((np.asarray(m["divergence"]) != NO_DIVERGENCE)
                                | (np.asarray(m["result"]) != SUCCESSFUL) | ~finite)
    with np.errstate(invalid="ignore"):
        irregular = (np.asarray(m["phi_R"]) < LOCKED_R) | (
            (np.asarray(m["peak_spread"]) > PEAK_SPREAD) & (np.asarray(m["swing"]) >= REST_SWING))
        quarter = np.mod(np.rint(np.nan_to_num(phi_bar) / (np.pi / 2)), 4).astype(int)  # nearest k pi/2
        alternating = np.asarray(m["alternation"]) >= ALTERNATING
    code = np.select(
        [out_of_steps, diverged, np.asarray(m["stopped"], dtype=bool), irregular, quarter == 0,
         (quarter == 1) | (quarter == 3), alternating],
        [mode_code(n) for n in ("out-of-steps", "diverged", "stopped", "irregular", "in-phase", "quadrature",
                                "anti-phase-alternating")],
        default=mode_code("anti-phase"))
    return code.astype(np.int8)


def classify_motion(m: dict, window_s: float) -> np.ndarray:
    """int8 codes into MOTION_NAMES from the per-cell metrics and the window length (s).

    Cells the mode rule calls irregular become drifting, multi-peak or bounded; every other cell keeps
    its mode (the LOCKED_MODES -> locked).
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
        [mode == mode_code("out-of-steps"), mode == mode_code("diverged"), mode == mode_code("stopped"), ~irregular,
         slip >= DRIFT, multi],
        [names.index(n) for n in ("out-of-steps", "diverged", "stopped", "locked", "drifting", "multi-peak")],
        default=names.index("bounded"))
    return code.astype(np.int8)


def motion_of_irregular(mode, motion) -> dict[str, int]:
    """How many of the mode rule's irregular cells the motion label calls bounded, multi-peak, drifting."""
    irr = np.asarray(mode) == mode_code("irregular")
    return {n: int((np.asarray(motion)[irr] == MOTION_NAMES.index(n)).sum()) for n in ("bounded", "multi-peak",
                                                                                         "drifting")}


# The paper's own regions (Sec. 3.2-3.3, Fig. 6a), read through its own measure, the plain mean phi_mean
# (docs/labels.md, "The paper's regions").
REGION_NAMES = ("diverged", "I", "II", "IIIa", "IIIb", "other", "out-of-steps")

REGION_RULE = (
    ("diverged", "as the mode rule"),
    ("I", "phi_mean within pi/4 of 0 or of 2 pi ('0 rad or 2 pi rad'; a phase pinned at 0 reads 0)"),
    ("II", "phi_mean within pi/4 of pi/2 (stays at the initial pi/2)"),
    ("IIIa", f"phi_mean within pi/4 of pi, alternation < {ALTERNATING}: steady oscillator speeds (Fig. 8a)"),
    ("IIIb", f"phi_mean within pi/4 of pi, alternation >= {ALTERNATING}: the oscillators alternate (Fig. 8b)"),
    ("other", "phi_mean within pi/4 of 3 pi/2 (a value the paper names no region for)"),
    ("out-of-steps", "as the mode rule"),
)

AMP_REGION_NAMES = ("diverged", "i", "ii", "iii", "iv", "none", "out-of-steps")

AMP_REGION_RULE = (
    ("diverged", "as the mode rule (the paper's hatched band)"),
    ("none", "omega <= 0: the paper describes regions i-iv for omega > 0 only"),
    ("ii", f"|amplitude| < {AMP_REST} rad: the pendulum at rest ('0 rad')"),
    ("iv", "moving, and a diverged cell lies at larger sigma on the same omega row: 'beyond the region where "
           "the pendulum motion diverges' as sigma decreases"),
    ("iii", "moving, a ii cell at larger sigma on the row and no diverged cell there: after ii as sigma decreases"),
    ("i", "moving, neither a ii nor a diverged cell at larger sigma: before ii as sigma decreases"),
    ("out-of-steps", "as the mode rule"),
)


def region_code(name: str) -> int:
    return REGION_NAMES.index(name)


def classify_region(m: dict) -> np.ndarray:
    """int8 codes into REGION_NAMES: the paper's Fig. 6a regions from phi_mean (any common shape).

    A cell that is not diverged needs a finite phi_mean (a file of a version without it has none: rerun it)."""
    pm = np.asarray(m["phi_mean"], dtype=float)
    mode = classify_mode(m)
    diverged, out_of_steps = mode == mode_code("diverged"), mode == mode_code("out-of-steps")
    if np.any(~diverged & ~out_of_steps & ~np.isfinite(pm)):
        raise ValueError("region: phi_mean is missing (NaN) on cells that did not diverge; a sweep written "
                         "before phi_mean existed has none: rerun it")
    with np.errstate(invalid="ignore"):
        quarter = np.mod(np.rint(np.nan_to_num(pm) / (np.pi / 2)), 4).astype(int)  # nearest k pi/2, 2 pi -> 0
        alternating = np.asarray(m["alternation"]) >= ALTERNATING
    code = np.select(
        [out_of_steps, diverged, quarter == 0, quarter == 1, (quarter == 2) & ~alternating, quarter == 2],
        [region_code("out-of-steps"), region_code("diverged"), region_code("I"), region_code("II"), region_code("IIIa"),
         region_code("IIIb")],
        default=region_code("other"))
    return code.astype(np.int8)


def classify_amp_region(m: dict, omega: ArrayLike, sigma: ArrayLike) -> np.ndarray:
    """int8 codes into AMP_REGION_NAMES: the paper's Fig. 6b regions i-iv on a (..., omega, sigma) grid.

    Each omega > 0 row is read as the paper reads it, with sigma decreasing: a moving cell is i before the
    row's first cell at rest (ii), iii after it, iv after a diverged cell."""
    omega, sigma = np.asarray(omega, dtype=float), np.asarray(sigma, dtype=float)
    amp = np.asarray(m["amplitude"], dtype=float)
    if amp.shape[-2:] != (omega.size, sigma.size):
        raise ValueError(f"amplitude shape {amp.shape} does not end in (omega, sigma) = ({omega.size}, {sigma.size})")
    mode = classify_mode(m)
    diverged, out_of_steps = mode == mode_code("diverged"), mode == mode_code("out-of-steps")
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
        [names.index(n) for n in ("out-of-steps", "diverged", "none", "ii", "iv", "iii")], default=names.index("i"))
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
    res["diverged"] = (np.asarray(res["divergence"]) != NO_DIVERGENCE) & ~out_of_steps_mask(res)
    res["mode"] = classify_mode(res)
    res["motion"] = classify_motion(res, window_s)
    res["mode_names"], res["motion_names"] = np.array(MODE_NAMES), np.array(MOTION_NAMES)
    return add_regions(res)


# The labellings a summary reports, each under its own name: the paper's regions first.
SUMMARY_LABELS = {"regions": "region", "amp_regions": "amp_region", "modes": "mode", "motion": "motion"}


def label_counts(res: Mapping) -> dict[str, dict[str, int]]:
    """Cells per label of a sweep (``sweep``'s result or ``load_sweep``'s): {"regions": the paper's regions
    (I, II, IIIa, IIIb, ...), "amp_regions": i-iv, "modes": the mode rule's labels, "motion": the motion label},
    each {name: cells} for the names that occur, in code order; a labelling the sweep lacks is left out."""
    out = {}
    for what, key in SUMMARY_LABELS.items():
        if key not in res:
            continue
        names = (mode_names_of(res["mode_names"]) if key == "mode" else
                 [str(x) for x in np.asarray(res[f"{key}_names"]).ravel()])
        codes, n = np.unique(np.asarray(res[key]), return_counts=True)
        out[what] = {names[c]: int(k) for c, k in zip(codes, n, strict=True)}
    return out
