"""The fixed-step map path (method="rk4") against the adaptive rtol 1e-8 reference on fixed Fig. 6 cells."""

import json

import numpy as np
import pytest

from mpajax._fixedstep import _hermite, step_plan
from mpajax._modes import MODE_NAMES
from mpajax._settings import Settings
from mpajax._sweep import sweep, sweep_key

PI = np.pi
# A fixed 6 x 9 subgrid of the 201 x 201 Fig. 6 map (every 40th omega, every 25th sigma): stopped,
# irregular, II, IIIa and diverged cells among them.
OMEGA = np.linspace(-2 * PI, 2 * PI, 201)[::40]
SIGMA = np.linspace(-0.2, 0.2, 201)[::25]
# Agreement demanded of the fast path (issue 16): phases of locked cells, amplitudes, labels.
PHASE_TOL, AMP_TOL = 0.05, 1e-3
# Cells allowed a different label because they sit on a mode boundary: none on this subgrid (measured
# agreement: docs/sweep.md, "Fixed-step maps").
BOUNDARY: set[tuple[int, int]] = set()


def _circ(a, b):
    return np.abs(np.angle(np.exp(1j * (np.asarray(a) - np.asarray(b)))))


@pytest.fixture(scope="module")
def both():
    ref = sweep(OMEGA, SIGMA, [PI / 2])
    fast = sweep(OMEGA, SIGMA, [PI / 2], method="rk4")
    return ref, fast


def _labels(res):
    """Every per-cell label the sweep file carries (int8 codes with a names table: mode, motion, ...)."""
    return [k[:-6] for k in res if k.endswith("_names") and k[:-6] in res and np.asarray(res[k[:-6]]).dtype == np.int8]


def test_fast_path_agrees_with_adaptive(both):
    ref, fast = both
    assert {"mode", "motion"} <= set(_labels(ref)) and _labels(ref) == _labels(fast)
    assert set(ref) == set(fast), "the fast path must give every key of the adaptive one"
    names = list(MODE_NAMES)
    for key in _labels(ref):
        diff = {(int(i), int(j)) for _, i, j in zip(*np.nonzero(ref[key] != fast[key]), strict=True)}
        assert diff <= BOUNDARY, (key, sorted(diff))
    locked = np.isin(ref["mode"], [names.index(n) for n in ("I", "II", "IIIa", "IIIb")])
    assert locked.sum() >= 5, "the subgrid was chosen to hold locked cells"
    phases = [k for k in ("phi_bar", "phi_mean") if k in ref]
    for k in phases:
        assert _circ(ref[k], fast[k])[locked].max() < PHASE_TOL, k
    ok = ref["divergence"] == 0
    assert np.abs(ref["amplitude"] - fast["amplitude"])[ok].max() < AMP_TOL
    div = ref["divergence"] != 0
    assert div.any(), "the subgrid was chosen to hold diverging cells"
    np.testing.assert_array_equal(ref["divergence"], fast["divergence"])  # same cause, not just "diverged"


def test_rk4_is_fourth_order():
    """Halving the step divides the error of the window samples by ~2^4 on a regular cell (a wrong stage
    or interpolant weight gives ~2^1 or ~2^2)."""
    import jax.numpy as jnp

    import mpajax
    from mpajax._fixedstep import fixed_batch

    t_final, ts = 6.0, Settings(t_final=6.0, window=(5.0, 6.0)).window_times()
    cell = {"omega": jnp.asarray([0.3 * PI]), "sigma": jnp.asarray([-0.05]), "phi0": jnp.asarray([PI / 2])}
    p = mpajax.Params().replace(omega=0.3 * PI, sigma=-0.05, phi0=PI / 2)
    ref = np.asarray(mpajax.simulate(p, t_final, ts=ts, rtol=1e-12, atol=1e-13).y)
    err = [np.abs(np.asarray(fixed_batch(cell, mpajax.Params(), ts, t_final, h)[0][0]) - ref).max()
           for h in (0.04, 0.02)]
    assert 10 < err[0] / err[1] < 25, err


def test_step_plan_and_interpolant():
    ts = Settings().window_times()
    step, n, first, per = step_plan(ts, 80.0, 0.025)
    assert step == pytest.approx(0.025) and n == 3200 and per == 3
    assert first[0] == 0 and first[-1] == ts.size - 1  # the last sample is t_final itself
    assert np.all(np.diff(first) >= 0) and first[2800] == 0 and first[2801] == 3
    step, n, _, _ = step_plan(ts, 80.0, 0.03)  # the largest step <= 0.03 that divides 80 s
    assert n == 2667 and step <= 0.03
    # the Hermite interpolant reproduces a cubic exactly and the step start at s = 0
    t0, h = 0.3, 0.05
    c = np.array([0.7, -1.1, 2.3, 0.9])

    def y(t):
        return np.polyval(c, t)

    def dy(t):
        return np.polyval(np.polyder(c), t)

    for s in (0.0, 0.25, 0.6):
        got = _hermite(y(t0), dy(t0), y(t0 + h), dy(t0 + h), s, h)
        assert got == pytest.approx(y(t0 + s * h), abs=1e-14)


