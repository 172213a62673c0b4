"""The paper's average phase difference phi_mean (plain mean of phi mod 2 pi over 70-80 s) beside the
circular phi_bar / phi_R: on the paper's own cells, on a phase pinned at 0, in sweep files, against scipy."""

import json
import warnings

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import mpajax as mp
from mpajax._dataset import load_sweep
from mpajax._metrics import plain_mean
from mpajax._sweep import save_sweep, sweep

PI = np.pi
SIGMA = np.array([-0.170, -0.075, 0.050])  # the fig7, fig5 and fig9 cells on omega = 0.2 pi, phi0 = pi/2


@pytest.fixture(scope="module")
def cells(tmp_path_factory):
    """One sweep file holding the fig7, fig5 and fig9 cells (80 s, window 70-80 s), read back from disk."""
    out = tmp_path_factory.mktemp("pm") / "cells.npz"
    sweep([0.2 * PI], SIGMA, [PI / 2], out=out, lanes=3)
    return load_sweep(out)


def _cell(res, sigma):
    j = int(np.argmin(np.abs(SIGMA - sigma)))
    return {k: v[0, 0, j] for k, v in res.items() if isinstance(v, np.ndarray) and v.shape == (1, 1, 3)}


def test_sweep_file_carries_phi_mean(cells):
    assert cells["phi_mean"].shape == cells["phi_bar"].shape == (1, 1, 3)
    assert cells["phi_mean_raw"].shape == (1, 1, 3)
    assert np.all((cells["phi_mean"] >= 0) & (cells["phi_mean"] < 2 * PI))


def test_fig7_plain_mean_near_pi_while_unlocked(cells):
    """Sec. 3.3: at sigma -0.170 the phase swings widely (circular R small, circular mean near 0), yet its
    plain mean reads about pi, 'the same' as fig5's."""
    c = _cell(cells, -0.170)
    assert abs(c["phi_mean"] - PI) < 0.1 and c["phi_R"] < 0.3
    assert min(c["phi_bar"], 2 * PI - c["phi_bar"]) < 0.5  # the circular mean says ~0: the measures differ


def test_fig5_both_measures_agree(cells):
    c = _cell(cells, -0.075)
    assert abs(c["phi_mean"] - 2.85) < 0.05 and abs(c["phi_bar"] - 2.85) < 0.05 and c["phi_R"] > 0.9
    assert c["phi_mean"] == c["phi_mean_raw"]  # no sample near 0: the pin rule does nothing


def test_pinned_at_zero_reads_zero(cells):
    """fig9: the oscillators stop with phi at 0 to the solver's noise (samples at ~1e-8 and just under 2 pi).
    phi_mean reads 0; the raw plain mean of those samples is kept as phi_mean_raw, equal to the numpy mean."""
    c = _cell(cells, 0.050)
    assert c["phi_mean"] == 0.0 and c["phi_R"] > 0.999
    assert 0.0 <= c["phi_mean_raw"] < 2 * PI


def test_plain_mean_rule_on_samples():
    """The rule on synthetic windows, against numpy."""
    rng = np.random.default_rng(0)
    noise = rng.normal(0.0, 1e-8, 1000)  # pinned at 0: raw mean lands anywhere in (0, 2 pi)
    m, raw = (float(x) for x in plain_mean(noise))
    assert m == 0.0 and raw == pytest.approx(np.mean(np.mod(noise, 2 * PI)), abs=1e-12) and raw > 1.0
    swing = 2.5 * np.sin(np.linspace(0, 20 * PI, 2001))  # swings widely about 0: the plain mean reads ~pi
    m, raw = (float(x) for x in plain_mean(swing))
    assert abs(m - PI) < 0.05 and raw == pytest.approx(np.mean(np.mod(swing, 2 * PI)), abs=1e-12)
    off = np.full(10, -0.5)  # held at 2 pi - 0.5, well outside the pin tolerance: read as it is
    assert float(plain_mean(off)[0]) == pytest.approx(2 * PI - 0.5, abs=1e-12)
    mask = np.array([True] * 5 + [False] * 5)  # masked samples (after a divergence) do not count, even NaN
    x = np.concatenate([np.full(5, 1.0), np.full(5, np.nan)])
    assert float(plain_mean(x, mask)[0]) == pytest.approx(1.0)


