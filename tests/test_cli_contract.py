"""One contract at every edge of the command line: bad input anywhere gets exit code 2, one line
``mpajax: error: ...`` on stderr naming the problem, no traceback and no output file left behind.

Every case runs in-process through ``mpajax.cli.main`` with the heavy entry points (the solver, the sweep,
the stability and identification fits, the report, the serial port) replaced by tripwires: a bad input
must be refused before any of them starts. A few cases run the real console script as a subprocess.
"""

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from mpajax.cli import main


@pytest.fixture
def files(tmp_path, monkeypatch):
    """A folder of inputs (good and bad parameter files, rig logs); the cwd of every case."""
    from mpajax import Params
    from mpajax.rig.runlog import COLUMNS, MAGIC

    monkeypatch.chdir(tmp_path)
    good = Params().to_dict()
    put = {
        "typo.json": {"mass": 2, "omgea": 3},
        "paramslist.json": {"params": [1]},
        "bool.json": {"m": True},
        "str.json": {"m": "heavy"},
        "list.json": {"m": [1, 2]},
        "range.json": {"A": 1e6},
        "array.json": [1, 2],
        "good.json": good,
        "plant.json": {"gamma": -100.0},
    }
    for name, obj in put.items():
        (tmp_path / name).write_text(json.dumps(obj))
    (tmp_path / "nan.json").write_text('{"m": NaN}')
    (tmp_path / "adir").mkdir()
    (tmp_path / "existing").write_text("a file")

    def log(name, meta, first=None, rows=30):
        lines = [MAGIC + json.dumps(meta), ",".join(COLUMNS)]
        for i in range(rows):
            vals = {c: 0 for c in COLUMNS} | {"seq": i, "t": 0.01 * i, "theta": 0.1 * math.sin(i / 5)}
            if i == 0 and first:
                vals |= first
            lines.append(",".join(repr(float(vals[c])) for c in COLUMNS))
        (tmp_path / name).write_text("\n".join(lines) + "\n")

    log("run.csv", {"params": good})
    log("noparams.csv", {"config": {}})
    log("badparams.csv", {"params": {"omgea": 1.0}})
    log("nanfirst.csv", {"params": good}, first={"theta": float("nan")})
    (tmp_path / "binary.csv").write_bytes(bytes(range(256)) * 4)
    t = np.linspace(0.0, 1.0, 11)
    np.savez(tmp_path / "sim.npz", **{k: t for k in ("t", "theta", "theta_dot", "phi1", "phi2", "p1", "p2")})
    np.savez(tmp_path / "bare.npz", x=t)
    return tmp_path


def listing(root):
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


