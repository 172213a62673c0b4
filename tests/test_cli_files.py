"""One error path for files and resources, one command-line grammar, and the files other tools read.

A write the system refuses (a full disk, a file size limit, no permission) is one named line with exit 2 and
nothing partial left, also when the write is killed; the crash reporter never fails itself; flags are never
taken by their prefix and a mistyped one gets the closest; old spellings warn; every subcommand has
--verbose/--quiet through the ``mpajax`` logger; ``python -m mpajax`` is the command. The sweep's file faults
(mid-run, at the end) are in tests/test_sweep_cli.py, which has the compiled sweep at hand.
"""

import errno
import json
import os
import signal
import subprocess
import sys
import types

import numpy as np
import pytest

from mpajax.cli import main


def _run(argv, capsys):
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, [ln for ln in err.splitlines() if ln.strip()], out



@pytest.fixture
def no_solve(monkeypatch):
    """`simulate` without the solve: a fixed 1 s trajectory (these tests are about its files, not the physics)."""
    import mpajax._metrics as metrics
    import mpajax._simulate as sim

    t = np.linspace(0.0, 1.0, 101)
    z = np.sin(t)
    sol = types.SimpleNamespace(t=t, theta=z, theta_dot=z, phi1=z, phi2=-z, y=np.stack([z] * 4, 1), t_end=1.0,
                                diverged=False, cause="none", num_steps=10, outcome="completed",
                                signals=lambda: {"p1": z, "p2": z, "f1": z, "f2": z})
    monkeypatch.setattr(sim, "simulate", lambda params, settings: sol)
    monkeypatch.setattr(metrics, "window_metrics", lambda t, y, w: {k: 0.5 for k in
                                                                   ("phi_mean", "phi_bar", "phi_R", "amplitude")})


SIM = ["simulate", "--preset", "fig5", "--t-final", "1"]


def test_simulate_on_a_full_disk_and_past_a_size_limit(tmp_path, capsys, monkeypatch, no_solve, file_size_limit):
    """ENOSPC while the trajectory is written, EFBIG while the figure is: one line naming the file and the
    system's reason, exit 2, neither file nor a temporary left (both appear together or not at all)."""
    monkeypatch.chdir(tmp_path)
    real = np.savez

    def full(fh, **arrays):
        fh.write(b"PK" * 100)  # part of it reached the disk
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(np, "savez", full)
    rc, err, _ = _run([*SIM, "--out", "run.npz", "--plot", "run.png"], capsys)
    assert rc == 2 and err == ["mpajax: error: run.npz: cannot write it (No space left on device)"], err
    assert os.listdir(tmp_path) == []
    monkeypatch.setattr(np, "savez", real)
    import mpajax._plot as plot

    draw = plot.plot_timeseries
    monkeypatch.setattr(plot, "plot_timeseries", lambda *a, **k: (file_size_limit(2000), draw(*a, **k)))
    rc, err, _ = _run([*SIM, "--out", "run.npz", "--plot", "run.png"], capsys)
    assert rc == 2 and err == ["mpajax: error: run.png: cannot write it (File too large)"], err
    assert os.listdir(tmp_path) == []


def test_plot_past_a_size_limit(tmp_path, capsys, file_size_limit):
    t = np.linspace(0, 1, 11)
    np.savez(tmp_path / "sim.npz", **{k: t for k in ("t", "theta", "theta_dot", "phi1", "phi2", "p1", "p2")})
    out = tmp_path / "out"
    out.mkdir()
    file_size_limit(5000)
    rc, err, _ = _run(["plot", tmp_path / "sim.npz", "--plot", out / "f.png"], capsys)
    file_size_limit(None)
    assert rc == 2 and err == [f"mpajax: error: {out / 'f.png'}: cannot write it (File too large)"], err
    assert os.listdir(out) == []


