"""The bifurcation sweep: every cell of an (omega, sigma, phi0) grid in one compiled, vmapped, sharded call.

How each cell is integrated is a :class:`~mpajax.Settings`: ``method="adaptive"`` runs the single-run solve of
``mpajax.simulate`` (the same steps) saving only the metric window's samples; ``method="rk4"`` runs every cell
of a batch as a lane of the fixed-step kernel (``_fixedstep``). Either way the window is reduced on the device
to the per-cell metrics of ``_metrics.window_metrics`` and ``_metrics.oscillator_metrics``. Cells are flattened in
(phi0, omega, sigma) order, run in batches of ``lanes`` cells per device (vmap inside one jit; a
``shard_map`` over a Mesh of the local devices splits each batch), and every batch is written to a
chunk store as soon as it is done, so an interrupted sweep resumes where it stopped. Design and file
format: docs/sweep.md.
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import sys
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np

from ._dataset import SweepData, chunk_dir, write_sweep
from ._domain import traced
from ._dynamics import initial_state
from ._fixedstep import run_cells
from ._limits import FIXED_LANES, batch_lanes, check_workers_memory, chunk_lanes, pool_lanes
from ._metrics import oscillator_metrics, window_metrics
from ._modes import MODE_NAMES, MOTION_NAMES, label_sweep
from ._params import Params
from ._results import DIVERGENCE_CAUSES, Divergence, divergence_code, result_code
from ._settings import FIELDS, Settings
from ._store import Progress, _Store
from ._xlaflags import one_thread_pool

if TYPE_CHECKING:
    from collections.abc import Sequence
    from typing import Any, TextIO

    from jax.typing import ArrayLike

__all__ = ["sweep", "sweep_cells", "distributed_init", "grid_cells", "chunk_lanes", "default_vmap_width",
           "save_sweep", "METRIC_KEYS", "STORE_VERSION", "FIXED_LANES"]

AXES = ("phi0", "omega", "sigma")  # array layout of the sweep file
STORE_VERSION = 1
# Per-cell outputs, in the order they are stored.
METRIC_KEYS = ("phi_mean", "phi_mean_raw", "phi_bar", "phi_R", "amplitude", "n_peaks", "swing", "posture", "speed1",
               "speed2", "alternation", "speed_cv", "eq9_residual", "peak_spread", "stopped", "t_end", "divergence",
               "result", "num_steps")
_INT_KEYS = {"divergence": np.int8, "result": np.int16, "num_steps": np.int64, "stopped": np.bool_}


def grid_cells(omega: ArrayLike, sigma: ArrayLike, phi0: ArrayLike,
               extra: dict | None = None) -> tuple[dict[str, np.ndarray], tuple[int, ...]]:
    """Flatten the grid to cells in (phi0, omega, sigma) C order.

    ``extra`` maps other parameter leaves (``A``, ``gamma``, ``braid_angle``, ...) to scalars or arrays
    broadcastable to the grid shape (phi0, omega, sigma). Returns ({leaf: (n_cells,)}, grid shape).
    """
    axes = {"omega": omega, "sigma": sigma, "phi0": phi0}
    for k, v in axes.items():
        a = np.atleast_1d(np.asarray(v, dtype=float))
        if a.ndim != 1 or a.size == 0 or not np.all(np.isfinite(a)):
            raise ValueError(f"{k}: need a non-empty 1-D array of finite numbers")
        axes[k] = a
    shape = (axes["phi0"].size, axes["omega"].size, axes["sigma"].size)
    P, O, S = np.meshgrid(axes["phi0"], axes["omega"], axes["sigma"], indexing="ij")
    cells = {"phi0": P.ravel(), "omega": O.ravel(), "sigma": S.ravel()}
    for k, v in (extra or {}).items():
        if k in cells:
            raise ValueError(f"extra leaf {k!r} is a grid axis")
        try:
            cells[k] = np.broadcast_to(np.asarray(v, dtype=float), shape).ravel().copy()
        except ValueError:
            raise ValueError(f"extra leaf {k!r}: shape {np.shape(v)} does not broadcast to the grid {shape}") from None
    return cells, shape


def _cell(cell: dict, base: Params, ts, settings: Settings):
    """One cell by the adaptive method: Params with the cell's leaves, the simulate solve, the window metrics.

    ``settings.two_phase``: solve 0 -> window start saving nothing but the end state, then window start ->
    t_final saving the window samples. Saving the window's samples costs on every step of an adaptive solve
    that carries them, so this is faster per cell (benchmarks/two_phase.py), but the restart at the window start
    (a step clipped to land on it, a fresh initial step) makes it differ from ``simulate`` by about the solver
    tolerance on regular cells, and by anything on chaotic ones. Opt-in; its error bound is tested."""
    import diffrax as dfx  # the adaptive path's solver (the fixed-step path loads no diffrax)

    from ._simulate import solve

    p = base.replace(**cell)
    y0 = initial_state(p, jnp)
    t_end_all = jnp.asarray(settings.t_final)
    if not settings.two_phase:
        _, ys, t_end, div, res, nsteps = solve(p, y0, ts, jnp.asarray(0.0), t_end_all, settings)
    else:
        w0 = ts[:1]
        _, y1, t1, div1, res1, n1 = solve(p, y0, w0, jnp.asarray(0.0), w0[0], settings)
        ok = (div1 == Divergence.none) & (res1 == dfx.RESULTS.successful)
        _, ys2, t2, div2, res2, n2 = solve(p, jnp.where(ok, y1[0], y0), ts, w0[0], t_end_all, settings)
        ys = jnp.where(ok, ys2, jnp.inf)
        t_end, nsteps = jnp.where(ok, t2, t1), n1 + jnp.where(ok, n2, 0)
        div, res = Divergence.where(ok, div2, div1), dfx.RESULTS.where(ok, res2, res1)
    out = _window_outputs(ts, ys, p, settings.window)
    out.update(t_end=t_end, divergence=divergence_code(div), result=result_code(res), num_steps=nsteps)
    return out


def _window_outputs(ts, ys, p, window):
    """Every per-cell metric of the window samples: both paths (adaptive, fixed-step) call this."""
    return window_metrics(ts, ys, window) | oscillator_metrics(ts, ys, p, window)


def default_vmap_width(devices, lanes: int) -> int:
    """Cells vectorised together per device: all lanes on an accelerator; 1 on the CPU, where a
    vmapped adaptive solve is slower per cell (every lane steps until the slowest is done, and branches
    become selects) and rounds differently from the single-run solve (docs/sweep.md, "CPU vs vmap")."""
    return 1 if devices[0].platform == "cpu" else lanes


def _batch_fn(ts, settings: Settings, devices, vmap_width):
    """jit(shard_map(lax.map(vmap(cell)))) over the devices; returns (run(cells, base), sharding).

    ``lax.map`` with ``batch_size`` runs ``vmap_width`` cells at a time vectorised, the groups in a
    loop; width 1 is the scalar solve of ``simulate`` itself. The base parameters are an argument with
    every numeric leaf traced (``_domain.traced``), as ``simulate`` passes them: so a cell runs the same
    program as ``simulate`` on its parameters, and sweeps that differ only in their base values (a
    calibration's parameter sets) share one compile."""
    if settings.fixed:
        raise ValueError("the fixed-step path runs in _fixedstep.run_cells' pools, not in a batch program")

    def one(c, base):
        return _cell(c, base, jnp.asarray(ts), settings)

    def local(cells, base):
        return jax.lax.map(lambda c: one(c, base), cells, batch_size=vmap_width if vmap_width > 1 else None)

    if len(devices) == 1:
        fn = jax.jit(local)
        return (lambda cells, base: fn(cells, traced(base))), None
    mode = os.environ.get("MPAJAX_SWEEP_SHARDING", "dispatch")
    if mode == "dispatch":
        # The single-device program on each device's slice, dispatched asynchronously so the devices
        # run at once. shard_map and pmap compile a different program whose rounding differs at the
        # ulp level, which ill-conditioned (stopped, chaotic) cells amplify; this path gives the
        # 1-device arrays bit for bit.
        fn = jax.jit(local)

        def run(cells, base):
            n, tb = len(devices), traced(base)
            parts = [jax.device_put(jax.tree.map(lambda a, i=i: a[i::n], cells), d) for i, d in enumerate(devices)]
            outs = jax.device_get([fn(p, jax.device_put(tb, d)) for p, d in zip(parts, devices, strict=True)])
            return jax.tree.map(lambda *a: np.stack(a, 1).reshape(-1, *a[0].shape[1:]), *outs)

        return run, None
    if mode == "pmap":
        # pmap compiles the single-device program once per device: the same rounding as 1 device.
        pm = jax.pmap(local, devices=devices, in_axes=(0, None))

        def run(cells, base):
            n = len(devices)
            x = jax.tree.map(lambda a: a.reshape(n, -1, *a.shape[1:]), cells)
            return jax.tree.map(lambda a: a.reshape(-1, *a.shape[2:]), pm(x, traced(base)))

        return run, None
    from jax.sharding import Mesh, NamedSharding
    from jax.sharding import PartitionSpec as P

    mesh = Mesh(np.asarray(devices), ("cells",))
    # check_vma off: diffrax's while loops carry unbatched counters next to per-cell state.
    f = jax.jit(jax.shard_map(local, mesh=mesh, in_specs=(P("cells"), P()), out_specs=P("cells"), check_vma=False))
    return (lambda cells, base: f(cells, traced(base))), NamedSharding(mesh, P("cells"))


_FN_CACHE: dict = {}


def _cached_batch_fn(ts, settings, devices, vmap_width):
    """Reuse the compiled batch function across calls with the same settings and devices (any base: its
    values are arguments, its static fields part of jit's own key)."""
    key = (settings, ts.size, tuple(d.id for d in devices), vmap_width)
    if key not in _FN_CACHE:
        if len(_FN_CACHE) > 8:
            _FN_CACHE.clear()
        _FN_CACHE[key] = _batch_fn(ts, settings, devices, vmap_width)
    return _FN_CACHE[key]


# How many cells a batch holds (chunk_lanes, FIXED_LANES, batch_lanes) is written in _limits, which the
# pre-flight estimates read before JAX loads.


def sweep_key(cells: dict, base: Params, settings: Settings) -> str:
    """Hash of everything that determines the per-cell values (not the batching or devices)."""
    h = hashlib.sha256()
    # A parameter set to None is "not set" (e.g. MPA.S_fit): it is left out, so that adding an optional
    # parameter leaves the key of every run that does not set it, and the stores it names, as they are.
    params = {k: v for k, v in base.to_dict().items() if v is not None}
    h.update(json.dumps({"v": STORE_VERSION, "params": params, "settings": settings.to_dict()},
                        sort_keys=True).encode())
    for k in sorted(cells):
        h.update(k.encode())
        h.update(np.ascontiguousarray(cells[k], dtype="<f8").tobytes())
    return h.hexdigest()[:32]


def _store_spec(cells: dict, base: Params, settings: Settings, key: str) -> dict:
    """What a sweep's chunk store records: the key, the grid (each leaf's values, or their range when
    there are many), the parameters and the solver settings."""
    grid = {}
    for k, v in sorted(cells.items()):
        u = np.unique(v)
        grid[k] = u.tolist() if u.size <= 2000 else {"n_unique": int(u.size), "min": float(u[0]), "max": float(u[-1])}
    return {"key": key, "grid": grid, "params": {k: v for k, v in base.to_dict().items() if v is not None},
            "settings": settings.to_dict()}


def distributed_init(coordinator: str | None = None, num_processes: int | None = None,
                     process_id: int | None = None, timeout_s: int = 300) -> None:
    """``jax.distributed.initialize`` for a multi-process sweep; call before any device is used.

    With all three arguments None, jax detects the cluster (SLURM, Open MPI, ...; see the jax docs);
    ``coordinator`` is HOST:PORT of process 0 (jax also reads ``JAX_COORDINATOR_ADDRESS``).
    """
    jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes,
                               process_id=process_id, initialization_timeout=int(timeout_s))


