"""The pre-flight measurements that need the model; the limits they feed, and the formulas that scale them
to a whole run, are :mod:`mpajax._limits` (plain Python).

- :func:`sweep_rate`: how fast this machine runs a sweep now. The sweep's own batch program (its method,
  step, tolerances, lanes and devices' platform) over a short duration, on cells spread across its grid, run
  twice: the first run compiles, the second is timed. Its rate is in lane-seconds simulated per second, the
  unit of ``SweepPlan.lane_seconds``; an adaptive calibration also gives the solver steps per simulated second
  of its slowest cell.
- :func:`probe_steps`: the steps an adaptive trajectory takes over its first seconds, through the very program
  the run then uses (a sample grid of the run's length, so nothing compiles twice).
"""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

from ._domain import traced
from ._dynamics import initial_state
from ._limits import LANE_ALIGN, SweepPlan, probe_seconds
from ._params import Params
from ._results import Divergence
from ._settings import Settings

__all__ = ["Rate", "sweep_rate", "probe_steps", "CAL_LANE_STEPS", "CAL_ADAPTIVE_CELLS", "CAL_ADAPTIVE_S"]

CAL_LANE_STEPS = 2.5e5  # fixed-step calibration: lanes x steps (~0.1-0.3 s on one CPU core)
CAL_MIN_STEPS = 50
CAL_ADAPTIVE_CELLS = 4  # the adaptive solve runs the cells of a batch one after another on the CPU
CAL_ADAPTIVE_S = 20.0  # s simulated by an adaptive calibration (past the start-up transient, which is cheaper)


@dataclasses.dataclass(frozen=True)
class Rate:
    """A measured sweep rate: ``lane_seconds_per_s`` (lane-seconds simulated per wall second on one device),
    ``compile_s`` (the first run's extra time), ``steps_per_s`` (adaptive: solver steps per simulated second
    of the slowest calibration cell; None for fixed steps), and what was run: ``cells`` cells (``lanes``
    computed) over ``t_cal`` s in ``run_s`` s."""

    lane_seconds_per_s: float
    compile_s: float
    steps_per_s: float | None
    cells: int
    lanes: int
    t_cal: float
    run_s: float

    def describe(self) -> str:
        return f"measured on {self.lanes} lanes over {self.t_cal:.3g} s simulated"


def _calibration(plan: SweepPlan, settings: Settings, vmap_width: int) -> tuple[Settings, int, int]:
    """(settings, cells, lanes computed) of the calibration run of ``plan``."""
    if settings.fixed:
        k = int(np.clip(CAL_LANE_STEPS / plan.computed_lanes, CAL_MIN_STEPS, max(plan.n_steps, CAL_MIN_STEPS)))
        t_cal = min(settings.t_final, k * settings.step)
        cells = plan.lanes
        lanes = -(-cells // LANE_ALIGN) * LANE_ALIGN
    else:
        t_cal = min(settings.t_final, CAL_ADAPTIVE_S)
        cells = lanes = plan.lanes if vmap_width > 1 else min(plan.lanes, CAL_ADAPTIVE_CELLS)
    cal = settings.replace(t_final=t_cal, window=(t_cal / 2, t_cal), dt=t_cal / 4, dt0=min(settings.dt0, t_cal))
    return cal, cells, lanes


def sweep_rate(cells: dict, base: Params, settings: Settings, plan: SweepPlan, *, device=None,
               vmap_width: int = 1, devices=None) -> Rate:
    """Measure how fast ``device`` (default the first local one) runs the sweep of ``cells`` ({leaf: (n,)})
    that ``plan`` describes: a calibration run of its batch program, timed on its second call. ``devices``: all
    the devices the sweep runs on; a fixed-step sweep is timed on them at once (its own program there), and
    the rate is per device."""
    from ._sweep import _batch_fn

    device = device or jax.local_devices()[0]
    n = {np.size(v) for v in cells.values()}.pop()
    if settings.fixed:  # the sweep's own pool program, at its t_final (so the run compiles it no second time)
        from ._fixedstep import pool_rate

        lanes = plan.computed_lanes
        k = int(np.clip(CAL_LANE_STEPS / lanes, CAL_MIN_STEPS, max(plan.n_steps, CAL_MIN_STEPS)))
        pick = np.linspace(0, n - 1, min(n, lanes)).round().astype(int)
        rate, compile_s = pool_rate({key: np.asarray(v, dtype=float).ravel()[pick] for key, v in cells.items()}, base,
                                    settings.window_times(), settings.t_final, settings.step, lanes, k, device,
                                    devices)
        t_cal = k * settings.step
        return Rate(rate * settings.step, compile_s, None, pick.size, lanes, t_cal, lanes * k / rate)
    cal, n_cal, lanes = _calibration(plan, settings, vmap_width)
    pick = np.linspace(0, n - 1, n_cal).round().astype(int)  # spread over the grid: its cells cost unalike
    x = {k: jnp.asarray(np.asarray(v, dtype=float).ravel()[pick]) for k, v in cells.items()}
    fn, _ = _batch_fn(cal.window_times(), cal, [device], min(vmap_width, n_cal))
    t0 = time.perf_counter()
    jax.device_get(fn(x, base))
    t1 = time.perf_counter()
    out = jax.device_get(fn(x, base))
    t2 = time.perf_counter()
    run_s = max(t2 - t1, 1e-6)
    steps = None if cal.fixed else float(np.max(np.asarray(out["num_steps"]))) / cal.t_final
    return Rate(lanes * cal.t_final / run_s, max(0.0, (t1 - t0) - run_s), steps, n_cal, lanes, cal.t_final, run_s)


def probe_steps(params: Params, settings: Settings) -> tuple[int, float, bool]:
    """(steps, seconds reached, diverged) of the adaptive solve of ``params`` over its first
    ``_limits.probe_seconds(settings)`` s. The probe saves on a grid of the run's own length, so it runs the
    program ``simulate`` compiles for the run (the steps do not depend on where the samples lie)."""
    from ._simulate import padded_grid, solve

    t_p = probe_seconds(settings)
    ts = padded_grid(jnp.linspace(0.0, t_p, settings.n_samples()))
    y0 = jnp.asarray(initial_state(params, jnp), dtype=float)
    _, _, t_end, div, _, nsteps = solve(traced(params), y0, ts, jnp.asarray(0.0), jnp.asarray(t_p), settings)
    return int(nsteps), float(t_end), bool(div != Divergence.none)
