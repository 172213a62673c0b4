"""Static identification of the tension models (Eqs. 14, 18) and `mpajax identify`."""

import json

import equinox as eqx
import numpy as np
import pytest

import mpajax as mp
from mpajax.cli import main
from mpajax.identify import IdentificationError, fit_conservation, fit_dynamic, fit_linear, fit_static, replay_plant
from mpajax.rig import virtual_log

TRUE = mp.MPA()
S_TRUE = dict(zip(("S1", "S2", "S3", "S4"), (float(s) for s in mp.linear_coefficients(TRUE)), strict=True))


def synthetic(seed, model, n=1500, noise=2.0):
    rng = np.random.default_rng(seed)
    P, L, v = rng.uniform(0, 1.6e5, n), rng.uniform(0.27, 0.33, n), rng.normal(0, 0.05, n)
    f = np.asarray(mp.tension(mp.MPA(tension_model=model), P, L, v)) + rng.normal(0, noise, n)
    return P, L, v, f


def within(fit, truth, k=3.0):
    for name, val in truth.items():
        assert abs(fit.values[name] - val) < k * fit.stderr[name], (name, fit.values[name], val, fit.stderr[name])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_linear_fit_recovers_within_standard_errors(seed):
    fit = fit_linear(*synthetic(seed, "linear"))
    within(fit, S_TRUE | {"gamma": float(TRUE.gamma)})
    assert fit.rms == pytest.approx(2.0, rel=0.1)  # the noise level we put in


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_conservation_fit_recovers_within_standard_errors(seed):
    start = mp.MPA(tension_model="conservation", braid_angle=0.45, C1=2e5, C2=2e4, gamma=-50.0)
    fit = fit_conservation(*synthetic(seed, "conservation"), start)
    within(fit, {"braid_angle": float(TRUE.braid_angle), "C1": float(TRUE.C1), "C2": float(TRUE.C2),
                 "gamma": float(TRUE.gamma)})


def test_bad_data_is_refused_with_the_reason():
    P, L, v, f = synthetic(0, "linear", n=200)
    with pytest.raises(IdentificationError, match=r"S1, S2, S3, S4 are collinear"):
        fit_linear(np.full_like(P, 5e4), L, v, f)  # constant pressure: P and P L duplicate 1 and L
    with pytest.raises(IdentificationError, match=r"6 usable samples for 5 parameters"):
        fit_linear(P[:6], L[:6], v[:6], f[:6])
    with pytest.raises(IdentificationError, match=r"gamma \(the data never excite them\)"):
        fit_linear(P, L, np.zeros_like(v), f)
    Pn = P.copy()
    Pn[:50] = np.nan
    with pytest.warns(UserWarning, match="dropped 50 of 200 samples"):
        fit_linear(Pn, L, v, f)
    with pytest.raises(IdentificationError, match="0 usable samples"), pytest.warns(UserWarning):
        fit_linear(np.full_like(P, np.nan), L, v, f)


def test_static_fit_outcomes_by_name():
    """A static fit ends converged, or stopped by its step limit (max_evaluations: its last point, with a note);
    a refused one raises with the outcome not_identifiable. Each by name, in the result's JSON or the error."""
    from mpajax.identify import FIT_OUTCOMES, FitOutcome, fit_outcome_name, require_converged

    for name in FIT_OUTCOMES:  # each outcome's stored name reads back as that outcome
        assert fit_outcome_name(getattr(FitOutcome, name)) == name
    P, L, v, f = synthetic(0, "linear", n=200)
    done = fit_linear(P, L, v, f)
    assert done.converged and done.to_dict()["outcome"] == "converged"
    require_converged(done, "the fit")
    short = fit_linear(P, L, v, f, max_steps=1)
    assert not short.converged and bool(short.outcome == FitOutcome.max_evaluations)
    assert json.loads(json.dumps(short.to_dict()))["outcome"] == "max_evaluations"
    assert any("stopped after 1 step(s)" in n for n in short.notes)
    with pytest.raises(IdentificationError, match=r"the fit did not converge \(max_evaluations\)") as e:
        require_converged(short, "the fit")  # not written out: its values are its last point
    assert fit_outcome_name(e.value.outcome) == "max_evaluations"
    assert max(abs(short.values[k] - done.values[k]) / done.stderr[k] for k in done.names) > 10  # not the minimum
    for bad in ((np.full_like(P, 5e4), L, v, f), (P[:6], L[:6], v[:6], f[:6]), (P, L, np.zeros_like(v), f)):
        with pytest.raises(IdentificationError) as e:
            fit_linear(*bad)
        assert fit_outcome_name(e.value.outcome) == "not_identifiable"



