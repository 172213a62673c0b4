import contextlib
import importlib
import importlib.util
import io
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

# -- a cheaper XLA code generator for the tests, set before jax starts (tests/_codegen.py says why) -------------
from _codegen import use_test_codegen

use_test_codegen()

import jax  # noqa: E402
import pytest  # noqa: E402


# -- a memo for JAX's traceback filter, a cost of tracing only --------------------------------------------------
#
# Every equinox error_if that diffrax traces walks the whole Python stack (pytest's is deep) and asks JAX, per
# frame and per excluded path, whether the file lies under it: abspath, commonpath and a stat each time, about
# 10 ms per error_if. The answer depends only on the two paths, so the tests memoise it; results are the same,
# and tracing an adaptive solve costs about a tenth less (docs/testing.md). Left alone if JAX moves it.
def _memoise_jax_path_filter():
    import functools

    from jax._src import traceback_util as tu

    f = getattr(tu, "_path_starts_with", None)
    if callable(f) and not hasattr(f, "cache_info"):
        tu._path_starts_with = functools.lru_cache(maxsize=4096)(f)


_memoise_jax_path_filter()
jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_dtype_promotion", "strict")
# as diffrax does: an implicit broadcast of arrays of different ranks ((n,) + (n, 1) -> (n, n)) is an error in
# the tests, not a silent outer product; the environment carries it into the subprocesses (mpajax CLI runs)
jax.config.update("jax_numpy_rank_promotion", "raise")
os.environ.setdefault("JAX_NUMPY_RANK_PROMOTION", "raise")

# -- one core per xdist worker ----------------------------------------------------------------------------------
#
# Each worker (and every subprocess it starts, which inherits the mask) runs on its own core. A wall-clock rig
# test (bridge and virtual rig on a pty, paced at 1x) then shares its core only with the worker that waits for
# it, never with the other worker's JAX compile, whose threads would otherwise take both cores and starve the
# bridge past the firmware's 200 ms command watchdog (vented runs, degraded rig cases). Set before JAX starts
# its thread pools; every thread already running is moved too.
def _pin_worker_to_a_core():
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    if not (worker.startswith("gw") and worker[2:].isdigit() and hasattr(os, "sched_setaffinity")):
        return
    cores = sorted(os.sched_getaffinity(0))
    n_workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "0") or 0)
    if len(cores) < 2 or n_workers > len(cores):
        return
    core = {cores[int(worker[2:]) % len(cores)]}
    for tid in os.listdir("/proc/self/task") if os.path.isdir("/proc/self/task") else [0]:
        with contextlib.suppress(OSError):
            os.sched_setaffinity(int(tid), core)


_pin_worker_to_a_core()

# -- one compilation cache for the whole run -------------------------------------------------------------------
#
# Both xdist workers and every subprocess a test starts (mpajax sweep, virtual-rig, reproduce's experiments)
# compile many of the same programs; JAX's persistent cache lets the first process that compiles one serve it to
# the others. It starts empty in a fresh temporary folder (so a run measures a cold start, and nothing of an
# earlier run or of the user's own cache is read) and is removed when the run ends. The folder is made by the
# first process to load this file (the xdist controller, or the only process with -n 0) and handed on by the
# environment, which the workers and subprocesses inherit. A user's own JAX_COMPILATION_CACHE_DIR is left alone.
_CACHE_ENV = "MPAJAX_TEST_JAX_CACHE"
if "JAX_COMPILATION_CACHE_DIR" not in os.environ or _CACHE_ENV in os.environ:
    if _CACHE_ENV not in os.environ:
        os.environ[_CACHE_ENV] = tempfile.mkdtemp(prefix="mpajax-test-jax-cache-")
        _OWN_CACHE = os.environ[_CACHE_ENV]  # this process made it: it removes it at the end
    os.environ["JAX_COMPILATION_CACHE_DIR"] = os.environ[_CACHE_ENV]
    jax.config.update("jax_compilation_cache_dir", os.environ[_CACHE_ENV])
    # JAX caches only compilations over 1 s by default; with the test code generator most take less, and the
    # second process to need one compiles it again (the gain is within the noise of a whole run: docs/testing.md)
    os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0.1"
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.1)


def pytest_unconfigure(config):
    own = globals().get("_OWN_CACHE")
    if own and not hasattr(config, "workerinput"):
        shutil.rmtree(own, ignore_errors=True)

