"""The pressure monitors' plausibility (issue 13's follow-up): a regulator whose measured pressure leaves
the sensor's range, or stays far from the set-point in force for longer than `safety.pressure_error_time`,
stops the run as a fault that vents; frame by frame through `SampleStep`, and over a real pseudo-terminal
with the virtual rig's `leak_after` (a leaking MPA), where `mpajax rig --json` reports the fault. Also the
`--json` closing summary of a run that completes."""

import json
import os
import sys

import _rig_pty
import numpy as np
import pytest

import mpajax
from mpajax.cli import main
from mpajax.rig.config import make_config
from mpajax.rig.protocol import Sensor
from mpajax.rig.runlog import load_log
from mpajax.rig.sample import SampleStep

CTRL = mpajax.preset("exp16")[0].controller
CFG = make_config()

rigs = pytest.fixture(_rig_pty.rigs_fixture, name="rigs")
fast_config = pytest.fixture(_rig_pty.fast_config_fixture, name="fast_config")
needs_pty = pytest.mark.skipif(not hasattr(os, "openpty") or sys.platform == "win32",
                               reason="needs POSIX pseudo-terminals")


def _mon(p_pa):
    """The monitor count that reads p_pa (the config's ITV1050 monitor calibration), as the firmware sends it."""
    r, a = CFG["regulator"], CFG["adc"]
    return int(round((p_pa / 1e6 / r["monitor_mpa_per_volt"] + r["monitor_zero_volt"]) / a["volts_per_count"]))


def _frame(k, p_meas=(0.0, 0.0), sp=(0, 0), mon=None):
    m1, m2 = mon if mon is not None else (_mon(p_meas[0]), _mon(p_meas[1]))
    return Sensor(10_000 * k, 2100, 2150, 2048, m1, m2, sp[0], sp[1])


def test_a_measured_pressure_off_its_setpoint_for_longer_than_the_limit_is_a_fault():
    """sp code 100 asks for 88 kPa; the monitor reads 0 from t = 0.5 s. Off by more than the 50 kPa
    tolerance for 1.0 s is allowed, the first frame past that (t = 1.51 s) is the fault."""
    step = SampleStep(CFG, CTRL)
    want = CFG.pressure_for(100)
    assert want - 1e6 * CFG["safety"]["pressure_tolerance"] > 5e3  # 0 Pa is clearly out of tolerance
    faults = []
    for k in range(200):
        s = step.frame(k, _frame(k, p_meas=(want if k < 50 else 0.0, want), sp=(100, 100)))
        if s.fault:
            faults.append((k, s.fault))
    assert [k for k, _ in faults] == [151], faults
    why = faults[0][1]
    assert why.startswith("regulator 1 measures") and "set-point 88.0 kPa" in why
    assert "safety.pressure_tolerance = 50 kPa" in why and "safety.pressure_error_time = 1 s" in why
    assert step.fault == why and step.frame(200, _frame(200, sp=(100, 100))).codes == (0, 0)  # latched


def test_the_regulators_own_lag_and_a_recovered_error_are_not_faults():
    """Off by more than the tolerance for 0.9 s at a time, back within it in between, for 5 s: no fault (the
    time is counted at a stretch); following the set-point with a lag of a few samples neither."""
    step = SampleStep(CFG, CTRL)
    want = CFG.pressure_for(200)
    for k in range(500):
        off = (k % 100) < 90  # 0.9 s off, 0.1 s on
        s = step.frame(k, _frame(k, p_meas=(0.0 if off else want, want * (1 - np.exp(-k / 5))), sp=(200, 200)))
        assert s.fault is None, (k, s.fault)


@pytest.mark.parametrize("mon, words", [((0, 819), "regulator 1's monitor reads -225.0 kPa, outside its 0 .. 900 kPa"),
                                        ((819, 4092 + 1000), "regulator 2's monitor reads")])
def test_a_monitor_outside_its_sensor_range_is_a_fault_at_once(mon, words):
    step = SampleStep(CFG, CTRL)
    assert step.frame(0, _frame(0)).fault is None
    s = step.frame(1, _frame(1, mon=mon))
    assert s.fault is not None and words in s.fault and "disconnected or faulty" in s.fault and s.codes == (0, 0)


def test_the_pressure_limits_are_config_keys_with_ranges():
    cfg = make_config({"safety": {"pressure_tolerance": "20kPa", "pressure_error_time": 0.5}})
    assert cfg["safety"]["pressure_tolerance"] == pytest.approx(0.02) and cfg["safety"]["pressure_error_time"] == 0.5
    from mpajax.rig.config import ConfigError

    for over, words in [({"pressure_tolerance": 0}, "safety.pressure_tolerance = 0"),
                        ({"pressure_tolerance": 0.0005}, "below 1 kPa"),
                        ({"pressure_error_time": 0}, "safety.pressure_error_time = 0 is out of range: allowed "
                                                     "[0.01, 3600] s")]:
        with pytest.raises(ConfigError) as e:
            make_config({"safety": over})
        assert words in str(e.value), str(e.value)