def test_static_fits_compile_once_per_size_class():
    """Other data, starting values and sample counts of one size class: the compiled fit is reused."""
    import jax
    import jax.monitoring

    traces = []

    def listener(event, duration, **kw):
        if event == "/jax/core/compile/jaxpr_trace_duration":
            traces.append(event)

    def conservation(data, i):  # other starting values, and via fit_static from a linear-model base
        if i % 2:
            return fit_static(*data, mp.Params().replace(C1=2e5 + i), "conservation")
        return fit_conservation(*data, mp.MPA(tension_model="conservation", braid_angle=0.45, gamma=-50.0 - i))

    fits = {"linear": lambda data, i: fit_linear(*data), "conservation": conservation}
    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        for model, fit in fits.items():
            fit(synthetic(0, model), 0)  # may compile (1500 samples, as above)
            data = [synthetic(10 + i, model, n=n) for i, n in ((1, 1500), (2, 1500), (3, 1900))]
            traces.clear()
            for i, d in enumerate(data, 1):
                fit(d, i)
            assert traces == [], (model, len(traces))
        jax.jit(lambda x: x + 1)(np.ones(3))  # a new function does trace: the listener sees it
        assert traces
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)


@pytest.mark.parametrize("model", ["linear", "conservation"])
def test_static_fit_repeats_exactly(model):
    """A second call with the same data (the cached compiled fit) gives the first call's result."""
    data = synthetic(0, model)
    fit = fit_linear if model == "linear" else fit_conservation
    a, b = fit(*data), fit(*data)
    assert a.names == b.names and a.n == b.n
    for x, y in [(list(a.values.values()), list(b.values.values())),
                 (list(a.stderr.values()), list(b.stderr.values())), ([a.cond, a.rms], [b.cond, b.rms]),
                 (a.residuals, b.residuals), (a.cov, b.cov)]:
        np.testing.assert_allclose(x, y, rtol=1e-12, atol=0)

# -- from virtual-rig logs, and the CLI round trip --------------------------------------------------------

@pytest.fixture(scope="module")
def rig_logs(tmp_path_factory):
    """10 s virtual-rig logs of case 16, made in rig time by `virtual_log` (the virtual rig's plant, firmware,
    sensor noise and quantisation under the bridge's own per-sample step, written as a run log): the same
    log a pty run writes, without its wall-clock pacing (20 s of a worker) or its load-dependent timing. The
    pty path itself is tested in test_rig_e2e and by the quick reproduce's rig cases."""
    tmp = tmp_path_factory.mktemp("idlogs")
    logs = {}
    for model, seed in (("linear", 3), ("conservation", 4)):
        p, _ = mp.preset("exp16", mp.Params().replace(tension_model=model))
        virtual_log(p, 10.0, seed=seed, path=tmp / f"rig_exp16_{model}.csv", preset="exp16")
        logs[model] = tmp / f"rig_exp16_{model}.csv"
    return logs