import mpajax  # noqa: E402,F401  (after the config, as a user script would)

# -- running under pytest-xdist (`-n auto --dist loadgroup` in pyproject.toml) ---------------------------------
#
# A module- or session-scoped fixture is computed once per worker that runs a test using it. So that the
# expensive ones (the quick reproduce, a reference sweep, a virtual-rig run, a firmware build) are computed
# once, every test that uses a non-function-scoped fixture defined under tests/ is put in an xdist group:
# one group per module for module-scoped fixtures, and modules that share a session-scoped fixture of this
# file join one group. A test with its own `xdist_group` mark keeps it. Tests using none stay free, one
# scheduling unit each. Fixtures named in _UNGROUPED are cheap helpers and group nothing.
_UNGROUPED = {"cli_run", "deferred_to_default_codegen"}
# The rig tests paced by the wall clock (virtual rig and bridge processes on a pty, simavr in real time) run
# one at a time, in one worker: beside them runs at most the other worker's test, not a second pair of
# real-time processes.
_WALLCLOCK = {"tests/test_rig_e2e.py", "tests/test_rig_firmware_sim.py", "tests/test_rig_bridge.py",
              "tests/test_rig_faults.py", "tests/test_rig_pressure.py"}


def _shared_fixtures(item):
    """(module-scoped, session-scoped) names of the fixtures under tests/ that `item` uses."""
    info = getattr(item, "_fixtureinfo", None)
    mods, sess = set(), set()
    if info is None:
        return mods, sess
    for name in item.fixturenames:
        defs = info.name2fixturedefs.get(name)
        if not defs or name in _UNGROUPED:
            continue
        fd = defs[-1]
        if fd.scope == "function" or not str(fd.baseid).startswith("tests"):
            continue
        (sess if fd.scope == "session" else mods).add(name)
    return mods, sess


# -- tests that must hold as users compile ----------------------------------------------------------------------
#
# A test marked `production_codegen` (an invariance the cheaper code generator could hide: phi = 0 kept exactly,
# the fixed-step path's labels, Lyapunov, periodic orbits) leaves this run when the suite
# compiles with TEST_XLA_FLAGS and tests/test_codegen.py's DEFAULT_CODEGEN_RUNNER is collected too: that one
# test runs them all in one subprocess under XLA's default flags, as users get them (a test runs once, not
# twice). Run on their own (no runner collected), or with MPAJAX_TEST_DEFAULT_CODEGEN=1, they run here.
DEFAULT_CODEGEN_RUNNER = "tests/test_codegen.py::test_production_codegen_tests_pass_under_the_default_code_generator"
_DEFERRED = pytest.StashKey[list]()


def _defer_to_default_codegen(config, items):
    config.stash[_DEFERRED] = []
    if os.environ.get("MPAJAX_TEST_DEFAULT_CODEGEN", "0") not in ("", "0"):
        return
    if not any(item.nodeid == DEFAULT_CODEGEN_RUNNER for item in items):
        return
    deferred = [item for item in items if item.get_closest_marker("production_codegen")]
    if deferred:
        config.stash[_DEFERRED] = [item.nodeid for item in deferred]
        config.hook.pytest_deselected(items=deferred)
        items[:] = [item for item in items if not item.get_closest_marker("production_codegen")]


@pytest.fixture(scope="session")
def deferred_to_default_codegen(request):
    """The node ids of this run's `production_codegen` tests that tests/test_codegen.py runs (see above)."""
    return list(request.config.stash.get(_DEFERRED, []))


def pytest_collection_modifyitems(config, items):
    _defer_to_default_codegen(config, items)
    parent = {}  # union-find over "module:<path>" and "fixture:<name>"

    def find(x):
        parent.setdefault(x, x)
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    shared = []
    for item in items:
        if item.nodeid.split("::", 1)[0] in _WALLCLOCK and not item.get_closest_marker("xdist_group"):
            item.add_marker(pytest.mark.xdist_group("rig-wallclock"))
            continue
        mods, sess = _shared_fixtures(item)
        if not (mods or sess) or item.get_closest_marker("xdist_group"):
            continue
        module = f"module:{item.nodeid.split('::', 1)[0]}"
        for s in sess:
            parent[find(f"fixture:{s}")] = find(module)
        find(module)
        shared.append((item, module))
    for item, module in shared:
        root = find(module)
        item.add_marker(pytest.mark.xdist_group(root.split(":", 1)[1].replace("/", ".")))


