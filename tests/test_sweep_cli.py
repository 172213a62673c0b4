"""``mpajax sweep``: the file contract, malformed grids, kill-and-resume."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import mpajax
from mpajax.cli import main

GRID = ["--omega=-2pi:2pi:3", "--sigma=-0.2:0.2:3", "--phi0", "0,pi/2", "--t-final", "20", "--devices", "1"]


@pytest.mark.parametrize("flag,value,needle", [
    ("--omega", "1:0:3", "empty range"),
    ("--omega", "0:1:0", "N = 0"),
    ("--sigma", "0:1:-2", "N = -2"),
    ("--sigma", "0:abc:3", "not a number"),
    ("--omega", "0:1", "not a range"),
    ("--phi0", "pi,,0", "not a list"),
    ("--phi0", "zero", "not a number"),
])
def test_malformed_grid(tmp_path, capsys, flag, value, needle):
    args = {"--omega": "0:1:2", "--sigma": "0:0.1:2", "--phi0": "0"}
    args[flag] = value
    out = tmp_path / "x.npz"
    rc = main(["sweep", *[f"{k}={v}" for k, v in args.items()], "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and needle in err and err.startswith("mpajax: error: --")
    assert not out.exists() and not (tmp_path / "x.chunks").exists()


def test_bad_options(tmp_path, capsys):
    assert main(["sweep", *GRID, "--out", str(tmp_path / "x.txt")]) == 2
    assert main(["sweep", *GRID, "--window", "15:30", "--out", str(tmp_path / "x.npz")]) == 2
    assert main(["sweep", *GRID, "--chunk", "0", "--out", str(tmp_path / "x.npz")]) == 2
    errs = capsys.readouterr().err.strip().splitlines()
    assert len(errs) == 3 and all(e.startswith("mpajax: error:") for e in errs)


def _cli(*args):
    return [sys.executable, "-m", "mpajax.cli", "sweep", *args]


RUN = ["--omega=-2pi:2pi:4", "--sigma=-0.2:0.2:3", "--phi0", "0,pi/2", "--t-final", "20", "--devices", "1",
       "--chunk", "2"]


@pytest.fixture(scope="module")
def ref(tmp_path_factory, cli_run):
    """An uninterrupted single-process run of RUN."""
    ref = tmp_path_factory.mktemp("ref") / "ref.npz"
    done = cli_run(["sweep", *RUN, "--out", ref])  # in-process: the tests below run the subprocesses
    assert done.returncode == 0, done.stderr
    assert "cells/s" in done.stderr and "ETA" in done.stderr
    return ref


def _paused_env() -> dict:
    """The environment of a sweep subprocess that pauses 0.5 s after each chunk it writes
    (tests/_chunk_pause/sitecustomize.py), so that it can be killed between chunks."""
    hook = os.path.join(os.path.dirname(os.path.abspath(__file__)), "_chunk_pause")
    path = os.pathsep.join(p for p in (hook, os.environ.get("PYTHONPATH")) if p)
    return dict(os.environ, PYTHONPATH=path, MPAJAX_TEST_CHUNK_PAUSE="0.5")


def _same_file(ref, other):
    with np.load(ref) as a, np.load(other) as b:
        assert sorted(a.files) == sorted(b.files)
        for k in a.files:
            if k != "sweep_json":
                np.testing.assert_array_equal(a[k], b[k], err_msg=k)



@pytest.mark.parametrize("stop", [signal.SIGKILL, signal.SIGTERM], ids=["SIGKILL", "SIGTERM"])
def test_contract_and_kill_resume(tmp_path, ref, cli_run, stop):
    """SIGKILL mid-run loses at most the chunk in flight; the rerun resumes and matches a clean run. SIGTERM (a
    scheduler's time limit) stops the run as Ctrl-C does: one line on stderr, exit code 143, the chunks kept."""
    grid = RUN
    cut = tmp_path / "cut.npz"

    env = _paused_env()
    proc = subprocess.Popen(_cli(*grid, "--out", str(cut)), env=env, stderr=subprocess.PIPE,
                            stdout=subprocess.DEVNULL, text=True)
    chunks = tmp_path / "cut.chunks"
    t0 = time.time()
    while len(list(chunks.glob("c*.npz"))) < 3 and time.time() - t0 < 90:
        time.sleep(0.02)
    proc.send_signal(stop)
    err = proc.communicate(timeout=60)[1]
    if stop == signal.SIGTERM:
        assert proc.returncode == 143 and err.strip().splitlines()[-1] == "mpajax: terminated (SIGTERM)", err
        assert "Traceback" not in err, err
    n_before = len(list(chunks.glob("c*.npz")))
    assert 3 <= n_before < 12 and not cut.exists()
    again = cli_run(["sweep", *grid, "--out", cut])  # the resume reads the killed process's chunks
    assert again.returncode == 0, again.stderr
    with np.load(ref) as a:
        assert {"omega", "sigma", "phi0", "phi_bar", "amplitude", "diverged", "mode", "motion", "motion_names",
                "params_json"} <= set(a.files)
        assert a["phi_bar"].shape == (2, 4, 3) and a["omega"].shape == (4,) and a["phi0"].shape == (2,)
    _same_file(ref, cut)


def _free_port():
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_multihost_two_processes(tmp_path, ref):
    """jax.distributed for real: two processes on 127.0.0.1 share the cells through one store; the
    file process 0 assembles equals the single-process run."""
    out, port = tmp_path / "mh.npz", _free_port()
    procs = [subprocess.Popen(_cli(*RUN, "--out", str(out), "--coordinator", f"127.0.0.1:{port}",
                                   "--num-processes", "2", "--process-id", str(i)),
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for i in (0, 1)]
    logs = [p.communicate(timeout=180) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], logs
    assert "[process 0/2] 12/12 cells" in logs[0][1] and "[process 1/2] 12/12 cells" in logs[1][1]
    assert "wrote" in logs[0][0] and "process 0 writes" in logs[1][0]
    chunks = [np.load(f)["index"] for f in sorted((tmp_path / "mh.chunks").glob("c*.npz"))]
    assert sorted(np.concatenate(chunks)) == list(range(24))  # every cell once
    assert {frozenset(c % 2) for c in chunks} == {frozenset({0}), frozenset({1})}  # each chunk from one process
    _same_file(ref, out)


def test_independent_jobs_then_assemble(tmp_path, ref, cli_run):
    """Without jax.distributed: --num-processes/--process-id jobs, then a plain rerun assembles (in-process:
    the jobs share nothing but the store)."""
    out = tmp_path / "job.npz"
    for i in (0, 1):
        r = cli_run(["sweep", *RUN, "--out", out, "--num-processes", "2", "--process-id", i])
        assert r.returncode == 0, r.stderr
        assert ("others are missing" in r.stdout) == (i == 0) and out.exists() == (i == 1)
    out.unlink()
    r = cli_run(["sweep", *RUN, "--out", out])
    assert r.returncode == 0 and "cells/s" not in r.stderr, r.stderr  # no batch left to compute
    _same_file(ref, out)
    assert not (tmp_path / "job.chunks").exists()  # the assembling run is a complete one: its store goes


def test_netcdf_out_equals_the_npz_and_the_store_goes(tmp_path, ref, cli_run):
    """`sweep --out FILE.nc`: netCDF with the same arrays, dtypes and records as FILE.npz; the complete run
    removes FILE.chunks/ (--clean is a no-op; test_local_jobs runs with --keep-chunks, which keeps it)."""
    pytest.importorskip("xarray")
    out = tmp_path / "run.nc"
    r = cli_run(["sweep", *RUN, "--out", out, "--clean"])
    assert r.returncode == 0, r.stderr
    assert "--clean has no effect" in r.stderr and sorted(p.name for p in tmp_path.iterdir()) == ["run.nc"]
    a, b = mpajax.load_sweep(ref), mpajax.load_sweep(out)
    assert set(a) == set(b)
    for k in a:
        x, y = np.asarray(a[k]), np.asarray(b[k])
        assert x.dtype == y.dtype, k
        np.testing.assert_array_equal(x, y, err_msg=k)


def test_file_faults_mid_run_and_at_the_end(tmp_path, ref, cli_run, monkeypatch):
    """A file size limit at the first chunk: one line, nothing left (not even the store's lock). No permission
    at the third chunk: one line, the two finished chunks kept and nothing else. A full disk at the assembled
    file: one line, no file and no temporary, the store kept; the rerun then computes nothing, writes the
    file and removes the store."""
    import errno
    import resource

    import mpajax._store as store

    write, soft, hard = store._Store.write, *resource.getrlimit(resource.RLIMIT_FSIZE)

    def too_large(self, index, out):
        resource.setrlimit(resource.RLIMIT_FSIZE, (100, hard))
        try:
            return write(self, index, out)
        finally:
            resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))

    monkeypatch.setattr(store._Store, "write", too_large)
    out = tmp_path / "f.npz"
    r = cli_run(["sweep", *RUN, "--out", out])
    err = r.stderr.strip().splitlines()
    assert r.returncode == 2 and "cannot write it (File too large)" in err[-1] and "Traceback" not in r.stderr, err
    assert os.listdir(tmp_path) == []
    calls = []

    def refused(self, index, out):
        calls.append(index)
        if len(calls) == 3:
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES))
        return write(self, index, out)

    monkeypatch.setattr(store._Store, "write", refused)
    r = cli_run(["sweep", *RUN, "--out", out])
    err = r.stderr.strip().splitlines()
    assert r.returncode == 2 and err[-1] == (f"mpajax: error: {tmp_path / 'f.chunks'}: cannot write it (Permission "
                                             f"denied); 2 finished chunks kept in {tmp_path / 'f.chunks'}/: a rerun "
                                             "resumes from them"), err
    assert os.listdir(tmp_path) == ["f.chunks"]
    assert sorted(p for p in os.listdir(tmp_path / "f.chunks") if p.startswith(("c", "."))) == \
        sorted([f"c{i[0]:09d}-{i[-1]:09d}.npz" for i in calls[:2]] + [".lock"])  # no temporary
    monkeypatch.setattr(store._Store, "write", write)
    savez = np.savez

    def full(fh, **arrays):  # the chunks are written; the assembled file beside them is not
        if os.path.dirname(fh.name) == str(tmp_path):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return savez(fh, **arrays)

    monkeypatch.setattr(np, "savez", full)
    r = cli_run(["sweep", *RUN, "--out", out])
    err = r.stderr.strip().splitlines()
    assert r.returncode == 2 and err[-1].startswith(f"mpajax: error: {out}: cannot write it (No space left on "
                                                    "device); 12 finished chunks kept"), err
    assert os.listdir(tmp_path) == ["f.chunks"]
    monkeypatch.setattr(np, "savez", savez)
    r = cli_run(["sweep", *RUN, "--out", out])
    assert r.returncode == 0 and "cells/s" not in r.stderr, r.stderr
    assert os.listdir(tmp_path) == ["f.npz"]
    _same_file(ref, out)


