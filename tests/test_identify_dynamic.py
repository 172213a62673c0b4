"""Dynamic fit (issue 7, item 2): gamma, the regulator lag, the set-points' delay and an angle offset
recovered from virtual-rig logs within their standard errors, and `mpajax identify --dynamic --report --split`.

The logs come from `virtual_log` (the virtual rig's plant, firmware, sensor noise and quantisation and the
bridge's loop, in-process with a fixed 2 ms command latency), so they do not depend on the machine's load.
Truth: gamma -80 N s/m, tau = virtual.regulator_tau = 50 ms, and, with the firmware's reported set-points as
the drive, a delay of 2 ms - 10 ms = -8 ms (the set-point reported at sample k+1 takes over 2 ms after
sample k). The virtual rig cannot have an angle offset (rig and bridge share one config), so one is added
to the logged angle: the open-loop fit never sees the controller, so this is the same log a miscalibrated
potentiometer zero in the bridge's config would give.

Every fit has the same shapes (3 shooting segments of 1 s, N_FIT samples), so one compile per tension model
serves all seeds, and the CLI's fit (a 7 s log split at 0.5: 350 samples, the same 3 segments) reuses the
linear one.
"""

import json
import math

import numpy as np
import pytest
from _logedit import write_with_nan_rows

import mpajax as mp
from mpajax.cli import main
from mpajax.identify import fit_static_dynamic, virtual_log, with_log_controller

SEEDS = (1, 2, 3)
N_FIT = 301  # samples fitted: 3 s at 100 Hz
OFFSET = {"linear": 0.01, "conservation": 0.0}  # rad added to the logged angle
PLANTS = {"linear": mp.Params().replace(tension_model="linear", gamma=-80.0),
          "conservation": mp.Params().replace(tension_model="conservation", braid_angle=math.radians(31.5),
                                              C1=0.39e6, gamma=-80.0)}
TRUTH = {"gamma": -80.0, "tau": 0.05, "delay": -0.008}


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("dyn")
    out = {}
    for model, plant in PLANTS.items():
        rig, _ = mp.preset("fig5", plant)
        for seed in SEEDS:
            cli = model == "linear" and seed == 1  # also the CLI's log: 7 s, written to a file
            out[model, seed] = virtual_log(rig, 7.0 if cli else (N_FIT - 1) / 100, seed=seed,
                                           path=tmp / "lin1.csv" if cli else None)
    out["path"] = tmp / "lin1.csv"
    return out


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("model", ["linear", "conservation"])
def test_dynamic_fit_recovers_virtual_rig(logs, model, seed):
    """Static fit, then the dynamic fit of the same 3 s (jointly with the static fit as the prior of the
    tension parameters); each true value within 3 standard errors.

    Measured: linear plant with a 0.01 rad offset (2 rounds of static refit), |z| <= 2.60 over the 12
    values; conservation plant, |z| <= 2.44. With the static values held instead of refitted (the errors
    then conditional on them), tau and the delay came out 9.0 and 11.2 of those errors off (linear, seed 1).
    """
    log = logs[model, seed]
    data = {k: np.array(v) for k, v in log.data.items()}
    data["theta"] = data["theta"] + OFFSET[model]
    log = type(log)(log.meta, data, log.events, log.end)
    base = with_log_controller(mp.Params().replace(tension_model=model), log)
    params, static, dyn, offsets = fit_static_dynamic(log, base, model=model, stop=N_FIT)
    assert dyn.fixed["segments"] == 3 and dyn.extra["samples"] == N_FIT and dyn.extra["drive"] == "fw_sp"
    assert dyn.to_dict()["outcome"] == static.to_dict()["outcome"] == "converged"
    truth = TRUTH | {"theta_offset": OFFSET[model]}
    for k, v in truth.items():
        assert abs(dyn.values[k] - v) < 3 * dyn.stderr[k], (k, dyn.values[k], v, dyn.stderr[k])
    # honest errors: white residuals at the noise level, and the static fit's uncertainty carried in
    assert abs(dyn.extra["residual_autocorr"]) < 0.3 and 0.5e-3 < dyn.extra["sigma_theta"] < 1.2e-3
    assert dyn.stderr["gamma"] > dyn.extra["stderr_given_static"]["gamma"]
    assert not any("disagree" in n or "correlated" in n for n in dyn.notes)  # prior and dynamics agree
    assert params.mpa.gamma == pytest.approx(dyn.values["gamma"]) and params.mpa.tension_model == model
    if OFFSET[model]:
        assert len(offsets) >= 2 and offsets[-1] == pytest.approx(OFFSET[model], abs=3e-4)


