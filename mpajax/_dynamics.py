"""The closed-loop vector field on y = (theta, theta_dot, phi1, phi2): Eqs. 1-8 together.

One pure function of (t, y, params), generic over JAX and NumPy, so the virtual rig's plant is
this same code in float64 NumPy.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ._oscillator import phase_velocity, pressure
from ._params import Params
from ._pendulum import angular_acceleration, contraction_velocities, mpa_lengths, pendulum_energy
from ._tension import elastic_energy, tension
from ._xp import SCALAR, Array, namespace, scalar_namespace

if TYPE_CHECKING:
    from types import ModuleType

__all__ = ["signals", "vector_field", "rates", "initial_state", "total_energy", "plant_vector_field"]


def initial_state(params: Params, xp: ModuleType | None = None) -> Array:
    """theta = 0, theta_dot = 0, phi1 = phi0, phi2 = 0 (so phi = phi1 - phi2 starts at phi0)."""
    phi0 = params.controller.phi0
    xp = xp or namespace(phi0)
    z = xp.zeros_like(xp.asarray(phi0, dtype=float))
    return xp.stack([z, z, z + phi0, z], axis=-1)


def signals(y: Array, params: Params, coeffs: tuple | None = None) -> dict[str, Array]:
    """Derived signals at state(s) y (last axis = 4): pressures (Eq. 7), MPA lengths (Eq. 3),
    contraction velocities (Eq. 4) and tensions (Eq. 5 or 14)."""
    xp = namespace(y)
    theta, theta_dot, phi1, phi2 = (y[..., i] for i in range(4))
    return _signals(params, theta, theta_dot, phi1, phi2, coeffs, xp)


def _signals(params, theta, theta_dot, phi1, phi2, coeffs, xp) -> dict[str, Array]:
    P1, P2 = pressure(_on_pair_axis(xp, params.controller), xp.stack([phi1, phi2]), xp)  # one expression: see _pair
    return _plant_signals(params, theta, theta_dot, P1, P2, coeffs, xp) | {"p1": P1, "p2": P2}


def _plant_signals(params, theta, theta_dot, P1, P2, coeffs=None, xp=None) -> dict[str, Array]:
    xp = xp or namespace(theta, theta_dot, P1, P2)
    L1, L2 = mpa_lengths(params.pendulum, theta, xp)
    v1, v2 = contraction_velocities(params.pendulum, theta, theta_dot, xp)
    if xp is SCALAR:  # Python floats round each operation as written: the two sides need no stacking
        f1, f2 = (tension(params.mpa, P, L, v, coeffs) for P, L, v in ((P1, L1, v1), (P2, L2, v2)))
    else:
        f1, f2 = tension(_on_pair_axis(xp, params.mpa), *_pair(xp, (P1, P2), (L1, L2), (v1, v2)),
                         _on_pair_axis(xp, coeffs))
    return {"L1": L1, "L2": L2, "v1": v1, "v2": v2, "f1": f1, "f2": f2}


def _pair(xp, *pairs):
    """Each (MPA1, MPA2) pair stacked on a new leading axis (broadcast to one shape first), so that one
    elementwise expression computes both sides. Written as two calls, a compiler may contract the two
    into fused multiply-adds differently, and the mirror-symmetric phi0 = 0 solution (bitwise equal
    sides, claim C5) then picks up a 1e-16 asymmetry that its unstable cells amplify to O(1)."""
    flat = xp.broadcast_arrays(*(xp.asarray(a) for pair in pairs for a in pair))
    return tuple(xp.stack(flat[2 * i:2 * i + 2]) for i in range(len(pairs)))


def _on_pair_axis(xp, tree):
    """``tree`` (parameters, S1..S4, theta) made to meet the (2, ...) pairs of :func:`_pair` at their rank:
    each non-scalar leaf (a sweep's per-lane parameter, shape (lanes,)) gets the leading unit axis, so the
    broadcast against the pairs is explicit (``jax_numpy_rank_promotion="raise"`` holds) and the values are
    those of the implicit one. NumPy has no such check: its path (the rig's, per sample) is left as it is."""
    if xp is np or tree is None:
        return tree
    import jax

    return jax.tree.map(lambda a: xp.expand_dims(a, 0) if np.ndim(a) else a, tree)


def vector_field(t: Array, y: Array, params: Params, coeffs: tuple | None = None) -> Array:
    """dy/dt for the closed loop. ``t`` is unused (autonomous); kept for diffrax's signature."""
    del t
    xp = namespace(y)
    return xp.stack(rates(*(y[..., i] for i in range(4)), params, coeffs, xp), axis=-1)


def rates(theta, theta_dot, phi1, phi2, params: Params, coeffs=None, xp=None) -> tuple[Array, Array, Array, Array]:
    """The vector field as four separate arrays (theta', theta'', phi1', phi2'): ``vector_field`` without the
    stacking, for callers that carry the state as four vectors (the fixed-step map kernel). ``xp``: the array
    namespace the physics computes in (default: the arguments'); the kernel passes ``_vecmath.namespace``."""
    xp = xp or namespace(theta, theta_dot, phi1, phi2)
    s = _signals(params, theta, theta_dot, phi1, phi2, coeffs, xp)
    return (
        theta_dot,
        angular_acceleration(params.pendulum, theta, s["f1"], s["f2"], xp),  # Eq. 1
        *phase_velocity(_on_pair_axis(xp, params.controller), xp.stack([s["f1"], s["f2"]]),  # Eq. 6, both
                        _on_pair_axis(xp, theta), xp),  # at once
    )


def plant_vector_field(theta: Array, theta_dot: Array, P1: Array, P2: Array, params: Params,
                       coeffs: tuple | None = None) -> tuple[Array, Array, Array, Array]:
    """Mechanics alone with the MPA pressures as inputs: (theta', theta'', f1, f2).

    The virtual rig integrates this with the regulator dynamics in between; the controller
    runs on the other side of the serial line. On Python floats (the rig's per-sample call) it computes
    in ``_xp.SCALAR``: the same float64 operations, Python floats out. Where Python's float arithmetic raises
    instead of giving IEEE inf/nan (sin of inf, a division by 0, an overflowing power) it computes in NumPy,
    whose values (and warnings) those are.
    """
    if scalar_namespace(theta, theta_dot, P1, P2) is SCALAR:
        try:
            return _plant(params, theta, theta_dot, P1, P2, coeffs, SCALAR)
        except (ValueError, ZeroDivisionError, OverflowError):
            pass
    return _plant(params, theta, theta_dot, P1, P2, coeffs, namespace(theta, theta_dot, P1, P2))


def _plant(params, theta, theta_dot, P1, P2, coeffs, xp):
    s = _plant_signals(params, theta, theta_dot, P1, P2, coeffs, xp)
    return theta_dot, angular_acceleration(params.pendulum, theta, s["f1"], s["f2"], xp), s["f1"], s["f2"]


def total_energy(y: Array, params: Params, coeffs: tuple | None = None) -> Array:
    """Kinetic + gravity + rubber elastic energy, J. Conserved when A = 0 and gamma = 0."""
    theta, theta_dot = y[..., 0], y[..., 1]
    L1, L2 = mpa_lengths(params.pendulum, theta)
    return (pendulum_energy(params.pendulum, theta, theta_dot)
            + elastic_energy(params.mpa, L1, coeffs) + elastic_energy(params.mpa, L2, coeffs))
