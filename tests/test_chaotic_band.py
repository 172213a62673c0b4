"""The mechanism behind the paper's speckled "chaotic" band (docs/lyapunov.md, "The chaotic band"), on two cells.

A phase pinned at 0 (fig9: the oscillators stopped, phi = 0 to the solver's noise) has samples at 0 and just
under 2 pi: the raw plain mean of phi mod 2 pi reads the share of samples below 0, near pi, not the phase.
Measured here: that reading is mostly a bias (it lies ~3 rad from the phase and moves by less than a tenth of
that when the window moves by 1 s or the initial state by 1e-9 rad: 0.03 and 0.14 rad on fig9; it depends on
the last bits of the pinned phase), and the pin rule of phi_mean reads 0 under both changes. A periodic cell
(fig5) moves under neither."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest


@pytest.fixture(scope="module")
def band():
    path = Path(__file__).resolve().parents[1] / "experiments" / "chaotic_band.py"
    spec = importlib.util.spec_from_file_location("experiment_chaotic_band", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    r = mod.band_grid([0.2 * np.pi], [-0.075, 0.050])
    return {k: np.asarray(getattr(r, k))[0] for k in mod.FIELDS}


def test_pinned_cell_raw_mean_is_biased_pin_rule_is_not(band):
    j = 1  # fig9
    assert band["phi_R"][j] > 0.999 and band["phi_mean"][j] == 0.0
    assert band["d_init"][j] == 0.0 and band["d_window"][j] == 0.0
    raw = band["phi_mean_raw"][j]
    assert 0.5 < raw < 2 * np.pi - 0.5  # the raw plain mean is far from the phase (0)
    off = min(raw, 2 * np.pi - raw)  # ... and stays far: it moves by much less than its distance from the phase
    assert max(band["d_init_raw"][j], band["d_window_raw"][j]) < 0.1 * off
    assert band["d_init_circ"][j] < 1e-6


def test_periodic_cell_moves_under_neither(band):
    j = 0  # fig5
    for k in ("d_window", "d_init", "d_window_raw", "d_init_raw", "d_init_circ"):
        assert band[k][j] < 0.05, k