P = ["--preset", "fig5"]
ST = ["--omega", "1", "--sigma", "0"]
RIG = ["--port", "/dev/nonexistent-port"]
G = ["--omega", "0:1:3", "--sigma", "0:0.1:3", "--phi0", "0"]
CASES = {
    # simulate: parameter files (issue 15: every one of these ran against the defaults or gave a traceback)
    "sim-typo": (["simulate", *P, "--params", "typo.json"],
                 "unknown parameters 'mass', 'omgea' (did you mean 'omega'?)"),
    "sim-paramslist": (["simulate", *P, "--params", "paramslist.json"], "'params' must be an object"),
    "sim-bool": (["simulate", *P, "--params", "bool.json"], "m must be a number (SI units), got a bool"),
    "sim-str": (["simulate", *P, "--params", "str.json"], "got a string"),
    "sim-list": (["simulate", *P, "--params", "list.json"], "got a list"),
    "sim-range": (["simulate", *P, "--params", "range.json"], "Controller.A = 1e+06 is out of range"),
    "sim-array": (["simulate", *P, "--params", "array.json"], "expected a JSON object"),
    "sim-nan-file": (["simulate", *P, "--params", "nan.json"], "NaN is not a number in strict JSON"),
    "sim-dir": (["simulate", *P, "--params", "adir"], "is a folder"),
    "sim-missing": (["simulate", *P, "--params", "nope.json"], "no such file"),
    "sim-plant-only": (["simulate", "--params", "plant.json"], "missing: omega, sigma, phi0"),
    "sim-set-typo": (["simulate", *P, "--set", "omgea=1"], "did you mean 'omega'"),
    "sim-set-bad": (["simulate", *P, "--set", "C1"], "is not KEY=VALUE"),
    # simulate: outputs, checked before the run
    "sim-plot-place": (["simulate", *P, "--out", "ok.npz", "--plot", "/proc/nope/x.png"], "--plot /proc/nope/x.png"),
    "sim-out-place": (["simulate", *P, "--out", "/proc/nope/x.npz"], "--out /proc/nope/x.npz"),
    "sim-out-dir": (["simulate", *P, "--out", "adir"], "is a folder"),
    "sim-out-suffix": (["simulate", *P, "--out", "x.txt"], "must end in .npz"),
    "sim-plot-format": (["simulate", *P, "--plot", "x.xyz"], "figure format must be one matplotlib writes"),
    "sim-out-under-file": (["simulate", *P, "--out", "existing/x.npz"], "is not a folder"),
    # simulate: pre-flight and meaningless values
    "sim-huge": (["simulate", *P, "--t-final", "1e12"], "--max-memory"),
    "sim-tiny-dt": (["simulate", *P, "--dt", "1e-12"], "--max-memory"),
    "sim-neg-t": (["simulate", *P, "--t-final", "-1"], "--t-final"),
    "sim-nan-t": (["simulate", *P, "--t-final", "nan"], "is not a number"),
    "sim-zero-dt": (["simulate", *P, "--dt", "0"], "--dt"),
    "sim-omega": (["simulate", "--omega", "1e300", "--sigma", "0", "--phi0", "0"], "Controller.omega"),
    "sim-A": (["simulate", *P, "--A", "1e7"], "Controller.A"),
    "sim-gamma": (["simulate", *P, "--gamma", "5"], "MPA.gamma"),
    "sim-rtol": (["simulate", *P, "--rtol", "2"], "--rtol"),
    "sim-no-run": (["simulate", "--omega", "1"], "missing: sigma, phi0"),
    "sim-preset": (["simulate", "--preset", "fig99"], "invalid choice"),
    # sweep
    "sweep-huge": (["sweep", "--omega", "0:1:100000", "--sigma", "0:1:100000", "--phi0", "0"], "--max-memory"),
    "sweep-long": (["sweep", "--omega", "0:1:4000", "--sigma", "0:0.1:4000", "--phi0", "0", "--max-memory", "100",
                    "--method", "adaptive"], "--max-hours"),
    "sweep-long-rk4": (["sweep", "--omega", "0:1:40000", "--sigma", "0:0.1:4000", "--phi0", "0", "--max-memory",
                        "100", "--method", "rk4"], "--max-hours"),
    "sweep-typo": (["sweep", *G, "--params", "typo.json"], "unknown parameter"),
    "sweep-out-place": (["sweep", *G, "--out", "/proc/nope/x.npz"], "--out /proc/nope/x.npz"),
    "sweep-out-dir": (["sweep", *G, "--out", "adir"], "is a folder"),
    "sweep-t-nan": (["sweep", *G, "--t-final", "inf"], "'inf' is not a number"),
    "sweep-axis-range": (["sweep", "--omega", "0:1e300:3", "--sigma", "0:0.1:3", "--phi0", "0"], "Controller.omega"),
    "sweep-sigma-range": (["sweep", "--omega", "0:1:3", "--sigma", "0:1e3:3", "--phi0", "0"], "Controller.sigma"),
    "sweep-window": (["sweep", *G, "--t-final", "20", "--window", "15:30"], "--window"),
    "sweep-range": (["sweep", "--omega", "1:0:3", "--sigma", "0:0.1:3", "--phi0", "0"], "LO must be below HI"),
    "sweep-gamma": (["sweep", *G, "--gamma", "5"], "MPA.gamma"),
    "sweep-set": (["sweep", *G, "--set", "omgea=1"], "did you mean 'omega'"),
    "sweep-chunk": (["sweep", *G, "--chunk", "99999999999"], "--chunk 99999999999: must be an integer >= 1 (at most"),
    "sweep-jobs": (["sweep", *G, "--jobs", "0"], "--jobs 0"),
    "sweep-mem": (["sweep", *G, "--mem-budget", "0"], "--mem-budget"),
    # stability
    "stab-omega": (["stability", "--omega", "1e300", "--sigma", "0"], "Controller.omega"),
    "stab-typo": (["stability", *ST, "--params", "typo.json"], "unknown parameter"),
    "stab-A": (["stability", *ST, "--A", "1e7"], "Controller.A"),
    "stab-gamma": (["stability", *ST, "--gamma", "5"], "MPA.gamma"),
    "stab-set": (["stability", *ST, "--set", "m=-1"], "Pendulum.m"),
    "stab-set-sfit": (["stability", *ST, "--set", "S_fit=1"], "give them in a --params file"),
    "stab-set-model": (["stability", *ST, "--set", "tension_model=1"], "use --tension-model"),
    "stab-missing": (["stability", "--omega", "1"], "--sigma"),
    # identify
    "id-fit-nan": (["identify", "run.csv", "--fit-seconds", "nan"], "is not a number"),
    "id-fit-neg": (["identify", "run.csv", "--fit-seconds", "-1"], "--fit-seconds"),
    "id-plot-bad": (["identify", "run.csv", "--out", "o.json", "--plot", "BAD"], "figure format"),
    "id-out-place": (["identify", "run.csv", "--out", "/proc/nope/o.json"], "--out /proc/nope/o.json"),
    "id-out-suffix": (["identify", "run.csv", "--out", "o.txt"], "must end in .json"),
    "id-report-file": (["identify", "run.csv", "--report", "existing"], "exists and is not a folder"),
    "id-no-log": (["identify", "nope.csv"], "no such log file"),
    "id-not-log": (["identify", "existing"], "not an mpajax rig log"),
    "id-binary": (["identify", "binary.csv"], "binary.csv"),
    "id-noparams": (["identify", "noparams.csv"], "holds no 'params'"),
    "id-badparams": (["identify", "badparams.csv"], "did you mean 'omega'"),
    "id-split": (["identify", "run.csv", "--split", "2"], "--split"),
    "id-horizon": (["identify", "run.csv", "--horizon", "0"], "--horizon"),
    "id-params": (["identify", "run.csv", "--params", "typo.json"], "unknown parameter"),
    # virtual-rig
    "vr-seed": (["virtual-rig", "--seed", "-1"], "--seed"),
    "vr-speed": (["virtual-rig", "--speed", "0"], "--speed"),
    "vr-garbage": (["virtual-rig", "--garbage", "2"], "--garbage"),
    "vr-stall": (["virtual-rig", "--stall-after", "-1"], "--stall-after"),
    "vr-record": (["virtual-rig", "--record", "/proc/nope/r.csv"], "--record"),
    "vr-record-dir": (["virtual-rig", "--record", "adir"], "is a folder"),
    "vr-params": (["virtual-rig", "--params", "bool.json"], "got a bool"),
    "vr-gamma": (["virtual-rig", "--gamma", "5"], "MPA.gamma"),
    "vr-config": (["virtual-rig", "--config", "nope.toml"], "nope.toml"),
    "vr-config-dir": (["virtual-rig", "--config", "adir"], "--config adir: is a folder"),
    "vr-config-binary": (["virtual-rig", "--config", "binary.csv"], "binary.csv"),
    "vr-micros": (["virtual-rig", "--micros-start", "-5"], "--micros-start"),
    # rig
    "rig-log-place": (["rig", *RIG, "--log", "/proc/nope/l.csv"], "--log /proc/nope/l.csv"),
    "rig-log-dir": (["rig", *RIG, "--log", "adir"], "is a folder"),
    "rig-duration": (["rig", *RIG, "--duration", "-1", "--log", "l.csv"], "--duration"),
    "rig-params": (["rig", *RIG, "--params", "typo.json", "--log", "l.csv"], "unknown parameter"),
    "rig-omega": (["rig", *RIG, "--omega", "1e300", "--sigma", "0", "--phi0", "0", "--log", "l.csv"],
                  "Controller.omega"),
    "rig-set": (["rig", *RIG, "--set", "slack=1", "--log", "l.csv"], "use --slack or --no-slack"),
    "rig-no-port": (["rig"], "--port"),
    # replay
    "replay-missing": (["replay", "nope.csv"], "no such log file"),
    "replay-nan": (["replay", "nanfirst.csv"], "first sample has non-finite theta"),
    "replay-noparams": (["replay", "noparams.csv", "--plot", "r.png"], "holds no 'params'"),
    "replay-plot-format": (["replay", "run.csv", "--plot", "r.xyz"], "figure format"),
    "replay-plot-place": (["replay", "run.csv", "--plot", "/proc/nope/r.png"], "--plot /proc/nope/r.png"),
    "replay-binary": (["replay", "binary.csv", "--plot", "r.png"], "binary.csv"),
    # reproduce
    "repro-gallery": (["reproduce", "--quick", "--gallery", "existing"], "--gallery existing: exists and is not a"),
    "repro-out": (["reproduce", "--quick", "--out-dir", "existing"], "--out-dir existing: exists and is not a folder"),
    "repro-out-place": (["reproduce", "--quick", "--out-dir", "/proc/nope/r"], "--out-dir /proc/nope/r"),
    # plot
    "plot-missing": (["plot", "nope.npz", "--plot", "x.png"], "no such file"),
    "plot-not-npz": (["plot", "existing", "--plot", "x.png"], "not a readable .npz"),
    "plot-empty": (["plot", "/dev/null", "--plot", "x.png"], "not a regular file"),
    "plot-dir": (["plot", "adir", "--plot", "x.png"], "adir"),
    "plot-kind": (["plot", "bare.npz", "--plot", "x.png"], "not a sweep or simulate file"),
    "plot-format": (["plot", "sim.npz", "--plot", "x.xyz"], "figure format"),
    "plot-place": (["plot", "sim.npz", "--plot", "/proc/nope/x.png"], "--plot /proc/nope/x.png"),
    "plot-var": (["plot", "sim.npz", "--var", "amplitude", "--plot", "x.png"], "apply to sweep files"),
    "plot-no-out": (["plot", "sim.npz"], "--plot"),
    "plot-dpi-zero": (["plot", "sim.npz", "--dpi", "0", "--plot", "x.png"], "--dpi 0: allowed a number"),
    "plot-dpi-huge": (["plot", "sim.npz", "--dpi", "5000", "--plot", "x.png"], "from 10 to 1200"),
    "plot-dpi-text": (["plot", "sim.npz", "--dpi", "many", "--plot", "x.png"], "--dpi"),
    "plot-title-math": (["plot", "sim.npz", "--title", "$\\foo$", "--plot", "x.png"], "not valid mathtext"),
    # the command itself
    "no-command": ([], "command"),
    "bad-command": (["simulat"], "invalid choice"),
    "bad-flag": (["simulate", *P, "--omgea", "1"], "unrecognized argument: --omgea (did you mean --omega?)"),
}


