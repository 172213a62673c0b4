"""Largest Lyapunov exponent (mpajax/_lyapunov.py) against the linear stability of the phi = 0 solution
(mpajax/_stability.py), on a cell the sweep calls irregular, and grid vs single cell.

Cells were picked from the 201 x 201 sweeps (results/reproduce/fig6_n201, fig10_n201; not read here)
and the 51 x 51 stability map (docs/stability.md); each is hard-coded with the reason.
"""

from __future__ import annotations

import io
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mpajax import Params
from mpajax import _lyapunov as ly
from mpajax import _stability as st

PI = math.pi


def _p(omega, sigma, phi0):
    # Array leaves: python floats would be static under filter_jit and recompile every cell.
    return Params().replace(omega=jnp.asarray(omega), sigma=jnp.asarray(sigma), phi0=jnp.asarray(phi0))


_lle = eqx.filter_jit(ly.lyapunov)
_stab = jax.jit(st.stability)
TOL = {"rtol": 1e-8, "atol": 1e-9}  # Settings' defaults, given explicitly
TIGHT = {"rtol": 1e-10, "atol": 1e-11}


def _ok(r):
    assert int(r.result) == 0 and int(r.divergence) == 0 and bool(r.ok)


# Stable equilibria of Eq. 9 (phi0 = 0 starts on the manifold and settles there; sweep: "stopped").
@pytest.mark.parametrize("omega, sigma", [(0.2 * PI, 0.1), (-PI, -0.1)])
def test_equilibrium_lle_is_the_leading_eigenvalue(omega, sigma):
    s = _stab(_p(omega, sigma, 0.0))
    assert st.KINDS[int(s.kind)] == "equilibrium" and bool(s.stable)
    expected = max(float(s.rate), complex(s.trivial).real)  # -0.569 and -1.139 1/s
    r = _lle(_p(omega, sigma, 0.0), **TOL)
    _ok(r)
    # The leading eigenvalue is real (the transverse phase difference), so log|v| is a straight line
    # once the faster modes (-2.6 +- 11.8i, -3.1 1/s) are gone: measured agreement 2e-9 1/s.
    assert float(r.lle) == pytest.approx(expected, abs=1e-6)
    assert float(r.spread) < 1e-4


def test_stable_synchronous_orbit_has_zero_lle():
    """omega 1.6 pi, sigma -0.05: a stable phi = 0 orbit (|mu| max 0.9945, rate -0.0071 1/s).

    The LLE of a periodic orbit is 0 (the phase direction). Over a 40 s window the estimate lies between
    the two leading exponents 0 and -0.0071 (they differ by less than 1/40 s, so the window cannot
    separate them): measured -0.0051 1/s."""
    p = _p(1.6 * PI, -0.05, 0.0)
    s = _stab(p)
    assert st.KINDS[int(s.kind)] == "periodic" and bool(s.stable)
    r = _lle(p, **TOL)
    _ok(r)
    assert float(s.rate) - 1e-3 <= float(r.lle) <= 1e-3


# Unstable phi = 0 orbits (docs/stability.md cells). Started exactly on phi = 0 the state never leaves the
# manifold (the sweep's C5), yet the tangent finds the unstable transverse direction.
@pytest.mark.parametrize("omega, sigma", [(0.2 * PI, -0.17), (0.8 * PI, -0.1), (-PI, 0.17)])
def test_unstable_orbit_lle_is_the_floquet_rate(omega, sigma):
    p = _p(omega, sigma, 0.0)
    s = _stab(p)
    assert st.KINDS[int(s.kind)] == "periodic" and not bool(s.stable)
    r = _lle(p, **TOL)
    _ok(r)
    y = np.asarray(r.y_end)
    assert y[0] == 0.0 and y[1] == 0.0 and y[2] == y[3]  # still exactly on the manifold at 110 s
    # log|mu_max| / T = 0.2318, 0.0618, 0.6913 1/s; measured |difference| <= 2.1e-4 1/s. The window is
    # not a whole number of periods; the least-squares slope keeps that error O(1/T^2) (the end-point
    # average lle_mean is 0.2603 at the first cell).
    assert float(r.lle) == pytest.approx(float(s.rate), rel=5e-3, abs=1e-3)


