"""mpajax: a pendulum driven by two antagonistic McKibben actuators under tension-feedback
phase oscillators (Eqs. 1-18 of the paper in docs/model.md), in JAX.

Importing mpajax enables float64 in JAX (the analysis needs it); set MPAJAX_X64=0 before import
to leave JAX's default alone.
"""

import os as _os

import jax as _jax

if _os.environ.get("MPAJAX_X64", "1") != "0":
    _jax.config.update("jax_enable_x64", True)

from ._boundaries import Boundary as Boundary  # noqa: E402
from ._boundaries import slice_boundaries as slice_boundaries  # noqa: E402
from ._dataset import SweepData as SweepData  # noqa: E402
from ._dataset import load_sweep as load_sweep  # noqa: E402
from ._dynamics import initial_state as initial_state  # noqa: E402
from ._dynamics import plant_vector_field as plant_vector_field  # noqa: E402
from ._dynamics import signals as signals  # noqa: E402
from ._dynamics import total_energy as total_energy  # noqa: E402
from ._dynamics import vector_field as vector_field  # noqa: E402
from ._lyapunov import Lyapunov as Lyapunov  # noqa: E402
from ._lyapunov import lyapunov as lyapunov  # noqa: E402
from ._lyapunov import lyapunov_grid as lyapunov_grid  # noqa: E402
from ._metrics import circular_mean as circular_mean  # noqa: E402
from ._metrics import window_metrics as window_metrics  # noqa: E402
from ._modes import MODE_NAMES as MODE_NAMES  # noqa: E402
from ._modes import MOTION_NAMES as MOTION_NAMES  # noqa: E402
from ._modes import classify_mode as classify_mode  # noqa: E402
from ._modes import classify_motion as classify_motion  # noqa: E402
from ._oscillator import controller_step as controller_step  # noqa: E402
from ._oscillator import phase_difference as phase_difference  # noqa: E402
from ._oscillator import phase_velocity as phase_velocity  # noqa: E402
from ._oscillator import pressure as pressure  # noqa: E402
from ._params import MPA as MPA  # noqa: E402
from ._params import Controller as Controller  # noqa: E402
from ._params import ParameterError as ParameterError  # noqa: E402
from ._params import Params as Params  # noqa: E402
from ._params import Pendulum as Pendulum  # noqa: E402
from ._pendulum import angular_acceleration as angular_acceleration  # noqa: E402
from ._pendulum import contraction_velocities as contraction_velocities  # noqa: E402
from ._pendulum import moment_arms as moment_arms  # noqa: E402
from ._pendulum import mpa_lengths as mpa_lengths  # noqa: E402
from ._periodic import Orbit as Orbit  # noqa: E402
from ._periodic import continue_orbit as continue_orbit  # noqa: E402
from ._periodic import find_orbit as find_orbit  # noqa: E402
from ._periodic import orbit_guess as orbit_guess  # noqa: E402
from ._presets import PRESETS as PRESETS  # noqa: E402
from ._presets import preset as preset  # noqa: E402
from ._sim2real import sim_to_real as sim_to_real  # noqa: E402
from ._simulate import DIVERGENCE_CAUSES as DIVERGENCE_CAUSES  # noqa: E402
from ._simulate import Solution as Solution  # noqa: E402
from ._simulate import simulate as simulate  # noqa: E402
from ._stability import Stability as Stability  # noqa: E402
from ._stability import stability as stability  # noqa: E402
from ._stability import stability_grid as stability_grid  # noqa: E402
from ._sweep import SweepJobError as SweepJobError  # noqa: E402
from ._sweep import grid_cells as grid_cells  # noqa: E402
from ._sweep import sweep as sweep  # noqa: E402
from ._sweep import sweep_cells as sweep_cells  # noqa: E402
from ._tension import G1 as G1  # noqa: E402
from ._tension import G2 as G2  # noqa: E402
from ._tension import conservation_tension as conservation_tension  # noqa: E402
from ._tension import elastic_energy as elastic_energy  # noqa: E402
from ._tension import linear_coefficients as linear_coefficients  # noqa: E402
from ._tension import linear_tension as linear_tension  # noqa: E402
from ._tension import strain_energy_density as strain_energy_density  # noqa: E402
from ._tension import tension as tension  # noqa: E402


def _version() -> str:
    # The version lives in pyproject.toml only; a source tree that was never installed has no metadata.
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("mpajax")
    except PackageNotFoundError:
        return "0+unknown"


__version__: str = _version()