@needs_pty
def test_rig_json_summary_of_a_completed_run(tmp_path, rigs, fast_config, capsys):
    vr = rigs(tmp_path, thread=True)
    path = tmp_path / "log.csv"
    rc = main(["rig", "--port", vr.port, "--duration", "1", "--log", str(path), "--config", str(fast_config),
               "--quiet", "--json"])
    out, err = capsys.readouterr()
    vr.stop()
    assert rc == 0, err
    lines = out.strip().splitlines()
    assert len(lines) == 1
    s = json.loads(lines[0], parse_constant=lambda c: pytest.fail(f"bare {c} in strict JSON"))
    log = load_log(path)
    assert s["reason"] == "completed" and s["exit_code"] == 0 and s["fault"] is None and s["signal"] is None
    assert s["samples"] == len(log.data["t"]) >= 100 and s["log"] == str(path)
    for k in ("missed", "bad", "duplicates", "stale", "vented", "vent_events", "degraded", "degraded_why"):
        assert s[k] == log.end[k], k
    assert s["dropped"] == s["duplicates"] + s["stale"]
    assert f"{s['samples']} samples, {s['missed']} missed" in err  # the closing line says the same


def test_a_leaking_mpa_on_the_virtual_rig_trips_the_pressure_fault():
    """The virtual rig (plant, regulator lag, monitor noise; stepped in rig time with the commands 2 ms
    late, as `mpajax.rig.virtual_log` does, so no load-dependent watchdog vent interrupts the stretch) with
    `leak_after` = 0.2 s: MPA 1 loses its pressure whatever the set-point. The step stops once its monitor
    has read more than 50 kPa below the set-point for over 1 s, and only then; without the leak, 3 s of
    exp16 pass."""
    from collections import deque

    from mpajax.rig.protocol import Command
    from mpajax.rig.virtual import FaultPlan, VirtualRig

    def run(faults, seconds):
        rig = VirtualRig(mpajax.preset("exp16")[0], CFG, faults=faults)
        step = SampleStep(CFG, CTRL)
        per, queue, rows = rig.frame_ticks, deque(), []
        for k in range(int(seconds * rig.rate / per)):
            while queue and queue[0][0] <= k * per:
                at, cmd = queue.popleft()
                rig._advance(at)
                rig.t_first_cmd = at / rig.rate if rig.t_first_cmd is None else rig.t_first_cmd
                rig.fw.command(at / rig.rate, cmd)
            rig._advance(k * per)
            s = step.frame(k, rig.sensor_frame())
            rows.append(s.row)
            if s.fault:
                return s.fault, rows, rig
            queue.append((k * per + 2, Command(*s.codes, k)))
        return None, rows, rig

    why, rows, _ = run(FaultPlan(), 3.0)
    assert why is None and max(r["p1_meas"] for r in rows) > 100e3  # it pressurised and tracked
    why, rows, rig = run(FaultPlan(leak_after=0.2), 10.0)
    assert why is not None and why.startswith("regulator 1 measures"), why
    t_fault, t_leak = rows[-1]["t"], rig.t_first_cmd + 0.2
    off = [r["t"] for r in rows if abs(r["p1_meas"] - CFG.pressure_for(r["fw_sp1"])) > 50e3]
    assert off and off[0] > t_leak and t_fault - off[0] == pytest.approx(1.01, abs=1e-9)  # the first frame past 1 s
    assert rows[-1]["code1"] == rows[-1]["code2"] == 0 and rows[-2]["code1"] > 0


@needs_pty
def test_rig_json_summary_of_a_fault(tmp_path, rigs, fast_config, capsys):
    """A fault that does not depend on timing (load cell 1 at its rail 0.3 s in): --json says how it ended."""
    vr = rigs(tmp_path, thread=True, rail_after=0.3)
    path = tmp_path / "log.csv"
    rc = main(["rig", "--port", vr.port, "--duration", "10", "--log", str(path), "--config", str(fast_config),
               "--quiet", "--json"])
    out, err = capsys.readouterr()
    vr.stop()
    s = json.loads(out)
    assert rc == 1 and s["exit_code"] == 1 and s["reason"] == "fault", err
    assert "load cell 1 reads 0 counts" in s["fault"] and f"rig: fault: {s['fault']}" in err
    log = load_log(path)
    assert s["samples"] == len(log.data["t"]) and any(e["kind"] == "fault" and e["message"] == s["fault"]
                                                       for e in log.events)


def test_leak_after_is_checked_like_the_other_fault_flags(cli_run):
    r = cli_run(["virtual-rig", "--leak-after", "-1"])
    assert r.returncode == 2 and r.stdout == "" and len(r.stderr.strip().splitlines()) == 1
    assert "--leak-after" in r.stderr


@needs_pty
def test_rig_json_summary_when_the_run_never_starts(tmp_path, capsys):
    """No hello on the port (nobody serves the pty): exit 1, and --json still prints one object saying why."""
    from mpajax.rig.virtual import open_pty

    master, slave, port = open_pty()
    cfg = tmp_path / "rig.toml"
    cfg.write_text("[serial]\nhello_timeout = 0.2\nhello_request_after = 0.05\n")
    try:
        rc = main(["rig", "--port", port, "--duration", "1", "--log", str(tmp_path / "log.csv"), "--config",
                   str(cfg), "--quiet", "--json"])
    finally:
        os.close(master)
        os.close(slave)
    out, err = capsys.readouterr()
    s = json.loads(out)
    assert rc == 1 and s["exit_code"] == 1 and s["reason"] == "error" and s["samples"] == 0 and s["log"] is None
    assert "no hello frame" in s["fault"] and f"mpajax: error: {s['fault']}" in err
