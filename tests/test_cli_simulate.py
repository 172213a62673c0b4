"""`mpajax simulate`: the docs/cli.md contract and its error paths."""

import json
import math

import numpy as np
import pytest

from mpajax.cli import main

ARRAYS = ("t", "theta", "theta_dot", "phi1", "phi2", "p1", "p2", "f1", "f2")
PARAM_KEYS = ("l0 m g l1 l2 l3 lw1 lw2 I L0 D0 b n Vr C1 C2 L_tilde S1 S2 S3 S4 gamma A omega sigma phi0 "
              "tension_model slack").split()


def test_npz_contract_and_plot(tmp_path, capsys):
    out, png = tmp_path / "run.npz", tmp_path / "run.png"
    assert main(["simulate", "--preset", "fig5", "--t-final", "2", "--out", str(out), "--plot", str(png)]) == 0
    z = np.load(out)
    for k in ARRAYS:
        assert z[k].ndim == 1 and z[k].shape == z["t"].shape and z[k].dtype == np.float64
    assert z["t"][-1] == pytest.approx(2.0) and z["t"].size == 201
    params = json.loads(str(z["params_json"]))
    assert set(PARAM_KEYS) <= set(params)
    assert params["omega"] == pytest.approx(0.2 * math.pi) and params["sigma"] == -0.075
    assert params["tension_model"] == "linear" and params["slack"] is False
    assert png.stat().st_size > 10_000
    # pressures in [0, 2A], phi1(0) - phi2(0) = phi0
    assert z["p1"].min() >= 0 and z["p1"].max() <= 2 * params["A"] * (1 + 1e-12)
    assert z["phi1"][0] - z["phi2"][0] == pytest.approx(math.pi / 2)
    assert "simulated 2.00 s" in capsys.readouterr().out


def test_diverging_run_is_reported_with_cause_and_time(tmp_path, capsys):
    """(2 pi, -0.056) at phi0 pi/2 swings over the top after ~4 s: exit 0, the cause and the time it stopped."""
    out = tmp_path / "div.npz"
    assert main(["simulate", "--omega", "2pi", "--sigma", "-0.056", "--phi0", "pi/2", "--t-final", "10",
                 "--out", str(out)]) == 0
    line = capsys.readouterr().out
    assert "diverged (over_the_top)" in line, line
    assert json.loads(str(np.load(out)["summary_json"]))["outcome"] == "diverged"
    t_end = float(line.split("simulated ", 1)[1].split(" s", 1)[0])
    assert 1.0 < t_end < 10.0 and np.load(out)["t"][-1] <= 10.0
    # the 0-10 s window holds the samples before the divergence: its metrics are theirs, not NaN
    z = np.load(out)
    summary = json.loads(str(z["summary_json"]))
    d = z["phi1"] - z["phi2"]
    want = np.mod(np.arctan2(np.sin(d).mean(), np.cos(d).mean()), 2 * np.pi)
    assert summary["phi_bar"] == pytest.approx(want, abs=1e-12)
    w = np.mod(d, 2 * np.pi)  # the paper's plain mean; a sample within 1e-3 rad of 0 (mod 2 pi) reads 0
    assert summary["phi_mean_raw"] == pytest.approx(w.mean(), abs=1e-12)
    assert summary["phi_mean"] == pytest.approx(np.where((w < 1e-3) | (w > 2 * np.pi - 1e-3), 0.0, w).mean(),
                                                abs=1e-12)
    assert summary["amplitude"] == pytest.approx(np.mean(
        [z["theta"][i] for i in range(1, z["t"].size - 1) if z["theta"][i - 1] < z["theta"][i] >= z["theta"][i + 1]]))


