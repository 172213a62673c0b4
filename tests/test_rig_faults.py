"""The rig's safety over a real pseudo-terminal (issue 13): every stop signal vents before exit, a lying sender
(duplicates, stale frames, a frozen clock, a sequence jump, a sensor at its rail) is dropped or trips a fault
that vents, and no command goes above p_max on a sweep of limits. The virtual rig plays the firmware (in a
thread of this process), the bridge is `mpajax rig` or run_bridge, in this process too."""

import errno
import io
import json
import os
import signal
import sys
import threading
import time

import _rig_pty
import numpy as np
import pytest
from _rig_pty import bridge_in_process

import mpajax
from mpajax.cli import main
from mpajax.rig.config import load_config
from mpajax.rig.runlog import load_log

pytestmark = pytest.mark.skipif(not hasattr(os, "openpty") or sys.platform == "win32",
                                reason="needs POSIX pseudo-terminals")

rigs = pytest.fixture(_rig_pty.rigs_fixture, name="rigs")
fast_config = pytest.fixture(_rig_pty.fast_config_fixture, name="fast_config")


class _Streams:
    """stdout and stderr that work until ``gone`` is set, then fail every write with it (a closed pipe, a
    hung-up terminal); ``fileno`` is unsupported, so nothing is redirected in this test process."""

    def __init__(self):
        self.gone = None
        self.text = {"out": [], "err": []}

    def stream(self, which):
        outer = self

        class S(io.TextIOBase):
            def write(self, text):
                if outer.gone is not None:
                    raise outer.gone
                outer.text[which].append(text)
                return len(text)

        return S()


# One signal of each kind: Python's Ctrl-C; a plain terminate; a hang-up that comes with a terminal whose writes
# fail (EIO); a core-dumping one; SIGPIPE, which Python ignores, with both pipes closed (EPIPE); a real-time one.
# test_rig_bridge sends every signal of stop_signals() to a scripted port.
@pytest.mark.parametrize("sig, lost", [("SIGINT", None), ("SIGTERM", None), ("SIGHUP", OSError(errno.EIO, "EIO")),
                                       ("SIGQUIT", None), ("SIGPIPE", BrokenPipeError(errno.EPIPE, "EPIPE")),
                                       ("SIGRTMIN", None)])
def test_each_stop_signal_commands_zero_and_logs_the_stop_before_exit(tmp_path, rigs, fast_config, sig, lost,
                                                                      monkeypatch):
    """What `kill`, `timeout`, a service manager (SIGTERM), a closed terminal (SIGHUP), a closed pipe
    (SIGPIPE), Ctrl-C (SIGINT) and any other signal that would end the process send: the bridge commands
    zero, logs the stop with the signal, and exits 128 + the signal number. Where the signal comes with the
    output gone, the writes that fail after it change neither the exit code nor what the log records, and
    leave no crash file. `mpajax rig` runs in this process (test_rig_e2e sends SIGINT and SIGKILL to it as a
    process); the signal comes from another thread once 100 rows are logged, and goes to the process, as
    `kill` does."""
    import tempfile

    vr = rigs(tmp_path, thread=True)
    path = tmp_path / "log.csv"
    done = threading.Event()
    signum = getattr(signal, sig)
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signum)}
    streams = _Streams()
    monkeypatch.setattr(sys, "stdout", streams.stream("out"))
    monkeypatch.setattr(sys, "stderr", streams.stream("err"))
    (tmp_path / "tmp").mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))  # where a crash file would go

    def kill_when_running():
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and not done.is_set() and (
                not path.exists() or path.read_text().count("\n") < 100):
            time.sleep(0.02)
        if not done.is_set():
            streams.gone = lost
            os.kill(os.getpid(), signum)

    threading.Thread(target=kill_when_running, daemon=True).start()
    try:
        rc = main(["rig", "--port", vr.port, "--duration", "300", "--log", str(path), "--config", str(fast_config),
                   "--json"])
    finally:
        done.set()
        monkeypatch.undo()
    err = "".join(streams.text["err"])
    stats = vr.stop()
    assert rc == 128 + signum, err
    if lost is None:
        assert f"rig: interrupted by {sig};" in err and "samples vented" in err
        assert json.loads("".join(streams.text["out"]))["signal"] == sig
    assert {s: signal.getsignal(s) for s in before} == before  # handlers put back
    assert list((tmp_path / "tmp").iterdir()) == []  # no crash file
    log = load_log(path)
    assert log.complete and log.end["reason"] == "interrupted" and log.end["signal"] == sig
    assert [e["kind"] for e in log.events] == ["stop"]  # no fault: a lost stream is not one
    stop = log.events[0]
    assert stop["signal"] == sig and stop["t"] == pytest.approx(log.data["t"][-1])
    cmds = vr.commands()
    assert np.any(cmds[:-3, 2:4] > 0)  # it was pressurising
    assert np.all(cmds[-3:, 2:4] == 0) and stats["sp_final"] == [0, 0]  # and the last commands were zero
    assert list(cmds[:-3, 4].astype(int)) == list(log.data["seq"][:len(cmds) - 3])  # one per row, then zeros


