"""Pendulum geometry and equation of motion, paper Eqs. 1-4 (Fig. 2b).

theta = 0 hangs straight down; MPA1 shortens as theta grows. Eq. 3 for MPA2 is printed with a
minus sign; the antagonist symmetry and Eq. 4 require a plus (docs/model.md).
Elementwise, JAX or NumPy (namespace follows the arguments). ``xp``: an array namespace to use instead
(the fixed-step map kernel passes jax.numpy with vectorisable sin/cos, ``_vecmath.namespace``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ._params import Pendulum
from ._xp import Array, namespace

if TYPE_CHECKING:
    from types import ModuleType

__all__ = ["attachment_distances", "mpa_lengths", "contraction_velocities", "moment_arms",
           "angular_acceleration", "pendulum_energy"]


def attachment_distances(pend: Pendulum, theta: Array, xp: ModuleType | None = None) -> tuple[Array, Array]:
    """Eq. 3 (corrected): d_i = L_mi + l_wi, the straight-line distance of each MPA + wire, m."""
    xp = xp or namespace(theta)
    s = xp.sin(theta)
    d1 = xp.sqrt(pend.l1**2 + pend.l3**2 - 2.0 * pend.l1 * pend.l3 * s)
    d2 = xp.sqrt(pend.l2**2 + pend.l3**2 + 2.0 * pend.l2 * pend.l3 * s)
    return d1, d2


def mpa_lengths(pend: Pendulum, theta: Array, xp: ModuleType | None = None) -> tuple[Array, Array]:
    """Eq. 3: L_mi = d_i - l_wi, m."""
    d1, d2 = attachment_distances(pend, theta, xp)
    return d1 - pend.lw1, d2 - pend.lw2


def contraction_velocities(pend: Pendulum, theta: Array, theta_dot: Array,
                           xp: ModuleType | None = None) -> tuple[Array, Array]:
    """Eq. 4: v_i = -dL_mi/dt (positive while MPA i shortens), m/s."""
    xp = xp or namespace(theta, theta_dot)
    d1, d2 = attachment_distances(pend, theta, xp)
    c = xp.cos(theta) * theta_dot
    return pend.l1 * pend.l3 * c / d1, -pend.l2 * pend.l3 * c / d2


def moment_arms(pend: Pendulum, theta: Array, xp: ModuleType | None = None) -> tuple[Array, Array]:
    """Eq. 2 times l3: l3 cos(alpha), l3 cos(beta) with cos(alpha) = l1 cos(theta)/d1, m."""
    xp = xp or namespace(theta)
    d1, d2 = attachment_distances(pend, theta, xp)
    c = xp.cos(theta)
    return pend.l3 * pend.l1 * c / d1, pend.l3 * pend.l2 * c / d2


def angular_acceleration(pend: Pendulum, theta: Array, f1: Array, f2: Array,
                         xp: ModuleType | None = None) -> Array:
    """Eq. 1: theta'' = (f1 l3 cos(alpha) - f2 l3 cos(beta) - m g l0 sin(theta) / 2) / I, rad/s^2."""
    xp = xp or namespace(theta, f1, f2)
    r1, r2 = moment_arms(pend, theta, xp)
    # f1 r1 - f2 r2 in sum/difference form: it is exactly 0 whenever the two sides are bitwise
    # equal, even if the compiler fuses a multiply-add. Written plainly, an FMA leaves a 1e-18
    # residue that an unstable phi = 0 solution amplifies, breaking the symmetric invariant.
    drive = 0.5 * ((f1 + f2) * (r1 - r2) + (f1 - f2) * (r1 + r2))
    return (drive - 0.5 * pend.m * pend.g * pend.l0 * xp.sin(theta)) / pend.I


def pendulum_energy(pend: Pendulum, theta, theta_dot) -> Array:
    """Kinetic plus gravitational energy of the rod, I theta'^2 / 2 - m g l0 cos(theta) / 2, J."""
    xp = namespace(theta, theta_dot)
    return 0.5 * pend.I * theta_dot**2 - 0.5 * pend.m * pend.g * pend.l0 * xp.cos(theta)
