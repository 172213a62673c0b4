"""Pre-flight limits: refuse a run this machine cannot finish before it starts, with the estimate and the
flag that overrides it, and values that have no physical meaning.

Plain Python (no JAX): the command line checks memory before the model loads. The estimates come from the
formulas the run itself follows (how a sweep batches its cells, what a fixed-step run allocates per step);
they are rough on purpose (within a factor of ~2): their job is to stop a run that would die allocating tens
of GiB, or take days, not to predict its exact cost.

- Memory (:func:`sweep_plan`, :func:`check_sweep_memory`, :func:`check_trajectory`): a sweep holds its
  per-cell results on the host (``SWEEP_BYTES_PER_CELL``), each process one batch of window samples per device
  (``BYTES_PER_WINDOW_SAMPLE`` per lane and sample, the lanes that ``batch_lanes`` gives) and, with the
  fixed-step method, the step plan of every step (``STEP_PLAN_BYTES_PER_STEP``). A trajectory holds its
  samples (``TRAJECTORY_BYTES_PER_SAMPLE``). The limit is the memory the system reports available
  (``MemAvailable``), overridden by ``--max-memory``.
- Time (:func:`check_sweep_time`): the work of a sweep is lanes x simulated seconds per device (the padded
  lanes every batch computes, over the batches of the largest process share); its rate is measured on this
  machine by a short calibration run (``mpajax._preflight``) or by the run's first batches. Refused above
  ``--max-hours`` (default ``DEFAULT_MAX_HOURS``). ``PRIOR_*`` rates, slow on purpose, only decide whether a
  run is small enough to need no calibration, and (times ``FASTEST_FACTOR``) refuse on the CPU, before JAX
  loads, a run so long that no machine could finish it within the budget.
- Solver steps (:func:`needs_step_probe`, :func:`check_steps`): an adaptive solve takes at most ``max_steps``
  steps; a trajectory long enough to need more is refused with the estimate of a short probe of its first
  seconds.
"""

from __future__ import annotations

import dataclasses
import math
import os

__all__ = ["LimitError", "available_memory", "SweepPlan", "sweep_plan", "batch_lanes", "chunk_lanes",
           "check_sweep_memory", "check_sweep_bound", "check_sweep_time", "needs_calibration", "check_trajectory",
           "needs_step_probe", "probe_seconds", "check_steps", "check_duration", "hours", "SWEEP_BYTES_PER_CELL",
           "TRAJECTORY_BYTES_PER_SAMPLE", "BYTES_PER_WINDOW_SAMPLE", "STEP_PLAN_BYTES_PER_STEP", "FIXED_LANES",
           "LANE_ALIGN", "pool_lanes", "padded_count", "padded_cells", "MAX_FIXED_STEPS", "DEFAULT_MAX_HOURS",
           "STEPS_PER_S_BOUND"]

SWEEP_BYTES_PER_CELL = 400  # the 19 metrics gathered from the store, the reshaped and derived arrays, the labels
TRAJECTORY_BYTES_PER_SAMPLE = 8 * 40  # saved states, the signals, the copies written out
# Device bytes per lane and window sample: the (T, 4) saved states plus the vector field and metric temporaries
# over them (the measured peak per cell on the CPU is below this).
BYTES_PER_WINDOW_SAMPLE = 4 * 8 * 12
# The fixed-step plan (_fixedstep.step_plan) per step: the step times, their shifted copy, the int64 sample
# index and its int32 copy, its differences, and that copy again on the device and in the compiled program.
STEP_PLAN_BYTES_PER_STEP = 40
# A worker process of `sweep --jobs` (interpreter, JAX and the sweep's programs): measured at 280 MB resident
# with its programs loaded from the compilation cache and 526 MB while the command's process compiled them.
WORKER_BYTES = 0.5 * 2**30
FIXED_LANES = 1024  # lanes of the fixed-step kernel's pool per device on the CPU (docs/sweep.md, Compaction)
LANE_ALIGN = 32  # the fixed-step kernel pads a batch to this many lanes: 4 AVX-512 vectors of float64
MAX_FIXED_STEPS = 2**31 - 1  # the fixed-step loop counts its steps in int32, as diffrax its max_steps
DEFAULT_MAX_HOURS = 4.0
# Adaptive solver steps per simulated second no cell of the parameter ranges was measured to exceed at rtol
# 1e-8 (~4e3 at |omega| = 1000 rad/s, ~100-200 at the paper's values); a tighter rtol takes more, as rtol^(-1/5).
STEPS_PER_S_BOUND = 1e4
# Slow rates per device (a fifth of those measured on one loaded core): a run they put under CALIBRATE_ABOVE_S
# needs no calibration. rk4: lane-steps per second; adaptive: lane-seconds simulated per second.
PRIOR_RK4_LANE_STEPS_PER_S = 2e5
PRIOR_ADAPTIVE_LANE_SECONDS_PER_S = 150.0
CALIBRATE_ABOVE_S = 60.0
# No CPU runs this many times the PRIOR rates (20 times the rate measured on one loaded core): a sweep that would
# exceed its budget even so is refused before JAX loads, without a calibration.
FASTEST_FACTOR = 100.0
PROBE_SHARE, PROBE_MAX_S = 0.1, 100.0  # a step probe runs this share of t_final, at most this long