def test_cli_dynamic_report_split(logs, tmp_path, capsys):
    """--dynamic --report --split 0.5: the report holds the dynamic set, and both fits stay inside the first
    half (NaN in every held-out sample leaves the dynamic fit bit-identical)."""
    path = logs["path"]
    rep, pj = tmp_path / "rep", tmp_path / "p.json"
    assert main(["identify", str(path), "--dynamic", "--report", str(rep), "--split", "0.5", "--out", str(pj)]) == 0
    printed = capsys.readouterr().out
    assert "dynamic fit of the first 350 samples (3 segments of 1 s" in printed
    assert "open-loop 1 s predictions from the measured state over the held-out part (351 samples)" in printed
    assert "with the built-in defaults" in printed
    assert "with the dynamic fit's parameters" in printed
    res = json.loads((rep / "sim2real.json").read_text())
    assert res["n_id"] == 350 and set(res["summary"]) == {"before", "after", "after_dynamic"}
    assert (rep / "sim2real.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    md = (rep / "sim2real.md").read_text()
    assert "| before | after | after_dynamic |" in md and "after_dynamic: the dynamic fit's gamma and tension" in md
    out = json.loads(pj.read_text())
    d = out["dynamic"]
    assert (d["fit_samples"], d["heldout_start"], d["heldout_is_split"]) == (350, 350, True)
    for k, v in (TRUTH | {"theta_offset": 0.0}).items():
        assert abs(d["values"][k] - v) < 3 * d["stderr"][k], (k, d["values"][k], v)
    # the static fit is the same with or without --dynamic; the dynamic set is reported beside it
    assert d["params"]["gamma"] == pytest.approx(d["values"]["gamma"])
    assert out["params"]["gamma"] == pytest.approx(out["fit"]["values"]["gamma"])
    assert all(d[k] > 0 for k in ("heldout_rms_base", "heldout_rms_before", "heldout_rms_after"))
    assert d["heldout_rms_after"] < 0.5 * d["heldout_rms_base"]  # the defaults' S1..S4, gamma are far off

    bad, pj2 = tmp_path / "bad.csv", tmp_path / "p2.json"
    write_with_nan_rows(path, bad, 350)
    assert main(["identify", str(bad), "--dynamic", "--split", "0.5", "--out", str(pj2)]) == 0
    assert "the held-out part holds NaN: the open-loop prediction error is not scored" in capsys.readouterr().out
    d2 = json.loads(pj2.read_text())["dynamic"]
    assert d2["values"] == d["values"] and d2["stderr"] == d["stderr"] and d2["heldout_rms_after"] is None


def test_dynamic_fit_outcomes_by_name(logs):
    """A dynamic fit stopped by a tiny max_nfev reports max_evaluations (in its JSON, with a note, no further
    offset round), and a non-finite start raises with the outcome failed. The shapes are those of the fits
    above: no new compile."""
    from mpajax.identify import FitOutcome, IdentificationError, fit_outcome_name

    log = logs["linear", 1]
    base = with_log_controller(mp.Params().replace(tension_model="linear"), log)
    _, static, dyn, offsets = fit_static_dynamic(log, base, model="linear", stop=N_FIT, max_nfev=3)
    assert static.converged and not dyn.converged and bool(dyn.outcome == FitOutcome.max_evaluations)
    assert json.loads(json.dumps(dyn.to_dict(), default=float))["outcome"] == "max_evaluations"
    assert any("stopped at its limit of evaluations" in n for n in dyn.notes) and len(offsets) == 1
    with pytest.raises(IdentificationError, match="non-finite residual") as e:
        fit_static_dynamic(log, base, model="linear", stop=N_FIT, gamma0=math.nan)
    assert fit_outcome_name(e.value.outcome) == "failed"


def test_delay_tangent_matches_finite_differences():
    """The replay's forward-mode derivative with respect to the delay equals central differences of the
    replay (step grid rebuilt for each delay, as the fit does) on a drive with a set-point step in every
    interval. The pressures have a kink at each switch; a solver stage evaluated on it took the tangent
    of one side or the other by the last bit of t - t_k, and this tangent was 25 % off (linear seed 1 fit),
    which moved the dynamic fit's standard errors by 3-7 % between two solutions 1e-8 apart."""
    import jax
    import jax.numpy as jnp

    from mpajax.identify.replay import _explicit_S, _jump_times, _replay_exact

    params = _explicit_S(mp.Params().replace(tension_model="linear", gamma=-80.0))
    n = 12
    ts = jnp.asarray(0.01 * np.arange(n + 1))
    rng = np.random.default_rng(0)
    w1, w2 = (jnp.asarray(rng.uniform(2e4, 1.2e5, n + 4)) for _ in range(2))
    y0 = jnp.asarray([0.2, -0.5, 6e4, 7e4])
    kk = jnp.arange(2, n + 2)

    def out(d, jumps):
        ys, P = _replay_exact(params, 0.05, d, y0, ts, kk, w1, w2, jumps)
        return jnp.concatenate([ys[:, 0], ys[:, 1]])

    for d0 in (-0.8, -0.137, 0.31):
        tangent = jax.jacfwd(out)(jnp.asarray(d0), jnp.asarray(_jump_times(np.asarray(ts), d0)))
        h = 1e-6
        fd = (out(jnp.asarray(d0 + h), jnp.asarray(_jump_times(np.asarray(ts), d0 + h)))
              - out(jnp.asarray(d0 - h), jnp.asarray(_jump_times(np.asarray(ts), d0 - h)))) / (2 * h)
        assert float(jnp.linalg.norm(tangent - fd) / jnp.linalg.norm(fd)) < 1e-5, d0