@pytest.mark.parametrize("argv, needle", list(CASES.values()), ids=list(CASES))
def test_bad_input_one_line_exit_2_no_output(argv, needle, files, tripwires, capsys):
    before = listing(files)
    rc = main(list(argv))
    out, err = capsys.readouterr()
    lines = [line for line in err.splitlines() if line.strip()]
    assert rc == 2, (rc, err)
    assert "Traceback" not in err + out
    assert len(lines) == 1 and lines[0].startswith("mpajax: error: "), err
    assert needle in lines[0], lines[0]
    assert listing(files) == before  # no output file, no chunk folder, no temporary left


def test_every_subcommand_is_covered():
    from mpajax.cli.main import build_parser

    sub = next(a for a in build_parser()._actions if a.__class__.__name__ == "_SubParsersAction")
    prefixes = {"simulate": "sim", "sweep": "sweep", "stability": "stab", "identify": "id", "virtual-rig": "vr",
                "rig": "rig", "replay": "replay", "reproduce": "repro", "plot": "plot"}
    covered = {argv[0] for argv, _ in CASES.values() if argv}
    missing = set(sub.choices) - covered
    assert not missing, f"subcommands without bad-input cases: {missing} (add cases to CASES)"
    assert set(prefixes) <= set(sub.choices)