@pytest.mark.parametrize("model", ["linear", "conservation"])
def test_identify_virtual_rig_log(tmp_path, capsys, model, rig_logs):
    """The virtual rig's plant (known parameters, sensor noise, quantisation, regulator lag) is fitted back."""
    log = rig_logs[model]
    out = tmp_path / "id.json"
    assert main(["identify", str(log), "--model", model, "--out", str(out), "--plot", str(tmp_path / "r.png")]) == 0
    res = json.loads(out.read_text())
    fit = res["fit"]
    assert fit["outcome"] == "converged"
    truth = S_TRUE if model == "linear" else {"braid_angle": float(TRUE.braid_angle), "C1": float(TRUE.C1),
                                               "C2": float(TRUE.C2)}
    # Over fresh logs the fits scatter up to 1.45x their reported errors (C1/C2; 12 seeds per model,
    # docs/identify.md): 4 errors, 2.8 of the measured scatter
    for name, val in truth.items():
        assert abs(fit["values"][name] - val) < 4 * fit["stderr"][name], (name, fit["values"][name], val)
    # gamma: errors in the regressors (theta' differenced from a noisy, quantised angle) attenuate it by
    # 1-2 % and make its standard error ~1.4x too small (docs/identify.md): 3 errors plus 3 % of gamma
    g, se = fit["values"]["gamma"], fit["stderr"]["gamma"]
    assert abs(g - float(TRUE.gamma)) < 3 * se + 0.03 * abs(float(TRUE.gamma)), (g, se)
    # the output is a parameter file for simulate
    npz = tmp_path / "s.npz"
    assert main(["simulate", "--params", str(out), "--preset", "exp16", "--t-final", "1", "--out", str(npz)]) == 0
    p = json.loads(str(np.load(npz)["params_json"]))
    assert p["tension_model"] == model
    if model == "linear":
        assert p["S_fit"] == pytest.approx([fit["values"][k] for k in ("S1", "S2", "S3", "S4")])
        assert p["S3"] == pytest.approx(fit["values"]["S3"])
    else:
        assert p["C1"] == pytest.approx(fit["values"]["C1"])


