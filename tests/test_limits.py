"""Pre-flight limits (mpajax._limits) and the controller's meaningful ranges: refused with the estimate
and the flag that overrides it."""

import math

import pytest

from mpajax import ParameterError, Params
from mpajax._limits import (
    FIXED_LANES,
    LimitError,
    check_duration,
    check_steps,
    check_sweep_bound,
    check_sweep_memory,
    check_sweep_time,
    check_trajectory,
    chunk_lanes,
    needs_calibration,
    needs_step_probe,
    probe_seconds,
    sweep_plan,
)
from mpajax._settings import Settings


def test_sweep_too_big_for_memory_names_estimate_and_flag():
    with pytest.raises(LimitError, match=r"sweep of 10,000,000,000 cells .* needs about 3.\d+e\+03 GiB.*--max-memory"):
        check_sweep_memory(sweep_plan(100000 * 100000, Settings()))
    mem = check_sweep_memory(sweep_plan(100, Settings()), max_memory_gb=1.0)
    assert mem["total"] < 2**28
    with pytest.raises(LimitError, match="--max-memory 1e-06"):
        check_sweep_memory(sweep_plan(10_000, Settings()), max_memory_gb=1e-6)


def test_jobs_count_their_worker_processes_memory(cli_run, tmp_path):
    """Each worker process of --jobs N costs WORKER_BYTES on this machine: a run that would start more than the
    memory holds is refused before any process starts, naming the workers and what to change."""
    from mpajax._limits import WORKER_BYTES

    rk4 = Settings(method="rk4")
    one, sixteen = sweep_plan(441, rk4, processes=16), sweep_plan(441, rk4, processes=16, workers=15)
    assert one.memory()["workers"] == 0.0
    assert sixteen.memory()["total"] - one.memory()["total"] == pytest.approx(15 * WORKER_BYTES)
    with pytest.raises(LimitError, match=r"15 worker processes of 512 MiB each.*use fewer --jobs \(--jobs 16 starts"):
        check_sweep_memory(sixteen, max_memory_gb=4.0)
    r = cli_run(["sweep", "--omega=-2pi:2pi:21", "--sigma=-0.2:0.2:21", "--phi0", "pi/2", "--jobs", "16",
                 "--max-memory", "4GiB", "--out", tmp_path / "j.npz"])
    assert r.returncode == 2 and "7.5 GiB 15 worker processes" in r.stderr and "use fewer --jobs" in r.stderr, r.stderr
    assert not (tmp_path / "j.chunks").exists()


def test_library_jobs_refuse_workers_that_do_not_fit(tmp_path, monkeypatch):
    """sweep(..., jobs=N) from Python: N - 1 workers that the memory available (or max_memory_gb) cannot hold are
    refused before any process starts; a larger max_memory_gb lets them start."""
    import multiprocessing.context as mpc

    import mpajax._limits as limits
    from mpajax._sweep import grid_cells, sweep_cells

    def no_start(self):
        raise AssertionError("a worker was started")

    monkeypatch.setattr(mpc.SpawnProcess, "start", no_start)
    monkeypatch.setattr(limits, "available_memory", lambda: 3 * 2**30)
    cells, _ = grid_cells([0.5, 1.0], [0.0, 0.1], [1.0])
    with pytest.raises(LimitError, match=r"jobs=8: 7 worker processes of 512 MiB each need about 3.5 GiB of memory, "
                                         r"more than the memory available \(3 GiB\): use fewer jobs"):
        sweep_cells(cells, store=tmp_path / "s.chunks", jobs=8, method="rk4")
    with pytest.raises(LimitError, match=r"more than max_memory_gb=2 \(2 GiB\)"):
        sweep_cells(cells, store=tmp_path / "s.chunks", jobs=8, method="rk4", max_memory_gb=2.0)
    with pytest.raises(AssertionError, match="a worker was started"):  # a larger allowance lets them start
        sweep_cells(cells, store=tmp_path / "s.chunks", jobs=8, method="rk4", max_memory_gb=4.0)


def test_fixed_step_runs_are_bounded_by_their_step_plan():
    """What a fixed-step run allocates per step bounds it: 1e9 s at the default step, or 3 s of 1e-9 s steps,
    are refused on four cells, naming the step plan and the flag; past the step count the loop holds no flag
    allows it."""
    rk4 = Settings(method="rk4")
    for settings, steps in ((rk4.replace(t_final=1e9), "4e\\+10"), (rk4.replace(t_final=3.0, step=1e-9), "3e\\+09")):
        with pytest.raises(LimitError, match=f"sweep of 4 cells \\(.* GiB the fixed-step plan of {steps} steps per cell"
                                             ".*--max-memory GB to allow it"):
            check_sweep_memory(sweep_plan(4, settings), max_memory_gb=16.0)
    with pytest.raises(LimitError, match="3e\\+09 fixed steps per cell, more than the 2147483647 one run counts"):
        check_sweep_memory(sweep_plan(4, rk4.replace(t_final=3.0, step=1e-9)), max_memory_gb=1e6)
    assert check_sweep_memory(sweep_plan(4, rk4.replace(t_final=8000.0)))["step_plan"] < 2**24