def test_duplicates_and_stale_frames_are_dropped_and_leave_t_and_missed_alone(tmp_path, rigs, fast_config):
    # Faults start with the first command the rig reads: a rig thread that reads its input late under load
    # (once 2.8 s of rig time, leaving 3 duplicates in a 3 s run) must still leave enough of the run for >= 10.
    vr = rigs(tmp_path, thread=True, seed=3, duplicate=0.1, stale=0.1)
    res = bridge_in_process(vr.port, tmp_path / "log.csv", fast_config, 6.0)
    stats = vr.stop()
    assert res.reason == "completed", res.fault
    log = load_log(tmp_path / "log.csv")
    d = log.data
    first, last = int(d["seq"][0]), int(d["seq"][-1])
    inj = stats["injected"]
    dup = [s for s, k in inj if k == "duplicate" and s <= last]
    stale = [s for s, k in inj if k == "stale" and s <= last]
    assert len(dup) >= 10 and len(stale) >= 10
    # every duplicate before the last row was read (one of the last row's may be left unread at the end)
    assert len(dup) - 1 <= res.counters["duplicates"] <= len(dup) and res.counters["stale"] == len(stale)
    assert log.end["duplicates"] == res.counters["duplicates"] and log.end["stale"] == len(stale)
    assert list(d["seq"]) == list(range(first, last + 1))  # each frame once, in order
    assert np.all(d["missed"] == 0)  # a duplicate leaves missed unchanged; a stale frame too
    np.testing.assert_allclose(np.diff(d["t"]), 0.01, atol=1e-9)
    assert np.all(d["fault"] == 0)


@pytest.mark.parametrize("fault, words", [
    ({"freeze_after": 0.5}, "the sensor clock did not advance"),
    ({"seq_jump_after": 0.5}, "frames missing at once"),
    ({"rail_after": 0.5}, "load cell 1 reads 0 counts, at the rail"),
])
def test_a_lying_sender_trips_a_fault_that_vents(tmp_path, rigs, fast_config, fault, words):
    vr = rigs(tmp_path, thread=True, **fault)
    res = bridge_in_process(vr.port, tmp_path / "log.csv", fast_config, 10.0)
    stats = vr.stop()
    assert res.reason == "fault" and res.exit_code == 1 and words in res.fault, res.fault
    log = load_log(tmp_path / "log.csv")
    d = log.data
    assert any(e["kind"] == "fault" and words in e["message"] for e in log.events)
    assert d["fault"][-1] == 1 and d["fault"][:-1].sum() == 0 and d["code1"][-1] == d["code2"][-1] == 0
    cmds = vr.commands()
    # The lie starts 0.5 s of rig time after the first command reached the rig (t_us is rig time here).
    assert d["t_us"][-1] / 1e6 == pytest.approx(cmds[0, 0] + 0.5, abs=0.025) and d["missed"][-1] == 0
    if "freeze_after" in fault:
        assert d["t_us"][-1] == d["t_us"][-2] and d["t"][-1] == d["t"][-2]  # t did not move with the lie
    if "seq_jump_after" in fault:
        assert (d["seq"][-1] - d["seq"][-2]) % 65536 == 30001 and d["t"][-1] == d["t"][-2]
    if "rail_after" in fault:
        assert d["lc1"][-1] == 0 and np.all(d["lc1"][:-1] > 0)
    assert np.any(cmds[:-4, 2:4] > 0)  # it was pressurising before the lie
    assert np.all(cmds[-4:, 2:4] == 0) and stats["sp_final"] == [0, 0]  # the faulting row's zero, then 3


