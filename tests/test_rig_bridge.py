"""The bridge loop against a scripted port: clock wrap, missed frames, the safety stops, the hello wait."""

import math
import sys

import numpy as np
import pytest

import mpajax
from mpajax.rig.bridge import BridgeError, run_bridge, wait_for_hello
from mpajax.rig.config import make_config
from mpajax.rig.protocol import FLAG_BOOT, Command, Decoder, Hello, HelloRequest, Sensor, encode
from mpajax.rig.runlog import RunLog, load_log


class FakeSerial:
    """Returns scripted chunks from read(), records writes; a fake clock advances 1 ms per read."""

    port = "fake"

    def __init__(self, chunks, clock):
        self.chunks = list(chunks)
        self.clock = clock
        self.written = bytearray()
        self.flushed_input = 0

    @property
    def in_waiting(self):
        return len(self.chunks[0]) if self.chunks else 0

    def read(self, n):
        self.clock.t += 0.001
        return self.chunks.pop(0) if self.chunks else b""

    def write(self, data):
        self.written += data
        return len(data)

    def flush(self):
        pass

    def reset_input_buffer(self):
        self.flushed_input += 1

    def commands(self):
        return [m for _, m in Decoder().feed(bytes(self.written))]


class Clock:
    t = 0.0

    def __call__(self):
        return self.t


def _sensor(t_us, pot=2048, lc=2048, flags=0):
    return Sensor(t_us % 2**32, lc, lc, pot, 819, 819, flags=flags)


def _run(tmp_path, frames, duration=1.0, step=None, hello=None, cfg=None):
    clock = Clock()
    # A leading partial frame: the bridge resyncs at the first delimiter after the flush.
    chunks = [b"\x00"] + [encode(m, s) for s, m in frames]
    ser = FakeSerial(chunks, clock)
    params, _ = mpajax.preset("exp16")
    log = RunLog(tmp_path / "log.csv", {"params": params.to_dict()})
    kw = {"step": step} if step else {}
    res = run_bridge(ser, cfg or make_config(), params, duration, log, hello=hello, status=None, clock=clock, **kw)
    log.close({"reason": res.reason})
    return res, ser, load_log(tmp_path / "log.csv")


def test_clock_wrap_missed_frames_and_completion(tmp_path):
    t0 = 2**32 - 25_000  # micros() wraps after 2.5 samples
    all_seqs = [65534, 65535, *range(0, 120)]  # seq wraps too
    frames = [(s, _sensor(t0 + 10_000 * i)) for i, s in enumerate(all_seqs) if s != 1]  # seq 1 is lost
    res, ser, log = _run(tmp_path, frames, duration=0.5)
    assert res.reason == "completed" and res.exit_code == 0
    d = log.data
    np.testing.assert_allclose(np.diff(d["t"])[:5], [0.01, 0.01, 0.02, 0.01, 0.01])  # across the wrap, the gap
    assert d["missed"][-1] == 1 and d["t"][-1] >= 0.5
    cmds = ser.commands()
    assert len(cmds) == len(log) + 3 and all(isinstance(c, Command) for c in cmds)
    assert [c.heartbeat for c in cmds[:len(log)]] == list(d["seq"])
    assert cmds[-3:] == [Command(0, 0, 0)] * 3  # zero at the end of the run
    assert max(max(c.sp1, c.sp2) for c in cmds) <= make_config().p_max_code
    assert log.events[-1]["kind"] == "stop"


def test_angle_outside_range_stops_with_zero(tmp_path):
    frames = [(i, _sensor(10_000 * i, pot=2048 + (1200 if i == 30 else 0))) for i in range(100)]  # 1.7 rad at 30
    res, ser, log = _run(tmp_path, frames)
    assert res.reason == "fault" and res.exit_code == 1 and "angle" in res.fault
    assert len(log) == 31 and log.data["fault"][-1] == 1
    assert log.data["p1_cmd"][-1] == 0 and log.data["p2_cmd"][-1] == 0
    assert all(c.sp1 == c.sp2 == 0 for c in ser.commands()[30:])
    assert any(e["kind"] == "fault" and "angle" in e["message"] for e in log.events)


