"""Eqs. 2-4: geometry of the antagonistic pair."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mpajax as mp


def test_rest_lengths_equal_natural_length():
    pend = mp.Pendulum()
    L1, L2 = mp.mpa_lengths(pend, jnp.asarray(0.0))
    assert abs(float(L1) - 0.300) < 1e-4 and abs(float(L2) - 0.300) < 1e-4  # Table 1 closes to 0.1 mm


@pytest.mark.parametrize("seed", range(3))
def test_contraction_velocity_is_minus_length_rate(seed):
    """Eq. 4 is v_i = -dL_mi/dt: autodiff of Eq. 3 (corrected for MPA2) times theta_dot."""
    pend = mp.Pendulum()
    rng = np.random.default_rng(seed)
    for theta, theta_dot in rng.uniform([-np.pi / 2, -5], [np.pi / 2, 5], size=(20, 2)):
        theta = jnp.asarray(theta)
        dL1, dL2 = jax.jacfwd(lambda th: jnp.stack(mp.mpa_lengths(pend, th)))(theta)
        v1, v2 = mp.contraction_velocities(pend, theta, jnp.asarray(theta_dot))
        np.testing.assert_allclose(float(dL1 * theta_dot), -float(v1), rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(float(dL2 * theta_dot), -float(v2), rtol=1e-12, atol=1e-15)


def test_moment_arms_do_virtual_work():
    """Eq. 1/2: the torque of tension f_i is -f_i dL_mi/dtheta (the pair does work f v)."""
    pend = mp.Pendulum()
    for theta in np.linspace(-1.4, 1.4, 15):
        theta = jnp.asarray(theta)
        dL1, dL2 = jax.jacfwd(lambda th: jnp.stack(mp.mpa_lengths(pend, th)))(theta)
        r1, r2 = mp.moment_arms(pend, theta)
        np.testing.assert_allclose(float(r1), -float(dL1), rtol=1e-12)
        np.testing.assert_allclose(float(r2), float(dL2), rtol=1e-12)


def test_mpa2_mirrors_mpa1():
    """The corrected Eq. 3: L_m2(theta) = L_m1(-theta) for a symmetric rig."""
    pend = mp.Pendulum()
    th = jnp.linspace(-1.5, 1.5, 31)
    L1, _ = mp.mpa_lengths(pend, -th)
    _, L2 = mp.mpa_lengths(pend, th)
    np.testing.assert_allclose(np.asarray(L2), np.asarray(L1), rtol=0, atol=1e-15)