class LimitError(ValueError):
    """A run refused before it starts (a ValueError: reported on one line, exit code 2)."""


def available_memory() -> int:
    """Bytes the system reports available (Linux MemAvailable), else physical memory, else 8 GiB."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):  # pragma: no cover - not POSIX
        return 8 << 30


def _gib(b: float) -> str:
    for unit, size in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if b >= size:
            return f"{b / size:.3g} {unit}"
    return f"{b:.0f} B"


def hours(s: float) -> str:
    """A duration in words: seconds, minutes or hours."""
    if s < 120:
        return f"{s:.2g} s"
    return f"{s / 3600:.3g} h" if s >= 3600 else f"{s / 60:.3g} min"


def _memory(need: float, what: str, max_memory_gb: float | None, flag: str, advice: str) -> None:
    limit = available_memory() if max_memory_gb is None else max_memory_gb * 2**30
    if need > limit:
        src = "the memory available" if max_memory_gb is None else f"{flag} {max_memory_gb:g}"
        raise LimitError(f"{what} needs about {_gib(need)} of memory, more than {src} ({_gib(limit)}): {advice}, "
                         f"or {flag} GB to allow it")


# -- how a sweep batches its cells (the formulas mpajax._sweep runs by) --------------------------------------
def chunk_lanes(n_window: int, mem_budget: float = 512e6, cap: int = 256) -> int:
    """Cells per device per call from a device-memory budget (bytes), capped: a vmapped adaptive
    solve runs until its slowest lane finishes, so small batches waste less on stragglers."""
    per_cell = n_window * BYTES_PER_WINDOW_SAMPLE
    return int(max(1, min(cap, mem_budget // per_cell)))


def batch_lanes(n_window: int, fixed: bool, cpu: bool, mem_budget: float = 512e6, lanes: int | None = None) -> int:
    """Cells per device per call: ``lanes`` when given; the fixed-step kernel at most FIXED_LANES on the CPU
    (sized for the cache), on an accelerator as many as ``mem_budget`` holds; the adaptive solve
    ``chunk_lanes``. Per device, so 1 and N devices batch alike."""
    if lanes:
        return int(lanes)
    if fixed:
        return chunk_lanes(n_window, mem_budget, cap=FIXED_LANES) if cpu else chunk_lanes(n_window, mem_budget,
                                                                                           cap=1 << 16)
    return chunk_lanes(n_window, mem_budget)


def pool_lanes(n_cells_per_device: int, lanes: int) -> int:
    """Lanes of the fixed-step kernel's pool on each device (``mpajax._sweep._fixed_sweep``): ``lanes`` rounded up
    to a multiple of LANE_ALIGN, and for few cells the smallest power of two times LANE_ALIGN that holds them (so
    that small sweeps share their compiled programs)."""
    pool = -(-int(lanes) // LANE_ALIGN) * LANE_ALIGN
    small = LANE_ALIGN * 2 ** max(0, math.ceil(math.log2(max(n_cells_per_device, 1) / LANE_ALIGN)))
    return max(LANE_ALIGN, min(pool, small))


def padded_count(n: int, floor: int = 8, block: int = 64) -> int:
    """The cells a grid's compiled map (``stability_grid``, ``lyapunov_grid``) runs for ``n`` cells: the next power
    of two, at least ``floor``, up to ``block``, above it the next multiple of ``block``. The cell count is part of
    the program; padded, grids of nearby sizes share one compile, for at most ``block - 1`` spare cells."""
    n = max(int(n), 1)
    if n <= block:
        return max(int(floor), 1 << (n - 1).bit_length())
    return -(-n // block) * block


def padded_cells(*flat):
    """(the 1-D arrays ``flat``, each padded to ``padded_count`` of their length by repeating its last value, their
    length): a grid's cells for its compiled map, whose outputs are cut back to the length."""
    import numpy as np

    n = len(flat[0])
    size = padded_count(n)
    return tuple(np.concatenate([a, np.full(size - n, a[-1])]) if size > n else np.asarray(a) for a in flat), n


