"""Pseudo-terminal helpers of the rig tests: `mpajax virtual-rig` as a process or as a thread of the test
process, and the bridge run in-process as `mpajax rig` runs it. Rig time runs SPEED times the wall clock."""

import json
import os
import signal
import subprocess
import sys
import threading

import numpy as np

import mpajax
from mpajax.rig.bridge import open_port, run_bridge, wait_for_hello
from mpajax.rig.config import load_config, make_config
from mpajax.rig.runlog import RunLog
from mpajax.rig.virtual import FaultPlan, VirtualRig, open_pty

CLI = [sys.executable, "-m", "mpajax.cli"]
SPEED = 5.0


class VirtualRigProcess:
    def __init__(self, tmp, *args, speed=SPEED):
        self.record = tmp / "commands.csv"
        self.proc = subprocess.Popen([*CLI, "virtual-rig", "--speed", str(speed), "--record", str(self.record),
                                      *map(str, args)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.port = self.proc.stdout.readline().strip()
        if not self.port.startswith("/dev/"):
            self.proc.kill()
            raise AssertionError(f"virtual-rig did not print its port: {self.proc.communicate()[1][-2000:]}")

    def stop(self) -> dict:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        _, err = self.proc.communicate(timeout=30)
        lines = [ln for ln in err.splitlines() if ln.startswith("virtual-rig: stats ")]
        assert lines, err[-2000:]
        return json.loads(lines[-1].split("stats ", 1)[1])

    def commands(self) -> np.ndarray:
        """Every valid command the rig received: t (rig s), seq, sp1, sp2, heartbeat."""
        return np.loadtxt(self.record, delimiter=",", skiprows=1, ndmin=2)


class VirtualRigThread:
    """The same virtual rig served from a thread of this process (saves a process start per test)."""

    def __init__(self, tmp, seed=0, params=None, speed=SPEED, **faults):
        self.record = tmp / "commands.csv"
        self._fh = open(self.record, "w", buffering=1)  # noqa: SIM115
        self._fh.write("t,seq,sp1,sp2,heartbeat\n")
        self.rig = VirtualRig(params or mpajax.preset("exp16")[0], make_config(), speed=speed, seed=seed,
                              faults=FaultPlan(**faults), record=self._fh)
        self.master, self.slave, self.port = open_pty()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self.rig.serve, args=(self.master, self._stop.is_set), daemon=True)
        self._thread.start()

    def state(self) -> str:
        """For a failure message: is the serving thread alive, and the rig's counters so far."""
        return f"rig thread alive: {self._thread.is_alive()}, stats: {self.rig.stats_json()}"

    def stop(self) -> dict:
        self._stop.set()
        self._thread.join(timeout=10)
        for fd in (self.master, self.slave):
            os.close(fd)
        self._fh.close()
        return json.loads(self.rig.stats_json())

    commands = VirtualRigProcess.commands


def rigs_fixture():
    """The ``rigs`` fixture (a test module binds it with ``pytest.fixture``): start(tmp, *args, thread=False,
    **kw) starts a virtual rig; every one started is stopped at the end of the test."""
    started = []

    def start(tmp, *args, thread=False, **kw):
        vr = VirtualRigThread(tmp, **kw) if thread else VirtualRigProcess(tmp, *args)
        started.append(vr)
        return vr

    yield start
    for vr in started:
        if isinstance(vr, VirtualRigProcess) and vr.proc.poll() is None:
            vr.proc.kill()
            vr.proc.communicate()
        elif isinstance(vr, VirtualRigThread) and not vr._stop.is_set():
            vr.stop()


def fast_config_fixture(tmp_path):
    """The defaults, except that hello requests start at once (the virtual rig does not reset on open), the
    hello may take 10 s and the wall-clock sensor timeout is 1 s: on two cores shared by many processes either
    end can go unscheduled for more than the built-in limits (3 s, for an Uno's reset; 100 ms), which is then
    (rightly) a fault; once, in a full run at idle, a bridge got no hello within 3 s from a rig thread. The
    tests that are about those limits set their own (test_rig_bridge checks the 100 ms one on a fake clock,
    test_rig_pressure a 0.2 s hello timeout)."""
    path = tmp_path / "fast.toml"
    path.write_text("[serial]\nhello_request_after = 0.05\nhello_timeout = 10.0\n[timing]\nsensor_timeout = 1.0\n")
    return path


def bridge_cli(port, log, duration, *extra, timeout=120):
    return subprocess.run([*CLI, "rig", "--port", port, "--preset", "exp16", "--duration", str(duration),
                           "--log", str(log), *map(str, extra)], capture_output=True, text=True, timeout=timeout)


def bridge_in_process(port, path, config, duration, step=mpajax.controller_step, params=None):
    """open_port, wait_for_hello and run_bridge as `mpajax rig` does, in this process."""
    cfg = load_config(config)
    params = params or mpajax.preset("exp16")[0]
    ser = open_port(port, cfg)
    try:
        hello = wait_for_hello(ser, cfg)
        log = RunLog(path, {"params": params.to_dict()})
        res = run_bridge(ser, cfg, params, duration, log, hello=hello, step=step, status=None)
        log.close({"reason": res.reason, "fault": res.fault, **res.counters})
    finally:
        ser.close()
    return res
