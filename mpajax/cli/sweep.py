"""``mpajax sweep``: the (omega, sigma, phi0) grid to FILE.npz or FILE.nc (docs/cli.md; docs/sweep.md)."""

from __future__ import annotations

import math
import sys
from pathlib import Path

from .common import (
    EXIT_MAX_STEPS,
    LogStream,
    UsageError,
    add_limit_flags,
    add_output_flags,
    add_param_flags,
    add_solver_flags,
    check_out,
    file_path,
    integer,
    log,
    memory,
    number,
    params_from_args,
    print_json,
    settings_from_args,
    warn_if_degrees,
)

__all__ = ["add_commands"]


def add_commands(sub) -> None:
    p = sub.add_parser("sweep", help="sweep an (omega, sigma, phi0) grid and write the window metrics")
    p.add_argument("--omega", required=True, help="LO:HI:N, rad/s, e.g. -2pi:2pi:201 (required)")
    p.add_argument("--sigma", required=True, help="LO:HI:M, rad/(s N), e.g. -0.2:0.2:201 (required)")
    p.add_argument("--phi0", required=True, help="P[,P...], rad, e.g. pi/2 or 0,pi (required)")
    p.add_argument("--out", type=file_path, default=Path("sweep.npz"), metavar="FILE.npz",
                   help="result file: FILE.npz (NumPy) or FILE.nc (netCDF, needs xarray: the data extra); chunks "
                        "stream to FILE.chunks/, a rerun resumes from them, and they are removed once FILE is "
                        "written (--keep-chunks keeps them); default: sweep.npz")
    add_param_flags(p)
    from .._settings import FIXED_STEP, Settings

    p.add_argument("--t-final", type=number, default=Settings.t_final,
                   help=f"duration, s; default: {Settings.t_final:g} s")
    p.add_argument("--window", help="metric window LO:HI, s; default: 70:80, or the last 10 s of a shorter run")
    p.add_argument("--method", choices=["rk4", "adaptive"], default="rk4",
                   help="rk4: fixed steps of --step s, every cell of a chunk in one loop, several times faster, its "
                   "agreement with adaptive tested (docs/sweep.md, 'Fixed-step maps'); adaptive: the Tsit5 solve "
                   "of simulate with --rtol/--atol, cell for cell equal to simulate (the reference); default: rk4")
    p.add_argument("--step", type=number, help=f"rk4 step, s; default: {FIXED_STEP:g} s")
    add_solver_flags(p)
    p.add_argument("--chunk", type=integer, help="cells per device per call (count); default: from --mem-budget")
    p.add_argument("--vmap-width", type=integer, help="cells vectorised together (count); default: 1 on CPU, all "
                   "on GPU")
    p.add_argument("--two-phase", action="store_true", help="faster (~1.5x on the CPU): solve to the window "
                   "start saving nothing, then the window; differs from simulate by ~the tolerance on regular "
                   "cells (docs/sweep.md); default: off")
    p.add_argument("--mem-budget", type=memory("--mem-budget", "MB", bare="MB"), default=512.0, metavar="SIZE",
                   help="device memory per device for a chunk, with its unit (e.g. 512MB, 2GiB; a bare number is "
                   "still MB, with a warning, for one release); default: 512MB")
    p.add_argument("--devices", type=integer, help="number of local devices (count); default: with --method rk4 on "
                   "the CPU one host device per core idle at start when the grid has at least 8 chunks per device "
                   "(their pools run at once, the same map as one device), else 1; all GPUs")
    g = p.add_argument_group("multi-process", "several processes share the cells through FILE.chunks/ "
                             "(a file system they all see); docs/parallel.md, 'Several processes, one chunk store'")
    g.add_argument("--coordinator", metavar="HOST:PORT", help="jax.distributed: address of process 0's "
                   "coordinator (needs --num-processes and --process-id); 'auto': let jax detect the cluster "
                   "(SLURM, Open MPI, ...); default: none")
    g.add_argument("--num-processes", type=integer, help="processes in the run (count); default: one process")
    g.add_argument("--process-id", type=integer, help="this process, 0 .. N-1 (without --coordinator: an "
                   "independent job that computes its share; rerun without these flags to assemble); default: none")
    g.add_argument("--jobs", type=integer, help="CPU hosts: run as N local processes of one device each, each on "
                   "its own core, sharing FILE.chunks/ (with --method rk4 on a large grid they draw cells as their "
                   "lanes free up); this one shows the progress and writes FILE.npz (benchmarks/parallel.py); "
                   "default: one process (with --method rk4 it takes host devices instead: --devices)")
    p.add_argument("--keep-chunks", action="store_true", help="keep FILE.chunks/ after FILE is written (to "
                   "extend or audit the run); default: removed")
    p.add_argument("--clean", action="store_true", help="no effect, kept for old scripts: FILE.chunks/ is removed "
                   "after a complete run unless --keep-chunks; default: off")
    add_limit_flags(p, hours=True)
    add_output_flags(p, quiet_help="no progress lines on stderr", json_help="print the summary (file, cells, the "
                     "paper's regions, amplitude regions, mode and motion counts) as one JSON object")
    p.set_defaults(run=_run_sweep)