@dataclasses.dataclass(frozen=True)
class SweepPlan:
    """What a sweep of ``n_cells`` cells costs: how it batches (per device) and what it holds.

    ``computed_lanes`` is what one call computes per device (the adaptive solve: a short last batch is padded to
    the full one; the fixed-step kernel: its pool, ``pool_lanes``), ``batches`` the calls (fixed-step: the pools'
    worth of cells) of the largest process share, ``n_steps`` a fixed-step cell's steps (None: adaptive)."""

    n_cells: int
    t_final: float
    method: str
    lanes: int
    computed_lanes: int
    devices: int
    processes: int
    n_window: int
    n_steps: int | None
    batches: int
    rtol: float
    workers: int = 0  # worker processes on this machine (--jobs N: N - 1)

    @property
    def lane_seconds(self) -> float:
        """Simulated lane-seconds one device computes: the unit the measured rates are in."""
        return float(self.batches) * self.computed_lanes * self.t_final

    def memory(self) -> dict[str, float]:
        """Bytes: ``results`` (per-cell arrays on the host), ``batch`` (window samples, all processes and
        devices), ``step_plan`` (fixed-step plans, all processes), ``workers`` (the worker processes on this
        machine themselves) and their ``total``."""
        out = {"results": float(self.n_cells) * SWEEP_BYTES_PER_CELL,
               "batch": float(self.processes) * self.devices * self.computed_lanes * (self.n_window + 1)
               * BYTES_PER_WINDOW_SAMPLE,
               "step_plan": float(self.processes) * ((self.n_steps or 0) + 1) * STEP_PLAN_BYTES_PER_STEP
               if self.n_steps else 0.0,
               "workers": float(self.workers) * WORKER_BYTES}
        out["total"] = sum(out.values())
        return out

    def seconds(self, lane_seconds_per_s: float, compile_s: float = 0.0) -> float:
        """Wall seconds at a measured rate (lane-seconds simulated per second on one device)."""
        return compile_s + self.lane_seconds / lane_seconds_per_s

    def prior_seconds(self) -> float:
        """Wall seconds at the slow PRIOR_* rates (an over-estimate on an ordinary machine)."""
        if self.n_steps is not None:
            return float(self.batches) * self.computed_lanes * self.n_steps / PRIOR_RK4_LANE_STEPS_PER_S
        return self.lane_seconds / PRIOR_ADAPTIVE_LANE_SECONDS_PER_S * _tolerance_factor(self.rtol)


def _tolerance_factor(rtol: float) -> float:
    """How many more steps an adaptive solve takes at ``rtol`` than at 1e-8 (as rtol^(-1/5); at least 1)."""
    return max(1.0, (1e-8 / rtol) ** 0.2)


