"""MPA tension models, paper Appendix A (Eqs. 10-18).

Conservation-law model (Eq. 10/14, after Chou & Hannaford's energy balance as extended by the
paper's ref. [13]):  f = -P G1(L) + G2(L) + gamma v, with
  G1(L) = dV_b/dL = (b^2 - 3 L^2) / (4 pi n^2)                      (Eq. 15)
  G2(L) = V_r dW/dL, W the Mooney-Rivlin strain energy density      (Eqs. 11, 16)
Linear approximation (Eq. 5/18): the first-order Taylor expansion of Eq. 14 about L~,
  f = S1 P + S2 P L + S3 L + S4 + gamma v,
  S1 = -G1(L~) + L~ G1'(L~), S2 = -G1'(L~), S3 = G2'(L~), S4 = G2(L~) - L~ G2'(L~)
with G1', G2' taken by jax.grad (the printed Eqs. 17/18 carry sign and term errors).

v is the contraction velocity (v > 0 while the MPA shortens). All functions are elementwise and
work on JAX or NumPy inputs (the namespace follows the arguments).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp

from ._xp import Array, namespace, scalar_namespace

if TYPE_CHECKING:  # annotations only: _params imports this module for S1..S4
    from ._params import MPA

__all__ = ["G1", "G2", "strain_energy_density", "conservation_tension", "linear_coefficients",
           "linear_tension", "tension", "elastic_energy"]


def _nD0sq(mpa: MPA):
    return (mpa.n * math.pi * mpa.D0) ** 2


def G1(mpa: MPA, L: Array) -> Array:
    """Eq. 15: dV_b/dL of the bladder V_b = L (b^2 - L^2) / (4 pi n^2), m^2."""
    return (mpa.b**2 - 3.0 * L**2) / (4.0 * math.pi * mpa.n**2)


def strain_energy_density(mpa: MPA, L: Array) -> Array:
    """Mooney-Rivlin W = C1 (I1 - 3) + C2 (I2 - 3) of the tube at length L, Pa.

    Stretches: axial L/L0, hoop D/D0 with D = sqrt(b^2 - L^2)/(n pi), radial from incompressibility.
    """
    lam1_sq = (L / mpa.L0) ** 2
    lam2_sq = (mpa.b**2 - L**2) / _nD0sq(mpa)
    lam3_sq = 1.0 / (lam1_sq * lam2_sq)
    I1 = lam1_sq + lam2_sq + lam3_sq
    I2 = 1.0 / lam1_sq + 1.0 / lam2_sq + 1.0 / lam3_sq
    return mpa.C1 * (I1 - 3.0) + mpa.C2 * (I2 - 3.0)


def G2(mpa: MPA, L: Array) -> Array:
    """Eq. 16: V_r dW/dL, N (closed form as printed; a test checks it against jax.grad of W)."""
    K = _nD0sq(mpa)  # (n pi D0)^2
    b2, L0 = mpa.b**2, mpa.L0
    c1 = 2 * L / L0**2 - 2 * L / K - 2 * L0**2 * K * (b2 - 2 * L**2) / (L**3 * (b2 - L**2) ** 2)
    c2 = -2 * L0**2 / L**3 + 2 * K * L / (b2 - L**2) ** 2 + (2 * L * b2 - 4 * L**3) / (L0**2 * K)
    return mpa.Vr * (mpa.C1 * c1 + mpa.C2 * c2)


def conservation_tension(mpa: MPA, P: Array, L: Array, v: Array) -> Array:
    """Eq. 10/14: f = -P G1(L) + G2(L) + gamma v, N."""
    return -P * G1(mpa, L) + G2(mpa, L) + mpa.gamma * v


def linear_coefficients(mpa: MPA) -> tuple[Array, Array, Array, Array]:
    """S1..S4 of Eq. 18 about L~ = L0, from jax.grad of G1 and G2 (units: m^2, m, N/m, N).

    An MPA with identified coefficients (``mpa.S_fit``) returns those instead.
    """
    if mpa.S_fit is not None:
        return tuple(jnp.asarray(s, dtype=float) for s in mpa.S_fit)
    return _linearised(mpa)


@jax.jit
def _linearised(mpa: MPA) -> tuple[Array, Array, Array, Array]:
    # Eq. 18's S1..S4, compiled as one program: called on concrete values (Params.to_dict, the rig's plant), op
    # by op it would compile each of its ~20 operations on first use, in every process that builds a key
    Lt = jnp.asarray(mpa.L_tilde, dtype=float)
    g1 = G1(mpa, Lt)
    g2 = G2(mpa, Lt)
    dg1 = jax.grad(lambda L: G1(mpa, L))(Lt)
    dg2 = jax.grad(lambda L: G2(mpa, L))(Lt)
    return (-g1 + Lt * dg1, -dg1, dg2, g2 - Lt * dg2)


def linear_tension(mpa: MPA, P: Array, L: Array, v: Array, coeffs: tuple | None = None) -> Array:
    """Eq. 5/18: f = S1 P + S2 P L + S3 L + S4 + gamma v, N.

    ``coeffs`` (S1..S4) may be precomputed, as the NumPy rig path does to stay JAX-free at run time.
    """
    S1, S2, S3, S4 = linear_coefficients(mpa) if coeffs is None else coeffs
    return S1 * P + S2 * P * L + S3 * L + S4 + mpa.gamma * v


def tension(mpa: MPA, P: Array, L: Array, v: Array, coeffs: tuple | None = None) -> Array:
    """Tension of the selected model; with ``mpa.slack`` it is clamped at 0 (an MPA cannot push)."""
    if mpa.tension_model == "linear":
        f = linear_tension(mpa, P, L, v, coeffs)
    else:
        f = conservation_tension(mpa, P, L, v)
    if mpa.slack:
        f = (scalar_namespace(f) or namespace(f)).maximum(f, 0.0)
    return f


def elastic_energy(mpa: MPA, L: Array, coeffs: tuple | None = None) -> Array:
    """Potential of the pressure-free, rate-free tension, U(L) with dU/dL = f(P=0, L, v=0), J.

    Conservation model: V_r W(L) (exact, W(L0) = 0). Linear model: S3 L^2 / 2 + S4 L.
    Used to check energy conservation when A = 0 and gamma = 0 (without slack).
    """
    if mpa.tension_model == "linear":
        _, _, S3, S4 = linear_coefficients(mpa) if coeffs is None else coeffs
        return 0.5 * S3 * L**2 + S4 * L
    return mpa.Vr * strain_energy_density(mpa, L)