def test_identify_cli_refuses_an_unconverged_fit(tmp_path, capsys, rig_logs, monkeypatch):
    """A fit that stopped at its limit (unreachable here with the default limits, so its outcome is set on the
    real fit's result) is not written: exit 2, one line naming the outcome, no output file."""
    import dataclasses

    import mpajax.identify.static as static

    real = static.fit_linear
    monkeypatch.setattr(static, "fit_linear", lambda *a, **k: dataclasses.replace(
        real(*a, **k), outcome=static.FitOutcome.max_evaluations))
    out = tmp_path / "id.json"
    assert main(["identify", str(rig_logs["linear"]), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "linear fit did not converge (max_evaluations)" in err, err
    assert not out.exists()


def test_identify_static_whole_log_or_its_first_part(rig_logs, tmp_path):
    """The library's identification is the command line's: the whole log, or its first part (the held-out part
    starts at the split's sample, and a split that leaves no room for the report's predictions is refused before
    any fit); the residual figure plots each fitted sample at its pressure, on a figure of its own."""
    from mpajax.identify import (
        Sim2RealError,
        identify_static,
        plot_static_fit,
        split_index,
        with_log_controller,
    )
    from mpajax.rig.runlog import load_log

    log = load_log(rig_logs["linear"])
    base = with_log_controller(mp.Params().replace(tension_model="linear"), log)
    params, fit, n_id = identify_static(log, base)
    out = tmp_path / "id.json"
    assert main(["identify", str(rig_logs["linear"]), "--out", str(out)]) == 0
    assert json.loads(out.read_text())["fit"]["values"] == pytest.approx(fit.values, rel=1e-12)
    # two samples (one per MPA) of each log sample
    assert n_id == len(log) and fit.n <= 2 * n_id and params.mpa.gamma == pytest.approx(fit.values["gamma"])
    fig = plot_static_fit(fit, log, base, tmp_path / "r.png")
    assert (tmp_path / "r.png").read_bytes()[:4] == b"\x89PNG" and fig.axes[0].lines[0].get_xdata().size == fit.n
    _, half, n_half = identify_static(log, base, split=0.5)
    assert n_half == split_index(log.data["t"], 0.5) < n_id and half.n <= 2 * n_half
    with pytest.raises(Sim2RealError, match="held-out part is too short"):
        identify_static(log, base, split=0.99, horizon=1.5)


def test_identify_cli_errors(tmp_path, capsys):
    bad = tmp_path / "x.csv"
    bad.write_text("hello\n")
    for argv, needle in [([str(tmp_path / "none.csv")], "no such log file"), ([str(bad)], "not an mpajax rig log"),
                         ([str(bad), "--out", "p.txt"], "must end in .json")]:
        assert main(["identify", *argv]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and needle in err


def test_dynamic_fit_recovers_lag_damping_and_offset():
    """A log made by the replay model itself (commands held per 10 ms sample, sensor noise): exact recovery."""
    import jax.numpy as jnp

    rng = np.random.default_rng(7)
    p, _ = mp.preset("exp16")
    t = np.round(np.arange(0, 3.0, 0.01), 10)
    u1 = 75e3 * (1 - np.sin(2.5 * t + 1.6)) + 20e3 * (np.sin(7 * t) > 0)
    u2 = 75e3 * (1 - np.sin(2.5 * t))
    ys = np.asarray(replay_plant(p, jnp.asarray(0.05), jnp.asarray([0.0, 0.0, 0.0, 0.0]), t, u1, u2))
    data = {"t": t, "theta": ys[:, 0] + 0.01 + rng.normal(0, 7e-4, t.size), "p1_cmd": u1, "p2_cmd": u2,
            "p1_meas": ys[:, 2] + rng.normal(0, 1e3, t.size), "p2_meas": ys[:, 3] + rng.normal(0, 1e3, t.size)}
    fit = fit_dynamic(data, p.replace(gamma=-50.0))
    within(fit, {"gamma": float(p.mpa.gamma), "tau": 0.05, "theta_offset": 0.01})


def test_replay_plant_lag_delay_tangents_and_one_compile():
    """The public replay (the dynamic fit's model): with delay 0 the pressures are the exact first-order lag of
    set-points held per sample, P[k+1] = u[k] + (P[k] - u[k]) exp(-h / tau); a delay of one whole sample is
    the same drive shifted by a sample; forward-mode derivatives with respect to tau, the start state and
    gamma match central differences; and another log of the same length (other set-points, lag, delay,
    gamma) reuses the compiled replay."""
    import jax
    import jax.monitoring
    import jax.numpy as jnp

    p, _ = mp.preset("exp16")
    rng = np.random.default_rng(3)
    n, tau = 40, 0.05
    t = 0.01 * np.arange(n)
    u1, u2 = rng.uniform(2e4, 1.4e5, n), rng.uniform(2e4, 1.4e5, n)
    y0 = np.array([0.1, -0.3, 6e4, 8e4])
    ys = np.asarray(replay_plant(p, tau, y0, t, u1, u2))
    assert ys.shape == (n, 4) and np.all(np.isfinite(ys))
    P = [y0[2:]]
    for k in range(n - 1):
        u = np.array([u1[k], u2[k]])
        P.append(u + (P[-1] - u) * np.exp(-(t[k + 1] - t[k]) / tau))
    np.testing.assert_allclose(ys[:, 2:], np.array(P), rtol=1e-10)
    shifted = np.asarray(replay_plant(p, tau, y0, t, np.r_[u1[0], u1[:-1]], np.r_[u2[0], u2[:-1]]))
    np.testing.assert_allclose(np.asarray(replay_plant(p, tau, y0, t, u1, u2, delay=0.01)), shifted, rtol=1e-9)

    pe = p.replace(S_fit=[float(s) for s in mp.linear_coefficients(p.mpa)])

    def theta_of(x):  # x = (tau, theta0, theta_dot0, P1_0 / 1e5, gamma / 100)
        q = eqx.tree_at(lambda q: q.mpa.gamma, pe, 100.0 * x[4])
        y = jnp.stack([x[1], x[2], 1e5 * x[3], jnp.asarray(y0[3])])
        return replay_plant(q, x[0], y, t, u1, u2, delay=-0.004)[:, :3].ravel()

    x0 = jnp.asarray([tau, 0.1, -0.3, 0.6, float(p.mpa.gamma) / 100.0])
    J = np.asarray(jax.jacfwd(theta_of)(x0))
    for i, h in enumerate((1e-6, 1e-6, 1e-6, 1e-6, 1e-6)):
        e = np.zeros(5)
        e[i] = h
        fd = (np.asarray(theta_of(x0 + e)) - np.asarray(theta_of(x0 - e))) / (2 * h)
        assert np.linalg.norm(J[:, i] - fd) < 1e-5 * np.linalg.norm(fd), i

    traces = []

    def listener(event, duration, **kw):
        if event == "/jax/core/compile/jaxpr_trace_duration":
            traces.append(event)

    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        replay_plant(p.replace(gamma=-90.0), 0.03, y0, t + 5.0, u2, u1, delay=0.013)
        assert traces == [], len(traces)
        jax.jit(lambda x: x + 1)(np.ones(3))  # a new function does trace: the listener sees it
        assert traces
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)