def _grid(args):
    from .._numbers import parse_list, parse_number, parse_range

    out = {}
    for flag in ("omega", "sigma"):
        try:
            lo, hi, n = parse_range(getattr(args, flag))
        except ValueError as e:
            raise UsageError(f"--{flag} {e}") from None
        out[flag] = (lo, hi, n)
    try:
        out["phi0"] = parse_list(args.phi0)
    except ValueError as e:
        raise UsageError(f"--phi0 {e}") from None
    for v in out["phi0"]:
        warn_if_degrees("--phi0", v)
    window = None
    if args.window is not None:
        parts = args.window.split(":")
        try:
            if len(parts) != 2:
                raise ValueError("use LO:HI, e.g. 70:80")
            window = (parse_number(parts[0]), parse_number(parts[1]))
        except ValueError as e:
            raise UsageError(f"--window {args.window!r}: {e}") from None
    return out, window


def _check(args, window):
    """The flags that are not settings (those: ``settings_from_args``), before any work."""
    from .._dataset import SWEEP_SUFFIXES, chunk_dir
    from .._io import check_output_dir

    check_out(args.out, SWEEP_SUFFIXES, "--out")
    if args.out.suffix.lower() == ".nc":
        import importlib.util

        if importlib.util.find_spec("xarray") is None:
            raise UsageError(f"--out {args.out}: a netCDF file needs xarray: pip install 'mpajax[data]' (or pip "
                             "install xarray), or write FILE.npz")
    chunks = chunk_dir(args.out)
    if chunks.exists() and not chunks.is_dir():
        raise UsageError(f"--out {args.out}: {chunks} (the chunk store) exists and is not a folder")
    check_output_dir(chunks, f"--out {args.out}: its chunk store")  # a name too long for the folder, too
    if args.keep_chunks and args.clean:
        raise UsageError("--keep-chunks and --clean: give one")
    if args.clean:
        log.info("sweep: --clean has no effect: the chunk store is removed after a complete run unless "
                 "--keep-chunks")
    for flag, v in (("--chunk", args.chunk), ("--vmap-width", args.vmap_width), ("--devices", args.devices),
                    ("--jobs", args.jobs), ("--num-processes", args.num_processes)):
        if v is not None and not 1 <= v <= _MAX_COUNT:  # a batch is allocated at once: 1e11 lanes would die
            raise UsageError(f"{flag} {v}: must be an integer >= 1 (at most {_MAX_COUNT})")
    if args.jobs is not None:
        if args.coordinator is not None or args.num_processes is not None or args.process_id is not None:
            raise UsageError("--jobs N starts its own processes: do not give --coordinator, --num-processes or "
                             "--process-id with it")
        if args.devices not in (None, 1):
            raise UsageError(f"--jobs {args.jobs} --devices {args.devices}: each job runs on one device")
    n, i = args.num_processes, args.process_id
    if args.coordinator == "auto":
        if n is not None or i is not None:
            raise UsageError("--coordinator auto: jax detects --num-processes and --process-id; do not give them")
    elif (n is None) != (i is None) or (args.coordinator is not None and n is None):
        raise UsageError("--coordinator HOST:PORT, --num-processes N and --process-id I go together "
                         "(--num-processes and --process-id alone: independent jobs)")
    if n is not None and not (n >= 1 and 0 <= i < n):
        raise UsageError(f"--num-processes {n} --process-id {i}: need N >= 1 and 0 <= I < N")
    if args.coordinator not in (None, "auto"):
        host, _, port = args.coordinator.rpartition(":")
        if not host or not port.isdigit():
            raise UsageError(f"--coordinator {args.coordinator!r}: use HOST:PORT, e.g. 10.0.0.1:12345")
    if not (math.isfinite(args.mem_budget) and args.mem_budget > 0):
        raise UsageError(f"--mem-budget {args.mem_budget:g}MB: must be > 0")


_MAX_COUNT = 65536  # cells per batch, devices, jobs, processes


def _kept(store: Path) -> str:
    """What a failed run leaves for a rerun, in words ("" when nothing)."""
    try:
        n = sum(1 for _ in store.glob("c*.npz")) if store.is_dir() else 0
    except OSError:
        n = 0
    return (f"; {n} finished chunk{'s' if n != 1 else ''} kept in {store}/: a rerun resumes from "
            f"{'them' if n != 1 else 'it'}") if n else ""