@pytest.mark.parametrize("sigma", [-0.075, -0.170])
def test_periodic_cells_match_dop853(cells, sigma):
    """On the periodic fig5 and fig7 cells the sweep's phi_mean matches scipy's DOP853 plain mean to 0.1 rad.

    DOP853 integrates 68-80 s from simulate's state at 68 s (a full 80 s DOP853 solve on the NumPy path takes
    about a minute): the window is the independent solver's alone, and on an attracting periodic orbit
    its mean does not depend on where on the orbit the run starts."""
    p, _ = mp.preset("fig5" if sigma == -0.075 else "fig7")
    y68 = np.asarray(mp.simulate(p, 68.0).y[-1])
    coeffs = tuple(float(c) for c in mp.linear_coefficients(p.mpa))
    ts = np.arange(7000, 8001) * 0.01
    r = solve_ivp(lambda t, y: mp.vector_field(t, y, p, coeffs), (68.0, 80.0), y68, method="DOP853",
                  rtol=1e-7, atol=1e-9, t_eval=ts)
    assert r.success
    ref = float(np.mean(np.mod(r.y[2] - r.y[3], 2 * PI)))
    assert abs(_cell(cells, sigma)["phi_mean"] - ref) < 0.1


def test_old_file_without_phi_mean(tmp_path):
    """A sweep file written before phi_mean loads with phi_mean NaN and a warning, never a stand-in."""
    old = {"omega": np.array([1.0]), "sigma": np.array([0.0]), "phi0": np.array([0.0]),
           "phi_bar": np.zeros((1, 1, 1)), "motion": np.zeros((1, 1, 1), np.int8),
           "sweep_json": json.dumps({"settings": {"window": [70.0, 80.0]}})}
    save_sweep(tmp_path / "old.npz", old)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        res = load_sweep(tmp_path / "old.npz")
    assert any("phi_mean" in str(x.message) for x in w)
    assert res["phi_mean"].shape == (1, 1, 1) and np.isnan(res["phi_mean"]).all()
    assert "region" not in res  # not derived from a stand-in


def test_paper_regions_on_known_cells(cells):
    """The paper's regions (docs/sweep.md): fig5 IIIa (steady speeds), fig7 IIIb (alternating), fig9 region I
    with the pendulum at rest (ii); every sweep file carries them with their names."""
    names, amp_names = [str(x) for x in cells["region_names"]], [str(x) for x in cells["amp_region_names"]]
    region = {s: names[_cell(cells, s)["region"]] for s in SIGMA}
    assert region == {-0.170: "IIIb", -0.075: "IIIa", 0.050: "I"}
    assert amp_names[_cell(cells, 0.050)["amp_region"]] == "ii"
    assert cells["region"].dtype == np.int8 and cells["amp_region"].shape == (1, 1, 3)


def test_amp_region_reads_rows_with_sigma_decreasing():
    """i before the first cell at rest, iii after it, iv after a diverged cell; omega <= 0 rows: none."""
    from mpajax._modes import AMP_REGION_NAMES, classify_amp_region

    sigma = np.array([-0.2, -0.1, 0.0, 0.1, 0.2])  # increasing in the array: the rule must not care
    amp = np.array([[0.5, 0.5, 0.3, 0.0, 1.0], [0.5, 0.5, 0.3, 0.0, 1.0]])
    div = np.array([[0, 1, 0, 0, 0], [0, 1, 0, 0, 0]])
    m = {"amplitude": amp, "divergence": div, "result": np.zeros_like(div), "stopped": np.zeros(amp.shape, bool),
         **{k: np.ones(amp.shape) for k in ("phi_bar", "phi_R", "swing", "alternation", "peak_spread")}}
    m["amplitude"] = np.where(div == 1, np.nan, amp)
    got = [[AMP_REGION_NAMES[c] for c in row] for row in classify_amp_region(m, [1.0, -1.0], sigma)]
    assert got[0] == ["iv", "diverged", "iii", "ii", "i"]
    assert got[1] == ["none", "diverged", "none", "none", "none"]
    with pytest.raises(ValueError, match="does not end in"):
        classify_amp_region(m, [1.0], sigma)