def test_every_flag_has_help_with_default_or_requirement():
    """Help text on every flag of every subcommand (the issue: --rtol, --atol, --vmap-width had none)."""
    from mpajax.cli.main import build_parser

    sub = next(a for a in build_parser()._actions if a.__class__.__name__ == "_SubParsersAction")
    for name, p in sub.choices.items():
        for a in p._actions:
            if a.help == "==SUPPRESS==" or a.dest == "help":
                continue
            assert a.help, f"{name} {a.option_strings or a.dest}: no help"
            if a.option_strings:
                assert "default" in a.help or "required" in a.help, f"{name} {a.option_strings}: no default in help"


def test_shared_flags_on_every_parameter_subcommand():
    from mpajax.cli.main import build_parser

    sub = next(a for a in build_parser()._actions if a.__class__.__name__ == "_SubParsersAction")
    full = {"--params", "--set", "--A", "--gamma", "--tension-model", "--slack"}
    for name in ("simulate", "sweep", "stability", "rig"):
        flags = {s for a in sub.choices[name]._actions for s in a.option_strings}
        assert full <= flags, f"{name} lacks {full - flags}"
    for name in ("simulate", "stability", "identify", "replay", "sweep"):
        assert "--json" in {s for a in sub.choices[name]._actions for s in a.option_strings}, name
    for name in ("sweep", "rig", "reproduce"):
        assert "--quiet" in {s for a in sub.choices[name]._actions for s in a.option_strings}, name


