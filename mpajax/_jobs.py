"""How many local processes a CPU sweep runs: one per core that is free at start-up, when the grid is large
enough to repay a process's start (interpreter, import, compile).

Plain Python (no JAX): the command line and ``reproduce`` decide before a backend starts. The measurements
behind the choice: benchmarks/parallel.py and benchmarks/README.md.
"""

from __future__ import annotations

import math
import os
import time

__all__ = ["IDLE_SHARE", "IDLE_INTERVAL_S", "MIN_CHUNKS_PER_JOB", "auto_jobs", "idle_cores", "jobs_for",
           "usable_cores"]

# A core counts as free for a second process when at least this share of it was idle at start-up.
IDLE_SHARE = 0.5
IDLE_INTERVAL_S = 0.2  # how long auto_jobs watches the CPU counters
MIN_CHUNKS_PER_JOB = 8  # a process's start costs a few seconds of CPU: fewer chunks than this do not repay it


def usable_cores() -> int:
    """The cores this process may run on (its affinity mask on Linux, else the CPU count; at least 1)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        return os.cpu_count() or 1


def _proc_stat_times(path: str = "/proc/stat") -> tuple[int, int] | None:
    """(idle, total) jiffies of all CPUs from the ``cpu`` line of /proc/stat (Linux), or None elsewhere.
    Idle is idle + iowait; total is user, nice, system, idle, iowait, irq, softirq and steal (guest time is
    already inside user). Time of niced processes counts as busy."""
    try:
        with open(path) as fh:
            fields = fh.readline().split()
    except OSError:
        return None
    if not fields or fields[0] != "cpu" or len(fields) < 5:
        return None
    vals = [int(x) for x in fields[1:9]]
    return vals[3] + (vals[4] if len(vals) > 4 else 0), sum(vals)


def idle_cores(interval: float = IDLE_INTERVAL_S, read=_proc_stat_times, sleep=time.sleep,
               n_cpus: int | None = None) -> tuple[float, str] | None:
    """Idle CPUs measured now: the idle share of the CPU counters over ``interval`` s (``read`` twice,
    ``sleep`` between) times the CPU count, with the source in words; None when the counters cannot be
    read (not Linux) or did not move."""
    a = read()
    if a is None:
        return None
    sleep(interval)
    b = read()
    if b is None or b[1] <= a[1]:
        return None
    n = n_cpus if n_cpus is not None else (os.cpu_count() or 1)
    share = min(1.0, max(0.0, (b[0] - a[0]) / (b[1] - a[1])))
    return share * n, f"{share * n:.1f} of {n} CPUs idle over {interval:g} s"


def jobs_for(n_cells: int, lanes: int, cores: int, idle: float) -> int:
    """The decision of auto_jobs: one process per free core (a core with at least IDLE_SHARE of it idle),
    at least one, at most ``cores``; one when the grid has fewer than MIN_CHUNKS_PER_JOB chunks of ``lanes``
    cells per process."""
    free = max(1, min(cores, int(math.floor(idle + 1.0 - IDLE_SHARE + 1e-9))))
    return free if n_cells >= MIN_CHUNKS_PER_JOB * lanes * free else 1


def auto_jobs(n_cells: int, lanes: int, stream=None, *, idle=None, unit: str = "process") -> int:
    """Local processes for a CPU sweep, from a measurement at start-up: the idle CPU time over 0.2 s
    (``idle_cores``: /proc/stat on Linux; elsewhere the one-minute load average, which lags: it reads
    0.5 just after a run), then ``jobs_for``. ``idle``: a reading (idle CPUs, source) to use instead
    (tests). Prints the decision and its reason on ``stream`` when given; ``unit``: what is counted ("process", or
    "host device" for devices in one process)."""
    cores = usable_cores()
    reading = idle if idle is not None else idle_cores()
    if reading is None:
        load = os.getloadavg()[0] if hasattr(os, "getloadavg") else 0.0
        # the load average lags (0.5 just after a run): 0.25 of a core added, so a core counts as free
        # when less than 0.75 of it is busy
        reading = (cores - load + 0.25, f"load average {load:.1f}")
    jobs = jobs_for(n_cells, lanes, cores, reading[0])
    if stream is not None:
        what = {"process": "processes"}.get(unit, unit + "s") if jobs > 1 else unit
        print(f"sweep: {jobs} {what} ({cores} cores, {reading[1]} at start, {n_cells} cells)", file=stream,
              flush=True)
    return jobs