def test_irregular_band_cell_is_not_chaotic():
    """omega 0.2 pi, sigma -0.13, phi0 pi/2: between the sweep's IIIa (sigma -0.094 .. -0.072 at this
    omega) and the paper's region-IIIb point sigma -0.17 (Fig. 7), in the band the paper calls chaotic.
    The sweep labels it irregular (phi not locked, phi_R 0.03 over 70-80 s; theta peaks period-1,
    peak_spread 4e-4). Its LLE is 0 to 1e-4 1/s, unchanged when renorm is halved and the tolerances are
    tightened 100x: the phases slip but the motion is regular (docs/lyapunov.md), not chaotic."""
    p = _p(0.2 * PI, -0.13, PI / 2)
    base = _lle(p, **TOL)
    half = _lle(p, renorm=0.25, **TOL)
    tight = _lle(p, **TIGHT)
    for r in (base, half, tight):
        _ok(r)
        assert abs(float(r.lle)) < 2e-3  # measured 6e-5 .. 7e-5 1/s
        assert float(r.spread) < 2e-3
    assert float(half.lle) == pytest.approx(float(base.lle), abs=5e-4)
    assert float(tight.lle) == pytest.approx(float(base.lle), abs=5e-4)
    # A positive exponent is found where there is one, at any renorm: the unstable orbit of the previous
    # test, with the renorm halved, is the same 0.232 1/s.
    q = _p(0.2 * PI, -0.17, 0.0)
    assert float(_lle(q, renorm=0.25, **TOL).lle) == pytest.approx(float(_stab(q).rate), rel=5e-3)


def test_grid_equals_cells_and_failure_is_data():
    """lyapunov_grid (one lax.map) gives each cell's single-run value. (2 pi, -0.056) at phi0 pi/2
    swings over the top after ~4 s (the sweep: diverged, t_end 4.0 s): NaN and a code, no exception."""
    om, sg = np.array([0.2 * PI, 2 * PI]), np.array([-0.13, -0.056])
    g = ly.lyapunov_grid(om, sg, PI / 2)
    assert g.lle.shape == (2, 2) and g.history.shape[:2] == (2, 2)
    for i in range(2):
        for j in range(2):
            c = _lle(_p(om[i], sg[j], PI / 2), **TOL)
            for k in ("lle", "spread", "t_end"):
                np.testing.assert_allclose(float(getattr(g, k)[i, j]), float(getattr(c, k)), rtol=1e-9,
                                           atol=1e-12)
            assert int(g.result[i, j]) == int(c.result) and int(g.divergence[i, j]) == int(c.divergence)
    assert np.isfinite(np.asarray(g.lle)).sum() == 3
    assert math.isnan(float(g.lle[1, 1])) and math.isnan(float(g.spread[1, 1]))
    assert int(g.divergence[1, 1]) == 1  # over_the_top (mpajax._simulate.DIVERGENCE_CAUSES)
    assert int(g.result[1, 1]) != 0 and float(g.t_end[1, 1]) < 10.0
    with pytest.raises(ValueError, match="multiples of renorm"):
        ly.lyapunov(Params(), t_transient=70.2)


def test_map_resumes_from_finished_blocks(tmp_path, experiment, stop_at_first_progress):
    """experiments/lyapunov.py keeps each finished row block: a run stopped after the first block, rerun,
    computes only the rest and gives the uninterrupted run's arrays; another map refuses the same store."""
    script = experiment("lyapunov")
    kw = {"n": 3, "chunks": 3, "t_transient": 2.0, "t_total": 4.0}
    whole = script.compute(**kw, stream=io.StringIO())
    store = tmp_path / "lyapunov.chunks"
    stream, stopped = stop_at_first_progress
    with pytest.raises(stopped):
        script.compute(**kw, store=store, stream=stream)
    assert [p.name for p in sorted(store.glob("c*.npz"))] == ["c000000000-000000002.npz"]  # cells 0-2: row 0
    out = io.StringIO()
    resumed = script.compute(**kw, store=store, stream=out)
    progress = out.getvalue().splitlines()
    assert len(progress) == 2 and progress[0].startswith("lyapunov: 6/9 cells")  # block 1 was loaded
    for k in script.PART_FIELDS:
        np.testing.assert_array_equal(resumed[k], whole[k])
    with pytest.raises(ValueError, match="holds a different Lyapunov map"):
        script.compute(**(kw | {"t_total": 6.0}), store=store, stream=io.StringIO())
