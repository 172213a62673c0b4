"""mpajax: a pendulum driven by two antagonistic McKibben actuators under tension-feedback
phase oscillators (Eqs. 1-18 of the paper in docs/model.md), in JAX.

Importing mpajax enables float64 in JAX (the analysis needs it); set MPAJAX_X64=0 before import
to leave JAX's default alone. On a CPU with AVX-512 it also asks XLA for 512-bit vectors
(mpajax/_xlaflags.py; MPAJAX_CPU_VECTOR_WIDTH=0 leaves XLA's default).

The public names below load on first use (PEP 562), so that ``import mpajax.cli`` and
``mpajax --help`` do not pay for importing JAX; a subcommand imports what it runs.
"""

import importlib as _importlib
import os as _os
import sys as _sys
import typing as _typing

if _os.environ.get("MPAJAX_X64", "1") != "0":
    if "jax" in _sys.modules:
        _sys.modules["jax"].config.update("jax_enable_x64", True)
    else:  # JAX reads its flags from the environment when it is first imported
        _os.environ["JAX_ENABLE_X64"] = "1"

from ._xlaflags import apply_cpu_flags as _apply_cpu_flags  # noqa: E402

_apply_cpu_flags()

# public name -> the private module that defines it
_EXPORTS = {
    "_batch": ("simulate_batch",),
    "_boundaries": ("Boundary", "slice_boundaries"),
    "_claims": ("CLAIMS", "MEASURES", "THRESHOLDS", "claim_checks", "run_features", "sweep_claims"),
    "_dataset": ("SweepData", "load_sweep"),
    "_dynamics": ("initial_state", "plant_vector_field", "signals", "total_energy", "vector_field"),
    "_lyapunov": ("Lyapunov", "lyapunov", "lyapunov_grid"),
    "_fixedstep": ("fixed_batch",),
    "_io": ("atomic_path",),
    "_metrics": ("circular_mean", "oscillator_metrics", "plain_mean", "window_metrics"),
    "_modes": ("AMP_REGION_NAMES", "LOCKED_MODES", "MODE_NAMES", "MODE_OF_REGION", "MOTION_NAMES", "REGION_NAMES",
               "classify_amp_region", "classify_mode", "classify_motion", "classify_region", "label_counts",
               "label_sweep"),
    "_oscillator": ("controller_step", "phase_difference", "phase_velocity", "pressure"),
    "_params": ("MPA", "Controller", "ParameterError", "Params", "Pendulum"),
    "_pendulum": ("angular_acceleration", "contraction_velocities", "moment_arms", "mpa_lengths"),
    "_periodic": ("Orbit", "continue_orbit", "find_orbit", "orbit_guess"),
    "_presets": ("PRESETS", "preset"),
    "identify": ("sim_to_real",),
    "_results": ("DIVERGENCE_CAUSES", "Divergence", "SOLVER_RESULTS", "divergence_code"),
    "_settings": ("FIXED_STEP", "Settings", "SettingsError"),
    "_simulate": ("Solution", "simulate", "solve"),
    "_store": ("map_rows",),
    "_stability": ("Stability", "stability", "stability_grid", "stability_summary"),
    "_sweep": ("SweepJobError", "grid_cells", "sweep", "sweep_cells"),
    "_tension": ("G1", "G2", "conservation_tension", "elastic_energy", "linear_coefficients", "linear_tension",
                 "strain_energy_density", "tension"),
}
_WHERE = {name: mod for mod, names in _EXPORTS.items() for name in names}
__all__ = sorted(_WHERE)


def _version() -> str:
    """The installed distribution's version: it is written once, in pyproject.toml."""
    from importlib import metadata  # ~0.1 s to import: only when asked

    try:
        return metadata.version("mpajax")
    except metadata.PackageNotFoundError:  # a source tree on sys.path without an install
        return "0+unknown"


def __getattr__(name: str):
    if name == "__version__":
        return _version()
    mod = _WHERE.get(name)
    if mod is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(_importlib.import_module(f".{mod}", __name__), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))


