"""Pre-flight limits: refuse a run this machine cannot finish before it starts, with the estimate and the
flag that overrides it, and values that have no physical meaning.

The estimates are rough on purpose (within a factor of ~2): their job is to stop a run that would die
allocating tens of GiB, or take days, not to predict its exact cost.

- Memory: a sweep holds its per-cell results on the host (the batches on the device are sized by
  ``--mem-budget`` and do not grow with the grid): ``SWEEP_BYTES_PER_CELL``, from the grid's cells, the
  17 metrics gathered from the store, and the reshaped and derived arrays of the result. A trajectory
  holds its samples: ``TRAJECTORY_BYTES_PER_SAMPLE`` (saved states, the signals, the copies written out).
  The limit is the memory the system reports available (``MemAvailable``), overridden by ``--max-memory``.
- Time (CPU only): ``CPU_CELLS_PER_S`` 80 s cells per second per device or job and method (measured on one
  loaded core), scaled by the duration; refused above ``--max-hours`` (default 12 h). On an
  accelerator the rate depends on the card, so only memory is checked there.
"""

from __future__ import annotations

import math
import os

__all__ = ["LimitError", "available_memory", "check_sweep", "check_trajectory", "check_duration",
           "SWEEP_BYTES_PER_CELL", "TRAJECTORY_BYTES_PER_SAMPLE", "CPU_CELLS_PER_S", "DEFAULT_MAX_HOURS"]

SWEEP_BYTES_PER_CELL = 400
TRAJECTORY_BYTES_PER_SAMPLE = 8 * 40
# 80 s cells per second on one CPU device: adaptive from docs/sweep.md, "Cost"; rk4 (the fixed-step path at its
# default step) measured 11.5x the adaptive rate in the same run (128 cells, lanes 32, the loaded 2-core machine).
CPU_CELLS_PER_S = {"adaptive": 110.0, "rk4": 1200.0}
DEFAULT_MAX_HOURS = 12.0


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
    return f"{b / 2**30:.3g} GiB" if b >= 2**30 else f"{b / 2**20:.3g} MiB"


def _hours(s: float) -> str:
    return f"{s / 3600:.3g} h" if s >= 3600 else f"{s / 60:.3g} min"


def _memory(need: float, what: str, max_memory_gb: float | None, flag: str) -> None:
    limit = available_memory() if max_memory_gb is None else max_memory_gb * 2**30
    if need > limit:
        src = "the memory available" if max_memory_gb is None else f"{flag} {max_memory_gb:g}"
        raise LimitError(f"{what} needs about {_gib(need)} of memory, more than {src} ({_gib(limit)}): use a "
                         f"coarser grid or shorter run, or {flag} GB to allow it")


def check_sweep(n_cells: int, settings, *, platform: str = "cpu", workers: int = 1,
                max_memory_gb: float | None = None, max_hours: float | None = None) -> dict:
    """Refuse a sweep of ``n_cells`` cells (run by a :class:`~mpajax.Settings`) that would not fit in memory, or
    (on the CPU, ``workers`` devices or jobs) would take longer than ``max_hours`` (default 12 h). Returns the
    estimates {"bytes", "seconds" (None off the CPU)}."""
    t_final, method = settings.t_final, settings.method
    need = float(n_cells) * SWEEP_BYTES_PER_CELL
    _memory(need, f"a sweep of {n_cells:,} cells", max_memory_gb, "--max-memory")
    seconds = None
    if platform == "cpu":
        rate = CPU_CELLS_PER_S.get(method, CPU_CELLS_PER_S["adaptive"]) * max(1, workers) * 80.0 / max(
            float(t_final), 1e-9)
        seconds = n_cells / rate
        hours = DEFAULT_MAX_HOURS if max_hours is None else max_hours
        if seconds > hours * 3600:
            raise LimitError(f"a sweep of {n_cells:,} cells of {t_final:g} s would take about {_hours(seconds)} "
                             f"at ~{rate:.3g} cells/s ({method}, {max(1, workers)} CPU device(s) or jobs), more than "
                             f"--max-hours {hours:g}: use a coarser grid, --jobs N, or --max-hours H to allow it")
    return {"bytes": need, "seconds": seconds}


def check_trajectory(settings, *, max_memory_gb: float | None = None) -> float:
    """Refuse a trajectory (its :class:`~mpajax.Settings`: t_final, dt) whose samples would not fit in memory;
    returns the estimate in bytes."""
    samples = settings.n_samples()
    need = samples * TRAJECTORY_BYTES_PER_SAMPLE
    _memory(need, f"a trajectory of {samples:.3g} samples ({settings.t_final:g} s every {settings.dt:g} s)",
            max_memory_gb, "--max-memory")
    return need


def check_duration(flag: str, value: float, *, allow_zero: bool = False) -> float:
    """A duration in seconds: finite and > 0 (>= 0 with ``allow_zero``)."""
    v = float(value)
    ok = math.isfinite(v) and (v >= 0 if allow_zero else v > 0)
    if not ok:
        raise LimitError(f"{flag} {value:g}: must be a finite number of seconds {'>=' if allow_zero else '>'} 0")
    return v
