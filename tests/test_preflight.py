"""Long runs that are safe and honest: refused before they start by memory, time and solver steps (with the
estimate and the flag that allows them), before JAX loads where no physics is needed; a run out of steps is
its own outcome; the progress line is smoothed and a run over its time budget stops after its first batches."""

import io
import json
import re
import subprocess
import sys

import numpy as np
import pytest

from mpajax._limits import LimitError
from mpajax._store import Progress, clock_time
from mpajax.cli import main

GRID = ["--omega", "0:1:2", "--sigma", "0:0.1:2", "--phi0", "0"]

_NO_JAX = r"""
import sys
from mpajax.cli import main
for argv in CASES:
    rc = main(argv)
    print(rc, "jax" in sys.modules, flush=True)
"""


def test_refusals_that_need_no_physics_come_before_jax(tmp_path):
    """A bare simulate, a wrong suffix, a missing output folder, and sweeps over the memory their step plan
    needs (1e9 s; 3 s of 1e-9 s steps): exit 2 on one line each, with jax never imported and nothing made.
    ~1 s (one interpreter, no JAX)."""
    out = str(tmp_path / "s.npz")
    cases = [["simulate"], ["simulate", "--preset", "fig5", "--out", "fig5.csv"],
             ["simulate", "--preset", "fig5", "--out", str(tmp_path / "nonexistent" / "x.npz")],
             ["sweep", *GRID, "--out", str(tmp_path / "nonexistent" / "x.npz")],
             ["sweep", *GRID, "--t-final", "1e9", "--out", out, "--max-memory", "16"],
             ["sweep", *GRID, "--t-final", "3", "--step", "1e-9", "--out", out, "--max-memory", "16"]]
    code = _NO_JAX.replace("CASES", repr(cases))
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert r.stdout.split() == ["2", "False"] * len(cases), (r.stdout, r.stderr)
    err = r.stderr.splitlines()
    assert len(err) == len(cases) and all(e.startswith("mpajax: error: ") for e in err), r.stderr
    assert "give --preset NAME" in err[0] and "must end in .npz" in err[1]
    assert all("nonexistent does not exist (create it first)" in e for e in err[2:4])
    assert "fixed-step plan of 4e+10 steps per cell" in err[4] and "--max-memory GB to allow it" in err[4]
    assert "fixed-step plan of 3e+09 steps per cell" in err[5]
    assert list(tmp_path.iterdir()) == []


