"""``mpajax sweep``: the (omega, sigma, phi0) grid to FILE.npz (docs/cli.md; docs/sweep.md)."""

from __future__ import annotations

import math
from pathlib import Path

from .common import (
    UsageError,
    add_limit_flags,
    add_output_flags,
    add_param_flags,
    add_solver_flags,
    check_out,
    number,
    params_from_args,
    print_json,
    settings_from_args,
)

__all__ = ["add_commands"]


def add_commands(sub) -> None:
    p = sub.add_parser("sweep", help="sweep an (omega, sigma, phi0) grid and write the window metrics")
    p.add_argument("--omega", required=True, help="LO:HI:N, rad/s, e.g. -2pi:2pi:201 (required)")
    p.add_argument("--sigma", required=True, help="LO:HI:M, rad/(s N), e.g. -0.2:0.2:201 (required)")
    p.add_argument("--phi0", required=True, help="P[,P...], rad, e.g. pi/2 or 0,pi (required)")
    p.add_argument("--out", type=Path, default=Path("sweep.npz"), metavar="FILE.npz",
                   help="result file; chunks stream to FILE.chunks/ and a rerun resumes from them; "
                        "default: sweep.npz")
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
    p.add_argument("--chunk", type=int, help="cells per device per call (count); default: from --mem-budget")
    p.add_argument("--vmap-width", type=int, help="cells vectorised together (count); default: 1 on CPU, all on "
                   "GPU")
    p.add_argument("--two-phase", action="store_true", help="faster (~1.5x on the CPU): solve to the window "
                   "start saving nothing, then the window; differs from simulate by ~the tolerance on regular "
                   "cells (docs/sweep.md); default: off")
    p.add_argument("--mem-budget", type=number, default=512.0, help="device memory per device for a chunk, MB; "
                   "default: 512 MB")
    p.add_argument("--devices", type=int, help="number of local devices (count); default: with --method rk4 on "
                   "the CPU one host device per core idle at start when the grid has at least 8 chunks per device "
                   "(their pools run at once, the same map as one device), else 1; all GPUs")
    g = p.add_argument_group("multi-process", "several processes share the cells through FILE.chunks/ "
                             "(a file system they all see); docs/sweep.md, 'Multi-process and multi-host runs'")
    g.add_argument("--coordinator", metavar="HOST:PORT", help="jax.distributed: address of process 0's "
                   "coordinator (needs --num-processes and --process-id); 'auto': let jax detect the cluster "
                   "(SLURM, Open MPI, ...); default: none")
    g.add_argument("--num-processes", type=int, help="processes in the run (count); default: one process")
    g.add_argument("--process-id", type=int, help="this process, 0 .. N-1 (without --coordinator: an "
                   "independent job that computes its share; rerun without these flags to assemble); default: none")
    g.add_argument("--jobs", type=int, help="CPU hosts: run as N local processes of one device each sharing "
                   "FILE.chunks/; this one shows its share's progress and writes FILE.npz (2 cores: 1.41x for "
                   "2,304 cells; benchmarks/parallel.py measures a machine); default: one process (with --method "
                   "rk4 it takes host devices instead: --devices)")
    p.add_argument("--clean", action="store_true", help="remove FILE.chunks/ after the file is written; "
                   "default: kept")
    add_limit_flags(p, hours=True)
    add_output_flags(p, quiet_help="no progress lines on stderr", json_help="print the summary (file, cells, mode "
                     "and motion counts) as one JSON object")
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
    check_out(args.out, ".npz", "--out")
    chunks = args.out.with_name(args.out.name[:-4] + ".chunks")
    if chunks.exists() and not chunks.is_dir():
        raise UsageError(f"--out {args.out}: {chunks} (the chunk store) exists and is not a folder")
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
        raise UsageError(f"--mem-budget {args.mem_budget:g}: must be > 0 MB")


_MAX_COUNT = 65536  # cells per batch, devices, jobs, processes


