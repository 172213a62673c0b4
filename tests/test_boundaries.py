"""Boundaries of phi = 0 located by gradient (issue 4, item 3) on the slice omega = 0.2 pi."""

import math

import numpy as np
import pytest

import mpajax as mp
from mpajax import _stability as st
from mpajax._boundaries import indicator_fn, locate, slice_boundaries, transverse_growth

OMEGA = 0.2 * math.pi
BASE = mp.Params().replace(omega=OMEGA)
# Grid cells of the 201-point sigma axis on [-0.2, 0.2] that the stability grid labels differently
# (docs/stability.md, "Boundaries by gradient"): unstable / stable orbit, orbit / equilibrium.
FLOQUET_CELLS = (-0.076, -0.074)
ONSET_CELLS = (0.002, 0.004)


@pytest.fixture(scope="module")
def floquet():
    return indicator_fn(BASE, "floquet", rtol=1e-10, atol=1e-10)


@pytest.fixture(scope="module")
def floquet_root(floquet):
    return locate(floquet, *FLOQUET_CELLS, tol=1e-9, kind="floquet")


def test_locate_converges_inside_the_bracket_with_newton_steps():
    f = lambda x: (x**3 - 2.0, 3 * x**2)  # noqa: E731
    b = locate(f, 0.0, 3.0, tol=1e-12)
    assert b.converged and b.bracket[0] <= b.value <= b.bracket[1]
    assert abs(b.value - 2 ** (1 / 3)) < 1e-12
    assert b.newton_steps > 0 and b.iterations < 20


def test_locate_survives_a_useless_derivative():
    b = locate(lambda x: (math.tanh(50 * (x - 0.3)), 0.0), -1.0, 1.0, tol=1e-10)  # bisection only
    assert b.converged and abs(b.value - 0.3) < 1e-10 and b.newton_steps == 0


def test_locate_rejects_a_bracket_without_sign_change():
    with pytest.raises(ValueError, match="does not change sign"):
        locate(lambda x: (x**2 + 1.0, 2 * x), -1.0, 1.0)
    with pytest.raises(ValueError, match="two distinct finite"):
        locate(lambda x: (x, 1.0), 1.0, 1.0)


def test_unknown_indicator_or_parameter_is_named():
    with pytest.raises(ValueError, match="unknown indicator 'hopf'"):
        indicator_fn(BASE, "hopf")
    with pytest.raises(mp.ParameterError, match="unknown parameter 'sgima'"):
        indicator_fn(BASE, "floquet", "sgima")


def test_floquet_boundary_lies_between_the_grid_cells_to_tolerance(floquet, floquet_root):
    b = floquet_root
    assert b.converged and b.newton_steps >= 1
    assert FLOQUET_CELLS[0] < b.value < FLOQUET_CELLS[1]
    assert b.bracket[1] - b.bracket[0] <= 2e-9  # far inside the 1e-4
    # the labels it separates (stable: every transverse |mu| < 1): unstable below, stable above
    T = float(st.synchronous_period(BASE.replace(sigma=b.value)))
    lo, hi = (np.exp(floquet(b.value + d)[0] * T) for d in (-1e-6, 1e-6))
    assert lo > 1.0 + st.NEUTRAL and hi < 1.0 - st.NEUTRAL


def test_floquet_slope_from_autodiff_matches_finite_differences(floquet, floquet_root):
    for x in (floquet_root.value, -0.05, -0.12):  # at the root and where the indicator is smooth
        h = 1e-6
        fd = (floquet(x + h)[0] - floquet(x - h)[0]) / (2 * h)
        assert floquet(x)[1] == pytest.approx(fd, rel=1e-6)


def test_floquet_boundary_moves_less_than_tolerance_when_solver_tightens(floquet_root):
    tight = indicator_fn(BASE, "floquet", rtol=1e-12, atol=1e-12)
    b = locate(tight, *FLOQUET_CELLS, tol=1e-9, kind="floquet")
    assert abs(b.value - floquet_root.value) < 1e-8


def test_onset_boundary_is_the_closed_form_root_of_eq9():
    # Eq. 9 on the manifold first has a root where omega = sigma f(P = 2A): g(-pi/2) is affine in sigma.
    f_max = OMEGA - float(st.synchronous_rate(BASE.replace(sigma=1.0), -math.pi / 2))
    b = locate(indicator_fn(BASE, "onset"), *ONSET_CELLS, tol=1e-12, kind="onset")
    assert b.value == pytest.approx(OMEGA / f_max, rel=1e-10)
    stops = [bool(st.has_equilibrium(BASE.replace(sigma=b.value + d))) for d in (-1e-9, 1e-9)]
    assert stops == [False, True]  # orbit below, equilibrium (the oscillators stop) above


def test_slice_boundaries_finds_both_on_a_coarse_slice_through_sigma_0():
    found, grid = slice_boundaries(OMEGA, np.linspace(-0.1, 0.02, 7), BASE, tol=1e-9)
    assert [b.kind for b in found] == ["floquet", "onset"]
    assert all(b.converged for b in found)
    assert found[0].value == pytest.approx(-0.0755650388, abs=1e-8)


def test_prediction_matches_direct_simulation_on_both_sides(floquet, floquet_root):
    for d in (-0.01, 0.01):
        p = BASE.replace(sigma=floquet_root.value + d)
        rate = floquet(floquet_root.value + d)[0]
        direct = transverse_growth(p, t_final=150.0)["growth"]
        assert np.sign(direct) == np.sign(rate) == -np.sign(d)
        assert direct == pytest.approx(rate, rel=0.02)


def test_eigen_indicator_slope_matches_finite_differences():
    # No equilibrium of phi = 0 on the Fig. 6 plane is unstable (docs/stability.md), so the eigen indicator
    # has no root there; its value and derivative are still pinned.
    f = indicator_fn(BASE, "eigen")
    v, g = f(0.1)
    h = 1e-6
    assert g == pytest.approx((f(0.1 + h)[0] - f(0.1 - h)[0]) / (2 * h), rel=1e-6)
    _, along, _, rate, _, _ = st._equilibrium(BASE.replace(sigma=0.1))  # what stability() reports
    assert v == pytest.approx(max(float(rate), float(along.real)), rel=1e-12)
    assert v < 0