def sweep_plan(n_cells: int, settings, *, lanes: int | None = None, mem_budget: float = 512e6, devices: int = 1,
               processes: int = 1, cpu: bool = True, workers: int = 0) -> SweepPlan:
    """The plan of a sweep of ``n_cells`` cells run by a :class:`~mpajax.Settings` on ``devices`` devices in each
    of ``processes`` processes (``--jobs``), batched as ``mpajax._sweep.sweep_cells`` batches; ``workers`` of the
    processes are started on this machine by this one (``--jobs N``: N - 1)."""
    n_window = settings.n_window_samples()
    lanes = batch_lanes(n_window, settings.fixed, cpu, mem_budget, lanes)
    devices, processes = max(1, int(devices)), max(1, int(processes))
    share = -(-int(n_cells) // processes)
    if settings.fixed:  # a pool per device that cells stream through (cells leaving it early not counted)
        computed = pool_lanes(-(-share // devices), lanes)
        batches = -(-share // (computed * devices))
    else:
        computed = lanes
        batches = -(-share // (lanes * devices))
    return SweepPlan(int(n_cells), settings.t_final, settings.method, lanes, computed, devices, processes, n_window,
                     settings.n_steps() if settings.fixed else None, batches, settings.rtol, max(0, int(workers)))


def check_workers_memory(jobs: int, max_memory_gb: float | None = None) -> None:
    """Refuse ``sweep(..., jobs=N)`` when its N - 1 worker processes (WORKER_BYTES each) would not fit in
    ``max_memory_gb`` (default: the memory available now). The command's pre-flight counts them with the rest
    of the sweep (:func:`check_sweep_memory`) and hands its ``--max-memory`` on."""
    workers = int(jobs) - 1
    need = workers * WORKER_BYTES
    limit = available_memory() if max_memory_gb is None else max_memory_gb * 2**30
    if workers > 0 and need > limit:
        src = "the memory available" if max_memory_gb is None else f"max_memory_gb={max_memory_gb:g}"
        raise LimitError(f"jobs={int(jobs)}: {workers} worker process{'es' if workers > 1 else ''} of "
                         f"{_gib(WORKER_BYTES)} each need about {_gib(need)} of memory, more than {src} "
                         f"({_gib(limit)}): use fewer jobs (each is a process of one core), or a larger max_memory_gb")


def check_sweep_memory(plan: SweepPlan, *, max_memory_gb: float | None = None) -> dict[str, float]:
    """Refuse a sweep whose plan does not fit in memory, or whose fixed-step cells take more steps than the
    loop counts; returns the plan's bytes."""
    mem = plan.memory()
    what = f"a sweep of {plan.n_cells:,} cells"
    parts = [(mem["results"], "the results"),
             (mem["batch"], f"the batches of {plan.computed_lanes} lanes x {plan.n_window:,} window samples")]
    if plan.n_steps:
        parts.append((mem["step_plan"], f"the fixed-step plan of {plan.n_steps:.3g} steps per cell"))
    if plan.workers:
        parts.append((mem["workers"], f"{plan.workers} worker process{'es' if plan.workers > 1 else ''} of "
                                      f"{_gib(WORKER_BYTES)} each"))
    detail = ", ".join(f"{_gib(b)} {name}" for b, name in sorted(parts, reverse=True))
    advice = "use a coarser grid, a shorter --t-final, a larger --step or a shorter --window"
    if plan.workers and mem["workers"] >= 0.5 * mem["total"]:
        advice = (f"use fewer --jobs (--jobs {plan.workers + 1} starts {plan.workers} worker processes beside this "
                  "one; each runs on one core)")
    _memory(mem["total"], f"{what} ({detail})", max_memory_gb, "--max-memory", advice)  # its parts: which to shrink
    if plan.n_steps and plan.n_steps > MAX_FIXED_STEPS:
        raise LimitError(f"{what}: {plan.t_final:g} s takes {plan.n_steps:.3g} fixed steps per cell, more than the "
                         f"{MAX_FIXED_STEPS} one run counts: use a larger --step or a shorter --t-final")
    return mem


def needs_calibration(plan: SweepPlan, max_hours: float | None = None) -> bool:
    """Whether a sweep may be long enough that its time must be measured before it starts: its slow prior
    estimate passes CALIBRATE_ABOVE_S or half the budget."""
    budget = 3600.0 * (DEFAULT_MAX_HOURS if max_hours is None else max_hours)
    return plan.prior_seconds() > min(CALIBRATE_ABOVE_S, 0.5 * budget)


def check_sweep_bound(plan: SweepPlan, *, max_hours: float | None = None) -> None:
    """Refuse, without measuring, a CPU sweep that would take longer than ``max_hours`` even at FASTEST_FACTOR
    times the PRIOR rates (a bound, not an estimate: a run that passes it is timed by a calibration)."""
    seconds = plan.prior_seconds() / FASTEST_FACTOR
    limit = DEFAULT_MAX_HOURS if max_hours is None else max_hours
    if seconds > limit * 3600:
        raise LimitError(f"a sweep of {plan.n_cells:,} cells of {plan.t_final:g} s would take at least "
                         f"{hours(seconds)} on the CPU ({plan.method}, even at {FASTEST_FACTOR:g} times the slow "
                         f"reference rate), more than --max-hours {limit:g}: use a coarser grid or a shorter "
                         f"--t-final, or --max-hours H to allow it")


def check_sweep_time(plan: SweepPlan, lane_seconds_per_s: float, *, compile_s: float = 0.0,
                     max_hours: float | None = None, source: str = "measured") -> float:
    """Refuse a sweep that would take longer than ``max_hours`` (default DEFAULT_MAX_HOURS) at a measured rate
    (lane-seconds simulated per second on one device; ``source`` says how it was measured); returns the
    estimate in seconds."""
    seconds = plan.seconds(lane_seconds_per_s, compile_s)
    limit = DEFAULT_MAX_HOURS if max_hours is None else max_hours
    if seconds > limit * 3600:
        cells_per_s = plan.n_cells / max(seconds - compile_s, 1e-9)
        who = f"{plan.processes} process{'es' if plan.processes > 1 else ''}"
        raise LimitError(f"a sweep of {plan.n_cells:,} cells of {plan.t_final:g} s would take about {hours(seconds)} "
                         f"at ~{cells_per_s:.3g} cells/s ({source}; {plan.method}, {who}), more than --max-hours "
                         f"{limit:g}: use a coarser grid or a shorter --t-final, or --max-hours "
                         f"{_round_up(seconds / 3600 * 1.2)} to allow it")
    return seconds


def _round_up(x: float) -> str:
    """A value a little above ``x``, written short (2 significant digits, rounded up)."""
    if x <= 0:
        return "1"
    e = math.floor(math.log10(x)) - 1
    return f"{math.ceil(x / 10**e) * 10**e:.2g}" if e < 0 else str(int(math.ceil(x / 10**e) * 10**e))


def check_trajectory(settings, *, max_memory_gb: float | None = None) -> float:
    """Refuse a trajectory (its :class:`~mpajax.Settings`: t_final, dt) whose samples would not fit in memory;
    returns the estimate in bytes."""
    samples = settings.n_samples()
    need = samples * TRAJECTORY_BYTES_PER_SAMPLE
    _memory(need, f"a trajectory of {samples:.3g} samples ({settings.t_final:g} s every {settings.dt:g} s)",
            max_memory_gb, "--max-memory", "use a shorter --t-final or a larger --dt")
    return need


def needs_step_probe(settings) -> bool:
    """Whether an adaptive solve of ``settings.t_final`` s might need more than ``max_steps`` steps (at
    STEPS_PER_S_BOUND, scaled by the tolerance): then its steps are estimated by a probe before it runs."""
    bound = STEPS_PER_S_BOUND * _tolerance_factor(settings.rtol)
    return not settings.fixed and settings.t_final * bound > settings.max_steps


def probe_seconds(settings) -> float:
    """How long a step probe integrates: PROBE_SHARE of t_final, at most PROBE_MAX_S."""
    return min(settings.t_final, max(min(PROBE_MAX_S, PROBE_SHARE * settings.t_final), 1e-3))


def check_steps(settings, probe_steps: int, probe_s: float, *, what: str = "the solve") -> float:
    """Refuse an adaptive solve whose steps, extrapolated from a probe (``probe_steps`` over its first
    ``probe_s`` s), pass ``max_steps``; returns the estimate."""
    per_s = probe_steps / probe_s
    need = per_s * settings.t_final
    if need > settings.max_steps:
        allow = (f"use a shorter --t-final, or --max-steps {_round_up(need * 1.25)} to allow it"
                 if need * 1.25 <= MAX_FIXED_STEPS else
                 f"use a shorter --t-final (one solve takes at most {MAX_FIXED_STEPS} steps)")
        raise LimitError(f"--t-final {settings.t_final:g}: {what} needs about {need:.3g} steps ({per_s:.3g} per "
                         f"simulated second over the first {probe_s:.3g} s), more than --max-steps "
                         f"{settings.max_steps}: {allow}")
    return need


def check_duration(flag: str, value: float, *, allow_zero: bool = False) -> float:
    """A duration in seconds: finite and > 0 (>= 0 with ``allow_zero``)."""
    v = float(value)
    ok = math.isfinite(v) and (v >= 0 if allow_zero else v > 0)
    if not ok:
        raise LimitError(f"{flag} {value:g}: must be a finite number of seconds {'>=' if allow_zero else '>'} 0")
    return v
