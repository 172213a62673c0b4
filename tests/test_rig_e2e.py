"""End to end over a real pseudo-terminal with real pyserial: `mpajax virtual-rig` plays the Arduino and the
pendulum, `mpajax rig` (or run_bridge in-process) drives it. Rig time runs 5x faster than the wall clock
(the exp16 run: 1x)."""

import json
import math
import os
import select
import signal
import subprocess
import sys
import time

import _rig_pty
import numpy as np
import pytest
from _rig_pty import CLI, VirtualRigProcess, bridge_cli, bridge_in_process

import mpajax
from mpajax.cli import main
from mpajax.rig.config import make_config
from mpajax.rig.protocol import FLAG_VENTED
from mpajax.rig.replay import simulate_log
from mpajax.rig.runlog import load_log
from mpajax.rig.sample import vented_mask

pytestmark = pytest.mark.skipif(not hasattr(os, "openpty") or sys.platform == "win32",
                                reason="needs POSIX pseudo-terminals")

# The exp16 run checks physics against the simulation, so vents must stay rare: at 5x the firmware's 200 ms
# command watchdog is 40 ms of wall time, which a bridge starved of CPU on a loaded machine misses (the
# issue-13 measurement: 22-66 % vented; 2x still vented at a load average of 27 on 2 cores). At 1x the
# watchdog has the real rig's 200 ms: 10 s of wall time for the run.
EXP16_SPEED = 1.0
P_MAX_CODE = make_config().p_max_code
rigs = pytest.fixture(_rig_pty.rigs_fixture, name="rigs")
fast_config = pytest.fixture(_rig_pty.fast_config_fixture, name="fast_config")


# -- the exp16 case of paper Sec. 4.2, with the built-in configuration but a 0.5 s sensor watchdog --------