def test_controller_nan_becomes_zero_and_a_fault(tmp_path):
    calls = []

    def bad_step(ctrl, phi1, phi2, f1, f2, theta, dt):
        calls.append(1)
        out = mpajax.controller_step(ctrl, phi1, phi2, f1, f2, theta, dt)
        return out if len(calls) < 20 else (out[0], out[1], np.float64(math.nan), out[3])

    frames = [(i, _sensor(10_000 * i)) for i in range(100)]
    res, ser, log = _run(tmp_path, frames, step=bad_step)
    assert res.reason == "fault" and "not finite" in res.fault
    assert len(log) == 20 and math.isnan(log.data["p1_ctrl"][-1]) and log.data["p1_cmd"][-1] == 0
    cmds = ser.commands()
    assert cmds[19] == Command(0, 0, 19) and cmds[-1] == Command(0, 0, 0)


def test_any_exception_in_the_loop_commands_zero_then_logs_the_stop(tmp_path):
    calls = []

    def broken_step(ctrl, phi1, phi2, f1, f2, theta, dt):
        calls.append(1)
        if len(calls) == 20:
            raise ZeroDivisionError("a bug")
        return mpajax.controller_step(ctrl, phi1, phi2, f1, f2, theta, dt)

    frames = [(i, _sensor(10_000 * i)) for i in range(100)]
    res, ser, log = _run(tmp_path, frames, step=broken_step)
    assert res.reason == "fault" and res.fault == "internal error: ZeroDivisionError: a bug" and res.exit_code == 1
    cmds = ser.commands()
    assert len(cmds) == 19 + 3 and cmds[-3:] == [Command(0, 0, 0)] * 3 and any(c.sp1 for c in cmds[:19])
    assert [e["kind"] for e in log.events] == ["fault", "stop"] and log.events[-1]["reason"] == "fault"


def test_a_stop_request_commands_zero_and_names_the_signal(tmp_path):
    import signal

    from mpajax.rig.bridge import StopRequest

    stop = StopRequest()
    n = [0]

    def step(ctrl, phi1, phi2, f1, f2, theta, dt):
        n[0] += 1
        if n[0] == 30:
            stop(signal.SIGTERM)  # what the installed handler does when the signal arrives
        return mpajax.controller_step(ctrl, phi1, phi2, f1, f2, theta, dt)

    clock = Clock()
    ser = FakeSerial([b"\x00"] + [encode(_sensor(10_000 * i), i) for i in range(100)], clock)
    log = RunLog(tmp_path / "log.csv", {"params": mpajax.preset("exp16")[0].to_dict()})
    res = run_bridge(ser, make_config(), mpajax.preset("exp16")[0], 5.0, log, step=step, status=None, clock=clock,
                     stop=stop)
    log.close({"reason": res.reason})
    assert (res.reason, res.signal, res.exit_code) == ("interrupted", "SIGTERM", 143)
    assert len(ser.commands()) == 30 + 3 and ser.commands()[-3:] == [Command(0, 0, 0)] * 3
    assert load_log(tmp_path / "log.csv").events[-1] | {"zero_confirmed": None} == {
        "kind": "stop", "reason": "interrupted", "signal": "SIGTERM", "zero_confirmed": None, "t": 0.29}


def test_no_sensor_frame_for_100_ms_is_a_fault(tmp_path):
    frames = [(i, _sensor(10_000 * i)) for i in range(10)]
    res, ser, log = _run(tmp_path, frames, duration=5.0)
    assert res.reason == "fault" and "no sensor frame for 100 ms" in res.fault
    assert len(log) == 10 and ser.commands()[-3:] == [Command(0, 0, 0)] * 3


def test_firmware_clock_gap_and_restart_are_faults(tmp_path):
    frames = [(0, _sensor(0)), (1, _sensor(10_000)), (2, _sensor(150_000))]
    res, _, _ = _run(tmp_path, frames)
    assert "ms apart by the firmware clock" in res.fault
    frames = [(0, _sensor(0)), (1, _sensor(10_000)), (0, _sensor(20_000, flags=FLAG_BOOT))]
    res, _, _ = _run(tmp_path, frames)
    assert "restarted" in res.fault