_BARRIERS = [0]


def _barrier(key: str) -> None:
    """Wait until every process of the ``jax.distributed`` job has reached this point.

    jax's public barrier (``multihost_utils.sync_global_devices``, a collective over every process's
    devices). It takes no timeout: a lost process stalls the others until jax's own collective timeout."""
    from jax.experimental import multihost_utils

    _BARRIERS[0] += 1
    multihost_utils.sync_global_devices(f"mpajax-sweep-{key}-{_BARRIERS[0]}")


def sweep_cells(cells: dict, params: Params | None = None, *, settings: Settings | None = None,
                lanes: int | None = None, vmap_width: int | None = None, mem_budget: float = 512e6,
                devices: Sequence[jax.Device] | None = None, store: str | Path | None = None,
                progress: bool | TextIO = False, process_index: int | None = None, process_count: int | None = None,
                jobs: int | None = None, max_seconds: float | None = None, max_memory_gb: float | None = None,
                _share: _Share | None = None,
                **options: Any) -> dict | None:
    """Metrics of flat cells {leaf: (n,)} (any Params leaf names: omega, sigma, phi0, A, gamma, ...).

    ``settings`` (a :class:`~mpajax.Settings`; default ``Settings()``, the adaptive solve of ``simulate``) says
    how each cell is integrated and measured; keyword ``options`` (any Settings field: ``t_final``, ``window``,
    ``method``, ``step``, ``rtol``, ...) replace its values. ``method="rk4"`` runs all ``lanes`` cells of a batch
    in one fixed-step loop (mpajax/_fixedstep.py; its agreement with the adaptive path is tested,
    docs/sweep.md).

    Each device runs ``lanes`` cells per call, ``vmap_width`` of them vectorised at a time (default:
    see :func:`default_vmap_width`); ``mem_budget`` (bytes per device) sizes ``lanes`` when not given.
    Returns {metric: (n,)} (METRIC_KEYS). With ``store`` (a directory), finished batches are read
    from it and new ones written to it.

    Several processes share the cells through one ``store`` (on a file system they all see): process
    ``i`` of ``n`` computes the cells with ``index % n == i`` not yet in the store. Defaults:
    ``jax.process_index()`` / ``jax.process_count()``, so under ``jax.distributed`` every process takes
    its share, waits at a barrier for the others and returns the whole result. Without
    ``jax.distributed`` (explicit ``process_index``/``process_count``, independent jobs) a process
    returns None while other processes' cells are still missing; rerunning with ``process_count=1``
    then only gathers the store.

    ``jobs`` (CPU hosts, needs ``store``): this process and ``jobs - 1`` spawned worker processes of one
    device each, each on its own core where there are enough, share the cells (the fixed-step kernel on a grid
    of more than one pool of lanes per process: each draws blocks of cells from one shared counter as its lanes
    free up; otherwise every ``jobs``-th cell),
    then this one gathers the store (benchmarks/parallel.py measures what it gains). The workers (about 0.5 GiB
    each) must fit in ``max_memory_gb`` (default: the memory available), or the call is refused before any starts.

    ``max_seconds``: a time budget checked once, at the first rate measured without the compile (the second
    batch): a run it puts over the budget stops there with a ``LimitError`` giving the estimate
    (``_store.Progress``); its finished batches stay in the store.
    """
    settings = Settings.build(settings, **options)
    if jobs is not None and int(jobs) > 1:
        if process_index is not None or process_count is not None or jax.process_count() > 1:
            raise ValueError("jobs starts its own processes: do not combine it with process_index/process_count "
                             "or jax.distributed")
        if store is None:
            raise ValueError("jobs needs a store (out=FILE.npz): the processes share it")
        if jax.default_backend() != "cpu":  # every worker would see every accelerator
            raise ValueError(f"jobs is for CPU hosts; on {jax.default_backend()} use the devices (--devices)")
        check_workers_memory(int(jobs), max_memory_gb)
        execution = {"lanes": lanes, "vmap_width": vmap_width, "mem_budget": mem_budget}
        return _run_jobs(cells, params, store, int(jobs), settings, execution, progress, max_seconds)
    base = Params() if params is None else params
    cells = {k: np.asarray(v, dtype=float).ravel() for k, v in cells.items()}
    n = {v.size for v in cells.values()}
    if len(n) != 1 or 0 in n:
        raise ValueError(f"cells: every leaf needs the same non-zero length, got {sorted(n)}")
    n = n.pop()
    for k in cells:  # fail fast on a bad leaf name, and on concrete values out of range
        base.replace(**{k: cells[k][:1].copy()})
    coordinated = process_count is None and jax.process_count() > 1
    process_count = jax.process_count() if process_count is None else int(process_count)
    process_index = jax.process_index() if process_index is None else int(process_index)
    if not 0 <= process_index < process_count:
        raise ValueError(f"process_index {process_index} must be in [0, process_count = {process_count})")
    if process_count > 1 and store is None:
        raise ValueError("a multi-process sweep needs a store (out=FILE.npz) that every process can see")
    ts = settings.window_times()
    devices = list(devices or jax.local_devices())
    lanes = batch_lanes(ts.size, settings.fixed, devices[0].platform == "cpu", mem_budget, lanes)
    vmap_width = min(vmap_width or default_vmap_width(devices, lanes), lanes)
    batch = lanes * len(devices)
    key = sweep_key(cells, base, settings)
    st = _Store(store, _store_spec(cells, base, settings, key), n, keys=METRIC_KEYS, dtypes=_INT_KEYS,
                what="sweep") if store else None
    done = st.done_mask() if st else np.zeros(n, bool)
    # This process's share, strided over the cells (neighbouring cells cost alike, so the shares do
    # too); independent of the batch size, so processes with different device counts still cover
    # every cell exactly once.
    shared = _share is not None and settings.fixed  # the processes of one jobs run draw cells from one counter
    own = np.arange(n) if shared else np.arange(process_index, n, process_count)
    todo = own[~done[own]]
    results = {}
    tag = f"[process {process_index}/{process_count}] " if process_count > 1 and not shared else ""
    stream = progress if hasattr(progress, "write") else sys.stderr if progress else None  # True, or a stream
    tracker = Progress(own.size, own.size - todo.size, stream=stream, tag=tag, budget_s=max_seconds,
                       store=st.path if st else None)
    if settings.fixed and todo.size:  # the kernel's pools of lanes, one per device
        order, update = None, tracker.update
        if shared:  # cells in blocks from the shared counter, as positions in todo (the cells of the grid that
            # were not in the store when this process read it: one that another process of the run finished
            # before then is skipped here; each cell is drawn once)
            position = np.full(n, -1)
            position[todo] = np.arange(todo.size)
            order = (int(position[i]) for i in _share.draw(n) if position[i] >= 0)
            update = _share.progress(tracker.update)
        _fixed_sweep(cells, base, settings, todo, lanes, devices, st, results, update, order)
        todo = todo[:0]
    fn, sharding = _cached_batch_fn(ts, settings, devices, vmap_width) if todo.size else (None, None)
    for first in range(0, todo.size, batch):
        need = todo[first:first + batch]
        idx = np.concatenate([need, np.full(batch - need.size, need[0])])  # pad: one compiled shape
        x = {k: jnp.asarray(v[idx]) for k, v in cells.items()}
        if sharding is not None:
            x = jax.device_put(x, sharding)
        y = jax.device_get(fn(x, base))
        out = {k: np.asarray(y[k])[: need.size].astype(_INT_KEYS.get(k, np.float64)) for k in METRIC_KEYS}
        if st:
            st.write(need, out)
        else:
            for k, v in out.items():
                results.setdefault(k, np.zeros(n, _INT_KEYS.get(k, np.float64)))[need] = v
        done[need] = True
        tracker.update(need.size)
    if coordinated:
        _barrier(key)  # every process has written its chunks
    if st is None:
        return results
    done = st.done_mask()
    if not done.all():
        if process_count == 1 or coordinated:
            raise RuntimeError(f"sweep store {st.path}: {int((~done).sum())} cells missing")  # pragma: no cover
        return None
    return st.gather()