@pytest.fixture(scope="module")
def exp16(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("exp16")
    # The watchdog is wall-clock: on CI's shared cores a 100 ms scheduling hiccup of either process tripped
    # it now and then (seen in a clean CI run). This run checks the physics and the log; the 100 ms
    # watchdog keeps its own test (test_stalled_rig_trips_the_fault_and_the_last_commands_are_zero).
    cfg = tmp / "rig.toml"
    cfg.write_text("[timing]\nsensor_timeout = 0.5\n")
    # The firmware clock starts 20 s before its 2^32 us wrap, so the wrap falls inside most runs.
    vr = VirtualRigProcess(tmp, "--preset", "exp16", "--seed", 1, "--micros-start", 2**32 - 20_000_000,
                           speed=EXP16_SPEED)
    try:
        r = bridge_cli(vr.port, tmp / "exp16.csv", 10, "--config", cfg)
    finally:
        stats = vr.stop()
    return {"run": r, "log": load_log(tmp / "exp16.csv"), "stats": stats, "cmds": vr.commands(),
            "path": tmp / "exp16.csv", "tmp": tmp}


def test_exp16_run_completes_with_a_status_line(exp16):
    r, log = exp16["run"], exp16["log"]
    assert r.returncode == 0, r.stderr[-2000:]
    assert "rig: completed" in r.stderr and "zero pressure confirmed" in r.stderr
    assert f"{log.end['vented']} of {len(log)} samples vented" in r.stderr  # the closing line counts the vents
    assert " theta " in r.stderr and "frames " in r.stderr  # the live status line
    assert log.complete and log.end["reason"] == "completed"
    assert log.data["t"][-1] >= 10.0 and len(log) >= 1000
    assert log.meta["preset"] == "exp16" and log.meta["params"]["sigma"] == -0.01


def test_exp16_no_sample_missing(exp16):
    d, cmds, stats = exp16["log"].data, exp16["cmds"], exp16["stats"]
    assert np.all(np.diff(d["seq"]) % 65536 == 1)  # sequence numbers contiguous
    assert d["missed"][-1] == 0 and d["bad"][-1] == 0 and exp16["log"].end["bad"] == 0
    np.testing.assert_allclose(np.diff(d["t"]), 0.01, atol=2e-6)  # dt from the firmware clock, wrap or not
    # ...and every sample's command reached the rig, in order, followed by the zero commands.
    hb = cmds[:, 4].astype(int)
    assert list(hb[:len(d["seq"])]) == list(d["seq"])
    assert stats["dropped"] == 0 and stats["rx_bad"] == 0


def test_exp16_every_setpoint_within_range(exp16):
    d, cmds, stats = exp16["log"].data, exp16["cmds"], exp16["stats"]
    p_max = make_config().p_max_pa
    for k in ("p1_cmd", "p2_cmd"):
        assert np.all((d[k] >= 0) & (d[k] <= p_max))
    assert np.all((cmds[:, 2:4] >= 0) & (cmds[:, 2:4] <= P_MAX_CODE))
    assert max(stats["max_sp"]) <= P_MAX_CODE
    assert np.all(cmds[-3:, 2:4] == 0) and stats["sp_final"] == [0, 0]  # zero at the end of the run
    # The firmware applied what was sent, in order: the set-points it reports (outside its vents) are an
    # ordered subsequence of the codes the bridge sent before each sample. How many frames back the echo is
    # depends on the scheduling of two processes on a busy machine; the order does not.
    echo, sent = d["fw_sp1"], d["code1"]
    j = 0
    for k in np.flatnonzero((d["fw_flags"] & FLAG_VENTED) == 0):
        while j < k and sent[j] != echo[k]:
            j += 1
        assert j < k, f"sample {k}: the firmware reports {echo[k]}, not a code sent before it (in order)"
    vented = vented_mask(d["fw_flags"])
    assert exp16["log"].end["vented"] == vented.sum()  # the bridge's count is the log's


def test_exp16_phase_difference_moves_up_from_pi_2_as_in_the_simulation(exp16):
    log = exp16["log"]
    d = log.data
    sol = simulate_log(log)
    ts, phi_sim = np.asarray(sol.t), np.asarray(sol.phi)
    phi_rig = d["phi1"] - d["phi2"]
    assert phi_rig[0] == pytest.approx(math.pi / 2)
    win_rig, win_sim = d["t"] >= 0.5, ts >= 0.5
    rig, sim = phi_rig[win_rig].mean(), phi_sim[win_sim].mean()
    print(f"mean phase difference over 0.5-10 s: rig {rig:.3f}, simulation {sim:.3f} rad (pi/2 = {math.pi / 2:.3f})")
    # The model's claim C9 for sigma = -0.01: phi moves up from pi/2. If this fails, the model does not show it.
    assert sim > math.pi / 2 + 0.01, f"the simulation itself does not move phi up: mean {sim:.3f} rad"
    assert rig > math.pi / 2 + 0.01, f"the rig's phi does not move up: mean {rig:.3f} rad"  # and the rig does
    assert abs(rig - sim) < 0.06  # through noise, quantisation, the regulator lag and the 100 Hz sampling
    swing_rig, swing_sim = np.ptp(d["theta"][win_rig]) / 2, np.ptp(np.asarray(sol.theta)[win_sim]) / 2
    assert 0.5 < swing_rig / swing_sim < 1.5  # a swing of the same size


def test_replay_plots_the_run_over_the_simulation(exp16, capsys):
    png = exp16["tmp"] / "replay.png"
    assert main(["replay", str(exp16["path"]), "--plot", str(png), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert png.is_file() and png.stat().st_size > 10_000
    assert summary["samples"] == len(exp16["log"]) and summary["complete"] and summary["missed"] == 0
    assert abs(summary["phi_bar_rig"] - summary["phi_bar_sim"]) < 0.3
    end = exp16["log"].end  # the vents, as the bridge counted them (issue 13)
    assert (summary["vented"], summary["vent_events"], summary["degraded"]) == (end["vented"], end["vent_events"],
                                                                               end["degraded"])
    assert (summary["duplicates"], summary["stale"]) == (0, 0)
    assert main(["replay", str(exp16["path"]), "--plot", str(png)]) == 0
    assert f"{end['vented']} samples vented in {end['vent_events']} watchdog vent(s)" in capsys.readouterr().out


def test_replay_rejects_a_file_that_is_not_a_log(tmp_path, capsys):
    bad = tmp_path / "x.csv"
    bad.write_text("a,b\n1,2\n")
    assert main(["replay", str(bad)]) == 2
    assert "not an mpajax rig log" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()


# -- faults -------------------------------------------------------------------------------------------------

def test_injected_garbage_truncation_and_drops_are_skipped_and_counted(tmp_path, rigs, fast_config):
    vr = rigs(tmp_path, thread=True, seed=2, garbage=0.05, truncate=0.05, drop=0.03)
    res = bridge_in_process(vr.port, tmp_path / "log.csv", fast_config, 4.0)
    stats = vr.stop()
    assert res.reason == "completed", res.fault
    log = load_log(tmp_path / "log.csv")
    d, end = log.data, log.end
    first, last = int(d["seq"][0]), int(d["seq"][-1])
    assert last > first  # no seq wrap in this short run
    inj = stats["injected"]
    bad_before_last = [s for s, k in inj if k in ("garbage", "truncate") and s <= last]
    assert len(bad_before_last) >= 10
    assert len(bad_before_last) <= end["bad"] <= stats["garbage_bursts"] + stats["truncated"]
    drops = {s for s, k in inj if k == "drop" and first < s < last}
    assert len(drops) > 0 and end["missed"] == d["missed"][-1] == len(drops)
    assert set(range(first, last + 1)) - set(d["seq"].tolist()) == drops  # all else logged
    assert end["frames"] >= len(log)


def test_stalled_rig_trips_the_fault_and_the_last_commands_are_zero(tmp_path, rigs, fast_config):
    vr = rigs(tmp_path, thread=True, stall_after=1.0)
    cfg = tmp_path / "stall.toml"  # 0.5 s: a loaded machine can hold either end for 100 ms before the stall
    cfg.write_text("[serial]\nhello_request_after = 0.05\n[timing]\nsensor_timeout = 0.5\n")
    res = bridge_in_process(vr.port, tmp_path / "log.csv", cfg, 30.0)
    stats = vr.stop()
    assert res.reason == "fault" and res.exit_code == 1 and "no sensor frame for 500 ms" in res.fault
    log = load_log(tmp_path / "log.csv")
    assert any(e["kind"] == "fault" and "no sensor frame" in e["message"] for e in log.events)
    cmds = vr.commands()
    # The rig stopped sending 1 s of rig time after the first command; its frame k is sampled at k * 10 ms.
    assert log.data["seq"][-1] * 0.01 == pytest.approx(cmds[0, 0] + 1.0, abs=0.03)
    assert stats["stalled"] and np.any(cmds[:-3, 2:4] > 0)  # it was pressurising before
    assert np.all(cmds[-3:, 2:4] == 0) and stats["sp_final"] == [0, 0]


def test_controller_nan_never_reaches_the_wire(tmp_path, rigs, fast_config):
    vr = rigs(tmp_path)  # the virtual rig as its own process here, the bridge in this one
    n = [0]

    def nan_after_100(ctrl, phi1, phi2, f1, f2, theta, dt):
        n[0] += 1
        phi1, phi2, P1, P2 = mpajax.controller_step(ctrl, phi1, phi2, f1, f2, theta, dt)
        return (phi1, phi2, P1, np.float64(math.nan)) if n[0] > 100 else (phi1, phi2, P1, P2)

    res = bridge_in_process(vr.port, tmp_path / "log.csv", fast_config, 10.0, step=nan_after_100)
    stats = vr.stop()
    assert res.reason == "fault" and "not finite" in res.fault
    d = load_log(tmp_path / "log.csv").data
    assert len(d["seq"]) == 101 and math.isnan(d["p2_ctrl"][-1]) and d["p2_cmd"][-1] == 0 == d["p1_cmd"][-1]
    cmds = vr.commands()
    nan_seq = int(d["seq"][-1])
    assert np.all(np.isfinite(cmds)) and np.all((cmds[:, 2:4] >= 0) & (cmds[:, 2:4] <= P_MAX_CODE))
    assert np.any(cmds[:100, 2:4] > 0)
    after = cmds[np.flatnonzero(cmds[:, 4] == nan_seq)[0]:]
    assert len(after) == 4 and np.all(after[:, 2:4] == 0)  # the NaN sample's command, then the zeros
    assert stats["sp_final"] == [0, 0]


def _wait_for_rows(p, path, n, vr):
    """Until the bridge process ``p`` has logged ``n`` lines to ``path``; it must not stop before (its stderr
    and the rig thread's state name why it did)."""
    deadline = time.monotonic() + 300  # a process start takes > 60 s at a load average of 30
    while time.monotonic() < deadline and (not path.exists() or path.read_text().count("\n") < n):
        assert p.poll() is None, (p.stderr.read(), vr.state())
        time.sleep(0.05)


def test_killed_bridge_leaves_a_log_with_every_sample_up_to_the_kill(tmp_path, rigs, fast_config):
    vr = rigs(tmp_path, thread=True)
    path = tmp_path / "log.csv"
    p = subprocess.Popen([*CLI, "rig", "--port", vr.port, "--duration", "300", "--log", str(path), "--config",
                          str(fast_config), "--quiet"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        _wait_for_rows(p, path, 200, vr)
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=10)
    finally:
        if p.poll() is None:
            p.kill()
    # Until the rig has read every command the killed bridge left on the wire and its watchdog has vented
    # after the last one (200 ms of rig time without a command), seen on two polls 0.1 s apart: polled, not a
    # fixed sleep, since a starved rig thread reads late (a gap between two buffered commands can vent
    # before the next is read) and re-anchors its clock, so rig time can lag the wall clock.
    def settled():
        return bool(vr.rig.fw.flags & FLAG_VENTED) and not select.select([vr.master], [], [], 0)[0]

    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (settled() and time.sleep(0.1) is None and settled()):
        time.sleep(0.02)
    stats = vr.stop()
    log = load_log(path)
    d = log.data
    assert not log.complete and len(log) >= 190
    assert np.all(np.diff(d["seq"]) % 65536 == 1) and d["missed"][-1] == 0
    assert np.all(np.isfinite(np.column_stack([d[k] for k in ("t", "theta", "f1", "f2", "phi1", "phi2")])))
    hb = vr.commands()[:, 4].astype(int)
    # Rows are written before their command is sent: every command on the wire has its row.
    assert list(hb) == list(d["seq"][:len(hb)]) and len(d["seq"]) - len(hb) in (0, 1)
    assert stats["vents"] >= 1 and stats["sp_final"] == [0, 0]


def test_ctrl_c_commands_zero_then_closes(tmp_path, rigs, fast_config):
    vr = rigs(tmp_path, thread=True)
    path = tmp_path / "log.csv"
    p = subprocess.Popen([*CLI, "rig", "--port", vr.port, "--duration", "300", "--log", str(path), "--config",
                          str(fast_config), "--quiet"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        _wait_for_rows(p, path, 100, vr)
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
    stats = vr.stop()
    assert p.returncode == 130 and "rig: interrupted" in err
    log = load_log(path)
    assert log.complete and log.end["reason"] == "interrupted"
    cmds = vr.commands()
    assert np.all(cmds[-3:, 2:4] == 0) and np.any(cmds[:-3, 2:4] > 0) and stats["sp_final"] == [0, 0]


def test_reproduce_rig_case_runs_through_the_bridge_over_a_pty(tmp_path):
    """The full reproduce's virtual-rig cases: `mpajax._reproduce.rig_log` runs `mpajax virtual-rig` and
    `mpajax rig` as processes at 1x (a degraded run rerun, each run's vents kept) and caches the log; the
    quick reproduce makes the same case in rig time in this process (pty=False), a log of the same form."""
    from mpajax._reproduce import rig_attempts, rig_log

    path = rig_log("exp16", tmp_path, duration=5.0, pty=True)
    log = load_log(path)
    assert log.complete and log.end["reason"] == "completed" and len(log) >= 500
    assert log.meta["preset"] == "exp16" and log.meta["port"].startswith("/dev/")
    runs = rig_attempts(path)
    assert 1 <= len(runs) <= 3 and not runs[-1]["degraded"]
    assert rig_log("exp16", tmp_path, duration=5.0, pty=True) == path  # cached: no second run
    assert rig_attempts(path) == runs
    quick = rig_log("exp16", tmp_path, duration=5.0, pty=False)
    qlog = load_log(quick)
    assert quick != path and qlog.meta["source"] == "mpajax.rig.virtual_log" and qlog.complete
    assert abs(len(qlog) - len(log)) <= 2 and qlog.meta["params"] == log.meta["params"]
    assert rig_attempts(quick) == [{"vented": 0, "vent_events": 0, "vented_share": 0.0, "degraded": False}]