def test_params_file_alone_is_a_run(files, monkeypatch, capsys):
    """`simulate --params FILE` needs nothing else when the file holds omega, sigma and phi0; the file's
    values reach the run (here: the solver's first argument, which then stops the command)."""
    import tempfile

    import mpajax._simulate as sim

    seen = {}

    def fake(params, t_final=None, *, settings, **kw):
        seen.update(params=params, t_final=settings.t_final)
        raise RuntimeError("stop here")

    monkeypatch.setattr(sim, "simulate", fake)
    monkeypatch.setattr(tempfile, "tempdir", str(files / "adir"))  # the crash report of the stop
    (files / "run.json").write_text(json.dumps({"omega": 1.25, "sigma": 0.02, "phi0": 0.5, "gamma": -90.0}))
    assert main(["simulate", "--params", "run.json", "--t-final", "5"]) == 1 and "stop here" in capsys.readouterr().err
    p = seen["params"]
    assert (float(p.controller.omega), float(p.controller.sigma), float(p.mpa.gamma)) == (1.25, 0.02, -90.0)
    # precedence: defaults < file < preset < flags
    assert main(["simulate", "--params", "run.json", "--preset", "fig7", "--sigma", "-0.1"]) == 1
    p = seen["params"]
    assert float(p.controller.sigma) == -0.1 and float(p.mpa.gamma) == -90.0 and seen["t_final"] == 80.0
    assert math.isclose(float(p.controller.omega), 0.2 * math.pi)


