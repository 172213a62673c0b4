"""Periodic orbits of the 4-D loop: shooting, continuation in sigma, Floquet multipliers (mpajax/_periodic.py).

Slice: omega = 0.2 pi rad/s, the anti-phase (region III) orbit a run from phi0 = pi settles on at
sigma = -0.07 rad/(s N). Everything is checked against finite differences or against direct simulation
(mpajax.simulate: Tsit5, a different integrator from the shooting's Dopri8).
"""

import math

import numpy as np
import pytest

from mpajax import Params, simulate
from mpajax import _periodic as per
from mpajax._modes import MODE_NAMES
from mpajax._periodic import return_factor

OMEGA = 0.2 * math.pi
BASE = Params().replace(omega=OMEGA, phi0=math.pi)


@pytest.fixture(scope="module")
def orbit():
    p = BASE.replace(sigma=-0.07)
    y_guess, T_guess, winding = per.orbit_guess(p, t_transient=150.0)
    return per.find_orbit(p, y_guess, T_guess, winding=winding), (y_guess, T_guess, winding)


@pytest.fixture(scope="module")
def branch(orbit):
    # From sigma = -0.07 up through the pitchfork near -0.0635 (reached after about 7 steps).
    return per.continue_orbit(orbit[0], direction=1.0, n_steps=10, keep_orbits=True)


def _fd_jacobian(fun, X, h):
    return np.stack([(fun(X + h * e) - fun(X - h * e)) / (2 * h) for e in np.eye(len(X))], axis=1)


@pytest.mark.parametrize("symmetric", [False, True])
def test_shooting_jacobian_matches_finite_differences(orbit, symmetric):
    orb = orbit[0]
    X = orb.X + np.array([0.01, -0.02, 0.0, 0.03, 0.01, 0.001])  # off the orbit: a generic Newton iterate
    kw = {"winding": orb.half_winding if symmetric else orb.winding, "symmetric": symmetric}

    def R(X):
        return np.asarray(per.shooting_residual(BASE.replace(sigma=X[5]), X[:4], X[4], **kw)[0])

    J = np.asarray(per.shooting_residual(BASE.replace(sigma=X[5]), X[:4], X[4], **kw)[1])
    J_fd = _fd_jacobian(R, X, 1e-6)
    # columns: y0 (4), T, sigma (entries up to ~1e2 for d/d sigma)
    np.testing.assert_allclose(J, J_fd, rtol=0, atol=1e-5 * np.abs(J_fd).max())
    assert np.abs(J[:, 5]).max() > 1.0  # the sigma column is not trivially zero


def test_orbit_from_simulation(orbit):
    orb, (y_guess, T_guess, winding) = orbit
    assert winding == (1, 1)
    assert orb.converged and orb.symmetric
    assert orb.residual < 1e-8
    assert abs(orb.trivial - 1.0) < 1e-8
    assert abs(orb.T - T_guess) < 1e-2 * T_guess
    assert orb.stable and 0.9 < orb.max_floquet < 1.0  # a run from phi0 = pi settled on it
    # Swap symmetric: y(T/2) = S y0 + 2 pi (0, 0, a, b); winding of the full orbit = a + b.
    assert orb.symmetry_defect < 1e-8 and sum(orb.half_winding) == 1
    # Floquet multipliers from the monodromy are the squares of the half-period map's eigenvalues.
    np.testing.assert_allclose(np.sort_complex(orb.floquet), np.sort_complex(orb.half_multipliers**2), atol=1e-8)


def test_orbit_agrees_with_direct_simulation(orbit):
    orb = orbit[0]
    n = 4
    ts = np.concatenate([(np.arange(per.N_SAMPLES) / per.N_SAMPLES + k) * orb.T for k in range(n)] + [[n * orb.T]])
    sol = simulate(orb.params, float(ts[-1]), ts=ts, y0=orb.y0, rtol=1e-11, atol=1e-12)
    y = np.asarray(sol.y)
    wind = np.array([0.0, 0.0, 2 * math.pi, 2 * math.pi])
    expected = np.concatenate([orb.samples[:-1] + k * wind for k in range(n)] + [orb.samples[-1:] + (n - 1) * wind])
    # stays on the orbit for n periods (a stable orbit: errors do not grow)
    assert np.abs(y - expected).max() < 1e-7
    assert np.abs(y[-1] - orb.y0 - n * wind).max() < 1e-7


def test_sweep_metrics_of_an_orbit_are_the_window_metrics_of_a_run_on_it(orbit):
    """An orbit's sweep metrics (phi_bar, phi_R, amplitude, swing, alternation) are what the sweep's window
    metrics (mpajax._metrics) give for samples of a run started on it, over whole periods."""
    from mpajax._metrics import oscillator_metrics, window_metrics

    orb = orbit[0]
    n = 3
    ts = np.concatenate([(np.arange(per.N_SAMPLES) / per.N_SAMPLES + k) * orb.T for k in range(n)])
    y = np.asarray(simulate(orb.params, float(n * orb.T), ts=ts, y0=orb.y0, rtol=1e-11, atol=1e-12).y)
    win = (0.0, float(ts[-1]))
    w, o = window_metrics(ts, y, win), oscillator_metrics(ts, y, orb.params, win)
    m = per.sweep_metrics(orb)
    for key in ("phi_bar", "phi_R"):
        assert abs(m[key] - float(w[key])) < 1e-7, key
    assert abs(m["swing"] - float(w["swing"])) < 1e-7
    assert abs(m["amplitude"] - float(np.max(y[:, 0]))) < 1e-3  # the orbit's max against the sampled one
    assert abs(m["alternation"] - float(o["alternation"])) <= 2.0 / per.N_SAMPLES
    assert MODE_NAMES[m["mode"]] == "anti-phase"  # the header's region III orbit