# -- the quick reproduce ----------------------------------------------------------------------------------------

@pytest.fixture(scope="session")
def quick_reproduce(tmp_path_factory):
    """One `mpajax reproduce --quick` (with --gallery) for every test that reads it: its OUT folder."""
    from mpajax.cli import main

    out = tmp_path_factory.mktemp("reproduce")
    assert main(["reproduce", "--quick", "--out-dir", str(out), "--gallery", str(out / "gallery")]) == 0
    return out


# -- bad input stops before real work ----------------------------------------------------------------------------

class HeavyWorkReached(AssertionError):
    pass


@pytest.fixture
def tripwires(monkeypatch):
    """Every entry point of real work raises HeavyWorkReached: a case that gets that far was not refused first.
    Returns the tripwire maker, trip(name), for a module that guards more."""
    import mpajax._plot as plot
    import mpajax._plotcmd as plotcmd
    import mpajax._reproduce as rep
    import mpajax._simulate as sim
    import mpajax._stability as stab
    import mpajax._sweep as sw
    import mpajax.identify.pipeline as ident  # where `mpajax identify` fits (identify_static)
    import mpajax.rig.bridge as bridge
    import mpajax.rig.virtual as virtual

    def trip(name):
        def f(*a, **k):
            raise HeavyWorkReached(f"{name} was reached: the bad input was not refused first")
        return f

    for mod, name in ((sim, "simulate"), (sw, "sweep"), (sw, "sweep_cells"), (stab, "stability_summary"),
                      (ident, "fit_static"), (rep, "reproduce"), (bridge, "open_port"), (plot, "plot_timeseries"),
                      (plotcmd, "plot_sweep"), (virtual, "open_pty")):
        monkeypatch.setattr(mod, name, trip(f"{mod.__name__}.{name}"))
    return trip


@pytest.fixture
def file_size_limit():
    """limit(n): from now until the test ends, no file of this process may grow past n bytes (RLIMIT_FSIZE,
    what `ulimit -f` sets; Python ignores SIGXFSZ, so a write past it fails with a real EFBIG "File too large",
    as one on a full disk fails with ENOSPC)."""
    resource = pytest.importorskip("resource")
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)

    def limit(n):
        """n bytes; None: the limit as it was"""
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft if n is None else n, hard))

    yield limit
    resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))


# -- in-process CLI calls --------------------------------------------------------------------------------------

def _cli_run(argv):
    """`mpajax ARGV` in this process, as subprocess.run(..., capture_output=True, text=True) reports it.

    For tests of what a command computes or prints, not of the process itself: it saves the interpreter
    start, the JAX import and the compile (compiled functions are reused within a worker). Every subcommand
    keeps at least one real subprocess test (test_sweep_cli, test_rig_e2e, ...)."""
    from mpajax.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main([str(a) for a in argv])
    return subprocess.CompletedProcess(["mpajax", *map(str, argv)], rc, out.getvalue(), err.getvalue())


@pytest.fixture(scope="session")
def cli_run():
    """A function: cli_run([subcommand, *args]) -> CompletedProcess (returncode, stdout, stderr)."""
    return _cli_run


@pytest.fixture
def experiment():
    """An experiment as a module: mpajax.experiments.<name> where it ships with the package, else the
    script experiments/<name>.py (the scripts are not a package)."""

    def load(name: str):
        try:
            return importlib.import_module(f"mpajax.experiments.{name}")
        except ModuleNotFoundError:
            pass
        path = Path(__file__).resolve().parents[1] / "experiments" / f"{name}.py"
        spec = importlib.util.spec_from_file_location(f"experiment_{name}", path)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        return mod

    return load


class RunStopped(Exception):
    """Raised by the ``stop_at_first_progress`` stream."""


class _StopAtFirstProgress:
    def write(self, s):
        if s.strip():
            raise RunStopped(s)

    def flush(self):
        pass


@pytest.fixture
def stop_at_first_progress():
    """(stream, exception): a progress stream that raises at the first line it is given. Long runs print
    progress after each finished (and saved) block, so this stops a run there, as a kill would."""
    return _StopAtFirstProgress(), RunStopped
