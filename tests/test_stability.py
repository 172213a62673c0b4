"""Stability of the phi = 0 solution (mpajax/_stability.py): autodiff vs finite differences, the
trivial multiplier, the period, and prediction vs direct simulation."""

from __future__ import annotations

import io
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mpajax import Params, simulate, vector_field
from mpajax import _stability as st

PI = math.pi


def _p(omega, sigma, **kw):
    # Array leaves: python floats would be static under filter_jit and recompile every cell.
    return Params().replace(omega=jnp.asarray(omega), sigma=jnp.asarray(sigma), **kw)


_stab = jax.jit(st.stability)
_mono = jax.jit(st.monodromy)
_flow = jax.jit(lambda p, y, T: st.flow(p, y, T, rtol=1e-13, atol=1e-13)[0])


def _orbit_start(p):
    return jnp.array([0.0, 0.0, PI / 2, PI / 2]), st.synchronous_period(p)


@pytest.mark.parametrize("omega, sigma", [(0.2 * PI, -0.17), (0.2 * PI, -0.075), (1.6 * PI, -0.05),
                                          (-2 * PI, 0.2), (2 * PI, 0.0)])
def test_monodromy_matches_finite_differences(omega, sigma):
    p = _p(omega, sigma)
    y0, T = _orbit_start(p)
    M, res = _mono(p, y0, T)
    assert int(res) == 0
    h = 1e-5  # central differences of tight solves: truncation ~h^2, solver noise ~1e-13/h
    fd = np.stack([(_flow(p, y0 + h * e, T) - _flow(p, y0 - h * e, T)) / (2 * h) for e in np.eye(4)], axis=1)
    rel = np.linalg.norm(np.asarray(M) - fd) / np.linalg.norm(fd)
    assert rel < 1e-6, rel  # measured 4e-10 .. 8e-9


def test_monodromy_is_jacfwd_of_the_flow_map():
    """The variational solve equals jax.jacfwd through a fixed-step diffrax solve of the flow map."""
    import diffrax as dfx

    p = _p(0.2 * PI, -0.17)
    y0, T = _orbit_start(p)
    n = 4000

    def fixed(y):
        return dfx.diffeqsolve(dfx.ODETerm(vector_field), dfx.Dopri8(), 0.0, T, T / n, y, args=p,
                               stepsize_controller=dfx.ConstantStepSize(), max_steps=n + 1,
                               adjoint=dfx.ForwardMode()).ys[-1]

    J = jax.jit(jax.jacfwd(fixed))(y0)
    M, _ = _mono(p, y0, T)
    assert np.linalg.norm(np.asarray(M - J)) / np.linalg.norm(np.asarray(J)) < 1e-8


@pytest.mark.parametrize("omega, sigma", [(0.2 * PI, -0.17), (0.8 * PI, -0.01), (-PI, 0.17), (0.05 * PI, -0.01)])
def test_trivial_multiplier_and_invariant_manifold(omega, sigma):
    r = _stab(_p(omega, sigma))
    assert st.KINDS[int(r.kind)] == "periodic"
    assert abs(complex(r.trivial) - 1.0) < 1e-8  # measured <= 4e-14
    assert float(r.coupling) < 1e-10  # block-triangular: the manifold is invariant


def test_solver_names_are_simulates():
    """One solver table: stability takes every solver name simulate does, and they agree."""
    p = Params().replace(omega=0.2 * PI, sigma=-0.17)
    ref = st.stability(p)
    for name in ("dopri5", "tsit5"):
        r = st.stability(p, solver=name)
        np.testing.assert_allclose(np.asarray(r.multipliers), np.asarray(ref.multipliers), atol=1e-6, err_msg=name)
    with pytest.raises(ValueError, match="unknown solver 'rk4': allowed"):
        st.stability(p, solver="rk4")


def test_period_closed_form_and_direct_solve():
    """Linear model: g = a + b sin(psi), T = 2 pi / sqrt(a^2 - b^2); the orbit returns after T."""
    for omega, sigma in [(0.2 * PI, -0.075), (0.05 * PI, -0.01), (-2 * PI, 0.2)]:
        p = _p(omega, sigma)
        hi, lo = st._rate_bounds(p)
        a, b = (hi + lo) / 2, (hi - lo) / 2
        T = float(st.synchronous_period(p))
        assert T == pytest.approx(2 * PI / math.sqrt(a * a - b * b), rel=1e-12)
        y0 = jnp.array([0.0, 0.0, PI / 2, PI / 2])
        yT = np.asarray(_flow(p, y0, T))
        shift = 2 * PI * np.sign(float(a))
        np.testing.assert_allclose(yT, np.asarray(y0) + [0, 0, shift, shift], atol=1e-8)


