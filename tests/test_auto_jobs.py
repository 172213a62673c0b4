"""The automatic --jobs choice (`_jobs.auto_jobs`): idle CPU measured at start-up, then the decision."""

import io
import os

import pytest

from mpajax._jobs import IDLE_SHARE, _proc_stat_times, auto_jobs, idle_cores, jobs_for

BIG, LANES = 40_401, 128  # the 201 x 201 map in batches of 128: 315 chunks


def _reader(*snapshots):
    it = iter(snapshots)
    return lambda: next(it)


def test_idle_cores_from_counter_deltas():
    """Idle share of the jiffies that passed between two readings, times the CPU count; the counters'
    totals before the interval do not matter (a machine busy for hours and idle now reads idle)."""
    slept = []
    got = idle_cores(0.2, read=_reader((10_000, 90_000), (10_150, 90_200)), sleep=slept.append, n_cpus=2)
    assert slept == [0.2]
    assert got[0] == pytest.approx(2 * 150 / 200) and "1.5 of 2 CPUs idle over 0.2 s" in got[1]
    busy = idle_cores(0.2, read=_reader((80_000, 90_000), (80_000, 90_200)), sleep=lambda s: None, n_cpus=2)
    assert busy[0] == 0.0


@pytest.mark.parametrize("snapshots", [(None,), ((5, 10), None), ((5, 10), (5, 10))])
def test_idle_cores_unreadable_or_still_counters(snapshots):
    """No /proc/stat (not Linux), or counters that did not move: no reading, so auto_jobs falls back."""
    assert idle_cores(0.2, read=_reader(*snapshots), sleep=lambda s: None, n_cpus=2) is None


@pytest.mark.parametrize(("idle", "cores", "jobs"), [
    (2.0, 2, 2), (1.6, 2, 2), (IDLE_SHARE + 1.0, 2, 2),  # a core at least half idle counts as free
    (1.4, 2, 1), (0.9, 2, 1), (0.0, 2, 1),  # never fewer than one process
    (7.9, 8, 8), (3.2, 8, 3), (16.0, 8, 8),  # never more processes than cores
])
def test_jobs_for_counts_free_cores(idle, cores, jobs):
    assert jobs_for(BIG, LANES, cores, idle) == jobs


def test_jobs_for_small_grid_is_one_process():
    """Fewer than 8 chunks per process: one process, however idle (each pays ~5 s of CPU to start)."""
    assert jobs_for(8 * LANES * 2 - 1, LANES, 2, 2.0) == 1
    assert jobs_for(8 * LANES * 2, LANES, 2, 2.0) == 2


def test_auto_jobs_uses_the_reading_and_says_so():
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    s = io.StringIO()
    assert auto_jobs(BIG, LANES, stream=s, idle=(0.1, "0.1 of 2 CPUs idle over 0.2 s")) == 1
    assert f"sweep: 1 process ({cores} cores, 0.1 of 2 CPUs idle over 0.2 s at start, {BIG} cells)" in s.getvalue()
    assert auto_jobs(BIG, LANES, idle=(float(cores), "all idle")) == cores


def test_proc_stat_parses_this_machine(tmp_path):
    """The real counters (where there are any), and a file in that format."""
    f = tmp_path / "stat"
    f.write_text("cpu  100 5 50 800 20 1 2 3 0 0\ncpu0 50 2 25 400 10 0 1 1 0 0\n")
    assert _proc_stat_times(str(f)) == (820, 981)
    assert _proc_stat_times(str(tmp_path / "missing")) is None
    if os.path.exists("/proc/stat"):
        idle, total = _proc_stat_times()
        assert 0 <= idle <= total
        got = idle_cores(0.05)
        assert got is None or 0.0 <= got[0] <= (os.cpu_count() or 1)
