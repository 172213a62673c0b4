"""`mpajax reproduce --quick` and every notebook, top to bottom, in quick mode (issue 6)."""

import os
import re
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

from mpajax._reproduce import CLAIMS, GALLERY
from mpajax.cli import main

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))


@pytest.fixture(scope="module")
def quick_out(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    assert main(["reproduce", "--quick", "--out", str(out), "--gallery", str(out / "gallery")]) == 0
    return out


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


def test_rerun_reuses_arrays(quick_out):
    cached = sorted((quick_out / "cache").glob("*.npz")) + [quick_out / "fig6_n21" / "fig6.npz"]
    before = {p: p.stat().st_mtime_ns for p in cached}
    assert main(["reproduce", "--quick", "--out", str(quick_out)]) == 0
    assert {p: p.stat().st_mtime_ns for p in cached} == before


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs(path, quick_out, monkeypatch):
    monkeypatch.setenv("MPAJAX_QUICK", "1")
    monkeypatch.setenv("MPAJAX_OUT", str(quick_out))
    monkeypatch.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")  # CI exports Agg
    nb = nbformat.read(path, as_version=4)
    NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(ROOT)}}).execute()
    figures = sum(1 for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
                  if "image/png" in o.get("data", {}))
    assert figures >= 1, f"{path.name} made no figure"
    assert not any(o.get("output_type") == "error" for c in nb.cells if c.cell_type == "code"
                   for o in c.get("outputs", []))


def test_notebooks_exist_per_figure_group():
    assert {p.stem for p in NOTEBOOKS} >= {"timeseries", "maps", "stability", "rig"}
    assert os.path.exists(ROOT / "tools" / "make_notebooks.py")