@pytest.mark.parametrize("model, slack", [("linear", False), ("conservation", False), ("linear", True)])
def test_rate_extremes_at_quarter_turns(model, slack):
    """g(psi) lies between g(pi/2) and g(-pi/2): the existence test for Eq. 9 is exact."""
    p = _p(0.2 * PI, 0.05, tension_model=model, slack=slack)
    g = np.asarray(st.synchronous_rate(p, jnp.linspace(0, 2 * PI, 2001)))
    hi, lo = (float(x) for x in st._rate_bounds(p))
    assert g.min() >= min(hi, lo) - 1e-12 and g.max() <= max(hi, lo) + 1e-12


def test_equilibrium_eigenvalues_match_finite_difference_jacobian():
    p = _p(0.2 * PI, 0.05)
    r = _stab(p)
    assert st.KINDS[int(r.kind)] == "equilibrium"
    y = jnp.array([0.0, 0.0, 1.0, 1.0]) * r.phase
    assert abs(float(st.synchronous_rate(p, r.phase))) < 1e-12  # Eq. 9
    h = 1e-6
    F = jax.jit(lambda x: vector_field(0.0, x, p))
    fd = np.stack([(F(y + h * e) - F(y - h * e)) / (2 * h) for e in np.eye(4)], axis=1)
    np.testing.assert_allclose(np.asarray(st.jacobian(p, y)), fd, rtol=1e-7, atol=1e-7)
    ev_fd = np.sort_complex(np.linalg.eigvals(fd))
    ev = np.sort_complex(np.asarray(r.multipliers))
    np.testing.assert_allclose(ev, ev_fd, rtol=1e-6, atol=1e-8)
    assert complex(r.trivial).real < 0 and bool(r.stable)


def test_symmetry_omega_sigma_sign_flip():
    """(psi1, psi2) -> (pi - psi1, pi - psi2) maps (omega, sigma) to (-omega, -sigma) exactly."""
    a, b = _stab(_p(0.8 * PI, -0.1)), _stab(_p(-0.8 * PI, 0.1))
    assert int(a.kind) == int(b.kind) == 1
    assert float(a.period) == pytest.approx(float(b.period), rel=1e-12)
    np.testing.assert_allclose(np.sort(np.abs(a.transverse)), np.sort(np.abs(b.transverse)), rtol=1e-7)


def test_vmappable_grid_matches_cells():
    """batch_size=4: the four cells go through jax.vmap of stability together."""
    om, sg = np.array([0.2 * PI, -PI]), np.array([-0.17, 0.05])
    g = st.stability_grid(om, sg, batch_size=4)
    for i in range(2):
        for j in range(2):
            c = _stab(_p(om[i], sg[j]))
            assert int(g.kind[i, j]) == int(c.kind) and bool(g.stable[i, j]) == bool(c.stable)
            np.testing.assert_allclose(np.sort(np.abs(g.transverse[i, j])), np.sort(np.abs(c.transverse)),
                                       rtol=1e-8)
            np.testing.assert_allclose(float(g.rate[i, j]), float(c.rate), rtol=1e-6, atol=1e-12)


def test_grids_of_nearby_sizes_share_one_compiled_map(monkeypatch):
    """A grid's cells are padded (``_limits.padded_count``: 3 and 7 cells both run as 8) so that grids of nearby
    sizes trace and compile one map; the padding is cut off and the cells are those of the smaller grid."""
    from mpajax._limits import padded_count

    assert [padded_count(n) for n in (1, 3, 8, 9, 63, 64, 65, 603)] == [8, 8, 8, 16, 64, 64, 128, 640]
    om = np.array([0.2 * PI])
    a = st.stability_grid(om, np.array([-0.17, 0.05, 0.1]))
    traced = []
    stability = st.stability
    monkeypatch.setattr(st, "stability", lambda *x, **k: traced.append(1) or stability(*x, **k))
    b = st.stability_grid(om, np.array([-0.17, 0.05, 0.1, -0.12, -0.05, 0.0, 0.15]))
    assert not traced and b.rate.shape == (1, 7) and a.rate.shape == (1, 3)
    np.testing.assert_array_equal(np.asarray(a.rate), np.asarray(b.rate)[:, :3])
    np.testing.assert_array_equal(np.asarray(a.kind), np.asarray(b.kind)[:, :3])