@pytest.mark.parametrize("p_max", [0.1, 0.0505, 0.1234])
def test_no_command_above_p_max_over_the_wire(tmp_path, rigs, p_max):
    """fig7's A = 80 kPa asks for up to 160 kPa, above each limit: the clamp is hit, and no code the
    virtual firmware received is above the limit."""
    params = mpajax.preset("fig7")[0]
    cfg_path = tmp_path / "rig.toml"
    cfg_path.write_text(f'[serial]\nhello_request_after = 0.05\n[timing]\nsensor_timeout = 1.0\n'
                        f'[safety]\np_max = "{p_max * 1e3:g}kPa"\n')
    cfg = load_config(cfg_path)
    vr = rigs(tmp_path, thread=True, params=params)
    # 3 s: under load the firmware's watchdog may vent for a while, and a vented stretch holds the phases back;
    # 1.5 s once ended with the highest demand at 112 kPa, below the 123.4 kPa limit (no clamp to check)
    res = bridge_in_process(vr.port, tmp_path / "log.csv", cfg_path, 3.0, params=params)
    stats = vr.stop()
    assert res.reason == "completed", res.fault
    cmds = vr.commands()[:, 2:4]
    assert cmds.max() == max(stats["max_sp"]) == cfg.p_max_code  # clamped to the limit's code...
    assert cfg.pressure_for(int(cmds.max())) <= p_max * 1e6  # ...which is at or below it
    d = load_log(tmp_path / "log.csv").data
    assert d["p1_cmd"].max() <= p_max * 1e6 and d["p2_cmd"].max() <= p_max * 1e6


def test_a_rig_thread_starts_without_a_full_collection(tmp_path, rigs, monkeypatch):
    """A virtual rig served from a thread does not run a full garbage collection as it starts (nor while it
    serves): in a process holding millions of objects (a test worker late in a run, measured: 1.5 M objects,
    1.4 s) one holds every other thread as long, and a bridge in that process missed its 3 s hello (twice in
    full runs). It freezes what exists instead (gc.freeze: the loop's collections scan only its own objects)."""
    import gc

    calls = []
    real = gc.collect
    monkeypatch.setattr(gc, "collect", lambda *a: calls.append(threading.current_thread().name) or real(*a))
    vr = rigs(tmp_path, thread=True)
    deadline = time.monotonic() + 30
    while vr.rig.stats.frames_sent < 50 and time.monotonic() < deadline:
        time.sleep(0.01)
    stats = vr.stop()
    assert stats["frames_sent"] >= 50 and calls == []


def test_a_rig_behind_its_schedule_still_takes_every_command(tmp_path, rigs):
    """A virtual rig that cannot keep its pace (here: asked for a million times real time, so every sample is
    always due) must still read what the client sends, as the firmware's receive interrupt does. One that wrote
    frames until it caught up read no command of a 10 s run on a loaded core (no fault started, no watchdog
    fed)."""
    from mpajax.rig.protocol import Command, encode

    vr = rigs(tmp_path, thread=True, speed=1e6)
    try:
        for k in range(5):
            os.write(vr.slave, encode(Command(10 * (k + 1), 0, k), k))
            deadline = time.monotonic() + 5.0
            while vr.rig.stats.commands <= k and time.monotonic() < deadline:
                time.sleep(0.005)
            assert vr.rig.stats.commands == k + 1, f"command {k} not read while serving: {vr.state()}"
    finally:  # stopped before a failure is reported: the rig's busy thread would starve the report for minutes
        stats = vr.stop()
    # (at 1e6x each sample is due 10 ns after the last: the loop is behind from its first frame on)
    assert vr.rig.t_first_cmd is not None and stats["max_sp"] == [50, 0] and stats["frames_sent"] > 0
    assert len(vr.commands()) == 5  # each one recorded as it arrived