def test_dac_full_scale_mismatch_stops_before_any_command(tmp_path):
    res, ser, log = _run(tmp_path, [(0, _sensor(0))], hello=Hello(dac_max=4095))
    assert res.reason == "fault" and "dac.max_code" in res.fault and len(log) == 0
    assert ser.commands() == [Command(0, 0, 0)] * 3


def test_wait_for_hello_skips_garbage_then_flushes(tmp_path):
    clock = Clock()
    ser = FakeSerial([b"\x13\x37\x00garbage", encode(_sensor(0), 3), encode(Hello(reset_flags=2), 0)], clock)
    hello = wait_for_hello(ser, make_config(), clock=clock)
    assert hello.reset_flags == 2 and ser.flushed_input == 1


def test_wait_for_hello_asks_then_gives_up_with_one_line(tmp_path):
    clock = Clock()
    ser = FakeSerial([], clock)
    with pytest.raises(BridgeError) as e:
        wait_for_hello(ser, make_config(), clock=clock)
    assert "no hello frame from fake within 3 s" in str(e.value) and "\n" not in str(e.value)
    requests = [m for _, m in Decoder().feed(bytes(ser.written))]
    assert len(requests) >= 5 and all(isinstance(m, HelloRequest) for m in requests)


# -- every signal that can end the bridge, a lost stderr, a full disk ----------------------------------------

# signal(7)'s default actions: Term and Core end a process
_TERM = ("SIGHUP", "SIGINT", "SIGPIPE", "SIGALRM", "SIGTERM", "SIGUSR1", "SIGUSR2", "SIGIO", "SIGPROF", "SIGVTALRM",
         "SIGSTKFLT", "SIGPWR")
_CORE = ("SIGQUIT", "SIGILL", "SIGABRT", "SIGFPE", "SIGSEGV", "SIGBUS", "SIGSYS", "SIGTRAP", "SIGXCPU", "SIGXFSZ")


@pytest.mark.skipif(sys.platform != "linux", reason="signal(7)'s table is Linux's")
def test_the_stop_signals_are_every_catchable_one_that_ends_a_process():
    """Every Term and Core signal and every real-time one, less the uncatchable and the CPU's own faults
    (a handler that returns re-runs the faulting instruction); none whose default is ignore, stop or
    continue."""
    import signal as sg

    from mpajax.rig.bridge import stop_signals

    ends = {int(getattr(sg, n)) for n in _TERM + _CORE if hasattr(sg, n)}
    ends |= set(range(sg.SIGRTMIN, sg.SIGRTMAX + 1))
    assert set(stop_signals()) == ends - {sg.SIGSEGV, sg.SIGBUS, sg.SIGILL, sg.SIGFPE}
    for n in ("SIGQUIT", "SIGUSR1", "SIGUSR2", "SIGALRM", "SIGPIPE", "SIGXCPU", "SIGXFSZ", "SIGVTALRM", "SIGPROF",
              "SIGPWR", "SIGINT", "SIGTERM", "SIGHUP"):
        assert getattr(sg, n) in stop_signals(), n


def _stop_signal_names():
    from mpajax.rig.bridge import signal_name, stop_signals

    return [signal_name(s) for s in stop_signals()]


