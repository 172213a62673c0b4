"""Tension-feedback phase oscillators, paper Eqs. 6-8, and the rig's discrete controller step.

Written once against the array namespace of its inputs: the simulator runs it in JAX, the serial
rig in float64 NumPy, so the two cannot drift apart.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ._params import Controller
from ._xp import Array, namespace

if TYPE_CHECKING:
    from types import ModuleType

__all__ = ["phase_velocity", "pressure", "phase_difference", "controller_step"]


def phase_velocity(ctrl: Controller, f: Array, theta: Array, xp: ModuleType | None = None) -> Array:
    """Eq. 6: phi_i' = omega - sigma f_mi cos(theta), rad/s. ``xp``: an array namespace to use instead of the
    arguments' (as in _pendulum)."""
    xp = xp or namespace(f, theta)
    return ctrl.omega - ctrl.sigma * f * xp.cos(theta)


def pressure(ctrl: Controller, phi: Array, xp: ModuleType | None = None) -> Array:
    """Eq. 7: P_i = A (1 - sin(phi_i)), Pa, in [0, 2A]."""
    xp = xp or namespace(phi)
    return ctrl.A * (1.0 - xp.sin(phi))


def phase_difference(phi1: Array, phi2: Array) -> Array:
    """Eq. 8: phi = phi1 - phi2, rad (unwrapped)."""
    return phi1 - phi2


def controller_step(ctrl: Controller, phi1: Array, phi2: Array, f1: Array, f2: Array, theta: Array,
                    dt: Array) -> tuple[Array, Array, Array, Array]:
    """One sample of the rig's controller: advance Eq. 6 over ``dt`` and return the new phases and
    the pressure commands of Eq. 7.

    The sensors are sampled and held (zero-order hold) over each interval, so Eq. 6's right-hand
    side is constant there and the forward step phi + dt phi' is its exact solution.
    Returns (phi1, phi2, P1, P2).
    """
    phi1 = phi1 + dt * phase_velocity(ctrl, f1, theta)
    phi2 = phi2 + dt * phase_velocity(ctrl, f2, theta)
    return phi1, phi2, pressure(ctrl, phi1), pressure(ctrl, phi2)