def test_a_bridge_whose_output_pipes_close_stops_on_sigpipe_and_exits_141(tmp_path, rigs, fast_config):
    """`mpajax rig ... | head`, or a parent that dies: both of the bridge's pipes close while it runs (as a
    process). Its next status line meets the closed pipe: SIGPIPE (which Python ignores; the bridge does not)
    stops the run, zero is commanded and the stop logged with SIGPIPE; the closing line and the JSON that can
    no longer be shown change nothing: exit 141, no traceback, no crash file."""
    import subprocess

    from _rig_pty import CLI

    vr = rigs(tmp_path, thread=True)
    path = tmp_path / "log.csv"
    (tmp_path / "tmp").mkdir()
    p = subprocess.Popen([*CLI, "rig", "--port", vr.port, "--duration", "300", "--log", str(path), "--config",
                          str(fast_config), "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         env=os.environ | {"TMPDIR": str(tmp_path / "tmp")})
    try:
        deadline = time.monotonic() + 300  # a process start takes > 60 s at a load average of 30
        while time.monotonic() < deadline and (not path.exists() or path.read_text().count("\n") < 100):
            assert p.poll() is None, (p.stderr.read(), vr.state())
            time.sleep(0.05)
        p.stdout.close()
        p.stderr.close()
        p.wait(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
    stats = vr.stop()
    assert p.returncode == 128 + signal.SIGPIPE
    assert list((tmp_path / "tmp").iterdir()) == []  # no crash file
    log = load_log(path)
    assert log.complete and log.end["signal"] == "SIGPIPE" and [e["kind"] for e in log.events] == ["stop"]
    cmds = vr.commands()
    assert np.all(cmds[-3:, 2:4] == 0) and stats["sp_final"] == [0, 0]
    assert list(cmds[:-3, 4].astype(int)) == list(log.data["seq"][:len(cmds) - 3])


def test_a_full_log_file_is_a_log_fault_that_vents(tmp_path, rigs, fast_config):
    """A real "File too large" (EFBIG) under the run log: the CSV may grow to 20 kB (RLIMIT_FSIZE, as `ulimit
    -f` sets it), about 60 rows. The row that does not fit is not logged and its command never sent; zero is;
    the fault and the stop are in the sidecar (which still has room); the closing line is the documented
    `rig: fault: log error: ...`, exit 1. (The kernel also sends SIGXFSZ, which the bridge takes as a stop
    signal; the fault is what ended the run.)"""
    resource = pytest.importorskip("resource")
    import tempfile

    vr = rigs(tmp_path, thread=True)
    path = tmp_path / "log.csv"
    limit = 20_000
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    if hard != resource.RLIM_INFINITY and hard < limit:
        pytest.skip("the file size limit is already below the test's")
    (tmp_path / "tmp").mkdir()
    err = io.StringIO()
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(sys, "stderr", err)
        mp.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, hard))
        try:
            rc = main(["rig", "--port", vr.port, "--duration", "300", "--log", str(path), "--config",
                       str(fast_config), "--quiet"])
        finally:
            resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
    stats = vr.stop()
    lines = err.getvalue().splitlines()
    assert rc == 1, lines
    assert lines[-1].startswith(f"rig: fault: log error: {path}: File too large;"), lines
    assert path.stat().st_size <= limit and list((tmp_path / "tmp").iterdir()) == []
    log = load_log(path)
    assert 30 < len(log) < 120 and log.end["reason"] == "fault"  # the sidecar had room for the end too
    assert [e["kind"] for e in log.events] == ["fault", "stop"] and "File too large" in log.events[0]["message"]
    assert log.events[1]["reason"] == "fault" and log.events[1]["signal"] is None
    cmds = vr.commands()
    assert list(cmds[:-3, 4].astype(int)) == list(log.data["seq"])  # each command has its row, no more
    assert np.all(cmds[-3:, 2:4] == 0) and stats["sp_final"] == [0, 0]


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full")
def test_a_log_that_cannot_be_started_is_one_line_and_zero_is_sent(tmp_path, rigs, fast_config, capsys):
    """The run log on a full disk from its first line (a link to /dev/full, whose writes fail with ENOSPC):
    after the hello, before any command: one line, exit 2, the zero commands sent all the same, and no
    half-made log or metadata file left."""
    vr = rigs(tmp_path, thread=True)
    path = tmp_path / "run.csv"
    path.symlink_to("/dev/full")
    rc = main(["rig", "--port", vr.port, "--duration", "5", "--log", str(path), "--config", str(fast_config),
               "--quiet", "--json"])
    out, err = capsys.readouterr()
    stats = vr.stop()
    lines = err.strip().splitlines()
    assert rc == 2 and out == "" and len(lines) == 1, err
    assert lines[0] == f"mpajax: error: --log {path}: cannot write the run log (No space left on device)"
    cmds = vr.commands()
    assert len(cmds) == 3 and np.all(cmds[:, 2:4] == 0) and stats["sp_final"] == [0, 0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["commands.csv", "fast.toml", "run.csv"]
