"""`mpajax reproduce --quick` and every notebook, top to bottom, in quick mode."""

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import nbformat
import numpy as np
import pytest
from nbclient import NotebookClient

from mpajax._reproduce import CLAIMS, GALLERY, sweep_claims
from mpajax._sweep import sweep
from mpajax.cli import main

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
PI = np.pi


@pytest.fixture
def quick_out(quick_reproduce):
    """The session's one quick reproduce (tests/conftest.py)."""
    return quick_reproduce


def test_report_lists_every_claim_with_a_measurement(quick_out):
    text = (quick_out / "report.md").read_text()
    for cid in CLAIMS:
        row = next(line for line in text.splitlines() if line.startswith(f"| {cid} |"))
        cells = [c.strip() for c in row.strip("|").split("|")]
        # claim, paper, then measured + holds under the paper's measure and under the circular one, why not
        assert len(cells) == 7 and re.search(r"\d", cells[2]), row  # a measured value with numbers
        assert re.search(r"\d", cells[4]) or cells[4] == "as the paper", row
        assert cells[3] in ("yes", "**no**") and cells[5] in ("yes", "**no**")
        if "**no**" in (cells[3], cells[5]):
            assert cells[6], f"{cid}: a claim that does not hold needs a reason"
    beyond = text.split("## Beyond the paper", 1)[1]
    assert re.search(r"\| floquet \| -0\.07\d+ \|", beyond) and re.search(r"\| onset \| 0\.00\d+ \|", beyond)
    assert re.search(r"Largest Lyapunov exponent.*max -?\d", beyond)
    assert re.search(r"Continuation of the anti-phase orbit.*residual \d\.\de-\d+", beyond)
    assert re.search(r"- symmetry-breaking pitchfork at sigma = -0\.0\d+", beyond)
    for img in re.findall(r"!\[[^]]*\]\(([^)]+)\)", text):
        assert (quick_out / img).stat().st_size > 10_000, img
    # The virtual-rig cases (issue 13): each drawn from a run that is not degraded, with its vent count, or
    # refused with the reason (then it has no figure).
    rig = text.split("## Virtual-rig runs", 1)[1].split("\n## ", 1)[0]
    refused = set()
    for name in ("exp13", "exp14", "exp15", "exp16"):
        row = next(line for line in rig.splitlines() if line.startswith(f"| {name} |"))
        if row.rstrip().endswith("| yes |"):
            assert re.search(r"\| \d+ \| \d+ \(\d+\.\d\d %\) \| \d+ \| \d+ \(", row), row
        else:
            assert "degraded in all" in row, row
            refused.add(f"rig_{name}")
    assert {p.stem for p in (quick_out / "gallery").glob("*.png")} == set(GALLERY) - refused
    # the maps' integrator: the rk4 default, named in the report and recorded in the map files
    assert "(quick, 21 x 21 sweeps, rk4)" in text.splitlines()[0]
    assert "maps (claims C5-C8) are integrated by fixed-step RK4 (step 0.025 s)" in text
    for name in ("fig6", "fig10"):
        with np.load(quick_out / f"{name}_n21" / f"{name}.npz") as z:
            settings = json.loads(str(z["sweep_json"]))["settings"]
        assert settings["method"] == "rk4" and settings["step"] == 0.025, settings
    with np.load(quick_out / "boundaries_n41" / "boundaries.npz") as z:  # its probe sweep: the maps' method too
        assert str(z["probe_method"]) == "rk4" and z["probe_mode"].shape == z["sigma"].shape


def test_boundaries_probe_method_flag():
    from mpajax.experiments import boundaries

    assert boundaries.parse([]).method == "rk4" and boundaries.parse(["--method", "adaptive"]).method == "adaptive"
    with pytest.raises(SystemExit):
        boundaries.parse(["--method", "euler"])


def test_rerun_reuses_arrays(quick_out):
    cached = sorted((quick_out / "cache").glob("*.npz")) + [quick_out / "fig6_n21" / "fig6.npz"]
    before = {p: p.stat().st_mtime_ns for p in cached}
    assert main(["reproduce", "--quick", "--out-dir", str(quick_out)]) == 0
    assert {p: p.stat().st_mtime_ns for p in cached} == before


def _cold_copy(quick_out: Path, out: Path, name: str) -> list[str]:
    """A copy of the session's quick reproduce with the product ``name`` makes on its own left out (COLD)."""
    shutil.copytree(quick_out, out, ignore=shutil.ignore_patterns("gallery"))  # copy2 keeps the mtimes: what is fresh
    removed = []
    for pattern in COLD[name]:
        for p in sorted(out.glob(pattern)):
            if p.suffix == ".npz" and p.parent.name == "cache":  # a time series: only the run the figure draws
                with np.load(p) as z:
                    if float(z["t"][-1]) != 100.0:
                        continue
            shutil.rmtree(p) if p.is_dir() else p.unlink()
            removed.append(p.name)
    return removed