def test_crash_reporter_never_fails(tmp_path, capsys, monkeypatch, file_size_limit):
    """Under a file size limit the trace cannot be written: the reporter says so on its one line (no raw
    traceback), leaves no cut-off file, and returns None."""
    import tempfile

    from mpajax._crash import crash_report

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    try:
        raise RuntimeError("boom " * 500)
    except RuntimeError as e:
        file_size_limit(1024)
        path = crash_report(e, ["x"])
        file_size_limit(None)
    err = capsys.readouterr().err.splitlines()
    assert path is None and len(err) == 1, err
    assert err[0].startswith("mpajax: internal error: RuntimeError: boom") and err[0].endswith(
        "(no trace file: File too large; please report it)"), err
    assert os.listdir(tmp_path) == []


def test_crash_reporter_under_ulimit_f_as_a_process(tmp_path):
    """The same through the console entry point under `ulimit -f 1` (1 KiB) for the whole process (no JAX is
    imported)."""
    code = ("import sys, mpajax.cli.plot as P\n"
            "def boom(args): raise RuntimeError('an internal failure ' * 100)\n"
            "P._run = boom\n"
            "from mpajax.cli import main\n"
            "sys.exit(main(['plot', 'x.npz', '--plot', 'y.png']))\n")
    r = subprocess.run(["bash", "-c", 'ulimit -f 1 && exec "$0" -c "$1"', sys.executable, code], capture_output=True,
                       text=True, cwd=tmp_path, timeout=120, env=os.environ | {"TMPDIR": str(tmp_path)})
    err = r.stderr.strip().splitlines()
    assert r.returncode == 1 and len(err) == 1 and "Traceback" not in r.stderr, r.stderr
    assert "no trace file: File too large" in err[0] and os.listdir(tmp_path) == []


def test_a_killed_write_leaves_a_temporary_the_next_write_removes(tmp_path):
    """SIGKILL inside an atomic write: no process can remove its own temporary then. Its name carries the
    writer's process id and host, and the next process that writes in that folder removes it once that process
    is gone; a live process's temporary is left alone."""
    code = ("import os, signal, sys\nfrom mpajax._io import atomic_path\n"
            "with atomic_path(sys.argv[1]) as tmp:\n"
            "    open(tmp, 'w').write('half a result')\n"
            "    os.kill(os.getpid(), signal.SIGKILL)\n")
    target = tmp_path / "result.json"
    r = subprocess.run([sys.executable, "-c", code, str(target)], capture_output=True, timeout=60)
    assert r.returncode == -signal.SIGKILL
    (orphan,) = os.listdir(tmp_path)
    assert orphan.startswith(".result.json.") and not target.exists()
    from mpajax._io import _HOST, write_json

    live = tmp_path / f".result.json.{os.getppid()}h{_HOST}-abcdefgh.json"  # a running process's write
    live.write_text("")
    write_json(target, {"ok": True})
    assert sorted(os.listdir(tmp_path)) == sorted([live.name, "result.json"])
    assert json.loads(target.read_text()) == {"ok": True}


def test_special_files_as_processes(tmp_path):
    """A pipe and a device as the file to draw, a trailing slash on --out: refused at once by the real command
    (a pipe opened for reading would wait for ever; /dev/zero never ends)."""
    os.mkfifo(tmp_path / "fifo.npz")
    for argv, words in ((["plot", "fifo.npz", "--plot", "f.png"], "fifo.npz: not a regular file"),
                        (["plot", "/dev/zero", "--plot", "f.png"], "/dev/zero: not a regular file"),
                        (["simulate", "--preset", "fig5", "--out", "run.npz/"], "'run.npz/' ends in '/'")):
        r = subprocess.run([sys.executable, "-m", "mpajax", *argv], capture_output=True, text=True, cwd=tmp_path,
                           timeout=60)
        assert r.returncode == 2 and r.stderr.count("\n") == 1 and words in r.stderr, r.stderr
    assert os.listdir(tmp_path) == ["fifo.npz"]


# -- one grammar ------------------------------------------------------------------------------------------