def test_continuation_steps_reuse_the_corrector_find_orbit_compiled(orbit, monkeypatch):
    """The corrector's static arguments (its configuration and Newton cap) in continuation steps are those of
    find_orbit's symmetric solve: continuing an orbit compiles no corrector of its own (one costs seconds)."""
    orb = orbit[0]
    seen, real = set(), per._correct

    def spy(X0, a, b, params, cfg, newton_tol, newton_steps):
        seen.add((cfg, newton_tol, newton_steps))
        return real(X0, a, b, params, cfg, newton_tol, newton_steps)

    monkeypatch.setattr(per, "_correct", spy)
    br = per.continue_orbit(orb, direction=-1.0, n_steps=2)
    assert len(br.p) == 3
    find = (per._cfg(orb.param, orb.section, orb.half_winding, True, *orb.ode), 1e-10, per.NEWTON_STEPS)
    assert seen == {find}


def test_continued_branch_orbits_are_periodic(branch):
    assert len(branch.p) == 11 and branch.p[-1] > -0.062
    assert branch.residual.max() < 1e-8
    assert branch.symmetry_defect.max() < 1e-8
    assert np.abs(branch.multipliers[:, 0] - 1.0).max() < 1e-6
    # independent check: one period of a direct simulation from three orbits of the branch
    for o in branch.orbits[::5]:
        sol = simulate(o.params, o.T, ts=np.array([o.T]), y0=o.y0, rtol=1e-11, atol=1e-12)
        R = np.asarray(sol.y)[-1] - o.y0 - np.array([0.0, 0.0, 2 * math.pi, 2 * math.pi])
        assert np.abs(R).max() < 1e-7


def test_pitchfork_detected_and_located(branch):
    (pt,) = branch.points
    assert pt["type"] == "symmetry-breaking pitchfork"
    assert -0.0637 < pt["p"] < -0.0633 and pt["tol_p"] < 1e-8
    # at the point a multiplier sits on +1 (lambda = -1 of the half-period map), the others inside
    assert abs(np.abs(pt["floquet"]).max() - 1.0) < 1e-6
    assert np.abs(pt["half_multipliers"] + 1.0).min() < 1e-6
    i = pt["index"]
    assert branch.stable[: i + 1].all() and not branch.stable[i + 1:].any()
    assert branch.p[i] < pt["p"] < branch.p[i + 1]


def _return_factor(orb, eps=1e-3, n_returns=40):
    factor, returns = return_factor(orb, eps, n_returns)
    assert returns >= n_returns - 2
    return factor


def test_stability_change_agrees_with_simulation(branch):
    (pt,) = branch.points
    i = pt["index"]
    # nearest orbits on either side whose largest multiplier is clear of 1 by 3e-3
    below = next(o for o in branch.orbits[i::-1] if o.max_floquet < 0.997)
    above = next(o for o in branch.orbits[i + 1:] if o.max_floquet > 1.003)
    for o in (below, above):
        g = _return_factor(o)
        assert (g < 1.0) == o.stable
        assert abs(g - o.max_floquet) < 2e-3, (o.p, g, o.max_floquet)


@pytest.mark.production_codegen
def test_uncoupled_point_sigma_zero():
    # sigma = 0: no feedback, the phases run at omega, every phase difference gives an orbit. The
    # anti-phase one has T = 2 pi / omega and a neutral multiplier 1 (the phase difference); on the
    # branch that is a symmetry-breaking point exactly at sigma = 0. (The full-period system is singular
    # there; the symmetric half-period one is not.)
    p = BASE.replace(sigma=0.0)
    y_guess, T_guess, _ = per.orbit_guess(p, t_transient=30.0, t_window=30.0, n_periods=2)
    o = per.find_orbit(p, y_guess, T_guess, symmetric=True, half_winding=(1, 0))
    assert o.converged and o.residual < 1e-8
    assert abs(o.T - 2 * math.pi / OMEGA) < 1e-9
    assert np.abs(o.floquet - 1.0).min() < 1e-8 and np.sort(np.abs(o.floquet))[1] < 1e-2
    o1 = per.find_orbit(p.replace(sigma=-5e-4), o.y0, o.T, symmetric=True, half_winding=o.half_winding)
    br = per.continue_orbit(o1, ds=1.0, n_steps=1)
    (pt,) = br.points
    assert pt["type"] == "symmetry-breaking pitchfork" and abs(pt["p"]) < 1e-9
    assert br.stable.tolist() == [False, True]  # unstable below 0, stable above (on this orbit)