def test_settings_and_bad_input():
    adaptive, rk4 = Settings(), Settings(method="rk4")
    assert "method" not in adaptive.to_dict() and "step" not in adaptive.to_dict()  # adaptive stores stay valid
    assert rk4.to_dict()["method"] == "rk4" and rk4.step > 0
    cells = {"omega": np.ones(1), "sigma": np.zeros(1), "phi0": np.ones(1)}
    from mpajax import Params

    assert sweep_key(cells, Params(), adaptive) != sweep_key(cells, Params(), rk4)
    with pytest.raises(ValueError, match="method = 'euler': not a method: allowed adaptive, rk4"):
        Settings(method="euler")
    with pytest.raises(ValueError, match="step = 0.01: only with method 'rk4'"):
        Settings(step=0.01)
    with pytest.raises(ValueError, match="two_phase: an option of method 'adaptive' only"):
        Settings(two_phase=True, method="rk4")
    with pytest.raises(ValueError, match=r"step = -1: must be in \(0, t_final = 80\] s"):
        Settings(method="rk4", step=-1.0)
    assert json.dumps(rk4.to_dict())  # settings go into the store manifest and the sweep file


def test_cli_method_flags(tmp_path, capsys):
    """`mpajax sweep` runs rk4 unless told --method adaptive; flags of the other method are refused (exit 2)."""
    from mpajax._dataset import load_sweep
    from mpajax._sweep import sweep_cells
    from mpajax.cli import main

    grid = ["--omega=0.2pi:0.3pi:2", "--sigma=-0.05:-0.05:1", "--phi0", "pi/2", "--t-final", "4", "--quiet"]
    assert main(["sweep", *grid, "--out", str(tmp_path / "a.npz")]) == 0
    a = load_sweep(tmp_path / "a.npz")
    assert json.loads(a["sweep_json"])["settings"]["method"] == "rk4"
    cells = {"omega": [0.2 * PI, 0.3 * PI], "sigma": [-0.05, -0.05], "phi0": [PI / 2, PI / 2]}
    lib = sweep_cells(cells, t_final=4.0, method="rk4")
    np.testing.assert_array_equal(np.ravel(a["phi_bar"]), lib["phi_bar"])  # the command is the library call
    capsys.readouterr()
    for bad in (["--method", "adaptive", "--step", "0.01"], ["--two-phase"], ["--step", "-1"], ["--method", "euler"]):
        assert main(["sweep", *grid, *bad, "--out", str(tmp_path / "b.npz")]) == 2, bad
    errs = capsys.readouterr().err.strip().splitlines()
    assert any("--step 0.01: only with --method rk4" in e for e in errs)
    assert any("--two-phase: an option of --method adaptive only" in e for e in errs)
    assert not (tmp_path / "b.npz").exists()


def test_auto_jobs_small_grid_is_one_process(capsys):
    import sys

    from mpajax._jobs import auto_jobs

    assert auto_jobs(18, 128, stream=sys.stderr) == 1  # a few cells never pay for a second interpreter
    assert "sweep: 1 process" in capsys.readouterr().err


def test_cell_independent_of_its_lane():
    """A cell's result is bit for bit the same whatever chunk and lane it runs in, so a multi-process run
    (strided shares) equals a one-process run; with an unpadded batch its last bits depended on the lane."""
    from mpajax._sweep import sweep_cells

    rng = np.random.default_rng(3)
    cells = {"omega": rng.uniform(-2 * PI, 2 * PI, 5), "sigma": rng.uniform(-0.2, 0.2, 5), "phi0": np.full(5, PI / 2)}
    kw = {"t_final": 4.0, "window": (3.0, 4.0), "method": "rk4"}
    a = sweep_cells(cells, lanes=2, **kw)
    perm = np.array([3, 1, 4, 0, 2])
    b = sweep_cells({k: v[perm] for k, v in cells.items()}, lanes=3, **kw)
    for k in a:
        np.testing.assert_array_equal(a[k][perm], b[k], err_msg=k)


def test_phi0_zero_stays_exactly_symmetric_where_the_orbit_is_unstable():
    """Mirror symmetry (MPA 1 <-> MPA 2, theta -> -theta) makes phi = 0, theta = 0 an invariant set: from
    phi0 = 0 the rk4 path must keep it to the last bit, also where it is an unstable orbit, since any
    rounding asymmetry there grows to O(1) in 80 s. These nine cells of the omega = -1.92 pi row of the
    201 x 201 Fig. 10 map left it (amplitude up to 0.8 rad) while the base parameters were compile-time
    constants of the rk4 batch; the adaptive path kept them at 0."""
    from mpajax._sweep import sweep_cells

    sigma = np.linspace(-0.2, 0.2, 201)[[147, 149, 158, 167, 172, 186, 191, 194, 195]]
    cells = {"omega": np.full(sigma.size, -1.92 * PI), "sigma": sigma, "phi0": np.zeros(sigma.size)}
    r = sweep_cells(cells, t_final=80.0, method="rk4")
    assert np.all(np.asarray(r["divergence"]) == 0), r["divergence"]
    np.testing.assert_array_equal(r["amplitude"], 0.0)
    np.testing.assert_array_equal(np.minimum(r["phi_bar"], 2 * PI - r["phi_bar"]), 0.0)
    np.testing.assert_array_equal(r["phi_mean"], 0.0)
