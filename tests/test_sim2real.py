"""Sim-to-real report (issue 7, item 4): identification on the first half of a rig log lowers the simulator's
error on the held-out second half, the fit never sees that half, and `mpajax identify --report`.

The "real rig" is the virtual rig (its plant, firmware, sensor noise and quantisation, the bridge's loop)
with actuators that differ from the simulator's defaults (experiments/sim2real.py's REAL), stepped in-process
(`virtual_log`), so the logs do not depend on the machine's load.
"""

import json
import math

import numpy as np
import pytest
from _logedit import write_with_nan_rows

import mpajax as mp
from mpajax.cli import main
from mpajax.identify import (
    Sim2RealError,
    delayed,
    estimate_lag,
    identify_split,
    replay_error,
    report_markdown,
    sim_to_real,
    virtual_log,
    with_log_controller,
)
from mpajax.rig.protocol import FLAG_VENTED

REAL = mp.Params().replace(tension_model="conservation", braid_angle=math.radians(31.5), C1=0.39e6, gamma=-80.0)
SEEDS = (1, 2, 3)
DURATION = 20.0  # s of rig time: 10 s to fit, 10 s held out (6 restarts of 1.5 s)


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("s2r")
    rig, _ = mp.preset("fig5", REAL)
    out = {s: virtual_log(rig, DURATION, seed=s, path=tmp / f"rig{s}.csv" if s == 1 else None) for s in SEEDS}
    out["path"] = tmp / "rig1.csv"
    return out


def before_of(log):
    return with_log_controller(mp.Params(), log)


@pytest.mark.parametrize("seed", SEEDS)
def test_identification_reduces_heldout_error(logs, seed):
    """Static linear fit on the first half; every held-out error at least a clear margin lower.

    Measured (seeds 1-3): after / before = 0.24-0.28 for the open-loop 1.5 s predictions, 0.26-0.31 for the
    open-loop replay of the whole held-out half, 0.43-0.44 (closed loop, theta), 0.56-0.58 (closed loop,
    phi). The thresholds leave more than 0.15 of headroom over these, yet demand at least halving the
    open-loop errors (the measure that isolates the plant parameters: the replay is driven by the logged
    set-points through the same lag for both sets); seed-to-seed, the before errors vary by at most 5 %.
    """
    log = logs[seed]
    before = before_of(log)
    after, fit, n_id = identify_split(log, before, model="linear", split=0.5)
    assert n_id == 1000 and fit.n == 2 * n_id  # both MPAs of every sample before the split, nothing after
    res = sim_to_real(log, before, after, split=0.5, horizon=1.5)
    b, a = res["summary"]["before"], res["summary"]["after"]
    assert res["restarts"] == 6 and res["restarts_vented"] == 0
    assert a["pred_open_loop_theta_rms"] < 0.5 * b["pred_open_loop_theta_rms"]
    assert a["replay_theta_rms"] < 0.5 * b["replay_theta_rms"]
    assert a["pred_theta_rms"] < 0.6 * b["pred_theta_rms"]
    assert a["pred_phi_rms"] < 0.75 * b["pred_phi_rms"]
    assert a["free_swing_err"] < b["free_swing_err"]
    # every restart, not just the total
    assert np.all(res["series"]["after"]["err_open_loop"] < res["series"]["before"]["err_open_loop"])
    if seed == 1:  # one replay model: the report's whole-half replay is the dynamic fit's replay_error
        assert a["replay_theta_rms"] == pytest.approx(
            replay_error(log, after, res["tau"], start=n_id, delay=res["delay"]), rel=1e-9)


def test_fit_never_sees_the_heldout_part(logs):
    """NaN in every held-out sample leaves the fit bit-identical; a NaN just before the split does not."""
    log = logs[1]
    before = before_of(log)
    _, fit, n_id = identify_split(log, before, split=0.5)
    bad = {k: np.asarray(v, float).copy() for k, v in log.data.items()}
    for k in bad:
        if k != "t":
            bad[k][n_id:] = np.nan
    _, fit2, n2 = identify_split(bad, before, split=0.5)
    assert n2 == n_id and fit2.n == fit.n and fit2.values == fit.values and fit2.stderr == fit.stderr
    bad["f1"][n_id - 1] = np.nan
    with pytest.warns(UserWarning, match="dropped 1 of"):
        _, fit3, _ = identify_split(bad, before, split=0.5)
    assert fit3.n == fit.n - 1
    # and the held-out part must be clean to be scored
    with pytest.raises(Sim2RealError, match="held-out part holds NaN"):
        sim_to_real(bad, before, before)