# One product per notebook left out of its copy of the session's quick reproduce, so that the notebook's kernel
# computes it through the library (the maps and the stability map: an experiment's main in the kernel, which
# draws its own figure file; the Fig. 9 run; a virtual-rig log) and then draws; everything else it reads stays
# cached, so this is not a second quick reproduce.
COLD = {"timeseries": ["cache/fig9-*.npz"], "maps": ["fig6_n21"], "stability": ["stability_n21"],
        "rig": ["cache/rig_exp13-*"]}


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_shows_every_figure_on_a_cold_cache(path, quick_out, tmp_path, monkeypatch):
    """Each notebook, top to bottom in its inline backend, with one product not yet computed: every figure
    cell (tagged "figure" by tools/make_notebooks.py) shows an image. Library code that selected a backend
    (matplotlib.use("Agg") in an experiment's drawing) left these cells without one."""
    out = tmp_path / "out"
    removed = _cold_copy(quick_out, out, path.stem)
    assert removed, f"{path.stem}: nothing of {COLD[path.stem]} in the quick reproduce to leave out"
    monkeypatch.setenv("MPAJAX_QUICK", "1")
    monkeypatch.setenv("MPAJAX_OUT", str(out))
    monkeypatch.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")  # CI exports Agg
    nb = nbformat.read(path, as_version=4)
    NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(ROOT)}}).execute()
    code = [c for c in nb.cells if c.cell_type == "code"]
    errors = [o for c in code for o in c.get("outputs", []) if o.get("output_type") == "error"]
    assert not errors, [f"{e.get('ename')}: {e.get('evalue')}" for e in errors]
    figures = [c for c in code if "figure" in c.metadata.get("tags", [])]
    assert figures, f"{path.name} has no figure cell"
    blank = [c.id for c in figures if not any("image/png" in o.get("data", {}) for o in c.get("outputs", []))]
    assert not blank, f"{path.name}: figure cells without an image: {blank}"
    for pattern in COLD[path.stem]:  # the notebook made what was left out
        assert list(out.glob(pattern)), pattern


def test_notebooks_exist_per_figure_group():
    assert {p.stem for p in NOTEBOOKS} >= {"timeseries", "maps", "stability", "rig"}
    assert os.path.exists(ROOT / "tools" / "make_notebooks.py")


# -- the maps' integrator: rk4 (the default) against the adaptive reference -------------------------------------

# A 9 x 9 subgrid of the 81 x 81 Fig. 6 grid (every 8th omega, every 5th sigma) around region IIIa, the
# smallest region (2.4 % of the map): its adaptive phi0 = pi/2 map holds I 25, II 35, IIIa 10, IIIb 10 and
# one diverged cell (measured).
OMEGA_CLAIMS, SIGMA_CLAIMS = np.linspace(-0.4 * PI, 1.2 * PI, 9), np.linspace(-0.105, 0.095, 9)
# Labels may differ only on cells next to a cell of another label in the reference map (a boundary
# cell), and on at most this share of them.
MAX_BOUNDARY_SHARE = 0.05


def _boundary(label: np.ndarray) -> np.ndarray:
    """Cells with a 4-neighbour of another label (per 2-D layer)."""
    b = np.zeros(label.shape, bool)
    b[..., 1:, :] |= label[..., 1:, :] != label[..., :-1, :]
    b[..., :-1, :] |= label[..., 1:, :] != label[..., :-1, :]
    b[..., :, 1:] |= label[..., :, 1:] != label[..., :, :-1]
    b[..., :, :-1] |= label[..., :, 1:] != label[..., :, :-1]
    return b