def test_jobs_share_draws_each_cell_once():
    """The processes of a --jobs run of the kernel draw blocks from one counter: however their draws interleave,
    every cell goes to exactly one of them; the shared progress count adds up what each reports."""
    import multiprocessing as mp

    from mpajax._sweep import _Share

    share = _Share(mp.get_context("spawn"))
    a, b = share.draw(100), share.draw(100)
    got = {"a": [], "b": []}
    rng = np.random.default_rng(0)
    live = {"a": a, "b": b}
    while live:
        name = rng.choice(sorted(live))
        try:
            got[name].append(next(live[name]))
        except StopIteration:
            del live[name]
    assert sorted(got["a"] + got["b"]) == list(range(100)) and got["a"] and got["b"]
    seen = []
    add_a, add_b = share.progress(seen.append), share.progress(lambda k: None)
    add_a(10)
    add_b(5)
    add_a(3)
    assert seen == [10, 8]  # the parent's count includes the other process's 5


def test_local_jobs_draw_cells_as_lanes_free_up(tmp_path, cli_run):
    """A grid of more than one pool of lanes per process: the processes of --jobs 2 draw cells from one counter
    (a late or slow one takes fewer) and the file is bit for bit one process's; progress counts the whole run."""
    grid = ["--omega=-2pi:2pi:8", "--sigma=-0.2:0.2:12", "--phi0", "pi/2", "--t-final", "20", "--chunk", "32"]
    one = tmp_path / "one.npz"
    assert cli_run(["sweep", *grid, "--devices", "1", "--out", one]).returncode == 0
    out = tmp_path / "jobs.npz"
    r = subprocess.run(_cli(*grid, "--out", str(out), "--jobs", "2", "--keep-chunks"), capture_output=True,
                       text=True, timeout=180)
    assert r.returncode == 0, r.stderr
    assert "96/96 cells" in r.stderr and "[process" not in r.stderr, r.stderr
    chunks = [np.load(f)["index"] for f in sorted((tmp_path / "jobs.chunks").glob("c*.npz"))]
    assert sorted(np.concatenate(chunks)) == list(range(96))
    _same_file(one, out)