class _Stop(BaseException):  # not an Exception: main() would report those as internal errors
    pass


@pytest.fixture
def stop_at(monkeypatch):
    """stop_at(module, name): that entry point records its arguments and ends the command there."""
    seen = {}

    def install(mod, name):
        def f(*a, **k):
            seen.update(args=a, kwargs=k)
            raise _Stop
        monkeypatch.setattr(mod, name, f)
        return seen
    return install


def test_no_prefix_matching_and_the_closest_flag_named(capsys):
    rc, err, _ = _run(["simulate", "--om", "1", "--sig", "0", "--phi", "0"], capsys)
    assert rc == 2 and err == ["mpajax: error: simulate: unrecognized arguments: --om (did you mean --omega?), "
                               "--sig (did you mean --sigma?), --phi (did you mean --phi0?)"], err
    rc, err, _ = _run(["sweep", "--omgea", "0:1:2", "--sigma", "0:1:2", "--phi0", "0"], capsys)
    assert rc == 2 and err == ["mpajax: error: sweep: unrecognized argument: --omgea (did you mean --omega?); the "
                               "following arguments are required: --omega"], err
    rc, err, _ = _run(["stabilty"], capsys)
    assert rc == 2 and err[0].endswith("(did you mean 'stability'?)"), err


def test_degrees_get_a_warning_and_run_as_given(stop_at, capsys):
    import mpajax._simulate as sim

    seen = stop_at(sim, "simulate")
    with pytest.raises(_Stop):
        main(["simulate", "--omega", "1", "--sigma", "0", "--phi0", "90", "--t-final", "1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["mpajax: warning: --phi0 90: read as 90 rad (14.3 turns); if that is degrees, write "
                   "90*pi/180"], err
    assert float(seen["args"][0].controller.phi0) == 90.0
    for quiet in (["--phi0", "pi/2"], ["--phi0", "3"], ["--phi0", "6.5"]):  # radians: no word
        with pytest.raises(_Stop):
            main(["simulate", "--omega", "1", "--sigma", "0", *quiet, "--t-final", "1"])
        assert capsys.readouterr().err == ""


def test_old_spellings_warn_and_still_work(stop_at, tmp_path, capsys):
    import mpajax._reproduce as rep

    seen = stop_at(rep, "reproduce")
    with pytest.raises(_Stop):
        main(["reproduce", "--quick", "--out", str(tmp_path / "r")])
    assert seen["args"][0] == tmp_path / "r"
    assert capsys.readouterr().err.strip() == ("mpajax: warning: reproduce --out DIR is deprecated and goes in the "
                                               "next release: use --out-dir DIR")


def test_memory_sizes_take_one_unit(capsys):
    from mpajax.cli.main import build_parser

    def parsed(*argv):
        return build_parser().parse_args(["sweep", "--omega", "0:1:2", "--sigma", "0:1:2", "--phi0", "0", *argv])

    a = parsed("--mem-budget", "2GiB", "--max-memory", "512MiB")
    assert a.mem_budget == pytest.approx(2 * 2**30 / 1e6) and a.max_memory == pytest.approx(0.5)
    assert parsed("--max-memory", "16").max_memory == 16.0  # a bare number: GiB
    assert capsys.readouterr().err == ""
    from mpajax.cli.main import _logging

    with _logging():
        assert parsed("--mem-budget", "256").mem_budget == 256.0  # the old bare MB, for one release
    assert "--mem-budget 256: a bare number is read as MB for one more release; write 256MB" in \
        capsys.readouterr().err


def test_help_says_one_default_and_what_each_command_does():
    from mpajax.cli.main import build_parser

    sub = next(a for a in build_parser()._actions if a.__class__.__name__ == "_SubParsersAction")
    rig = next(a for a in sub.choices["rig"]._actions if a.dest == "preset")
    assert rig.help.count("default") == 1 and "exp16" in rig.help
    assert "--dynamic" in next(a.help for a in sub._choices_actions if a.dest == "identify")
    quick = next(a for a in sub.choices["reproduce"]._actions if a.dest == "quick")
    assert "minutes" not in quick.help
    for name, p in sub.choices.items():  # every subcommand: how much goes to stderr
        flags = {s for a in p._actions for s in a.option_strings}
        assert {"--verbose", "--quiet"} <= flags, name


def test_verbose_and_quiet_through_the_logger(tmp_path, capsys):
    """--verbose adds debug lines on stderr, --quiet leaves warnings only; stdout is the same either way."""
    t = np.linspace(0, 1, 11)
    np.savez(tmp_path / "sim.npz", **{k: t for k in ("t", "theta", "theta_dot", "phi1", "phi2", "p1", "p2")})
    rc, err, out = _run(["plot", tmp_path / "sim.npz", "--plot", tmp_path / "a.png", "--verbose"], capsys)
    assert rc == 0 and out == f"wrote {tmp_path / 'a.png'}\n"
    assert err[0].startswith("mpajax: debug: mpajax ") and f"mpajax: debug: wrote {tmp_path / 'a.png'}" in err, err
    rc, err, out = _run(["plot", tmp_path / "sim.npz", "--out", tmp_path / "b.png", "--quiet"], capsys)
    assert rc == 0 and out == f"wrote {tmp_path / 'b.png'}\n" and len(err) == 1 and "deprecated" in err[0]
    import logging

    assert not logging.getLogger("mpajax").handlers  # main() leaves the logger as it found it


def test_warnings_fold_into_the_one_error_line(tmp_path, capsys):
    """A warning the run gave before it failed is part of its one line, not a line (and a source line) of its
    own: here a sweep file from before phi_mean existed, drawn with an array it does not hold."""
    g = np.zeros((1, 2, 2))
    np.savez(tmp_path / "old.npz", phi0=np.zeros(1), omega=np.arange(2.0), sigma=np.arange(2.0), phi_bar=g)
    rc, err, _ = _run(["plot", tmp_path / "old.npz", "--var", "nope", "--plot", tmp_path / "x.png"], capsys)
    assert rc == 2 and len(err) == 1, err
    assert "--var 'nope' is not an array of this sweep" in err[0] and "(warnings: " in err[0] and \
        "written before phi_mean existed" in err[0], err


def test_python_dash_m_mpajax(tmp_path):
    r = subprocess.run([sys.executable, "-m", "mpajax", "--version"], capture_output=True, text=True, timeout=60,
                       cwd=tmp_path)
    assert r.returncode == 0 and r.stdout.startswith("mpajax "), r


def test_one_results_folder_from_anywhere_in_the_checkout(tmp_path, monkeypatch):
    """`mpajax reproduce` run in the checkout's root and a notebook run in notebooks/ use one folder."""
    from mpajax._reproduce import default_out

    root = tmp_path / "checkout"
    (root / "notebooks").mkdir(parents=True)
    (root / "pyproject.toml").write_text('[project]\nname = "mpajax"\n')
    monkeypatch.delenv("MPAJAX_OUT", raising=False)
    monkeypatch.chdir(root)
    top = (root / default_out(quick=True)).resolve()
    monkeypatch.chdir(root / "notebooks")
    assert default_out(quick=True).resolve() == top == (root / "results" / "reproduce-quick").resolve()
    monkeypatch.chdir(tmp_path)  # outside a checkout: the current folder's
    assert default_out(quick=False) == default_out(quick=False).__class__("results/reproduce")
    monkeypatch.setenv("MPAJAX_OUT", str(tmp_path / "mine"))
    assert default_out() == tmp_path / "mine"


def test_citation_names_the_version_pyproject_sets():
    import re
    import tomllib
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    version = tomllib.loads((root / "pyproject.toml").read_text())["project"]["version"]
    cff = (root / "CITATION.cff").read_text()
    assert re.search(r"^cff-version: 1\.2\.0$", cff, re.M) and re.search(rf"^version: {re.escape(version)}$", cff, re.M)