def _fixed_sweep(cells, base, settings: Settings, todo, lanes, devices, st, results, progress, order=None) -> None:
    """The cells ``todo`` by the fixed-step kernel (``_fixedstep.run_cells``: a pool of ``lanes`` lanes on each
    device, cells leaving it as they settle or diverge, the window in full batches; the devices run at once).
    Finished cells go to the store ``st`` (or into ``results``) in chunks of ``lanes`` cells as soon as that many
    are done, the rest at the end; ``progress(n)`` after each chunk of n cells. ``order``: positions in ``todo``
    in the order they are run (``run_cells``; default all, in order)."""
    chunk, n_all = max(1, int(lanes)), next(iter(cells.values())).size
    pending: list = []  # (cell indices, outputs) finished and not written yet

    def flush(everything):
        while pending and (everything or sum(p[0].size for p in pending) >= chunk):
            idx = np.concatenate([p[0] for p in pending])
            out = {k: np.concatenate([np.asarray(p[1][k]) for p in pending]) for k in METRIC_KEYS}
            order = np.argsort(idx)
            now, later = order[:chunk], order[chunk:]
            pending[:] = [(idx[later], {k: v[later] for k, v in out.items()})] if later.size else []
            part = {k: v[now].astype(_INT_KEYS.get(k, np.float64)) for k, v in out.items()}
            if st:
                st.write(idx[now], part)
            else:
                for k, v in part.items():
                    results.setdefault(k, np.zeros(n_all, _INT_KEYS.get(k, np.float64)))[idx[now]] = v
            progress(now.size)

    def on_done(i, out):
        pending.append((todo[i], out))
        flush(False)

    run_cells({k: v[todo] for k, v in cells.items()}, base, settings.window_times(), settings.t_final, settings.step,
              on_done, lanes=pool_lanes(-(-todo.size // len(devices)), chunk), devices=devices, order=order)
    flush(True)


class _Share:
    """How the processes of one ``jobs`` run of the fixed-step kernel split the grid: each draws the next block of
    cell indices from one counter in shared memory when its pool has free lanes, so a process that starts late
    (a spawned interpreter imports JAX first) or runs slower takes fewer cells and none waits for another at the
    end; and one count of the cells done, which the parent's progress reports."""

    BLOCK = 32  # cells per draw: small against a pool of lanes, so the processes end within a call of each other

    def __init__(self, ctx):
        self.next = ctx.Value("q", 0)
        self.done = ctx.Value("q", 0)

    def draw(self, n: int):
        """Indices 0..n-1, each handed to exactly one of the processes that draw."""
        while True:
            with self.next.get_lock():
                first = self.next.value
                self.next.value = first + self.BLOCK
            if first >= n:
                return
            yield from range(first, min(first + self.BLOCK, n))

    def progress(self, update):
        """A progress callback that adds a process's finished cells to the shared count and hands ``update`` the
        cells every process finished since its last call."""
        seen = [0]

        def add(k: int) -> None:
            with self.done.get_lock():
                self.done.value += int(k)
                total = self.done.value
            update(total - seen[0])
            seen[0] = total

        return add


class SweepJobError(RuntimeError):
    """A worker process of ``sweep(..., jobs=N)`` failed (its finished chunks are kept)."""


def _job(cells: dict, params: dict, store: str, index: int, jobs: int, settings: dict, execution: dict,
         parent: int | None = None, core: int | None = None, share: _Share | None = None) -> None:
    """A spawned worker of ``jobs`` (a fresh interpreter): one host device, its share into the store (the cells it
    draws from ``share``, or every ``jobs``-th), on its own ``core`` when given. It ends when ``parent`` (the
    process that started it) dies."""
    _end_with_parent(parent)
    # Ctrl-C in a terminal reaches the whole process group: the command stops its workers itself (and says so
    # in one line), so a worker's own KeyboardInterrupt would only add a traceback
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if core is not None:
        _pin({core})
    one_thread_pool()  # on its core (or sharing the cores with the others): one XLA thread
    _local_cpu_devices(1)
    sweep_cells(cells, Params.from_dict(params), settings=Settings.from_dict(settings), store=store,
                process_index=index, process_count=jobs, _share=share, **execution)


_PR_SET_PDEATHSIG = 1  # linux/prctl.h


def _end_with_parent(parent: int | None, interval: float = 0.5) -> None:
    """End this process when ``parent`` dies (a SIGKILL of the command leaves no one to terminate its workers):
    on Linux the kernel sends SIGKILL at once (``prctl(PR_SET_PDEATHSIG)``), and everywhere a thread that polls
    the parent's pid every ``interval`` s. Killed between batches or inside one, a worker leaves the store
    as a kill of the command does: whole chunks only, resumable."""
    if parent is None:
        return
    if sys.platform.startswith("linux"):
        import ctypes

        try:
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        except (OSError, AttributeError):  # no prctl in this libc: the thread below still watches
            pass
    if os.getppid() != parent:  # the parent died before the signal was set
        os._exit(1)

    def watch():
        while os.getppid() == parent:
            time.sleep(interval)
        os._exit(1)

    threading.Thread(target=watch, name="mpajax-parent-watch", daemon=True).start()


def _affinity() -> list[int] | None:
    """The cores this process may run on (Linux), or None where that cannot be read or set."""
    try:
        return sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return None


def _pin(cores: set[int]) -> None:
    """Run every thread of this process (and those it starts) on ``cores``. Threads of a JAX CPU backend share
    one pool: unpinned, the threads of the processes of one run migrate over each other's cores
    (docs/parallel.md)."""
    tasks = os.listdir("/proc/self/task") if os.path.isdir("/proc/self/task") else ["0"]
    for tid in tasks:
        try:
            os.sched_setaffinity(int(tid), cores)
        except OSError:  # a thread that ended meanwhile
            pass


def _run_jobs(cells, params, store, jobs, settings: Settings, execution: dict, progress, max_seconds=None):
    import multiprocessing as mp

    base = Params() if params is None else params
    cells = {k: np.asarray(v, dtype=float).ravel() for k, v in cells.items()}
    ctx = mp.get_context("spawn")  # fresh interpreters: jax and its device count start clean
    allowed = _affinity()
    cores = allowed[:jobs] if allowed is not None and len(allowed) >= jobs else None  # one core each, if enough
    share = None
    if settings.fixed:  # cells drawn as lanes free up, where the grid fills more than one pool per process
        pool = pool_lanes(1 << 30, batch_lanes(settings.window_times().size, True, True, execution["mem_budget"],
                                               execution["lanes"]))
        share = _Share(ctx) if next(iter(cells.values())).size > jobs * pool else None
    procs = [ctx.Process(target=_job, args=(cells, base.to_dict(), str(store), i, jobs, settings.to_dict(),
                                            execution, os.getpid(), None if cores is None else cores[i], share),
                         daemon=True)
             for i in range(1, jobs)]
    try:
        for p in procs:  # returns once the worker has read its arguments (after importing mpajax)
            try:
                p.start()
            except OSError as e:  # no memory or process slots left
                raise SweepJobError(f"a sweep job could not start: {e}") from e
        if cores is not None:
            _pin({cores[0]})
        sweep_cells(cells, base, settings=settings, store=store, process_index=0, process_count=jobs,
                    progress=progress, max_seconds=max_seconds, _share=share, **execution)
        for p in procs:
            p.join()
        failed = [f"{i} (exit code {p.exitcode})" for i, p in enumerate(procs, 1) if p.exitcode != 0]
        if failed:
            raise SweepJobError(f"sweep job {', '.join(failed)} failed; the finished chunks are kept in {store}: "
                               "rerun to resume")
    finally:  # an error or Ctrl-C here stops the workers too
        for p in procs:
            if p.pid is not None and p.is_alive():
                p.terminate()
                p.join()
        if cores is not None:
            _pin(set(allowed))
    return sweep_cells(cells, base, settings=settings, store=store, process_index=0, process_count=1,
                       **execution)  # only gathers


def sweep(omega: ArrayLike, sigma: ArrayLike, phi0: ArrayLike, params: Params | None = None, *,
          settings: Settings | None = None, extra: dict | None = None, out: str | Path | None = None,
          **kw: Any) -> SweepData | None:
    """Sweep the (omega, sigma, phi0) grid; arrays shaped (phi0, omega, sigma).

    ``settings`` and the keyword settings options as in :func:`sweep_cells`. ``out`` (FILE.npz, or FILE.nc
    for netCDF): stream batches to ``FILE.chunks/`` (resumable: rerun to continue) and write the assembled
    file (under ``jax.distributed``: process 0 writes it). Other keywords go to :func:`sweep_cells`. Returns a
    :class:`~mpajax.SweepData`, the object ``load_sweep(out)`` gives, or None for an independent process of a
    multi-process run whose partners are not finished.
    """
    base = Params() if params is None else params
    options = {k: kw.pop(k) for k in list(kw) if k in FIELDS}
    settings = Settings.build(settings, **options)
    cells, shape = grid_cells(omega, sigma, phi0, extra)
    store = kw.pop("store", None) or (_chunk_dir(out) if out is not None else None)
    m = sweep_cells(cells, base, settings=settings, store=store, **kw)
    if m is None:
        return None
    res = {"omega": np.atleast_1d(np.asarray(omega, float)), "sigma": np.atleast_1d(np.asarray(sigma, float)),
           "phi0": np.atleast_1d(np.asarray(phi0, float))}
    res.update({k: v.reshape(shape) for k, v in m.items()})
    label_sweep(res, settings.window[1] - settings.window[0])
    for k in extra or {}:
        res[f"leaf_{k}"] = cells[k].reshape(shape)
    res["params_json"] = json.dumps(base.to_dict())
    res["sweep_json"] = json.dumps({"axes": list(AXES), "settings": settings.to_dict(), "extra": sorted(extra or {}),
                                    "mode_names": list(MODE_NAMES), "motion_names": list(MOTION_NAMES),
                                    "cause_names": list(DIVERGENCE_CAUSES),
                                    "key": sweep_key(cells, base, settings)})
    res["cause_names"] = np.array(DIVERGENCE_CAUSES)
    # Under jax.distributed every process holds the result; process 0 writes the file.
    if out is not None and (kw.get("process_count") is not None or jax.process_index() == 0):
        save_sweep(out, res)
    return SweepData(res, path=out)


def _chunk_dir(out) -> Path:
    return chunk_dir(out)


def save_sweep(path, res: Mapping) -> None:
    """Write the assembled sweep atomically (it appears whole or not at all): FILE.npz, or netCDF for FILE.nc."""
    write_sweep(path, res)


def _local_cpu_devices(n: int | None) -> None:
    """Ask for ``n`` host devices before the backend starts (CPU only; a no-op once it has started)."""
    if n is None:
        return
    try:
        jax.config.update("jax_num_cpu_devices", int(n))
    except RuntimeError:  # jax refuses a new count once the backend has started: keep the one it has
        pass