def test_gradients_are_finite_and_match_fd():
    """d T / d sigma (quadrature) and d psi* / d sigma (implicit Newton step) against finite differences."""
    def T(s):
        return st.synchronous_period(Params().replace(omega=0.2 * PI, sigma=s))

    def psi(s):
        return st.equilibrium_phase(Params().replace(omega=0.2 * PI, sigma=s))

    for fun, s0 in ((T, -0.1), (psi, 0.05)):
        d = float(jax.grad(fun)(jnp.asarray(s0)))
        h = 1e-6
        fd = (float(fun(jnp.asarray(s0 + h))) - float(fun(jnp.asarray(s0 - h)))) / (2 * h)
        assert math.isfinite(d) and d == pytest.approx(fd, rel=1e-6)


def _max_abs_phi(sol, lo, hi):
    t = np.asarray(sol.t)
    phi = np.angle(np.exp(1j * np.asarray(sol.phi)))  # distance to the nearest multiple of 2 pi
    return np.abs(phi[(t >= lo) & (t <= hi)]).max()


# (omega, sigma, t_final): cells with |rate| >= 0.007 1/s, chosen from both sides of the boundaries.
CELLS = [(0.2 * PI, 0.05, 30.0), (-PI, -0.1, 30.0), (1.6 * PI, -0.05, 80.0),  # stable: eq, eq, orbit
         (0.2 * PI, -0.17, 30.0), (0.8 * PI, -0.1, 30.0), (-PI, 0.17, 30.0)]  # unstable orbits


def test_prediction_matches_simulation():
    for omega, sigma, tf in CELLS:
        p = _p(omega, sigma, phi0=0.05)
        r = _stab(p)
        sol = simulate(p, tf, dt=0.02)
        assert not bool(sol.diverged)
        # Compare over whole periods: within one, phi breathes with the transverse eigenvector.
        span = float(r.period) if int(r.kind) == 1 else 1.0
        start, end = _max_abs_phi(sol, 0.0, span), _max_abs_phi(sol, tf - span, tf)
        if bool(r.stable):
            assert end < 0.8 * start, (omega, sigma, start, end)
        else:
            assert end > 2.0 * start, (omega, sigma, start, end)


def test_growth_rate_matches_simulation():
    """Small phi0: the stroboscopic growth per period is the largest transverse multiplier."""
    p = _p(0.2 * PI, -0.17, phi0=1e-6)  # small: quadratic terms shift the phase along the orbit
    r = _stab(p)
    T = float(r.period)
    # Tight tolerances: phi is a small difference of two phases that grow to ~60 rad.
    sol = simulate(p, 10 * T, ts=np.arange(11) * T, rtol=1e-13, atol=1e-13)
    phi = np.asarray(sol.phi)
    measured = phi[7:] / phi[6:-1]  # after the transient of the decaying pair (|mu| = 0.116)
    np.testing.assert_allclose(measured, np.abs(np.asarray(r.transverse)).max(), rtol=1e-4)  # measured 1e-5


def test_map_resumes_from_finished_blocks(tmp_path, experiment, stop_at_first_progress):
    """experiments/stability.py keeps each finished row block: a run stopped after the first block, rerun,
    computes only the rest and gives the uninterrupted run's arrays; another map refuses the same store."""
    script = experiment("stability")
    whole = script.compute(3, chunks=3, stream=io.StringIO())
    store = tmp_path / "stability.chunks"
    stream, stopped = stop_at_first_progress
    with pytest.raises(stopped):
        script.compute(3, chunks=3, store=store, stream=stream)
    assert [p.name for p in sorted(store.glob("c*.npz"))] == ["c000000000-000000002.npz"]  # cells 0-2: row 0
    out = io.StringIO()
    resumed = script.compute(3, chunks=3, store=store, stream=out)
    progress = out.getvalue().splitlines()
    assert len(progress) == 2 and progress[0].startswith("stability: 6/9 cells")  # block 1 was loaded
    for k in (*script.FIELDS, "max_mu", "max_re", "category"):
        np.testing.assert_array_equal(resumed[k], whole[k])
    assert resumed["multipliers"].shape == (3, 3, 4) and np.iscomplexobj(resumed["multipliers"])
    with pytest.raises(ValueError, match="holds a different stability map"):
        script.compute(3, chunks=1, store=store, stream=io.StringIO())
