"""Invariants of the closed loop (Eqs. 1-8)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mpajax as mp

MODELS = ["linear", "conservation"]


def params(model="linear", **kw):
    return mp.Params().replace(tension_model=model, **kw)


def random_states(seed, n=25):
    rng = np.random.default_rng(seed)
    return rng.uniform([-1.2, -4, -10, -10], [1.2, 4, 10, 10], size=(n, 4))


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("slack", [False, True])
def test_mirror_symmetry(model, slack):
    """theta -> -theta with MPA1 <-> MPA2 maps the vector field onto itself."""
    p = params(model, slack=slack, sigma=-0.12)
    field = jax.jit(jax.vmap(lambda y: mp.vector_field(0.0, y, p)))  # one compile, not 50 eager evaluations
    ys = random_states(0)
    Sys = np.stack([-ys[:, 0], -ys[:, 1], ys[:, 3], ys[:, 2]], axis=1)
    F, FS = np.asarray(field(jnp.asarray(ys))), np.asarray(field(jnp.asarray(Sys)))
    for f, fs in zip(F, FS, strict=True):  # state by state, as before
        np.testing.assert_allclose(fs, [-f[0], -f[1], f[3], f[2]], rtol=1e-12, atol=1e-10)


@pytest.mark.parametrize("model", MODELS)
def test_numpy_and_jax_vector_fields_agree(model):
    p = params(model, sigma=0.07)
    coeffs = tuple(float(c) for c in mp.linear_coefficients(p.mpa))
    ys = random_states(1)
    F_np = mp.vector_field(0.0, ys, p, coeffs)
    assert isinstance(F_np, np.ndarray) and F_np.dtype == np.float64
    F_j = jax.vmap(lambda y: mp.vector_field(0.0, y, p))(jnp.asarray(ys))
    np.testing.assert_allclose(F_np, np.asarray(F_j), rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("slack", [False, True])
def test_plant_on_python_floats_agrees_with_numpy_arrays(model, slack):
    """The rig's per-sample call (Python floats: _xp.SCALAR, one side at a time) gives Python floats, and the
    values of the stacked NumPy path: bit for bit with the linear tension; within a few ulp with the
    conservation one, whose squares and cubes Python takes by C pow (NumPy squares by a multiply), and exactly
    mirror-symmetric (theta -> -theta, P1 <-> P2) on both."""
    from mpajax.rig.virtual import _plain, attribute_snapshot

    p = attribute_snapshot(_plain(params(model, slack=slack)))
    coeffs = tuple(float(c) for c in mp.linear_coefficients(params(model).mpa))
    rng = np.random.default_rng(4)
    for th, td, P1, P2 in rng.uniform([-1.2, -6, -1e5, -1e5], [1.2, 6, 6e5, 6e5], size=(400, 4)).tolist():
        a = mp.plant_vector_field(th, td, P1, P2, p, coeffs)
        assert all(type(x) is float for x in a), [type(x) for x in a]
        b = [float(x) for x in mp.plant_vector_field(*map(np.asarray, (th, td, P1, P2)), p, coeffs)]
        if model == "linear":
            assert list(a) == b
        else:
            np.testing.assert_allclose(a, b, rtol=4e-15, atol=1e-12)
        m = mp.plant_vector_field(-th, -td, P2, P1, p, coeffs)
        assert (m[0], m[1], m[2], m[3]) == (-a[0], -a[1], a[3], a[2])
    # where Python floats raise (sin of inf) or stay finite differently, the NumPy path's inf/nan, not an exception
    for bad in ((math.inf, 0.0, 1e5, 1e5), (math.nan, 0.0, 1e5, 1e5), (0.3, math.inf, 1e5, -math.inf)):
        with np.errstate(all="ignore"):
            a = [float(x) for x in mp.plant_vector_field(*bad, p, coeffs)]
            b = [float(x) for x in mp.plant_vector_field(*map(np.asarray, bad), p, coeffs)]
        np.testing.assert_array_equal(a, b)
        assert not all(math.isfinite(x) for x in a)


@pytest.mark.production_codegen
@pytest.mark.parametrize("model", MODELS)
def test_phi0_zero_stays_synchronous(model):
    """C5: phi0 = 0 keeps phi1 - phi2 = 0 and theta = 0 exactly over 80 s, also where the phi = 0 orbit is unstable
    (omega -1.92 pi, sigma 0.094: any rounding asymmetry between the two sides grows to O(1) there)."""
    for omega, sigma in [(0.2 * np.pi, -0.075), (0.8 * np.pi, 0.01), (-1.5 * np.pi, 0.15), (-1.92 * np.pi, 0.094)]:
        # array leaves: one compile for every cell
        p = params(model, omega=jnp.asarray(omega), sigma=jnp.asarray(sigma), phi0=jnp.asarray(0.0))
        sol = mp.simulate(p, 80.0, dt=0.1)
        assert not bool(sol.diverged)
        assert float(jnp.max(jnp.abs(sol.phi))) == 0.0, (omega, sigma)
        assert float(jnp.max(jnp.abs(sol.theta))) == 0.0, (omega, sigma)


@pytest.mark.parametrize("model", MODELS)
def test_energy_conserved_without_pressure_or_damping(model):
    """A = 0, gamma = 0: kinetic + gravity + rubber elastic energy is a constant of motion.

    The only loss is the integrator's: its local error is held to rtol, so the drift must shrink
    in proportion when rtol does (measured with the defaults: 0.8-1.2e-6 J at 1e-8 and 0.8-1.3e-8 J at
    1e-10 over 20 s, for a kinetic-energy peak of 2.4-2.8 J). Bound: drift < 100 rtol * E_kin,max, and >= 30x smaller
    at a 100x tighter rtol (first-order-in-tolerance scaling).
    """
    p = params(model, A=0.0, gamma=0.0, sigma=-0.1)
    y0 = jnp.asarray([0.6, 0.0, 0.3, 0.0])
    drifts = []
    for rtol in (1e-8, 1e-10):
        sol = mp.simulate(p, 20.0, y0=y0, rtol=rtol, atol=rtol / 10)
        E = np.asarray(mp.total_energy(sol.y, p))
        ek = 0.5 * float(p.pendulum.I) * np.max(np.asarray(sol.theta_dot) ** 2)
        drift = np.max(np.abs(E - E[0]))
        assert drift < 100 * rtol * ek
        drifts.append(drift)
    assert drifts[0] / drifts[1] > 30


def test_energy_decays_with_damping():
    p = params("conservation", A=0.0, gamma=-50.0)
    sol = mp.simulate(p, 10.0, y0=jnp.asarray([0.6, 0.0, 0.0, 0.0]))
    E = np.asarray(mp.total_energy(sol.y, p))
    assert np.all(np.diff(E) <= 1e-9) and E[-1] < E[0] - 0.1


def test_gradient_through_solver_is_finite():
    """d(theta(5 s))/d(sigma) by reverse mode through diffrax: finite and matching a central difference."""
    def final_theta(sigma):
        p = params("linear").replace(sigma=sigma)
        return mp.simulate(p, 5.0, dt=0.5).theta[-1]

    s0 = -0.075
    g = float(jax.grad(final_theta)(jnp.asarray(s0)))
    h = 1e-6
    fd = (float(final_theta(s0 + h)) - float(final_theta(s0 - h))) / (2 * h)
    assert np.isfinite(g)
    np.testing.assert_allclose(g, fd, rtol=1e-4)


def test_sample_grid_reaches_t_final_exactly():
    """n dt can overshoot t_final by an ulp (e.g. 10.009999999999831 with dt 0.01); the grid ends at t_final."""
    t_final = 10.009999999999831
    sol = mp.simulate(params(), t_final, dt=0.01)
    assert float(sol.t[-1]) <= t_final and float(sol.t[-1]) == pytest.approx(t_final, abs=1e-12)


@pytest.mark.parametrize("t_final", [6.0, 20.0])  # (2 pi, -0.056) swings over the top at ~4 s: stopped by the event
def test_padded_save_grid_gives_the_unpadded_solution(t_final):
    """simulate pads its save grid to an octave of length (one compile per octave); the samples, the end time
    and the cause are those of the solve on the grid as asked, bit for bit."""
    from mpajax._settings import Settings
    from mpajax._simulate import initial_state, padded_grid, solve, traced

    p = mp.Params().replace(omega=2 * np.pi, sigma=-0.056)
    s = Settings(t_final=t_final, dt=0.05)
    ts = jnp.asarray(s.sample_times())
    assert padded_grid(ts).shape[0] > ts.shape[0]  # the case pads
    sol = mp.simulate(p, settings=s)
    t, y, t_end, div, res, n = solve(traced(p), initial_state(p, jnp), ts, jnp.asarray(0.0), jnp.asarray(t_final), s)
    np.testing.assert_array_equal(sol.t, t)
    np.testing.assert_array_equal(sol.y, y)
    assert float(sol.t_end) == float(t_end) and bool(sol.divergence == div) and int(sol.num_steps) == int(n)
    assert bool(sol.diverged) == (t_final > 5.0)


def test_runs_in_one_octave_of_samples_share_one_compile(caplog):
    """A run of another length or step compiles no new solve while its save grid stays in the same octave."""
    p = params()
    mp.simulate(p, 3.0, dt=0.01)  # 301 samples -> 1024 (MIN_SAVED)
    with jax.log_compiles(True), caplog.at_level("WARNING"):
        for tf, dt in ((4.0, 0.01), (4.5, 0.01), (2.6, 0.008), (1.0, 0.1), (9.0, 0.01)):  # 401 ... 11, 901: 1024
            mp.simulate(p, tf, dt=dt)
    traced = [r.getMessage() for r in caplog.records if "tracing _solve " in r.getMessage()]
    assert not traced, traced


def test_another_tolerance_runs_the_same_compiled_solve(caplog):
    """rtol, atol and dt0 are arguments of the compiled solve, not constants in it: a tolerance study compiles once
    (and the steps taken still follow the tolerance)."""
    p = params()
    steps = [int(mp.simulate(p, 3.0, rtol=1e-8, atol=1e-9).num_steps)]
    with jax.log_compiles(True), caplog.at_level("WARNING"):
        for rtol in (1e-6, 1e-10):
            steps.append(int(mp.simulate(p, 3.0, rtol=rtol, atol=rtol / 10, dt0=2e-3).num_steps))
    traced = [r.getMessage() for r in caplog.records if "tracing _solve " in r.getMessage()]
    assert not traced, traced
    assert steps[1] < steps[0] < steps[2], steps


@pytest.mark.parametrize("model", ["linear", "conservation"])
def test_solution_signals_are_the_jax_paths_values_computed_in_numpy(model):
    """Solution.signals computes on the host in NumPy (no JAX operation per run length); its values are those of
    the same functions in JAX on the solution's samples, a divergence's inf/NaN samples included."""
    from mpajax._dynamics import signals

    for p, tf in ((params(model, omega=0.2 * math.pi, sigma=-0.07), 12.0),
                  (params(model, omega=2 * math.pi, sigma=-0.056), 8.0)):  # over the top at ~4 s
        sol = mp.simulate(p, tf)
        got, ref = sol.signals(), signals(sol.y, sol.params)
        assert set(got) == set(ref) >= {"p1", "p2", "f1", "f2", "L1", "L2", "v1", "v2"}
        for k in ref:
            assert isinstance(got[k], np.ndarray), k
            np.testing.assert_allclose(got[k], np.asarray(ref[k]), rtol=1e-13, atol=1e-12, err_msg=k)
    if model == "linear":  # the second run's samples after the stop
        assert sol.diverged and not np.isfinite(got["f1"]).all()