def _remove_if_empty(store: Path) -> None:
    """Remove a chunk store this run made when it holds no finished chunk (its lock and manifest only): a
    failed first run leaves nothing; one with chunks stays, for a rerun to resume."""
    import shutil

    try:
        if store.is_dir() and not any(store.glob("c*.npz")):
            shutil.rmtree(store, ignore_errors=True)
    except OSError:
        pass


def _check_ranges(args, grid):
    """The parameters with every axis's end (their ranges): needs the model."""
    base = params_from_args(args, run_flags=False)
    for name in ("omega", "sigma"):
        for v in grid[name][:2]:
            base.replace(**{name: v})
    for v in grid["phi0"]:
        base.replace(phi0=v)
    return base


def _plan(args, grid, settings, processes: int):
    """The sweep's batches and memory (mpajax._limits: the formulas the run follows), refused over
    --max-memory, and on the CPU a run too long for any machine; plain Python, so it runs before JAX loads."""
    from .._limits import check_sweep_bound, check_sweep_memory, sweep_plan

    n_cells = grid["omega"][2] * grid["sigma"][2] * len(grid["phi0"])
    cpu = _cpu_only()
    plan = sweep_plan(n_cells, settings, lanes=args.chunk, mem_budget=args.mem_budget * 1e6,
                      devices=args.devices or 1, processes=processes, cpu=cpu, workers=(args.jobs or 1) - 1)
    check_sweep_memory(plan, max_memory_gb=args.max_memory)
    if cpu and args.coordinator is None:
        check_sweep_bound(plan, max_hours=args.max_hours)
    return plan


def _check_time(args, plan, settings, cells, params, devices, vmap_width) -> None:
    """A sweep that may be long is timed before it starts (mpajax._preflight: a short calibration run of its
    own batch program) and refused over --max-hours, or over --max-steps when its slowest calibration cell
    would run out of steps. A rerun that resumes from FILE.chunks/ is checked after its first batches
    instead (the cells left are known only there)."""
    from .._dataset import chunk_dir
    from .._limits import check_steps, check_sweep_time, hours, needs_calibration

    if chunk_dir(args.out).exists() or not needs_calibration(plan, args.max_hours):
        return
    from .._preflight import sweep_rate

    rate = sweep_rate(cells, params, settings, plan, device=devices[0], vmap_width=vmap_width, devices=devices)
    seconds = check_sweep_time(plan, rate.lane_seconds_per_s, compile_s=rate.compile_s, max_hours=args.max_hours,
                               source=rate.describe())
    if rate.steps_per_s is not None:
        check_steps(settings, rate.steps_per_s * rate.t_cal, rate.t_cal, what="its slowest calibration cell")
    log.info(f"sweep: estimated {hours(seconds)} for {plan.n_cells:,} cells at "
             f"{plan.n_cells / max(seconds - rate.compile_s, 1e-9):.3g} cells/s ({rate.describe()})")


def _cpu_only() -> bool:
    """Whether jax will run on the CPU, without starting a backend: no accelerator plugin or platform set."""
    import importlib.util
    import os

    plat = os.environ.get("JAX_PLATFORMS", os.environ.get("JAX_PLATFORM_NAME", ""))
    if plat:
        return plat.split(",")[0].strip().lower() == "cpu"
    return not any(importlib.util.find_spec(m) for m in ("jax_cuda12_plugin", "jax_cuda13_plugin", "jax_rocm60_plugin",
                                                          "libtpu"))


