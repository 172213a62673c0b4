"""A generated battery of bad input across every subcommand: each case exits 2 with at most two lines on stderr
(the error, and a warning where the input also earned one), no traceback, and nothing left behind, neither in
the folder it runs in nor beside its inputs.

The cases are made by crossing each subcommand's file, number, choice and flag arguments with the ways such an
argument goes wrong (a missing file, a folder, a device, a pipe, a name too long, a trailing slash, JSON nested
too deeply, a 5000-digit number, a corrupted archive, NaN, a typo, an abbreviation, ...), starting from an
argument list that is valid: ``test_each_base_reaches_its_work`` checks that each base gets as far as the real
work, so each case is refused for what its mutation broke. Everything runs in this process through
``mpajax.cli.main`` with the work replaced by tripwires (no JAX computation); a few run as real processes in
tests/test_cli_files.py.
"""

import json
import math
import os
import signal

import numpy as np
import pytest

from mpajax.cli import main

LONG = "x" * 300  # over every common file system's 255-byte name limit



@pytest.fixture
def tripwires(tripwires, monkeypatch):
    """The shared tripwires (tests/conftest.py), and the replay of a log too: every log this battery gives
    `replay` is refused before it."""
    import mpajax.rig.replay as replay

    monkeypatch.setattr(replay, "simulate_log", tripwires("mpajax.rig.replay.simulate_log"))
    return tripwires


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """One folder of inputs, good and bad, shared by every case (never written by one)."""
    from mpajax import Params
    from mpajax.rig.runlog import COLUMNS, MAGIC

    d = tmp_path_factory.mktemp("inputs")
    good = Params().to_dict()
    (d / "good.json").write_text(json.dumps(good))
    (d / "typo.json").write_text(json.dumps({"omgea": 1.0}))
    (d / "nested.json").write_text("[" * 100_000 + "]" * 100_000)
    (d / "digits.json").write_text('{"m": ' + "1" * 5000 + "}")
    (d / "overflow.json").write_text('{"m": ' + "9" * 400 + "}")
    (d / "big.json").write_text('{"m": 1' + " " * (5 << 20) + "}")
    (d / "nan.json").write_text('{"m": NaN}')
    (d / "binary.bin").write_bytes(bytes(range(256)) * 8)
    (d / "empty.json").write_text("")
    (d / "existing").write_text("a file")
    (d / "adir").mkdir()
    os.mkfifo(d / "fifo")
    lines = [MAGIC + json.dumps({"params": good}), ",".join(COLUMNS)]
    for i in range(30):
        vals = {c: 0.0 for c in COLUMNS} | {"seq": float(i), "t": 0.01 * i, "theta": 0.1 * math.sin(i / 5)}
        lines.append(",".join(repr(vals[c]) for c in COLUMNS))
    (d / "run.csv").write_text("\n".join(lines) + "\n")
    t = np.linspace(0.0, 1.0, 11)
    np.savez(d / "sim.npz", **{k: t for k in ("t", "theta", "theta_dot", "phi1", "phi2", "p1", "p2")},
             params_json=json.dumps(good))
    raw = (d / "sim.npz").read_bytes()
    (d / "cut.npz").write_bytes(raw[: len(raw) // 2])
    flipped = bytearray(raw)
    flipped[raw.index(b"\x93NUMPY", 100) + 140] ^= 0xFF  # inside the second array's values
    (d / "flip.npz").write_bytes(bytes(flipped))
    (d / "bare.npz").write_bytes(_npz(x=t))
    return d


def _npz(**arrays) -> bytes:
    import io

    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def listing(root):
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


# -- the bases: valid argument lists, one per subcommand; "@" is the inputs folder ----------------------------
BASES = {
    "simulate": ["simulate", "--preset", "fig5", "--t-final", "0.3"],
    "sweep": ["sweep", "--omega", "0:1:2", "--sigma", "0:0.1:2", "--phi0", "0", "--t-final", "1"],
    "stability": ["stability", "--omega", "1", "--sigma", "-0.1"],
    "identify": ["identify", "@/run.csv"],
    "replay": ["replay", "@/run.csv", "--plot", "r.png"],
    "rig": ["rig", "--port", "/dev/nonexistent-port", "--log", "l.csv"],
    "virtual-rig": ["virtual-rig"],
    "plot": ["plot", "@/sim.npz", "--plot", "o.png"],
    "reproduce": ["reproduce", "--quick", "--out-dir", "rep"],
}

# Input files: (subcommand, flag or None for the positional it replaces)
INPUTS = [("simulate", "--params"), ("sweep", "--params"), ("stability", "--params"), ("rig", "--params"),
          ("virtual-rig", "--params"), ("rig", "--config"), ("virtual-rig", "--config"), ("identify", "@/run.csv"),
          ("identify", "--params"), ("replay", "@/run.csv"), ("plot", "@/sim.npz")]
BAD_INPUTS = {"missing": "@/nope.json", "folder": "@/adir", "device": "/dev/zero", "null": "/dev/null",
              "fifo": "@/fifo", "slash": "@/good.json/", "empty-name": "", "long-name": f"@/{LONG}.json",
              "binary": "@/binary.bin", "nested": "@/nested.json", "digits": "@/digits.json",
              "oversized": "@/big.json", "empty": "@/empty.json", "under-file": "@/existing/x.json",
              "cut-npz": "@/cut.npz", "flipped-npz": "@/flip.npz"}
# these are good files for one flag and bad for another: refused where they are bad
BAD_FOR = {"--params": {"overflow": "@/overflow.json", "typo": "@/typo.json", "nan": "@/nan.json",
                        "bare-npz": "@/bare.npz"},
           "@/sim.npz": {"bare-npz": "@/bare.npz", "json": "@/good.json", "log": "@/run.csv"},
           "@/run.csv": {"json": "@/good.json", "npz": "@/sim.npz"}}
NOT_BAD_FOR = {"--config": {"empty"},  # an empty TOML is the built-in config
               "--params": {"flipped-npz"}}  # the flip is in an array, not in the params_json read from it

# Output files: (subcommand, flag, suffix)
OUTPUTS = [("simulate", "--out", ".npz"), ("simulate", "--plot", ".png"), ("sweep", "--out", ".npz"),
           ("identify", "--out", ".json"), ("identify", "--plot", ".png"), ("replay", "--plot", ".png"),
           ("rig", "--log", ".csv"), ("virtual-rig", "--record", ".csv"), ("plot", "--plot", ".png")]
BAD_OUTPUTS = {"slash": "o{s}/", "slash-dot": "o{s}/.", "folder": "@/adir", "long-name": LONG + "{s}",
               "under-file": "@/existing/o{s}", "no-place": "/proc/self/o{s}", "empty-name": "",
               "missing-parent-file": "@/existing/sub/o{s}"}
SUFFIXED = {("simulate", "--out"): "o.txt", ("sweep", "--out"): "o.csv", ("identify", "--out"): "o.npz",
            ("simulate", "--plot"): "o.xyz", ("identify", "--plot"): "o.npz", ("replay", "--plot"): "o.csv",
            ("plot", "--plot"): "o.npz"}
FOLDERS = [("identify", "--report"), ("reproduce", "--out-dir"), ("reproduce", "--gallery")]
BAD_FOLDERS = {"file": "@/existing", "under-file": "@/existing/d", "no-place": "/proc/self/d", "long-name": LONG}

# Numbers: (subcommand, flag)
NUMBERS = [("simulate", "--omega"), ("simulate", "--sigma"), ("simulate", "--phi0"), ("simulate", "--A"),
           ("simulate", "--gamma"), ("simulate", "--t-final"), ("simulate", "--dt"), ("simulate", "--rtol"),
           ("simulate", "--atol"), ("simulate", "--max-memory"), ("sweep", "--t-final"), ("sweep", "--step"),
           ("sweep", "--rtol"), ("sweep", "--mem-budget"), ("sweep", "--max-hours"), ("sweep", "--chunk"),
           ("sweep", "--jobs"), ("stability", "--omega"), ("stability", "--sigma"), ("stability", "--A"),
           ("identify", "--split"), ("identify", "--horizon"), ("identify", "--fit-seconds"),
           ("identify", "--gamma"), ("virtual-rig", "--speed"), ("virtual-rig", "--seed"),
           ("virtual-rig", "--garbage"), ("virtual-rig", "--stall-after"), ("virtual-rig", "--micros-start"),
           ("rig", "--duration"), ("rig", "--omega"), ("rig", "--A"), ("plot", "--phi0")]
BAD_NUMBERS = {"nan": "nan", "inf": "-inf", "junk": "1e2x", "empty": "", "huge": "1e999"}

CHOICES = [("simulate", "--preset", "fig99"), ("simulate", "--tension-model", "quadratic"),
           ("sweep", "--method", "euler"), ("identify", "--model", "cubic"), ("identify", "--pressure", "set"),
           ("rig", "--preset", "exp99"), ("virtual-rig", "--preset", "fig"), ("reproduce", "--method", "euler")]

# A mistyped and an abbreviated flag of each subcommand
TYPOS = {"simulate": ("--omgea", "--t-fin"), "sweep": ("--sigam", "--mem"), "stability": ("--sigmaa", "--om"),
         "identify": ("--modle", "--spl"), "replay": ("--plto", "--pl"), "rig": ("--duratoin", "--dur"),
         "virtual-rig": ("--sede", "--spe"), "plot": ("--vra", "--ph"), "reproduce": ("--qiuck", "--forc")}

# Input a command cannot honour (each valid on its own)
SEMANTIC = {
    "sweep-set-omega": ["sweep", "--omega", "0:1:2", "--sigma", "0:0.1:2", "--phi0", "0", "--set", "omega=1"],
    "sweep-set-sigma": ["sweep", "--omega", "0:1:2", "--sigma", "0:0.1:2", "--phi0", "0", "--set", "sigma=0"],
    "sweep-set-phi0": ["sweep", "--omega", "0:1:2", "--sigma", "0:0.1:2", "--phi0", "0", "--set", "phi0=1"],
    "sim-set-and-flag": ["simulate", "--preset", "fig5", "--A", "60kPa", "--set", "A=70kPa"],
    "sim-set-twice": ["simulate", "--preset", "fig5", "--set", "m=0.5", "--set", "m=0.6"],
    "stab-set-and-flag": ["stability", "--omega", "1", "--sigma", "0", "--set", "omega=2"],
    "rig-set-and-flag": ["rig", "--port", "/dev/x", "--gamma", "-100", "--set", "gamma=-90"],
    "plot-var-empty": ["plot", "@/sim.npz", "--var", "", "--plot", "o.png"],
    "plot-var-blank": ["plot", "@/sim.npz", "--var", "  ", "--plot", "o.png"],
    "plot-both-spellings": ["plot", "@/sim.npz", "--plot", "o.png", "--out", "p.png"],
    "plot-no-figure": ["plot", "@/sim.npz"],
    "repro-both-spellings": ["reproduce", "--out-dir", "a", "--out", "b"],
    "sweep-keep-and-clean": ["sweep", "--omega", "0:1:2", "--sigma", "0:0.1:2", "--phi0", "0", "--keep-chunks",
                             "--clean"],
    "sweep-nc-suffix": ["sweep", "--omega", "0:1:2", "--sigma", "0:0.1:2", "--phi0", "0", "--out", "o.netcdf"],
    "sweep-mem-unit": ["sweep", "--omega", "0:1:2", "--sigma", "0:0.1:2", "--phi0", "0", "--mem-budget", "5parsecs"],
    "sim-mem-negative": ["simulate", "--preset", "fig5", "--max-memory=-1GiB"],
    "no-command": [],
    "bad-command": ["simulat"],
    "id-set-controller": ["identify", "@/run.csv", "--set", "omega=1"],
}


def _replace_input(base, flag, value):
    if flag.startswith("@"):
        return [value if a == flag else a for a in base]
    return [*base, flag, value]


def _set_flag(base, flag, value):
    """``base`` with ``flag value`` (replacing the flag where the base already gives it)."""
    if flag in base:
        i = base.index(flag)
        return [*base[:i], flag, value, *base[i + 2:]]
    return [*base, flag, value]


def _cases():
    cases = {}
    for cmd, flag in INPUTS:
        bad = dict(BAD_INPUTS) | BAD_FOR.get(flag, {})
        for name, value in bad.items():
            if name in NOT_BAD_FOR.get(flag, ()):
                continue
            cases[f"{cmd}-{flag.strip('@/-')}-{name}"] = _replace_input(BASES[cmd], flag, value)
    for cmd, flag, suffix in OUTPUTS:
        for name, value in BAD_OUTPUTS.items():
            cases[f"{cmd}-{flag.strip('-')}-{name}"] = _set_flag(BASES[cmd], flag, value.format(s=suffix))
        if (cmd, flag) in SUFFIXED:
            cases[f"{cmd}-{flag.strip('-')}-suffix"] = _set_flag(BASES[cmd], flag, SUFFIXED[cmd, flag])
    for cmd, flag in FOLDERS:
        for name, value in BAD_FOLDERS.items():
            cases[f"{cmd}-{flag.strip('-')}-{name}"] = _set_flag(BASES[cmd], flag, value)
    for cmd, flag in NUMBERS:
        for name, value in BAD_NUMBERS.items():
            cases[f"{cmd}-{flag.strip('-')}-{name}"] = _set_flag(BASES[cmd], flag, value)
    for cmd, flag, value in CHOICES:
        cases[f"{cmd}-{flag.strip('-')}-choice"] = _set_flag(BASES[cmd], flag, value)
    for cmd, (typo, abbrev) in TYPOS.items():
        cases[f"{cmd}-typo"] = [*BASES[cmd], typo, "1"]
        cases[f"{cmd}-abbrev"] = [*BASES[cmd], abbrev, "1"]
        cases[f"{cmd}-stray"] = [*BASES[cmd], "stray-positional"]
    cases.update(SEMANTIC)
    return cases


CASES = _cases()


def _argv(case, root):
    return [a.replace("@", str(root)) if a.startswith("@") else a for a in case]


@pytest.fixture
def guard():
    """A case that waits (a pipe opened for reading) fails after 20 s instead of hanging the suite."""
    def expire(signum, frame):
        raise TimeoutError("the case waited for 20 s: an input was opened that should have been refused")

    old = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, 20)
    yield
    signal.setitimer(signal.ITIMER_REAL, 0)
    signal.signal(signal.SIGALRM, old)


def test_the_battery_is_large_and_covers_every_subcommand():
    from mpajax.cli.main import build_parser

    sub = next(a for a in build_parser()._actions if a.__class__.__name__ == "_SubParsersAction")
    assert len(CASES) >= 300, len(CASES)
    covered = {argv[0] for argv in CASES.values() if argv} & set(sub.choices)
    assert covered == set(sub.choices) == set(BASES), set(sub.choices) ^ covered


@pytest.mark.parametrize("name", sorted(BASES))
def test_each_base_reaches_its_work(name, inputs, tripwires, tmp_path, monkeypatch, capsys, guard):
    """The unmutated argument lists are good: each gets as far as its real work (a tripwire here)."""
    monkeypatch.chdir(tmp_path)
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # the crash report the tripwire causes
    assert main(_argv(BASES[name], inputs)) == 1
    assert "HeavyWorkReached" in capsys.readouterr().err


@pytest.mark.parametrize("name", sorted(CASES))
def test_bad_input(name, inputs, tripwires, tmp_path, monkeypatch, capsys, guard):
    monkeypatch.chdir(tmp_path)
    before = listing(inputs)
    rc = main(_argv(CASES[name], inputs))
    out, err = capsys.readouterr()
    lines = [line for line in err.splitlines() if line.strip()]
    assert rc == 2, (rc, err)
    assert "Traceback" not in err + out
    assert 1 <= len(lines) <= 2 and lines[-1].startswith("mpajax: error: "), err
    assert all(line.startswith("mpajax: warning: ") for line in lines[:-1]), err
    assert list(tmp_path.iterdir()) == [], "left behind in the working folder"
    assert listing(inputs) == before, "left behind beside the inputs"