def test_map_claims_from_rk4_agree_with_adaptive():
    """What the report reads from the maps (C5-C8 verdicts, the region, amplitude-region, mode and motion
    labels) comes out the same from the rk4 maps reproduce draws by default and from the adaptive
    reference, but for cells on a label boundary."""
    omega, sigma = OMEGA_CLAIMS, SIGMA_CLAIMS
    maps = {m: (sweep(omega, sigma, [PI / 2], method=m), sweep(omega, sigma, [0.0, PI], method=m))
            for m in ("adaptive", "rk4")}
    regions = {str(n) for n in maps["adaptive"][0]["region_names"]}
    assert {"I", "II", "IIIa", "IIIb"} <= {str(maps["adaptive"][0]["region_names"][c])
                                           for c in np.unique(maps["adaptive"][0]["region"])} <= regions
    for ref, fast in zip(maps["adaptive"], maps["rk4"], strict=True):
        np.testing.assert_array_equal(ref["divergence"], fast["divergence"])
        for key in ("region", "amp_region", "mode", "motion"):
            diff = ref[key] != fast[key]
            assert not (diff & ~_boundary(ref[key])).any(), (key, np.argwhere(diff & ~_boundary(ref[key])))
            assert diff.sum() <= MAX_BOUNDARY_SHARE * diff.size, (key, np.argwhere(diff))
    for measure in ("paper", "circular"):
        ref, fast = sweep_claims(*maps["adaptive"], measure), sweep_claims(*maps["rk4"], measure)
        assert {c: v[0] for c, v in ref.items()} == {c: v[0] for c, v in fast.items()}, (measure, ref, fast)


def test_fig6_as_a_module_process_and_its_method_flag(tmp_path):
    """`python -m mpajax.experiments.fig6` (how the full reproduce starts it, from an installed package too)
    writes the map with its integrator recorded; --method adaptive selects the reference solve."""
    from mpajax.experiments import fig6

    args = ["--n", "3", "--t-final", "12"]
    r = subprocess.run([sys.executable, "-m", "mpajax.experiments.fig6", "--out-dir", str(tmp_path / "rk4"), *args],
                       capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "(fixed-step RK4, step 0.025 s, 12 s cells)" in r.stderr
    fig6.main(["--out-dir", str(tmp_path / "adaptive"), *args, "--method", "adaptive"])
    got = {}
    for m in ("rk4", "adaptive"):
        assert (tmp_path / m / "fig6.png").stat().st_size > 10_000
        with np.load(tmp_path / m / "fig6.npz") as z:
            got[m] = json.loads(str(z["sweep_json"]))["settings"]
    assert got["rk4"]["method"] == "rk4" and got["rk4"]["step"] == 0.025
    assert "method" not in got["adaptive"] and got["adaptive"]["rtol"] == 1e-8


def test_rk4_keeps_the_mirror_symmetric_solution():
    """Claim C5 (phi0 = 0: phi stays 0) on cells where phi = 0 is unstable: the rk4 map must keep the two
    sides bitwise equal, as the adaptive solve does. With each side's expression compiled on its own, fused
    multiply-adds left a 1e-16 asymmetry that these cells grew to phi_mean ~3 rad (81 x 81: 115 cells)."""
    cells = {"omega": np.array([-2.0, -1.7, 1.3, 1.9]) * PI, "sigma": np.array([0.1, 0.16, -0.195, -0.11]),
             "phi0": np.zeros(4)}
    from mpajax._sweep import sweep_cells

    m = sweep_cells(cells, method="rk4")
    assert np.all(m["phi_mean"] == 0) and np.all(m["amplitude"] == 0) and np.all(m["divergence"] == 0), m


def test_rig_case_fault_stop_is_a_failed_attempt_not_a_crash(tmp_path, monkeypatch):
    """A bridge that stops on a fault (a virtual rig starved on a loaded machine: 'no sensor frame') is one
    failed attempt: rig_log reruns it, records each attempt, and after the last refuses the case with the
    fault's line (RigCaseDegraded, which reproduce reports) instead of aborting the whole reproduction."""
    import io

    from mpajax import _reproduce

    class FakeRig:  # the virtual rig: prints its port, then waits to be terminated
        def __init__(self, *a, **k):
            self.stdout = io.StringIO("/dev/pts/none\n")

        def terminate(self):
            pass

        def wait(self, timeout=None):
            return 0

    calls = []

    def bridge(cmd, **kw):
        calls.append(cmd)
        return subprocess.CompletedProcess(cmd, 1, "", "rig: fault: no sensor frame for 1000 ms; vented\n")

    monkeypatch.setattr(_reproduce.subprocess, "Popen", FakeRig)
    monkeypatch.setattr(_reproduce.subprocess, "run", bridge)
    with pytest.raises(_reproduce.RigCaseDegraded, match="failed or degraded in all 3 runs.*no sensor frame"):
        _reproduce.rig_log("exp13", tmp_path, duration=1.0, attempts=3)
    assert len(calls) == 3
    (attempts,) = tmp_path.joinpath("cache").glob("*.attempts.json")
    runs = json.loads(attempts.read_text())
    assert [r["exit"] for r in runs] == [1, 1, 1] and all("no sensor frame" in r["failed"] for r in runs)
