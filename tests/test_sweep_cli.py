"""``mpajax sweep``: the file contract, malformed grids, kill-and-resume."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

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


def test_contract_and_kill_resume(tmp_path):
    """SIGKILL mid-run loses at most the chunk in flight; the rerun resumes and matches a clean run."""
    grid = ["--omega=-2pi:2pi:4", "--sigma=-0.2:0.2:3", "--phi0", "0,pi/2", "--t-final", "20",
            "--devices", "1", "--chunk", "2"]
    ref, cut = tmp_path / "ref.npz", tmp_path / "cut.npz"
    done = subprocess.run(_cli(*grid, "--out", str(ref)), capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "cells/s" in done.stderr and "ETA" in done.stderr

    env = dict(os.environ, MPAJAX_SWEEP_TEST_SLEEP="0.5")
    proc = subprocess.Popen(_cli(*grid, "--out", str(cut)), env=env, stderr=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL)
    chunks = tmp_path / "cut.chunks"
    t0 = time.time()
    while len(list(chunks.glob("c*.npz"))) < 3 and time.time() - t0 < 90:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    n_before = len(list(chunks.glob("c*.npz")))
    assert 3 <= n_before < 12 and not cut.exists()
    again = subprocess.run(_cli(*grid, "--out", str(cut)), capture_output=True, text=True, timeout=120)
    assert again.returncode == 0, again.stderr
    with np.load(ref) as a, np.load(cut) as b:
        assert {"omega", "sigma", "phi0", "phi_bar", "amplitude", "diverged", "mode", "params_json"} <= set(a.files)
        assert a["phi_bar"].shape == (2, 4, 3) and a["omega"].shape == (4,) and a["phi0"].shape == (2,)
        for k in a.files:
            if k != "sweep_json":
                np.testing.assert_array_equal(a[k], b[k], err_msg=k)
