"""Solver accuracy: tolerance convergence and agreement with scipy's DOP853."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import mpajax as mp

CASES = [("fig5", "linear"), ("fig5", "conservation"), ("exp16", "linear"), ("fig9", "conservation")]


@pytest.mark.parametrize("name,model", CASES)
def test_tolerance_convergence(name, model):
    """Default tolerances (rtol 1e-8, atol 1e-9) vs 100x tighter over 10 s.

    Measured (calibrated defaults): max state difference 2.0e-8..1.2e-7 (rad, rad/s) on these cases.
    Bound 1e-5: the error
    of a tolerance-controlled solve grows with the steps taken (~1e3 here) and with the flow's
    stretching over 10 s; 1e-5 rad is far below anything a figure or metric can resolve and 80x
    above what we measured.
    """
    p, _ = mp.preset(name)
    p = p.replace(tension_model=model)
    a = mp.simulate(p, 10.0)
    b = mp.simulate(p, 10.0, rtol=1e-10, atol=1e-11)
    assert not bool(a.diverged)
    assert np.max(np.abs(np.asarray(a.y) - np.asarray(b.y))) < 1e-5


@pytest.mark.parametrize("name,model", CASES[:2])
def test_matches_scipy_dop853(name, model):
    """An independent integrator on the NumPy path of the same vector field (tight tolerances)."""
    p, _ = mp.preset(name)
    p = p.replace(tension_model=model)
    ref = mp.simulate(p, 5.0, rtol=1e-11, atol=1e-12)
    coeffs = tuple(float(c) for c in mp.linear_coefficients(p.mpa))
    r = solve_ivp(lambda t, y: mp.vector_field(t, y, p, coeffs), (0.0, 5.0), np.asarray(mp.initial_state(p)),
                  method="DOP853", rtol=1e-12, atol=1e-12, t_eval=np.asarray(ref.t))
    assert r.success
    np.testing.assert_allclose(r.y.T, np.asarray(ref.y), atol=1e-7)