class _Gone:
    """A stderr or stdout whose reader went away: every write fails with ``error``."""

    def __init__(self, error):
        self.error = error
        self.writes = 0

    def write(self, text):
        self.writes += 1
        raise self.error

    def flush(self):
        pass

    def isatty(self):
        return False


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")
@pytest.mark.parametrize("name", _stop_signal_names())
def test_every_stop_signal_delivered_to_the_process_commands_zero_and_names_itself(tmp_path, name):
    """The signal is sent to this process (os.kill, as `kill -s NAME` would) while the loop runs, with the
    handlers installed as `mpajax rig` installs them: zero commanded, the stop logged with the signal's name,
    exit code 128 + its number, and the previous handlers put back."""
    import os
    import signal as sg
    import threading

    from mpajax.rig.bridge import StopRequest, signal_name, stop_signals

    if threading.current_thread() is not threading.main_thread():
        pytest.skip("signal handlers are installed from the main thread only")
    signum = next(s for s in stop_signals() if signal_name(s) == name)
    before = sg.getsignal(signum)
    stop = StopRequest()
    n = [0]

    def step(ctrl, phi1, phi2, f1, f2, theta, dt):
        n[0] += 1
        if n[0] == 30:
            os.kill(os.getpid(), signum)
        return mpajax.controller_step(ctrl, phi1, phi2, f1, f2, theta, dt)

    clock = Clock()
    ser = FakeSerial([b"\x00"] + [encode(_sensor(10_000 * i), i) for i in range(100)], clock)
    log = RunLog(tmp_path / "log.csv", {"params": mpajax.preset("exp16")[0].to_dict()})
    restore = stop.install()
    try:
        res = run_bridge(ser, make_config(), mpajax.preset("exp16")[0], 5.0, log, step=step, status=None,
                         clock=clock, stop=stop)
    finally:
        restore()
    log.close({"reason": res.reason})
    assert sg.getsignal(signum) == before
    assert (res.reason, res.signal, res.exit_code) == ("interrupted", name, 128 + signum)
    cmds = ser.commands()
    got = load_log(tmp_path / "log.csv")
    assert 30 <= len(got) <= 31 and len(cmds) == len(got) + 3 and cmds[-3:] == [Command(0, 0, 0)] * 3
    assert [c.heartbeat for c in cmds[:-3]] == list(got.data["seq"])
    assert got.events[-1]["kind"] == "stop" and got.events[-1]["signal"] == name and res.zero_confirmed


@pytest.mark.parametrize("error", [BrokenPipeError(32, "Broken pipe"), OSError(5, "Input/output error")])
def test_a_status_stream_that_is_gone_is_not_a_fault(tmp_path, error):
    """A closed stderr pipe (EPIPE) or a hung-up terminal (EIO) under the live status line: the status goes
    silent and the run goes on (the signal that comes with either, SIGPIPE or SIGHUP, is what stops it)."""
    frames = [(i, _sensor(10_000 * i)) for i in range(100)]
    clock = Clock()
    ser = FakeSerial([b"\x00"] + [encode(m, s) for s, m in frames], clock)
    params = mpajax.preset("exp16")[0]
    log = RunLog(tmp_path / "log.csv", {"params": params.to_dict()})
    gone = _Gone(error)
    res = run_bridge(ser, make_config(), params, 0.5, log, status=gone, clock=clock)
    log.close({"reason": res.reason})
    assert res.reason == "completed" and res.fault is None and gone.writes == 1
    assert ser.commands()[-3:] == [Command(0, 0, 0)] * 3


def test_a_full_disk_under_the_log_is_a_log_fault_and_no_command_lacks_its_row(tmp_path, monkeypatch):
    """ENOSPC on the 21st row (the disk filled up during the run): that row's command is never sent, zero
    is, the fault and the stop are logged in the sidecar (which still has room here), and the fault is the
    log error, one line."""
    import errno
    import os

    from mpajax.rig import runlog

    path = tmp_path / "log.csv"
    params = mpajax.preset("exp16")[0]
    log = RunLog(path, {"params": params.to_dict()})
    real_write, csv_fd = os.write, log._fds[path]

    def write(fd, data):
        if fd == csv_fd and log.rows >= 20:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_write(fd, data)

    monkeypatch.setattr(runlog.os, "write", write)
    clock = Clock()
    ser = FakeSerial([b"\x00"] + [encode(_sensor(10_000 * i), i) for i in range(100)], clock)
    res = run_bridge(ser, make_config(), params, 5.0, log, status=None, clock=clock)
    err = log.close({"reason": res.reason})
    monkeypatch.undo()
    assert res.reason == "fault" and res.exit_code == 1
    assert res.fault == f"log error: {path}: No space left on device" == str(err)
    got = load_log(path)
    cmds = ser.commands()
    assert len(got) == 20 and [c.heartbeat for c in cmds[:-3]] == list(got.data["seq"])  # each command has its row
    assert cmds[-3:] == [Command(0, 0, 0)] * 3
    assert [e["kind"] for e in got.events] == ["fault", "stop"] and got.events[0]["message"] == res.fault