def test_sweep_timed_by_a_calibration_run_is_refused_before_any_file(tmp_path, capsys):
    """4 cells of 8000 s (a whole 32-lane pool of 320,000 steps) is timed by a calibration run of its own
    program and refused over --max-hours with the measured estimate; no chunk store is made. ~5 s (the
    calibration's compile)."""
    out = tmp_path / "long.npz"
    assert main(["sweep", *GRID, "--t-final", "8000", "--max-hours", "0.001", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("mpajax: error: a sweep of 4 cells of 8000 s would take about "), err
    assert "(measured on 32 lanes over" in err and "more than --max-hours 0.001" in err, err
    assert list(tmp_path.iterdir()) == []


def test_a_typo_grid_is_refused_at_the_measured_rate(tmp_path, capsys, monkeypatch):
    """2001 x 2001 typed for 201 x 201: at a measured rate of one loaded core (the calibration stood in for
    here, so the test does not depend on this machine's speed) it would take hours: refused with the estimate,
    before any worker, chunk store or file. ~1 s."""
    from mpajax import _preflight

    rate = _preflight.Rate(2e4, 5.0, None, 128, 128, 48.8, 0.3)
    monkeypatch.setattr(_preflight, "sweep_rate", lambda *a, **k: rate)
    out = tmp_path / "typo.npz"
    assert main(["sweep", "--omega=-2pi:2pi:2001", "--sigma=-0.2:0.2:2001", "--phi0", "pi/2", "--jobs", "1",
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "4,004,001 cells of 80 s would take about" in err and "more than --max-hours 4" in err, err
    assert list(tmp_path.iterdir()) == []


def test_progress_is_smoothed_and_says_cells_rate_and_eta():
    """The rate is a moving average of the batches' (the first, which compiles, dropped once a second is in):
    one slow batch moves the ETA part of the way. Hours are not wrapped at a day."""
    now = [0.0]
    out = io.StringIO()
    p = Progress(1000, stream=out, clock=lambda: now[0])
    for dt in (10.0, 1.0, 1.0, 5.0):  # s per batch of 100 cells: compile, two steady ones, a slow one
        now[0] += dt
        p.update(100)
    lines = out.getvalue().splitlines()
    assert lines[0] == "sweep: 100/1000 cells (10.0%), 10 cells/s, ETA 0:01:30"
    assert lines[1] == "sweep: 200/1000 cells (20.0%), 100 cells/s, ETA 0:00:08"
    assert lines[2] == "sweep: 300/1000 cells (30.0%), 100 cells/s, ETA 0:00:07"
    # the slow batch alone would say 20 cells/s and 30 s left; smoothed: 45.5 cells/s, 13 s
    assert lines[3] == "sweep: 400/1000 cells (40.0%), 45.5 cells/s, ETA 0:00:13"
    assert clock_time(30 * 3600 + 61) == "30:01:01" and clock_time(float("inf")) == "?"


def test_a_run_over_its_budget_stops_after_its_first_batches():
    """The first rate measured without the compile is checked once against the budget: a run that it puts
    past the budget stops there, naming the estimate and the flag; one within it goes on."""
    now = [0.0]
    p = Progress(1000, budget_s=10.0, clock=lambda: now[0], store="x.chunks")
    now[0] += 10.0
    p.update(100)  # the compile: not judged
    now[0] += 1.0
    with pytest.raises(LimitError, match=r"sweep: stopped after 200 of 1,000 cells: at the measured 100 cells/s it "
                                         r"would take about 19 s, more than --max-hours 0.00278; the finished cells "
                                         r"are kept in x.chunks: rerun with --max-hours 1 to resume"):
        p.update(100)
    ok = Progress(1000, budget_s=60.0, clock=lambda: now[0])
    for _ in range(3):
        now[0] += 1.0
        ok.update(100)


def test_sweep_over_its_budget_keeps_its_chunks_and_resumes(tmp_path):
    """sweep_cells with a budget it cannot meet stops at its second batch with a LimitError; the two chunks
    stay in the store and a rerun without the budget resumes from them. ~3 s (a 6-cell rk4 sweep)."""
    from mpajax import sweep_cells
    from mpajax._settings import Settings

    cells = {"omega": np.linspace(-2 * np.pi, 2 * np.pi, 6), "sigma": np.full(6, -0.05), "phi0": np.full(6, np.pi / 2)}
    settings = Settings(method="rk4", t_final=20.0)
    store = tmp_path / "b.chunks"
    with pytest.raises(LimitError, match=r"stopped after 4 of 6 cells.*kept in .*b.chunks"):
        sweep_cells(cells, settings=settings, lanes=2, store=store, max_seconds=1e-9)
    assert len(list(store.glob("c*.npz"))) == 2
    whole = sweep_cells(cells, settings=settings, lanes=2, store=store)
    assert len(list(store.glob("c*.npz"))) == 3 and whole["t_end"].shape == (6,)


def test_simulate_that_would_run_out_of_steps_is_refused_and_one_that_does_says_so(tmp_path, capsys, monkeypatch):
    """fig5 for 20 s within 200 steps: a probe of its first 2 s (as far as its steps reach), through the run's
    own program, puts it at ~2e3 steps: refused with the estimate and the --max-steps that allows it, nothing
    written. A solve that runs out anyway (the probe switched off) did not diverge: Solution.outcome
    "max_steps", cause none; the command writes what it computed, says so, and exits 3 (docs/cli.md). ~5 s
    (one compile for all three)."""
    import mpajax
    from mpajax import _limits

    run = ["simulate", "--preset", "fig5", "--t-final", "20", "--max-steps", "200"]
    out = tmp_path / "short.npz"
    assert main([*run, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and not out.exists(), err
    assert err.startswith("mpajax: error: --t-final 20: the solve needs about ") and " steps (" in err, err
    # the probe ran out of its 200 steps before 2 s: its rate is over the seconds it reached
    assert re.search(r"over the first 1\.\d+ s\), more than --max-steps 200: use a shorter --t-final, or "
                     r"--max-steps \d+ to allow it$", err), err
    p = mpajax.Params().replace(omega=0.2 * np.pi, sigma=-0.075, phi0=np.pi / 2)
    sol = mpajax.simulate(p, 20.0, max_steps=200)
    assert sol.outcome == "max_steps" and not bool(sol.diverged) and sol.cause == "none"
    assert float(sol.t_end) < 20.0 and int(sol.num_steps) == 200
    monkeypatch.setattr(_limits, "needs_step_probe", lambda settings: False)
    assert main([*run, "--json", "--out", str(out)]) == 3
    cap = capsys.readouterr()
    summary = json.loads(cap.out.strip().splitlines()[-1])
    assert summary["outcome"] == "max_steps" and summary["diverged"] is False and summary["cause"] == "none"
    assert summary["num_steps"] == 200 and summary["max_steps"] == 200 and summary["t_end"] < 20
    assert "mpajax: incomplete: the solve ran out of steps" in cap.err and "--max-steps 200" in cap.err
    assert json.loads(str(np.load(out)["summary_json"]))["outcome"] == "max_steps"


def test_sweep_cells_out_of_steps_are_labelled_max_steps(tmp_path, capsys):
    """Adaptive sweep cells that run out of steps: result max_steps_reached, divergence none, not diverged,
    labelled max_steps in every label; the command says how many and exits 3. ~6 s (an adaptive compile)."""
    out = tmp_path / "ms.npz"
    assert main(["sweep", "--omega=0.2pi:0.3pi:2", "--sigma=-0.05:-0.05:1", "--phi0", "pi/2", "--method", "adaptive",
                 "--t-final", "20", "--max-steps", "200", "--quiet", "--json", "--out", str(out)]) == 3
    cap = capsys.readouterr()
    summary = json.loads(cap.out.strip().splitlines()[-1])
    assert summary["modes"] == {"out-of-steps": 2} and summary["motion"] == {"out-of-steps": 2}
    assert summary["max_steps"] == 2 and "2 of 2 cells ran out of solver steps" in cap.err
    with np.load(out) as z:
        assert (z["result"] == 1).all() and (z["divergence"] == 0).all() and not z["diverged"].any()
        for key in ("mode", "motion", "region", "amp_region"):
            assert {str(z[f"{key}_names"][c]) for c in z[key].ravel()} == {"out-of-steps"}, key


def test_labels_of_cells_out_of_steps():
    """The label rules read result max_steps_reached before anything else: max_steps, never diverged, also in
    a file written when such a cell was stored as a solver failure (divergence 4); ~0 s."""
    from mpajax._modes import AMP_REGION_NAMES, MODE_NAMES, MOTION_NAMES, REGION_NAMES, label_sweep

    nan = np.nan
    res = {"omega": np.array([1.0]), "sigma": np.array([-0.1, 0.0, 0.1]),
           "phi_bar": np.array([[[nan, nan, 0.1]]]), "phi_mean": np.array([[[nan, nan, 0.1]]]),
           "phi_R": np.array([[[nan, nan, 1.0]]]), "amplitude": np.array([[[nan, nan, 0.3]]]),
           "swing": np.array([[[nan, nan, 0.3]]]), "peak_spread": np.zeros((1, 1, 3)),
           "alternation": np.zeros((1, 1, 3)), "stopped": np.zeros((1, 1, 3), bool),
           "speed1": np.ones((1, 1, 3)), "speed2": np.ones((1, 1, 3)),
           "divergence": np.array([[[0, 4, 0]]]), "result": np.array([[[1, 1, 0]]])}
    label_sweep(res, 10.0)
    for key, names in (("mode", MODE_NAMES), ("motion", MOTION_NAMES), ("region", REGION_NAMES),
                       ("amp_region", AMP_REGION_NAMES)):
        got = [names[c] for c in res[key].ravel()]
        assert got[:2] == ["out-of-steps", "out-of-steps"] and got[2] != "out-of-steps", (key, got)
    assert not res["diverged"].any()