if _typing.TYPE_CHECKING:
    from ._batch import simulate_batch as simulate_batch
    from ._boundaries import Boundary as Boundary
    from ._boundaries import slice_boundaries as slice_boundaries
    from ._claims import CLAIMS as CLAIMS
    from ._claims import MEASURES as MEASURES
    from ._claims import THRESHOLDS as THRESHOLDS
    from ._claims import claim_checks as claim_checks
    from ._claims import run_features as run_features
    from ._claims import sweep_claims as sweep_claims
    from ._dataset import SweepData as SweepData
    from ._dataset import load_sweep as load_sweep
    from ._dynamics import initial_state as initial_state
    from ._dynamics import plant_vector_field as plant_vector_field
    from ._dynamics import signals as signals
    from ._dynamics import total_energy as total_energy
    from ._dynamics import vector_field as vector_field
    from ._fixedstep import fixed_batch as fixed_batch
    from ._io import atomic_path as atomic_path
    from ._lyapunov import Lyapunov as Lyapunov
    from ._lyapunov import lyapunov as lyapunov
    from ._lyapunov import lyapunov_grid as lyapunov_grid
    from ._metrics import circular_mean as circular_mean
    from ._metrics import oscillator_metrics as oscillator_metrics
    from ._metrics import plain_mean as plain_mean
    from ._metrics import window_metrics as window_metrics
    from ._modes import AMP_REGION_NAMES as AMP_REGION_NAMES
    from ._modes import LOCKED_MODES as LOCKED_MODES
    from ._modes import MODE_NAMES as MODE_NAMES
    from ._modes import MODE_OF_REGION as MODE_OF_REGION
    from ._modes import MOTION_NAMES as MOTION_NAMES
    from ._modes import REGION_NAMES as REGION_NAMES
    from ._modes import classify_amp_region as classify_amp_region
    from ._modes import classify_mode as classify_mode
    from ._modes import classify_motion as classify_motion
    from ._modes import classify_region as classify_region
    from ._modes import label_counts as label_counts
    from ._modes import label_sweep as label_sweep
    from ._oscillator import controller_step as controller_step
    from ._oscillator import phase_difference as phase_difference
    from ._oscillator import phase_velocity as phase_velocity
    from ._oscillator import pressure as pressure
    from ._params import MPA as MPA
    from ._params import Controller as Controller
    from ._params import ParameterError as ParameterError
    from ._params import Params as Params
    from ._params import Pendulum as Pendulum
    from ._pendulum import angular_acceleration as angular_acceleration
    from ._pendulum import contraction_velocities as contraction_velocities
    from ._pendulum import moment_arms as moment_arms
    from ._pendulum import mpa_lengths as mpa_lengths
    from ._periodic import Orbit as Orbit
    from ._periodic import continue_orbit as continue_orbit
    from ._periodic import find_orbit as find_orbit
    from ._periodic import orbit_guess as orbit_guess
    from ._presets import PRESETS as PRESETS
    from ._presets import preset as preset
    from ._results import DIVERGENCE_CAUSES as DIVERGENCE_CAUSES
    from ._results import SOLVER_RESULTS as SOLVER_RESULTS
    from ._results import Divergence as Divergence
    from ._results import divergence_code as divergence_code
    from ._settings import FIXED_STEP as FIXED_STEP
    from ._settings import Settings as Settings
    from ._settings import SettingsError as SettingsError
    from ._simulate import Solution as Solution
    from ._simulate import simulate as simulate
    from ._simulate import solve as solve
    from ._stability import Stability as Stability
    from ._stability import stability as stability
    from ._stability import stability_grid as stability_grid
    from ._stability import stability_summary as stability_summary
    from ._store import map_rows as map_rows
    from ._sweep import SweepJobError as SweepJobError
    from ._sweep import grid_cells as grid_cells
    from ._sweep import sweep as sweep
    from ._sweep import sweep_cells as sweep_cells
    from ._tension import G1 as G1
    from ._tension import G2 as G2
    from ._tension import conservation_tension as conservation_tension
    from ._tension import elastic_energy as elastic_energy
    from ._tension import linear_coefficients as linear_coefficients
    from ._tension import linear_tension as linear_tension
    from ._tension import strain_energy_density as strain_energy_density
    from ._tension import tension as tension
    from .identify import sim_to_real as sim_to_real
