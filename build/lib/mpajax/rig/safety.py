"""Safety rules of the bridge (issue 5, item 4); pure functions so they are tested on their own."""

from __future__ import annotations

import math

__all__ = ["safe_setpoints", "angle_fault"]


def safe_setpoints(p1, p2, p_max: float) -> tuple[float, float, str | None]:
    """Set-points (Pa) that may go on the wire, and a fault message or None.

    A non-finite controller output becomes 0 for both regulators and a fault; finite values are
    clamped to [0, p_max] (the clamp alone is not a fault: Eq. 7 never asks for P < 0, and 2A > p_max
    is warned about when the run starts).
    """
    p1, p2 = float(p1), float(p2)
    if not (math.isfinite(p1) and math.isfinite(p2)):
        return 0.0, 0.0, f"controller output not finite (P1 = {p1!r}, P2 = {p2!r} Pa): commanded 0"
    return min(max(p1, 0.0), p_max), min(max(p2, 0.0), p_max), None


def angle_fault(theta: float, theta_min: float, theta_max: float) -> str | None:
    """A message if the measured angle (rad) is outside the configured range (or not finite), else None."""
    if not (math.isfinite(theta) and theta_min <= theta <= theta_max):
        return f"angle {theta:.3f} rad outside the safe range [{theta_min:g}, {theta_max:g}] rad: stopped"
    return None