def _run_sweep(args) -> int:
    import io
    import shutil

    grid, window = _grid(args)
    _check(args, window)
    settings = settings_from_args(args, t_final=args.t_final, window=window)
    plan = _plan(args, grid, settings, args.jobs or args.num_processes or 1)  # before JAX loads
    from .._jobs import usable_cores

    cores = usable_cores()
    if args.jobs is not None and args.jobs > cores:
        log.info(f"sweep: --jobs {args.jobs} on {cores} core{'s' if cores > 1 else ''}: the processes share them (no "
                 f"faster than --jobs {cores})")

    import numpy as np

    from .. import _sweep
    from .._limits import DEFAULT_MAX_HOURS

    params = _check_ranges(args, grid)
    # Host devices must be requested before the backend starts. The rk4 kernel on the CPU takes one per core idle at
    # start (when the grid is big enough) in this one process: its pools run at once and the map is bit for bit
    # that of one device (one interpreter and import fewer than --jobs, docs/sweep.md). Otherwise one.
    n_devices, decision = args.devices or 1, io.StringIO()  # said once the run is allowed: a refusal stays one line
    if (args.devices is None and args.jobs is None and settings.fixed and args.coordinator is None
            and args.num_processes is None and _cpu_only()):
        from .._jobs import auto_jobs

        n_devices = auto_jobs(plan.n_cells, args.chunk or _sweep.FIXED_LANES, stream=decision, unit="host device")
    _sweep._local_cpu_devices(n_devices)
    if (args.jobs or 1) > 1:  # one core for each process (or fewer than they): one XLA thread (_xlaflags.py)
        from .._xlaflags import one_thread_pool

        one_thread_pool()
    split = {}
    if args.coordinator is not None:  # before any device is used
        auto = args.coordinator == "auto"
        _sweep.distributed_init(None if auto else args.coordinator, args.num_processes, args.process_id)
    elif args.num_processes is not None:
        split = {"process_index": args.process_id, "process_count": args.num_processes}
    import jax

    devices = jax.local_devices()
    if args.devices is not None:
        if args.devices > len(devices):
            raise UsageError(f"--devices {args.devices}: only {len(devices)} local devices")
        devices = devices[: args.devices]
    axes = {k: np.linspace(*grid[k]) for k in ("omega", "sigma")}
    if args.devices is None:
        devices = devices[:n_devices]
    jobs = args.jobs
    cells, _ = _sweep.grid_cells(axes["omega"], axes["sigma"], np.asarray(grid["phi0"]))
    vmap_width = args.vmap_width or _sweep.default_vmap_width(devices, plan.lanes)
    try:
        _check_time(args, plan, settings, cells, params, devices, vmap_width)
    except ValueError as e:
        raise UsageError(str(e)) from None
    if decision.getvalue():
        log.info(decision.getvalue().rstrip("\n"))
    # under jax.distributed a process stopping alone would leave the others at a barrier: no budget there
    budget = None if args.coordinator is not None else 3600.0 * (args.max_hours or DEFAULT_MAX_HOURS)
    store = _sweep._chunk_dir(args.out)
    new_store = not store.exists()
    try:
        res = _sweep.sweep(axes["omega"], axes["sigma"], np.asarray(grid["phi0"]), params, settings=settings,
                           out=args.out, lanes=args.chunk, vmap_width=args.vmap_width,
                           mem_budget=args.mem_budget * 1e6, devices=devices,
                           progress=False if args.quiet else LogStream(), jobs=jobs, max_seconds=budget,
                           max_memory_gb=args.max_memory, **split)
    except BaseException as e:
        if new_store:
            _remove_if_empty(store)
        kept = _kept(store)
        if isinstance(e, OSError):  # the store's own files (its journal, its folder) on a full disk, ...
            from .._io import write_error

            raise UsageError(f"{write_error(store, e)}{kept}") from None
        if isinstance(e, ValueError):
            raise UsageError(f"{e}{kept}") from None
        if isinstance(e, _sweep.SweepJobError):  # a worker of --jobs died: one line; the chunks are kept
            print(f"mpajax: error: {e}", file=sys.stderr)
            return 1
        raise
    if res is None:  # an independent job whose partners have not finished
        print(f"process {args.process_id}/{args.num_processes}: its cells are in {_sweep._chunk_dir(args.out)}; "
              f"others are missing; rerun without --num-processes/--process-id once all jobs are done to write "
              f"{args.out}", file=sys.stdout)
        return 0
    if jax.process_index() != 0:
        print(f"process {jax.process_index()}/{jax.process_count()}: done; process 0 writes {args.out}",
              file=sys.stdout)
        return 0
    if not args.keep_chunks and not split and args.coordinator is None:  # other processes may still read it
        shutil.rmtree(store, ignore_errors=True)
        log.debug(f"sweep: removed {store} (--keep-chunks keeps it)")
    from .._modes import label_counts

    counts = label_counts(res)
    out_of_steps = counts["modes"].get("out-of-steps", 0)
    if args.json:
        print_json({"out": str(args.out), "cells": int(res["mode"].size), **counts, "max_steps": out_of_steps})
    else:
        print(f"wrote {args.out}: {res['mode'].size} cells, the paper's regions {counts['regions']}, amplitude "
              f"regions {counts['amp_regions']}, modes {counts['modes']}, motion {counts['motion']}", file=sys.stdout)
    if out_of_steps:
        print(f"mpajax: incomplete: {out_of_steps} of {res['mode'].size} cells ran out of solver steps before "
              f"t_final (--max-steps {settings.max_steps}; labelled out-of-steps in {args.out}): give a larger "
              "--max-steps to finish them", file=sys.stderr)
        return EXIT_MAX_STEPS
    return 0