def test_local_jobs(tmp_path, ref):
    """--jobs 2: a spawned worker and the command itself share the store; the file equals one process's."""
    out = tmp_path / "jobs.npz"
    r = subprocess.run(_cli(*RUN, "--out", str(out), "--jobs", "2", "--keep-chunks"), capture_output=True, text=True,
                       timeout=180)
    assert r.returncode == 0, r.stderr
    assert "[process 0/2] 12/12 cells" in r.stderr and "wrote" in r.stdout and "others are missing" not in r.stdout
    chunks = [np.load(f)["index"] for f in sorted((tmp_path / "jobs.chunks").glob("c*.npz"))]
    assert sorted(np.concatenate(chunks)) == list(range(24))
    assert {frozenset(c % 2) for c in chunks} == {frozenset({0}), frozenset({1})}  # both processes computed
    _same_file(ref, out)


def _spawned_children(pid):
    out = []
    for d in os.listdir("/proc"):
        try:
            with open(f"/proc/{d}/stat") as fh:
                ppid = int(fh.read().rsplit(")", 1)[1].split()[1])
            with open(f"/proc/{d}/cmdline", "rb") as fh:
                cmd = fh.read()
        except (OSError, ValueError, IndexError):
            continue
        if ppid == pid and b"spawn_main" in cmd:
            out.append(int(d))
    return out


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="finds the worker through /proc")
def test_local_jobs_worker_killed_then_resume(tmp_path, ref, cli_run):
    """A --jobs worker killed mid-run: the command fails on one line, keeps the chunks, and a rerun
    resumes to the same file."""
    out = tmp_path / "jk.npz"
    env = _paused_env()
    proc = subprocess.Popen(_cli(*RUN, "--out", str(out), "--jobs", "2"), env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    chunks, t0 = tmp_path / "jk.chunks", time.time()
    while not any(int(np.load(f)["index"][0]) % 2 for f in chunks.glob("c*.npz")) and time.time() - t0 < 90:
        time.sleep(0.05)  # until the worker (odd cells) has written a chunk
    workers = _spawned_children(proc.pid)
    assert len(workers) == 1
    os.kill(workers[0], signal.SIGKILL)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 1 and "job 1 (exit code -9) failed" in err and "rerun to resume" in err, err
    assert not out.exists() and len(list(chunks.glob("c*.npz"))) >= 1
    again = cli_run(["sweep", *RUN, "--out", out])
    assert again.returncode == 0, again.stderr
    _same_file(ref, out)


def _xla_threads(pid) -> int:
    """The threads of XLA's CPU intra-op pool in process ``pid`` (named by XLA's thread pool)."""
    names = []
    for t in os.listdir(f"/proc/{pid}/task"):
        try:
            with open(f"/proc/{pid}/task/{t}/comm") as fh:
                names.append(fh.read().strip())
        except OSError:  # a thread that ended meanwhile
            pass
    return sum(n == "tf_XLAEigen" for n in names)


def _running(pid) -> bool:
    """Whether ``pid`` is a process that still runs (a zombie waiting for its new parent has ended)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="finds the worker through /proc")
def test_local_jobs_parent_killed_worker_ends_then_resume(tmp_path, ref, cli_run):
    """SIGKILL of a --jobs command: its worker ends with it instead of computing and writing its share on
    (3 s pauses after each chunk give it ~15 s of work left), writes nothing more, and the store it leaves
    resumes to the same file."""
    out = tmp_path / "pk.npz"
    env = dict(_paused_env(), MPAJAX_TEST_CHUNK_PAUSE="3")
    proc = subprocess.Popen(_cli(*RUN, "--out", str(out), "--jobs", "2"), env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    chunks, t0 = tmp_path / "pk.chunks", time.time()
    while not any(int(np.load(f)["index"][0]) % 2 for f in chunks.glob("c*.npz")) and time.time() - t0 < 90:
        time.sleep(0.05)  # until the worker (odd cells) has written a chunk
    workers = _spawned_children(proc.pid)
    assert len(workers) == 1
    # each process runs on one core with one XLA intra-op thread (mpajax/_xlaflags.py, one_thread_pool)
    assert [_xla_threads(p) for p in (proc.pid, workers[0])] == [1, 1]
    proc.kill()
    proc.wait()
    t0 = time.time()
    while _running(workers[0]) and time.time() - t0 < 5:
        time.sleep(0.02)
    assert not _running(workers[0]), "the worker outlived its parent"
    left = sorted(f.name for f in chunks.glob("c*.npz"))
    time.sleep(1.0)
    assert sorted(f.name for f in chunks.glob("c*.npz")) == left and not out.exists()
    again = cli_run(["sweep", *RUN, "--out", out])
    assert again.returncode == 0, again.stderr
    _same_file(ref, out)


@pytest.mark.parametrize("extra,needle", [
    (["--coordinator", "127.0.0.1:1234"], "go together"),
    (["--jobs", "0"], ">= 1"),
    (["--jobs", "2", "--num-processes", "2", "--process-id", "0"], "starts its own processes"),
    (["--jobs", "2", "--devices", "2"], "one device"),
    (["--process-id", "0"], "go together"),
    (["--num-processes", "2", "--process-id", "2"], "0 <= I < N"),
    (["--coordinator", "nohost", "--num-processes", "2", "--process-id", "0"], "HOST:PORT"),
    (["--coordinator", "auto", "--num-processes", "2", "--process-id", "0"], "jax detects"),
])
def test_bad_multiprocess_options(tmp_path, capsys, extra, needle):
    assert main(["sweep", *GRID, *extra, "--out", str(tmp_path / "x.npz")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err


def test_fixed_step_sweep_loads_no_solver_library(tmp_path):
    """`mpajax sweep` with the default fixed-step method, start to file, imports neither diffrax nor optimistix
    nor lineax (their import is ~0.5 s of every process's start); the adaptive solve, loaded after, does."""
    code = ("import json, sys\nfrom mpajax.cli import main\n"
            "def solvers():\n    return sorted(m for m in sys.modules if m in ('diffrax', 'optimistix', 'lineax'))\n"
            "rc = main(['sweep', *json.loads(sys.argv[2]), '--out', sys.argv[1]])\n"
            "after_sweep = solvers()\nimport mpajax._simulate\n"
            "print(json.dumps([rc, after_sweep, solvers()]))")
    # RUN: the programs of the module's reference run, so the child loads them from the suite's compilation cache
    r = subprocess.run([sys.executable, "-c", code, str(tmp_path / "map.npz"), json.dumps(RUN)], capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    rc, after_sweep, after_simulate = json.loads(r.stdout.strip().splitlines()[-1])
    assert rc == 0, r.stderr[-3000:]
    assert after_sweep == [] and "diffrax" in after_simulate, (after_sweep, after_simulate)
    with np.load(tmp_path / "map.npz") as z:
        assert z["mode"].shape == (2, 4, 3)


def test_jobs_draw_resumes_a_store_that_holds_some_cells(tmp_path):
    """A process of a --jobs run that finds some cells in the store already (a resumed run, or a partner that
    wrote chunks before this process read the store) draws the others from the shared counter: the result is
    the whole map, cell for cell the map of one process without a store."""
    import multiprocessing as mp

    from mpajax._sweep import _Share, grid_cells, sweep_cells

    cells, _ = grid_cells(np.linspace(-2 * np.pi, 2 * np.pi, 8), np.linspace(-0.2, 0.2, 12), [np.pi / 2])
    run = {"method": "rk4", "t_final": 20.0, "window": (10.0, 20.0), "lanes": 32}
    ref = sweep_cells(cells, **run)
    store = tmp_path / "jobs.chunks"
    assert sweep_cells(cells, store=store, process_index=0, process_count=3, **run) is None  # a third of the cells
    got = sweep_cells(cells, store=store, process_index=0, process_count=1, _share=_Share(mp.get_context("spawn")),
                      **run)
    assert sorted(got) == sorted(ref)
    for k in ref:
        np.testing.assert_array_equal(got[k], ref[k], err_msg=k)


def test_jobs_worker_that_cannot_start_is_a_sweep_job_error(tmp_path, monkeypatch):
    """A --jobs worker whose process cannot be started (no memory, no process slots) stops the run before any
    work with a SweepJobError that names the cause (the command prints it in one line, exit code 1)."""
    import multiprocessing.context as mpc

    from mpajax._sweep import SweepJobError, grid_cells, sweep_cells

    def refuse(self):
        raise OSError(11, "Resource temporarily unavailable")

    monkeypatch.setattr(mpc.SpawnProcess, "start", refuse)
    cells, _ = grid_cells(np.linspace(-2 * np.pi, 2 * np.pi, 3), np.linspace(-0.2, 0.2, 3), [np.pi / 2])
    with pytest.raises(SweepJobError, match="could not start.*Resource temporarily unavailable"):
        sweep_cells(cells, store=tmp_path / "jobs.chunks", jobs=2, method="rk4", t_final=20.0, window=(10.0, 20.0),
                    lanes=32)