def _preflight(args, grid, settings):
    """Before any device starts or array is allocated: the parameters with every axis's ends (their ranges),
    and the grid's memory and time (mpajax._limits; --max-memory, --max-hours)."""
    from .._limits import check_sweep

    base = params_from_args(args, run_flags=False)
    for name in ("omega", "sigma"):
        for v in grid[name][:2]:
            base.replace(**{name: v})
    for v in grid["phi0"]:
        base.replace(phi0=v)
    n_cells = grid["omega"][2] * grid["sigma"][2] * len(grid["phi0"])
    platform = "cpu" if args.coordinator is None and _cpu_only() else "accelerator"
    workers = args.jobs or args.devices or 1
    check_sweep(n_cells, settings, platform=platform, workers=workers, max_memory_gb=args.max_memory,
                max_hours=args.max_hours)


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
    import shutil
    import sys

    import numpy as np

    from .. import _sweep

    grid, window = _grid(args)
    _check(args, window)
    settings = settings_from_args(args, t_final=args.t_final, window=window)
    _preflight(args, grid, settings)
    # Host devices must be requested before the backend starts. The rk4 kernel on the CPU takes one per core idle at
    # start (when the grid is big enough) in this one process: its pools run at once and the map is bit for bit
    # that of one device (one interpreter and import fewer than --jobs, docs/sweep.md). Otherwise one.
    n_devices = args.devices or 1
    n_cells = grid["omega"][2] * grid["sigma"][2] * len(grid["phi0"])
    if (args.devices is None and args.jobs is None and settings.fixed and args.coordinator is None
            and args.num_processes is None and _cpu_only()):
        from .._jobs import auto_jobs

        n_devices = auto_jobs(n_cells, args.chunk or _sweep.FIXED_LANES, stream=None if args.quiet else sys.stderr,
                              unit="host device")
    _sweep._local_cpu_devices(n_devices)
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
    params = params_from_args(args, run_flags=False)
    axes = {k: np.linspace(*grid[k]) for k in ("omega", "sigma")}
    if args.devices is None:
        devices = devices[:n_devices]
    jobs = args.jobs
    try:
        res = _sweep.sweep(axes["omega"], axes["sigma"], np.asarray(grid["phi0"]), params, settings=settings,
                           out=args.out, lanes=args.chunk, vmap_width=args.vmap_width,
                           mem_budget=args.mem_budget * 1e6, devices=devices, progress=not args.quiet, jobs=jobs,
                           **split)
    except ValueError as e:
        raise UsageError(str(e)) from None
    except _sweep.SweepJobError as e:  # a worker of --jobs died: say so on one line; the chunks are kept
        print(f"mpajax: error: {e}", file=sys.stderr)
        return 1
    if res is None:  # an independent job whose partners have not finished
        print(f"process {args.process_id}/{args.num_processes}: its cells are in {_sweep._chunk_dir(args.out)}; "
              f"others are missing; rerun without --num-processes/--process-id once all jobs are done to write "
              f"{args.out}", file=sys.stdout)
        return 0
    if jax.process_index() != 0:
        print(f"process {jax.process_index()}/{jax.process_count()}: done; process 0 writes {args.out}",
              file=sys.stdout)
        return 0
    if args.clean:
        shutil.rmtree(_sweep._chunk_dir(args.out), ignore_errors=True)
    names = res["mode_names"]
    counts = {str(names[c]): int(n) for c, n in zip(*np.unique(res["mode"], return_counts=True), strict=True)}
    motion = {str(res["motion_names"][c]): int(n)
              for c, n in zip(*np.unique(res["motion"], return_counts=True), strict=True)}
    if args.json:
        print_json({"out": str(args.out), "cells": int(res["mode"].size), "modes": counts, "motion": motion})
    else:
        print(f"wrote {args.out}: {res['mode'].size} cells, modes {counts}, motion {motion}", file=sys.stdout)
    return 0