def test_unexpected_error_one_line_and_trace_file(files, monkeypatch, capsys, tmp_path):
    import tempfile

    import mpajax._stability as stab

    def boom(params):
        raise RuntimeError("an internal failure")

    monkeypatch.setattr(stab, "stability_summary", boom)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    assert main(["stability", *ST]) == 1
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1 and "internal error: RuntimeError: an internal failure" in lines[0]
    trace = lines[0].split("full trace in ")[1].split(";")[0]
    assert "Traceback" in open(trace).read()


@pytest.mark.skipif(not hasattr(__import__("signal"), "SIGTERM") or os.name != "posix", reason="POSIX signals")
def test_sigterm_mid_run_is_one_line_and_exit_143(files, monkeypatch, capsys):
    """SIGTERM (a scheduler's time limit) while a command runs stops it as Ctrl-C does, with one line and exit
    code 128 + 15; the handler the process had before is back afterwards."""
    import signal

    import mpajax._stability as stab

    def killed(params):
        os.kill(os.getpid(), signal.SIGTERM)
        raise AssertionError("the signal did not stop the run")

    monkeypatch.setattr(stab, "stability_summary", killed)
    before = signal.getsignal(signal.SIGTERM)
    assert main(["stability", *ST]) == 143
    assert capsys.readouterr().err.splitlines() == ["mpajax: terminated (SIGTERM)"]
    assert signal.getsignal(signal.SIGTERM) is before


@pytest.mark.xdist_group("cli_contract_fig5")  # one worker: the second run reuses the first's compiled solve
def test_failed_plot_leaves_no_trajectory(files, monkeypatch, capsys):
    """An error after the run (the figure) leaves neither file: both appear at the end or not at all."""
    import mpajax._plot as plot

    def broken(*a, **k):
        raise RuntimeError("the figure failed")

    monkeypatch.setattr(plot, "plot_timeseries", broken)
    before = listing(files)
    assert main(["simulate", *P, "--t-final", "0.3", "--out", "ok.npz", "--plot", "ok.pdf"]) == 1
    assert listing(files) == before


@pytest.mark.xdist_group("cli_contract_fig5")
def test_json_is_strict(files, capsys, monkeypatch):
    """simulate --json prints null where a metric is NaN (here: every metric), never a bare NaN token."""
    import mpajax._metrics as metrics

    real = metrics.window_metrics
    monkeypatch.setattr(metrics, "window_metrics", lambda *a, **k: {k: math.nan for k in real(*a, **k)})
    assert main(["simulate", "--omega", "0.2pi", "--sigma", "-0.075", "--phi0", "pi/2", "--t-final", "0.3",
                 "--json"]) == 0
    text = capsys.readouterr().out
    assert "NaN" not in text and "Infinity" not in text
    d = json.loads(text, parse_constant=lambda c: pytest.fail(f"bare {c} in the JSON output"))
    assert d["phi_bar"] is None and d["t_end"] == pytest.approx(0.3)


def _run(*argv, cwd):
    env = dict(os.environ, MPLBACKEND="Agg")
    return subprocess.run([sys.executable, "-m", "mpajax.cli", *argv], capture_output=True, text=True, cwd=cwd,
                          env=env, timeout=300)


@pytest.mark.parametrize("argv, needle", [
    (["simulate", "--params", "typo.json"], "did you mean 'omega'"),
    (["stability", "--omega", "1e300", "--sigma", "0"], "Controller.omega"),
    (["sweep", "--omega", "0:1:100000", "--sigma", "0:1:100000", "--phi0", "0"], "--max-memory"),
])
def test_console_bad_input(files, argv, needle):
    before = listing(files)
    r = _run(*argv, cwd=files)
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert r.returncode == 2 and len(lines) == 1 and needle in lines[0] and "Traceback" not in r.stderr, r.stderr
    assert listing(files) == before


def test_console_version(tmp_path):
    r = _run("--version", cwd=tmp_path)
    assert r.returncode == 0 and r.stdout.startswith("mpajax "), r