def test_vented_spans_are_left_out_and_lag_is_estimated(logs):
    log = logs[2]
    tau, d = estimate_lag(log, 1000)
    assert tau == pytest.approx(0.05, rel=0.05)  # virtual.regulator_tau
    assert d == pytest.approx(-0.8, abs=0.15)  # the firmware's code changes 2 ms into each 10 ms interval
    assert np.allclose(delayed([0, 1, 2, 3], 1.5), [0, 0, 0.5, 1.5]) and np.allclose(delayed([0, 1, 2], -1), [1, 2, 2])
    data = {k: np.array(v) for k, v in log.data.items()}
    data["fw_flags"][1300] |= FLAG_VENTED  # inside the third restart's span
    vlog = type(log)(log.meta, data, log.events, log.end)
    res = sim_to_real(vlog, before_of(log), before_of(log))
    assert (res["restarts"], res["restarts_vented"], res["vented_heldout"]) == (5, 1, 1)
    assert (res["vents"]["vented"], res["vents"]["degraded"]) == (1, False)  # the run's own vent count (issue 13)
    assert "Watchdog vents: 1 of " in report_markdown(res)


def test_bad_split_and_short_heldout_are_refused(logs):
    log = logs[1]
    p = before_of(log)
    for split in (0.0, 1.0, 1.5, -0.2, float("nan")):
        with pytest.raises(Sim2RealError, match=r"must be a fraction of the log's duration in \(0, 1\)"):
            sim_to_real(log, p, p, split=split)
        with pytest.raises(Sim2RealError, match=r"in \(0, 1\)"):
            identify_split(log, p, split=split)
    with pytest.raises(Sim2RealError, match=r"held-out part is too short: 1\.4 s .* need at least 3\.03 s"):
        sim_to_real(log, p, p, split=0.93)
    with pytest.raises(Sim2RealError, match="horizon"):
        sim_to_real(log, p, p, horizon=0.0)


def test_cli_report(logs, tmp_path, capsys):
    path = logs["path"]
    rep, pj = tmp_path / "rep", tmp_path / "p.json"
    assert main(["identify", str(path), "--report", str(rep), "--out", str(pj)]) == 0
    printed = capsys.readouterr().out
    assert "first 0.5 of the log" in printed and "sim-to-real on the held-out part (6 restarts" in printed
    res = json.loads((rep / "sim2real.json").read_text())
    assert res["n_id"] == 1000 and res["split"] == 0.5
    b, a = res["summary"]["before"], res["summary"]["after"]
    assert a["pred_open_loop_theta_rms"] < 0.5 * b["pred_open_loop_theta_rms"]
    # before: the built-in defaults with the log's controller; after: the written parameter file
    assert res["params"]["before"]["C1"] == mp.Params().mpa.C1 and res["params"]["before"]["sigma"] == -0.075
    out = json.loads(pj.read_text())
    assert res["params"]["after"]["S_fit"] == pytest.approx(out["params"]["S_fit"])
    assert out["split"] == {"fraction": 0.5, "fit_samples": 1000, "heldout_samples": 1001}
    png = (rep / "sim2real.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 50_000
    md = (rep / "sim2real.md").read_text()
    assert "| closed-loop 1.5 s prediction, theta RMS [rad] |" in md and "| before | after |" in md

    # the held-out rows of the file corrupted: --split fits exactly the same; --report refuses to score them
    bad = tmp_path / "bad.csv"
    write_with_nan_rows(path, bad, 1000)
    pj2 = tmp_path / "p2.json"
    assert main(["identify", str(bad), "--split", "0.5", "--out", str(pj2)]) == 0
    assert json.loads(pj2.read_text())["fit"]["values"] == out["fit"]["values"]
    capsys.readouterr()
    assert main(["identify", str(bad), "--report", str(tmp_path / "rep2")]) == 2
    assert "held-out part holds NaN/inf in theta" in capsys.readouterr().err


def test_cli_report_bad_input(logs, tmp_path, capsys):
    path = str(logs["path"])
    afile = tmp_path / "f.txt"
    afile.write_text("x")
    for argv, needle in [([path, "--split", "1.2"], "--split 1.2: must be a fraction"),
                         ([path, "--report", str(tmp_path / "r"), "--split", "0"], "--split 0: must be a fraction"),
                         ([path, "--report", str(tmp_path / "r"), "--split", "0.95"], "held-out part is too short"),
                         ([path, "--report", str(afile)], "exists and is not a folder"),
                         ([path, "--report", str(tmp_path / "r"), "--horizon", "-1"], "--horizon -1: must be")]:
        assert main(["identify", *argv]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and needle in err, err
    assert not (tmp_path / "r").exists()