def test_the_plan_batches_as_the_sweep_does():
    """Lanes per call, the lanes a call computes and the batches of the largest share: a short last batch
    and a small grid cost a whole batch (the fixed-step kernel: a pool per device that the cells stream
    through, a multiple of 32 lanes, for few cells the smallest power of two of 32 that holds them)."""
    rk4, adaptive = Settings(method="rk4", t_final=20.0), Settings(t_final=20.0)
    p = sweep_plan(24, rk4, lanes=2)  # tests/test_sweep_cli.py's RUN: 12 chunks of 2 cells
    assert (p.lanes, p.computed_lanes, p.batches) == (2, 32, 1)  # one pool of 32 lanes streams the 24 cells
    assert sweep_plan(24, rk4, lanes=2, processes=2).batches == 1
    assert sweep_plan(100, rk4, lanes=32).batches == 4
    p = sweep_plan(4, rk4.replace(t_final=8000.0))  # 4 cells of 8000 s: a whole 32-lane pool
    assert (p.lanes, p.computed_lanes, p.batches, p.n_steps) == (FIXED_LANES, 32, 1, 320_000)
    assert p.lane_seconds == 32 * 8000.0
    assert sweep_plan(4, adaptive).computed_lanes == 256  # chunk_lanes' cap: the adaptive batch
    assert sweep_plan(4, rk4, cpu=False).lanes == chunk_lanes(rk4.n_window_samples(), cap=1 << 16)
    p = sweep_plan(1000, rk4, lanes=100, devices=2)  # pools of 128 lanes (100 rounded up) on both devices
    assert (p.computed_lanes, p.batches) == (128, 4)


def test_sweep_time_from_a_measured_rate():
    """The time is the plan's work over a measured rate: a 2001 x 2001 grid typed for 201 x 201 is refused at
    the rate one loaded core gives (~2e4 lane-seconds per second), naming the estimate and --max-hours; the
    201 x 201 grid it was meant to be fits."""
    rk4 = Settings(method="rk4")
    with pytest.raises(LimitError, match=r"4,004,001 cells of 80 s would take about \d+(\.\d+)? h at ~\d+ cells/s "
                                         r"\(measured.*more than --max-hours 4: .*--max-hours \d+(\.\d+)? to allow it"):
        check_sweep_time(sweep_plan(2001 * 2001, rk4), 2e4, source="measured")
    assert check_sweep_time(sweep_plan(201 * 201, rk4), 2e4) < 600
    check_sweep_time(sweep_plan(2001 * 2001, rk4, processes=2), 2e4, max_hours=10.0)  # allowed
    # a small grid of a long run: its padded pool, not its cells, is the work
    assert check_sweep_time(sweep_plan(4, rk4.replace(t_final=8000.0)), 2e4, compile_s=5.0) == 5.0 + 32 * 8000 / 2e4


def test_a_sweep_no_machine_finishes_in_time_is_refused_unmeasured():
    """On the CPU a run over its budget even at FASTEST_FACTOR times the slow prior rates is refused before
    JAX loads (a bound: 'at least'); the typo grid is not that long, it is measured."""
    with pytest.raises(LimitError, match=r"16,000,000 cells of 80 s would take at least 23.7 h on the CPU "
                                         r"\(adaptive, even at 100 times.*--max-hours 4"):
        check_sweep_bound(sweep_plan(4000 * 4000, Settings()))
    check_sweep_bound(sweep_plan(4000 * 4000, Settings()), max_hours=30.0)
    check_sweep_bound(sweep_plan(2001 * 2001, Settings(method="rk4")))


def test_which_sweeps_are_calibrated():
    """A sweep that even the slow prior rates put under a minute starts at once; one that may be long is timed
    first: 4 cells of 20,000 s are, 24 cells of 20 s are not."""
    rk4 = Settings(method="rk4")
    assert not needs_calibration(sweep_plan(24, rk4.replace(t_final=20.0), lanes=2))
    assert needs_calibration(sweep_plan(4, rk4.replace(t_final=20000.0)))
    assert needs_calibration(sweep_plan(2001 * 2001, rk4))
    assert needs_calibration(sweep_plan(24, rk4.replace(t_final=20.0), lanes=2), max_hours=1e-5)  # a tight budget


def test_solver_steps_are_checked_before_a_long_solve():
    """A trajectory whose t_final may need more than max_steps is probed; the probe's rate over its first
    seconds is extrapolated and a solve over max_steps is refused, naming the estimate and --max-steps."""
    assert not needs_step_probe(Settings())  # 80 s: within 2^20 steps at any rate the parameters reach
    long = Settings(t_final=1e5)
    assert needs_step_probe(long) and not needs_step_probe(long.replace(max_steps=2**31 - 1))
    assert not needs_step_probe(Settings(method="rk4", t_final=1e5))  # fixed steps: no max_steps
    assert probe_seconds(long) == 100.0 and probe_seconds(Settings(t_final=50.0)) == 5.0
    with pytest.raises(LimitError, match=r"--t-final 100000: the solve needs about 9.5e\+06 steps \(95 per simulated "
                                         r"second over the first 100 s\), more than --max-steps 1048576: .*"
                                         r"--max-steps 12000000 to allow it"):
        check_steps(long, 9500, 100.0)
    assert check_steps(long.replace(max_steps=10**7), 9500, 100.0) == pytest.approx(9.5e6)
    with pytest.raises(LimitError, match="at most 2147483647 steps"):
        check_steps(Settings(t_final=1e9), 9500, 100.0)


def test_trajectory_limits():
    with pytest.raises(LimitError, match="trajectory of 1e\\+14 samples .* needs about .*--max-memory"):
        check_trajectory(Settings(t_final=1e12))
    assert check_trajectory(Settings()) < 2**24
    for bad in (math.nan, math.inf, -1.0, 0.0):
        with pytest.raises(LimitError, match="must be a finite number of seconds > 0"):
            check_duration("--t-final", bad)
    assert check_duration("--stall-after", 0.0, allow_zero=True) == 0.0


@pytest.mark.parametrize("key, value", [("omega", 1e300), ("omega", -2000.0), ("sigma", 1e3), ("phi0", 1e6)])
def test_meaningless_controller_values(key, value):
    with pytest.raises(ParameterError, match=f"Controller.{key} = .* out of range"):
        Params().replace(**{key: value})
