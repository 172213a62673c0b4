"""Eqs. 10-18: the conservation-law model and its linear approximation."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mpajax as mp


def mpa(**kw):
    return mp.MPA(**kw)


def test_braid_relation_and_unstrained_rest():
    a = mpa()
    assert float(a.b**2) == pytest.approx(float(a.L0**2 + (a.n * math.pi * a.D0) ** 2), rel=1e-14)
    assert abs(float(mp.G2(a, jnp.asarray(a.L0)))) < 1e-9  # N; the rubber is unstrained at L0
    assert abs(float(mp.strain_energy_density(a, jnp.asarray(a.L0)))) < 1e-9


def test_G1_is_bladder_volume_slope():
    a = mpa()

    def Vb(L):  # cylinder of diameter D = sqrt(b^2 - L^2) / (n pi)
        D2 = (a.b**2 - L**2) / (a.n * math.pi) ** 2
        return math.pi * D2 * L / 4

    for L in np.linspace(0.2, 0.32, 7):
        np.testing.assert_allclose(float(jax.grad(Vb)(jnp.asarray(L))), float(mp.G1(a, jnp.asarray(L))),
                                   rtol=1e-12)


@pytest.mark.parametrize("C1,C2", [(1e5, 0.0), (0.0, 2e4), (3e5, 5e4)])
def test_G2_closed_form_is_Vr_dW_dL(C1, C2):
    """Eq. 16 as printed equals V_r dW/dL of the Mooney-Rivlin energy (Eq. 11's derivation)."""
    a = mpa(C1=C1, C2=C2)
    for L in np.linspace(0.22, 0.325, 9):
        L = jnp.asarray(L)
        dW = jax.grad(lambda x: mp.strain_energy_density(a, x))(L)
        np.testing.assert_allclose(float(mp.G2(a, L)), float(a.Vr * dW), rtol=1e-10, atol=1e-9)


@pytest.mark.parametrize("angle", [18.0, 25.0, 32.0])
def test_S_coefficients_match_design_closed_forms(angle):
    """docs/model.md: S1 = -G1 + L~ G1', S2 = -G1', S3 = G2', S4 = G2 - L~ G2' at L~ = L0.

    G1' = -6 L / (4 pi n^2) by hand; G2' by a 4th-order central difference of Eq. 16.
    """
    a = mpa(braid_angle=math.radians(angle), C1=2e5, C2=3e4)
    Lt = float(a.L0)
    g1 = (a.b**2 - 3 * Lt**2) / (4 * math.pi * a.n**2)
    dg1 = -6 * Lt / (4 * math.pi * a.n**2)
    h = 1e-5

    def G2(L):
        return float(mp.G2(a, jnp.asarray(L)))

    dg2 = (-G2(Lt + 2 * h) + 8 * G2(Lt + h) - 8 * G2(Lt - h) + G2(Lt - 2 * h)) / (12 * h)
    S1, S2, S3, S4 = (float(s) for s in mp.linear_coefficients(a))
    np.testing.assert_allclose(S1, -g1 + Lt * dg1, rtol=1e-12)
    np.testing.assert_allclose(S2, -dg1, rtol=1e-12)
    np.testing.assert_allclose(S3, dg2, rtol=1e-7)
    np.testing.assert_allclose(S4, G2(Lt) - Lt * dg2, rtol=1e-7, atol=1e-6)


@pytest.mark.parametrize("P", [0.0, 5e4, 2e5])
def test_linear_model_is_tangent_to_conservation_model(P):
    a_lin, a_con = mpa(tension_model="linear"), mpa(tension_model="conservation")
    L0 = jnp.asarray(float(a_lin.L0))
    P, v = jnp.asarray(P), jnp.asarray(0.013)
    f_lin = mp.tension(a_lin, P, L0, v)
    f_con = mp.tension(a_con, P, L0, v)
    np.testing.assert_allclose(float(f_lin), float(f_con), rtol=1e-12, atol=1e-9)
    for arg in (1, 2):  # slope in L and in v
        d_lin = jax.grad(lambda *x: mp.tension(a_lin, *x), argnums=arg)(P, L0, v)
        d_con = jax.grad(lambda *x: mp.tension(a_con, *x), argnums=arg)(P, L0, v)
        np.testing.assert_allclose(float(d_lin), float(d_con), rtol=1e-12, atol=1e-9)
    # and the two part ways away from L0 (second order): the approximation is not the model
    L = L0 * 0.9
    assert abs(float(mp.tension(a_lin, P, L, v) - mp.tension(a_con, P, L, v))) > 1e-3


def test_pressure_contracts_below_magic_angle():
    """At L0, f = -P G1(L0) > 0: pressure pulls (braid angle < 54.7 deg)."""
    a = mpa()
    assert float(mp.conservation_tension(a, 1e5, a.L0, 0.0)) > 0


def test_slack_clamps_at_zero():
    a = mpa(slack=True)
    L = jnp.linspace(0.25, 0.32, 50)
    f = mp.tension(a, jnp.asarray(0.0), L, jnp.asarray(0.0))
    f_taut = mp.tension(mpa(), jnp.asarray(0.0), L, jnp.asarray(0.0))
    assert float(f.min()) == 0.0 and float(f_taut.min()) < 0  # it matters on this range
    np.testing.assert_array_equal(np.asarray(f), np.maximum(np.asarray(f_taut), 0.0))


def test_numpy_and_jax_tension_agree():
    a = mpa(tension_model="conservation")
    rng = np.random.default_rng(1)
    P, L, v = rng.uniform(0, 2e5, 30), rng.uniform(0.25, 0.32, 30), rng.uniform(-0.3, 0.3, 30)
    f_np = mp.tension(a, P, L, v)
    assert isinstance(f_np, np.ndarray)
    f_j = mp.tension(a, jnp.asarray(P), jnp.asarray(L), jnp.asarray(v))
    np.testing.assert_allclose(f_np, np.asarray(f_j), rtol=1e-13)
