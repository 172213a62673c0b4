"""The claim measurements behave on signals whose answer is known."""

import numpy as np
import pytest

import mpajax as mp
from mpajax._claims import _recurrence, claim_checks, claim_conditions, run_features


def test_recurrence_detects_periodicity():
    t = np.arange(0, 80.001, 0.01)
    periodic = np.stack([np.sin(2 * np.pi * 0.7 * t), np.cos(2 * np.pi * 1.4 * t)], 1)
    assert _recurrence(t, periodic) < 1e-2
    rng = np.random.default_rng(0)
    assert _recurrence(t, rng.standard_normal((t.size, 2))) > 0.5


def test_stopped_run_satisfies_c4_measurements():
    """fig9 (sigma = 0.05) with the defaults: features computed from a real run agree with Eq. 9."""
    p, _ = mp.preset("fig9")
    sol = mp.simulate(p, 80.0)
    f = run_features(sol.t, sol.y, p)
    assert not f["diverged"]
    assert abs(f["speed1"]) < 1e-6 and f["eq9_residual"] < 1e-6  # at rest: omega = sigma f cos(theta)
    div = {"diverged": True}
    out = claim_checks(div, div, f, float(p.controller.A))
    assert out["C1"] is False and out["C2"] is False and out["C3"] is False and out["C4"] is True


def test_calibrated_defaults_reproduce_documented_claims():
    """docs/calibration.md: with the defaults (linear model) C1-C4 hold under the paper's measure (phi_mean); under
    the circular one C2 does not, because fig7's phase swings widely (phi_R ~ 0.2) while its plain mean is ~pi."""
    feats = {}
    for name in ("fig5", "fig7", "fig9"):
        p, _ = mp.preset(name)
        sol = mp.simulate(p, 80.0)
        feats[name] = run_features(sol.t, sol.y, p)
    A = float(mp.Params().controller.A)
    assert claim_checks(feats["fig5"], feats["fig7"], feats["fig9"], A) == {"C1": True, "C2": True, "C3": True,
                                                                           "C4": True}
    got = claim_checks(feats["fig5"], feats["fig7"], feats["fig9"], A, measure="circular")
    assert got == {"C1": True, "C2": False, "C3": True, "C4": True}
    conds = claim_conditions(feats["fig5"], feats["fig7"], feats["fig9"], A, measure="circular")
    assert not conds["C2"]["phi locked (phi_R > 0.8)"] and conds["C2"]["amplitude larger than C1's"]
    with pytest.raises(ValueError, match="measure 'plain'"):
        claim_conditions(feats["fig5"], feats["fig7"], feats["fig9"], A, measure="plain")
