"""Named runs of the paper: the simulations of Figs. 5/7/9 and the rig cases of Sec. 4.2."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the table is read by `mpajax --help`, which must not import JAX
    from ._params import Params

__all__ = ["PRESETS", "preset"]

PI = math.pi
# Flat Params fields plus t_final (s). Simulation presets keep the calibrated default A.
PRESETS: dict[str, dict] = {
    "fig5": {"omega": 0.2 * PI, "sigma": -0.075, "phi0": PI / 2, "t_final": 80.0},
    "fig7": {"omega": 0.2 * PI, "sigma": -0.170, "phi0": PI / 2, "t_final": 80.0},
    "fig9": {"omega": 0.2 * PI, "sigma": 0.050, "phi0": PI / 2, "t_final": 100.0},
    "exp13": {"omega": 0.8 * PI, "sigma": 0.01, "phi0": 0.0, "A": 0.05e6, "t_final": 70.0},
    "exp14": {"omega": 0.8 * PI, "sigma": -0.01, "phi0": 0.0, "A": 0.05e6, "t_final": 70.0},
    "exp15": {"omega": 0.8 * PI, "sigma": 0.01, "phi0": PI / 2, "A": 0.075e6, "t_final": 70.0},
    "exp16": {"omega": 0.8 * PI, "sigma": -0.01, "phi0": PI / 2, "A": 0.075e6, "t_final": 70.0},
}


def preset(name: str, base: Params | None = None) -> tuple[Params, float]:
    """(params, t_final) of a named preset, applied on top of ``base`` (default parameters)."""
    try:
        spec = dict(PRESETS[name])
    except KeyError:
        raise ValueError(f"unknown preset {name!r}: allowed {', '.join(PRESETS)}") from None
    from ._params import Params

    t_final = spec.pop("t_final")
    return (base or Params()).replace(**spec), t_final