def test_flags_override_preset_and_negative_values(tmp_path, capsys):
    for argv in (["--omega", "-0.2pi", "--sigma", "-0.075"], ["--omega=-0.2pi", "--sigma=-0.075"]):
        out = tmp_path / "neg.npz"
        assert main(["simulate", *argv, "--phi0", "pi/2", "--t-final", "1", "--A", "60000",
                     "--tension-model", "conservation", "--slack", "--out", str(out)]) == 0
        p = json.loads(str(np.load(out)["params_json"]))
        assert p["omega"] == pytest.approx(-0.2 * math.pi) and p["sigma"] == -0.075 and p["A"] == 60000
        assert p["tension_model"] == "conservation" and p["slack"] is True
    assert main(["simulate", "--preset", "exp16", "--sigma", "0.01", "--t-final", "0.5", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["t_end"] == pytest.approx(0.5) and summary["diverged"] is False
    assert summary["outcome"] == "completed"
    assert {"phi_mean", "phi_mean_raw", "phi_bar", "phi_R"} <= set(summary)


def test_set_any_field(tmp_path):
    out = tmp_path / "s.npz"
    assert main(["simulate", "--preset", "fig5", "--t-final", "0.2", "--set", "braid_angle=28*pi/180",
                 "--set", "C1=2e5", "--set", "wall=1.5e-3", "--out", str(out)]) == 0
    p = json.loads(str(np.load(out)["params_json"]))
    assert p["braid_angle"] == pytest.approx(28 * math.pi / 180) and p["C1"] == 2e5 and p["wall"] == 1.5e-3


def test_params_file_round_trip(tmp_path):
    a, b = tmp_path / "a.npz", tmp_path / "b.npz"
    assert main(["simulate", "--preset", "fig7", "--gamma", "-250", "--t-final", "0.5", "--out", str(a)]) == 0
    pj = tmp_path / "p.json"
    pj.write_text(str(np.load(a)["params_json"]))
    assert main(["simulate", "--params", str(pj), "--omega", "0.2pi", "--sigma", "-0.17", "--phi0", "pi/2",
                 "--t-final", "0.5", "--out", str(b)]) == 0
    np.testing.assert_array_equal(np.load(a)["theta"], np.load(b)["theta"])


@pytest.mark.parametrize("argv,needle", [
    (["--omega", "abc", "--sigma", "0", "--phi0", "0"], "'abc' is not a number"),
    (["--preset", "nope"], "invalid choice: 'nope'"),
    (["--sigma", "0.1"], "give --preset NAME, a --params file that holds omega, sigma and phi0, or all of"),
    (["--preset", "fig5", "--A", "-5"], "read as -5 Pa, below 1 kPa: give the unit"),
    (["--preset", "fig5", "--A=-5kPa"], "Controller.A = -5000 is out of range"),
    (["--preset", "fig5", "--A", "0.075"], "'0.075' without a unit is read as 0.075 Pa"),
    (["--preset", "fig5", "--gamma", "10"], "gamma <= 0"),
    (["--preset", "fig5", "--t-final", "-1"], "must be a finite number of seconds > 0"),
    (["--preset", "fig5", "--t-final", "0"], "must be a finite number of seconds > 0"),
    (["--preset", "fig5", "--tension-model", "hill"], "invalid choice: 'hill'"),
    (["--preset", "fig5", "--out", "x.txt"], "must end in .npz"),
    (["--preset", "fig5", "--plot", "x.xyz"], "figure format must be one matplotlib writes"),
    (["--preset", "fig5", "--params", "/nonexistent/p.json"], "no such file"),
    (["--preset", "fig5", "--dt", "100"], "dt"),
    (["--preset", "fig5", "--bogus"], "unrecognized argument: --bogus"),
    (["--preset", "fig5", "--set", "omgea=1"], "unknown parameter 'omgea'"),
    (["--preset", "fig5", "--set", "C1"], "is not KEY=VALUE"),
    (["--preset", "fig5", "--set", "braid_angle=60*pi/180"], "MPA.braid_angle"),
])
def test_bad_input_one_line_exit_2_no_file(argv, needle, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "never.npz"
    extra = [] if "--out" in argv else ["--out", str(out)]
    assert main(["simulate", *argv, *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("mpajax: error:") and needle in err
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_bad_params_json(tmp_path, capsys):
    pj = tmp_path / "p.json"
    pj.write_text("{not json")
    assert main(["simulate", "--params", str(pj), "--preset", "fig5"]) == 2
    assert "not valid JSON" in capsys.readouterr().err
    pj.write_text(json.dumps({"C1": -3}))
    assert main(["simulate", "--params", str(pj), "--preset", "fig5"]) == 2
    assert "MPA.C1" in capsys.readouterr().err
