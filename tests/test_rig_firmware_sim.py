"""Firmware in the loop: the real AVR binary on simavr's ATmega328P, spoken to with mpajax.rig.protocol.

hardware/firmware/sim/rig_sim.c runs build/avr/rig_firmware.elf at 16 MHz with UART0 on its stdin/stdout and
A0..A4 held at fixed millivolts. Every time below is simulated time (the firmware's own micros() stamps), so
the assertions do not depend on how fast the host runs the simulation. The expectations are
hardware/PROTOCOL.md's, not the firmware's source.
"""

import os
import select
import shutil
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from cobs import cobs

from mpajax.cli import main
from mpajax.rig.config import make_config
from mpajax.rig.protocol import (
    FLAG_BOOT,
    FLAG_CLAMPED,
    FLAG_LATE,
    FLAG_VENTED,
    SAMPLE_PERIOD_US,
    WATCHDOG_MS,
    Command,
    Decoder,
    Hello,
    HelloRequest,
    Sensor,
    encode,
)
from mpajax.rig.runlog import load_log
from mpajax.rig.sample import vented_mask
from mpajax.rig.virtual import open_pty

FIRMWARE = Path(__file__).resolve().parents[1] / "hardware" / "firmware"
ADC_MV = (0, 1234, 2500, 3777, 5000)  # A0..A4 = lc1, lc2, pot, mon1, mon2; distinct, so a swap shows
PERIOD = SAMPLE_PERIOD_US
WD_US = WATCHDOG_MS * 1000
JITTER_US = 50  # loop iteration + micros()'s 4 us steps; the measured spread is +-8 us


def _missing():
    if shutil.which("make") is None or shutil.which("gcc") is None:
        return "gcc and make are needed"
    if shutil.which("avr-gcc") is None or not Path("/usr/share/arduino/Arduino.mk").exists():
        return "gcc-avr, avr-libc, arduino-core-avr and arduino-mk are needed for the AVR build"
    if not Path("/usr/include/simavr/sim_avr.h").exists() and (shutil.which("pkg-config") is None or subprocess.run(
            ["pkg-config", "--exists", "simavr"], capture_output=True).returncode != 0):
        return "libsimavr-dev (simavr headers and library) is needed for the firmware-in-the-loop harness"
    return None


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    """Build the firmware and the harness once; return (harness, elf)."""
    reason = _missing()
    if reason:
        pytest.skip(reason)
    build = tmp_path_factory.mktemp("fwsim")
    r = subprocess.run(["make", "-C", str(FIRMWARE), "sim", f"BUILD={build}"], capture_output=True, text=True,
                       timeout=180)
    assert r.returncode == 0, (r.stdout + r.stderr)[-3000:]
    return build / "rig_sim", build / "avr" / "rig_firmware.elf"


class Rig:
    """One simulated Uno behind a pipe pair. ``frames`` keeps every (seq, message) received, in order."""

    def __init__(self, sim, adc=ADC_MV, ms=5000):
        harness, elf = sim
        self.p = subprocess.Popen([str(harness), "--adc", ",".join(map(str, adc)), "--ms", str(ms), str(elf)],
                                  stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, bufsize=0)
        self.dec = Decoder()
        self.frames = []
        self._pos = 0  # until() searches from here
        self._seq = 0

    def send(self, msg):
        self.p.stdin.write(encode(msg, self._seq))
        self._seq += 1

    def until(self, pred, timeout=15.0):
        """The first frame after the last one returned that satisfies pred, reading as needed. The wall
        timeout only guards against a hang."""
        deadline = time.monotonic() + timeout
        while True:
            for i in range(self._pos, len(self.frames)):
                if pred(self.frames[i][1]):
                    self._pos = i + 1
                    return self.frames[i]
            left = deadline - time.monotonic()
            assert left > 0, f"no matching frame; last: {self.frames[-3:]}"
            if select.select([self.p.stdout], [], [], left)[0]:
                data = os.read(self.p.stdout.fileno(), 65536)
                assert data, "harness exited: " + self.p.stderr.read().decode()
                self.frames += self.dec.feed(data)

    def sensor_after(self, t_us):
        return self.until(lambda m: isinstance(m, Sensor) and m.t_us > t_us)

    def close(self):
        """EOF on stdin (communicate closes it) ends the run; kill only a harness that does not stop."""
        try:
            self.p.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            self.p.kill()
            self.p.communicate()


@pytest.fixture
def rig(sim):
    rigs = []

    def start(**kw):
        rigs.append(Rig(sim, **kw))
        return rigs[-1]

    yield start
    for r in rigs:
        r.close()


def _flip_a_bit(wire):
    """One payload bit flipped and re-stuffed: valid COBS, bad CRC (CRC-16 detects every 1-bit error)."""
    body = bytearray(cobs.decode(wire[:-1]))
    body[4] ^= 0x10
    return cobs.encode(bytes(body)) + b"\x00"


def _sensors(frames):
    return [(s, m) for s, m in frames if isinstance(m, Sensor)]


def test_boot_hello_then_sensor_frames_and_hello_request(rig):
    r = rig()
    r.until(lambda m: isinstance(m, Sensor) and not m.flags & FLAG_BOOT)
    seq, hello = r.frames[0]
    assert seq == 0 and isinstance(hello, Hello)  # the first frame after reset, seq from 0
    assert (hello.fw_version, hello.sample_period_us, hello.watchdog_ms, hello.adc_max, hello.dac_max) == (
        0x0100, 10000, 200, 4092, 1023)
    assert hello.reset_flags == 1  # MCUSR: power-on
    (s1, first), (s2, second) = _sensors(r.frames)[:2]
    assert (s1, s2) == (1, 2)
    assert first.flags == FLAG_BOOT | FLAG_VENTED and second.flags == FLAG_VENTED  # nothing commanded yet
    assert (first.sp1, first.sp2, first.ack, first.rx_errors) == (0, 0, 0, 0)
    t = second.t_us
    r.send(HelloRequest())
    r.until(lambda m: isinstance(m, Hello))
    r.sensor_after(t + 3 * PERIOD)
    assert [s for s, _ in r.frames] == list(range(len(r.frames)))  # one seq space for every frame sent
    assert [m for _, m in r.frames].count(hello) == 2 and r.dec.stats.bad == 0


def test_sensor_frames_every_10_ms_with_the_adc_counts(sim):
    """A scripted run: stdin at EOF at once, --linger keeps the simulation going 1 s after it."""
    harness, elf = sim
    t0 = time.monotonic()
    out = subprocess.run([str(harness), "--adc", ",".join(map(str, ADC_MV)), "--linger", "1000", str(elf)],
                         stdin=subprocess.DEVNULL, capture_output=True, timeout=60)
    wall = time.monotonic() - t0
    assert out.returncode == 0, out.stderr.decode()
    dec = Decoder()
    sensors = [m for _, m in _sensors(dec.feed(out.stdout))]
    assert dec.stats.bad == 0
    assert len(sensors) in (100, 101)  # 1 s of simulated time, then the run stops
    t = [s.t_us for s in sensors]
    assert all(abs(b - a - PERIOD) <= JITTER_US for a, b in zip(t, t[1:], strict=False))
    assert all(abs(tk - t[1] - (k - 1) * PERIOD) <= JITTER_US for k, tk in enumerate(t[1:], 1))  # no drift
    assert not any(s.flags & FLAG_LATE for s in sensors)
    for s in sensors:
        counts = (s.lc1, s.lc2, s.pot, s.mon1, s.mon2)
        for c, mv in zip(counts, ADC_MV, strict=True):
            assert abs(c - 4 * round(mv / 5000 * 1023)) <= 4, (counts, ADC_MV)  # sum of 4 conversions, +-1 LSB
            assert c % 4 == 0  # a constant input converts 4 times to the same code
    assert sensors[0].mon2 == 4092  # 5 V reads full scale, the hello's adc_max
    print(f"1 s simulated in {wall:.2f} s wall")


def test_commands_are_applied_clamped_and_acked(rig):
    r = rig()
    seq, _ = r.until(lambda m: isinstance(m, Sensor))
    expected = []
    for sp1, sp2, want, clamped in [(300, 700, (300, 700), False), (2000, 1023, (1023, 1023), True),
                                    (0, 1024, (0, 1023), True), (512, 1, (512, 1), False)]:
        r.send(Command(sp1, sp2, seq))
        seq, s = r.until(lambda m, hb=seq: isinstance(m, Sensor) and m.ack == hb)
        assert (s.sp1, s.sp2) == want
        assert s.flags & (FLAG_VENTED | FLAG_CLAMPED) == (FLAG_CLAMPED if clamped else 0)
        expected.append(s.ack)
    sensors = _sensors(r.frames)
    acks = [m.ack for _, m in sensors]
    assert [a for i, a in enumerate(acks) if i == 0 or a != acks[i - 1]] == [0, *expected]  # echoes, in order
    assert [q for q, _ in r.frames] == list(range(len(r.frames)))
    assert all(m.rx_errors == 0 for _, m in sensors)


def test_watchdog_vents_200_ms_after_the_last_command(rig):
    r = rig()
    seq, _ = r.until(lambda m: isinstance(m, Sensor))
    r.send(Command(400, 600, seq))
    _, applied = r.until(lambda m: isinstance(m, Sensor) and m.ack == seq)
    _, vented = r.until(lambda m: isinstance(m, Sensor) and m.flags & FLAG_VENTED)  # the first: all after applied
    assert WD_US - PERIOD - JITTER_US <= vented.t_us - applied.t_us <= WD_US + PERIOD + JITTER_US
    assert (vented.sp1, vented.sp2, vented.ack) == (0, 0, seq)
    held = [m for _, m in _sensors(r.frames) if applied.t_us <= m.t_us < vented.t_us]
    assert len(held) >= 18 and all((m.sp1, m.sp2, m.flags) == (400, 600, 0) for m in held)
    later = r.sensor_after(vented.t_us + 5 * PERIOD)[1]  # stays vented without commands
    assert (later.sp1, later.sp2, later.flags & FLAG_VENTED) == (0, 0, FLAG_VENTED)
    r.send(Command(10, 20, 77))  # the next command ends the vent
    s = r.until(lambda m: isinstance(m, Sensor) and m.ack == 77)[1]
    assert (s.sp1, s.sp2, s.flags) == (10, 20, 0)


def test_garbled_frames_are_counted_not_applied_and_do_not_feed_the_watchdog(rig):
    """A good command, then 9 bad frames spread over the next ~180 ms. The spacing is line time, not host
    time: 200 zero bytes (empty chunks, ignored) take ~19 ms at 115200 baud, so the timing holds however
    slowly the host runs the harness. A receiver that took any bad frame for a heartbeat would vent late."""
    r = rig()
    seq, _ = r.until(lambda m: isinstance(m, Sensor))
    bad = [_flip_a_bit(encode(Command(900, 900, 4242), 0)), b"\x13\x37\xff\x01\x02\x00",  # bad CRC, garbage,
           encode(Command(900, 900, 4243), 1)[:-4] + b"\x00"]  # and a command cut short
    r.p.stdin.write(encode(Command(100, 200, seq), 0) + b"".join(b"\x00" * 200 + bad[i % 3] for i in range(9)))
    _, applied = r.until(lambda m: isinstance(m, Sensor) and m.ack == seq)
    r.until(lambda m: isinstance(m, Sensor) and m.flags & FLAG_VENTED)
    after = [m for _, m in _sensors(r.frames) if m.t_us >= applied.t_us]
    vented = next(m for m in after if m.flags & FLAG_VENTED)
    assert WD_US - PERIOD - JITTER_US <= vented.t_us - applied.t_us <= WD_US + PERIOD + JITTER_US
    held = [m for m in after if m.t_us < vented.t_us]
    assert all((m.sp1, m.sp2, m.ack, m.flags) == (100, 200, seq, 0) for m in held)
    errors = [m.rx_errors for m in held]
    assert errors == sorted(errors) and set(errors) == set(range(10)) and vented.rx_errors == 9  # each once
    r.send(Command(5, 6, 99))  # the receiver resynchronised: the next good frame is taken
    s = r.until(lambda m: isinstance(m, Sensor) and m.ack == 99)[1]
    assert (s.sp1, s.sp2, s.rx_errors, s.flags) == (5, 6, 9, 0)


def test_a_burst_of_commands_arrives_without_a_lost_byte(rig):
    """1300 bytes at once, ~120 ms of line time at 115200 baud: the harness paces them by simavr's XON/XOFF,
    as the USB-serial chip paces the real line, and the firmware keeps up with back-to-back frames."""
    r = rig()
    r.until(lambda m: isinstance(m, Sensor))
    r.p.stdin.write(b"".join(encode(Command(k, 1023 - k, 1000 + k), k) for k in range(100)))
    _, last = r.until(lambda m: isinstance(m, Sensor) and m.ack == 1099)
    assert (last.sp1, last.sp2, last.rx_errors, last.flags) == (99, 924, 0, 0)
    acks = [m.ack for _, m in _sensors(r.frames) if m.ack]
    assert acks == sorted(acks) and len(acks) >= 12  # one sample every 10 ms while the burst arrives
    assert all((m.sp1, m.sp2) == (m.ack - 1000, 2023 - m.ack) for _, m in _sensors(r.frames) if m.ack)


def _timer1_reports(log):
    """(ms, registers) of each `rig_sim: timer1` line."""
    out = []
    for line in log.splitlines():
        if line.startswith("rig_sim: timer1 "):
            head, regs = line[len("rig_sim: timer1 "):].split(": ", 1)
            f = regs.split()
            out.append((float(head), {f[i]: int(f[i + 1], 0) for i in range(0, len(f), 2)}))
    return out


def test_set_points_drive_timer1_pwm_as_wiring_md_says(sim):
    """The PWM behind the regulators' 0-5 V (hardware/WIRING.md): Timer1 in mode 3 (10-bit phase-correct,
    TOP 1023), non-inverting on OC1A (D9) and OC1B (D10), no prescaler, both pins outputs, OCR1x = the
    set-points. simavr does not drive the OC1x pins in this mode, so the registers are read, and the waveform
    follows from the datasheet: duty OCR1x / 1023 at 16 MHz / (2 x 1023) = 7.82 kHz, WIRING.md's 7.8 kHz."""
    harness, elf = sim
    script = encode(Command(300, 700, 1), 0) + b"\x00" * 1200 + encode(Command(1023, 0, 2), 1)  # 2nd at ~105 ms
    out = subprocess.run([str(harness), "--adc", ",".join(map(str, ADC_MV)), "--timer1", "--linger", "450",
                          str(elf)], input=script, capture_output=True, timeout=60)
    assert out.returncode == 0, out.stderr.decode()
    reports = _timer1_reports(out.stderr.decode())
    assert [ms for ms, _ in reports] == [100.0, 200.0, 300.0, 400.0, 500.0]  # linger: 450 ms after the input
    for _, r in reports:
        wgm = (r["TCCR1B"] >> 3 & 3) << 2 | r["TCCR1A"] & 3
        assert wgm == 3, f"Timer1 mode {wgm}, not 3 (phase-correct 10 bit)"
        assert (r["TCCR1A"] >> 6, r["TCCR1A"] >> 4 & 3) == (2, 2), "OC1A/OC1B not non-inverting"
        assert r["TCCR1B"] & 7 == 1, "Timer1 prescaler is not 1"
        assert r["DDRB"] & 0b110 == 0b110, "D9/D10 (PB1/PB2) are not outputs"
    assert 16e6 / (2 * 1023) == pytest.approx(7.8e3, rel=3e-3)
    # 100 ms: the first command; 200 and 300 ms: the second (1023 = constant high); 400 ms: vented by the
    # command watchdog 200 ms after it (constant low)
    assert [(r["OCR1A"], r["OCR1B"]) for _, r in reports] == [(300, 700), (1023, 0), (1023, 0), (0, 0), (0, 0)]


def _hang_and_reset(log):
    """The simulated ms of the harness's --hang-at and of the reset that ended it, from its stderr."""
    assert "rig_sim: reset at" in log, "the hardware watchdog never reset the hung CPU:\n" + log
    return tuple(float(log.split(f"rig_sim: {w} at ", 1)[1].split(" ms", 1)[0]) for w in ("hang", "reset"))


def test_a_hung_loop_is_reset_by_the_hardware_watchdog_and_boots_vented(sim):
    """--hang-at sends the CPU into a jump-to-self 150 ms in, with set-points (400, 600) applied (the 200 ms
    command watchdog has not vented yet). The AVR watchdog (WDTO_250MS: 256 ms on its 128 kHz clock) must
    reset the MCU, which boots with MCUSR = watchdog, set-points 0 and VENTED, and then keeps running (after a
    watchdog reset the part restarts the watchdog at 16 ms: a slow start-up would reset again and again)."""
    harness, elf = sim
    out = subprocess.run([str(harness), "--adc", ",".join(map(str, ADC_MV)), "--linger", "1500", "--hang-at",
                          "150", str(elf)], input=encode(Command(400, 600, 31), 0), capture_output=True, timeout=60)
    assert out.returncode == 0, out.stderr.decode()
    log = out.stderr.decode()
    hang, reset = _hang_and_reset(log)
    assert 250.0 <= reset - hang <= 260.0, log
    dec = Decoder()
    frames = dec.feed(out.stdout)
    assert dec.stats.bad == 0
    hellos = [i for i, (_, m) in enumerate(frames) if isinstance(m, Hello)]
    assert len(hellos) == 2, "one boot at power-on, one after the watchdog reset, no reset loop"
    first, second = frames[hellos[0]][1], frames[hellos[1]][1]
    assert (first.reset_flags, second.reset_flags) == (1, 8)  # MCUSR: power-on, then watchdog (WDRF)
    before = [m for _, m in _sensors(frames[:hellos[1]])]
    assert before[-1].t_us < 150_000 and (before[-1].sp1, before[-1].sp2, before[-1].ack) == (400, 600, 31)
    assert before[-1].flags == 0  # held, not yet vented by the command watchdog
    after = _sensors(frames[hellos[1]:])
    assert frames[hellos[1]][0] == 0 and [s for s, _ in after[:3]] == [1, 2, 3]  # a fresh seq space
    s0 = after[0][1]
    assert s0.flags == FLAG_BOOT | FLAG_VENTED and (s0.sp1, s0.sp2, s0.ack) == (0, 0, 0)
    assert all((m.sp1, m.sp2) == (0, 0) and m.flags & FLAG_VENTED for _, m in after)
    t = [m.t_us for _, m in after]
    assert t[-1] > (1500.0 - reset) * 1000 - 2 * PERIOD  # ran on to the end of the linger (1.5 s after EOF)
    assert all(abs(b - a - PERIOD) <= JITTER_US for a, b in zip(t, t[1:], strict=False))


FW_ADC = (2700, 2600, 2500, 1000, 1000)  # ~96 N and ~54 N, theta ~0, both regulators at 0 MPa


def _bridge_on_firmware(sim, tmp_path, duration, *harness_args, until=lambda msgs: False, kill_after_rows=None):
    """`mpajax rig` (in-process) on a pty whose other end is the harness, paced to the wall clock. Returns
    the bridge's exit code, its log, every message the firmware sent after the bridge let go (read until
    ``until(messages)`` or 5 s), and the harness's stderr. ``kill_after_rows``: (rows, signal) sends the
    signal to this process once the log has that many rows, as `kill` would."""
    harness, elf = sim
    master, slave, port = open_pty()
    p = subprocess.Popen([str(harness), "--adc", ",".join(map(str, FW_ADC)), "--realtime", "--ms", "60000",
                          "--linger", "50", *harness_args, str(elf)], stdin=master, stdout=master,
                         stderr=subprocess.PIPE)
    os.close(master)
    try:
        log_path = tmp_path / "fw.csv"
        cfg_path = tmp_path / "rig.toml"  # a 0.5 s sensor watchdog, as in test_rig_e2e's exp16 run: on shared CI
        cfg_path.write_text("[timing]\nsensor_timeout = 0.5\n"  # cores 100 ms of wall time can pass unscheduled
                            # No plant: the monitors read a fixed 0 MPa whatever is commanded, which the
                            # pressure-tracking check would (rightly) stop after 1 s.
                            "[safety]\npressure_error_time = 3600.0\n")
        done = threading.Event()
        if kill_after_rows is not None:
            def kill():
                deadline = time.monotonic() + 120
                while time.monotonic() < deadline and not done.is_set() and (
                        not log_path.exists() or log_path.read_text().count("\n") < kill_after_rows[0]):
                    time.sleep(0.02)
                if not done.is_set():
                    os.kill(os.getpid(), kill_after_rows[1])

            threading.Thread(target=kill, daemon=True).start()
        try:
            rc = main(["rig", "--port", port, "--preset", "exp16", "--duration", str(duration), "--log",
                       str(log_path), "--config", str(cfg_path), "--quiet"])
        finally:
            done.set()
        dec, after = Decoder(), []
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and not until(after):
            if select.select([slave], [], [], 0.5)[0]:
                after += [m for _, m in dec.feed(os.read(slave, 4096))]
    finally:
        os.close(slave)  # the harness reads EOF (EIO) on its master and stops after --linger
        try:
            _, err = p.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
            _, err = p.communicate()
    assert p.returncode == 0, err.decode()[-2000:]
    return rc, load_log(log_path), after, err.decode()


def test_the_bridge_runs_the_real_firmware_on_a_pty(sim, tmp_path):
    """`mpajax rig` against the firmware binary instead of the virtual rig: the harness, paced to the wall
    clock (--realtime), serves the pty the bridge opens. No plant: the sensors read fixed voltages, so this is
    the protocol and timing path with the real firmware, and the controller sees constant inputs."""
    rc, log, after, _ = _bridge_on_firmware(sim, tmp_path, 2, until=lambda msgs: any(
        isinstance(m, Sensor) and m.flags & FLAG_VENTED for m in msgs))
    assert rc == 0
    after = [m for m in after if isinstance(m, Sensor)]
    d = log.data
    assert log.complete and log.end["reason"] == "completed" and log.meta["hello"]["fw_version"] == 0x0100
    assert 200 <= len(d["seq"]) <= 202 and d["t"][-1] >= 2.0
    assert np.all(np.diff(d["seq"]) % 65536 == 1) and d["missed"][-1] == 0 and d["bad"][-1] == 0
    # dt is the firmware's own clock. A frame is late by the commands the loop handled first (measured up to
    # 120 us; more if a slow host let several queue up), and the schedule does not drift.
    late_us = (d["t"] - d["t"][0]) * 1e6 - np.arange(len(d["t"])) * PERIOD
    print(f"frame times against the 10 ms schedule: {late_us.min():+.0f} .. {late_us.max():+.0f} us")
    assert np.all(np.abs(late_us) <= 500)
    cfg = make_config()
    counts = [4 * (mv * 1023 // 5000) for mv in FW_ADC]  # simavr's conversion (docs/rig.md)
    np.testing.assert_array_equal(d["lc1"], counts[0])
    np.testing.assert_array_equal(d["pot"], counts[2])
    assert d["f1"][0] == pytest.approx(cfg.tension(1, counts[0])) and d["theta"][0] == pytest.approx(
        cfg.angle(counts[2]))
    assert np.all((d["code1"] >= 0) & (d["code1"] <= cfg.p_max_code))
    assert d["code1"].max() > 0 and d["code2"].max() > 0  # the controller did command pressure
    # The firmware applied what was sent, in order: outside its vents, the set-points it reports are the
    # bridge's codes of an earlier frame (the frame before, or a few back when the host was slow to schedule
    # the bridge), and they come in the order sent. Load-independent: a lag or a vent does not break it.
    j = 0
    for k in np.flatnonzero((d["fw_flags"] & FLAG_VENTED) == 0):
        while j < k and (d["code1"][j], d["code2"][j]) != (d["fw_sp1"][k], d["fw_sp2"][k]):
            j += 1
        assert j < k, f"sample {k}: the firmware reports {d['fw_sp1'][k]}, {d['fw_sp2'][k]}, not sent before it"
    # VENTED from boot until the first command lands (a frame or a few in). A vent later in the run (the
    # bridge starved for 200 ms on a loaded machine) is counted and reported by the bridge.
    boot = np.argmin((d["fw_flags"] & FLAG_VENTED) != 0)  # the first row without VENTED
    assert d["fw_flags"][0] & FLAG_VENTED and 1 <= boot <= 10 and not d["fw_flags"][boot] & FLAG_VENTED
    assert log.end["vented"] == vented_mask(d["fw_flags"]).sum()
    print(f"vented during the run: {log.end['vented']} samples")
    assert after and (after[0].sp1, after[0].sp2) == (0, 0), after[:3]
    vented = next(m for m in after if m.flags & FLAG_VENTED)
    assert all(not m.flags & FLAG_VENTED for m in after if m.t_us < vented.t_us)


def test_a_firmware_hang_mid_run_ends_the_run_and_the_watchdog_zeroes_the_valves(sim, tmp_path):
    """Both safety layers against the real binary: the firmware hangs 5 s in (simulated = wall time here)
    while the bridge is commanding pressure. The AVR watchdog resets it 256 ms later, to 0 V on both
    set-points; the bridge ends the run as a fault, on the restart's BOOT flag or on the silence (0.5 s
    here), and commands zero. No frame after the bridge let go shows a non-zero set-point."""
    rc, log, after, err = _bridge_on_firmware(sim, tmp_path, 30, "--hang-at", "5000", until=lambda msgs: sum(
        isinstance(m, Sensor) for m in msgs) >= 30)
    hang, reset = _hang_and_reset(err)
    assert 250.0 <= reset - hang <= 260.0, err
    assert rc == 1 and log.complete and log.end["reason"] == "fault", log.end
    fault = next(e for e in log.events if e["kind"] == "fault")["message"]
    print(f"bridge fault: {fault}")
    assert "restarted" in fault or "no sensor frame" in fault, fault
    d = log.data
    pre = d["t_us"] < hang * 1000  # the firmware's clock: rows from before the hang (a BOOT row may follow)
    assert pre.sum() >= 50 and np.all(pre[:-1])  # the bridge ran until the hang; at most one row after it
    assert d["fw_sp1"][pre].max() > 0  # pressure was commanded when the firmware hung
    if not pre[-1]:
        assert d["fw_flags"][-1] & FLAG_BOOT and (d["fw_sp1"][-1], d["fw_sp2"][-1]) == (0, 0)
    sensors = [m for m in after if isinstance(m, Sensor)]
    assert len(sensors) >= 30 and all((m.sp1, m.sp2) == (0, 0) for m in sensors)


def test_sigterm_to_the_bridge_zeroes_the_real_firmware_at_once(sim, tmp_path):
    """SIGTERM mid-run (what `kill`, `timeout` and service managers send): the bridge commands zero before
    it exits, so the real firmware's next frames show both set-points at 0 and ack 0, the heartbeat of the
    zero commands (so they came as commands, not from the 200 ms watchdog, which leaves ack alone), and the
    log's stop event names the signal."""
    rc, log, after, _ = _bridge_on_firmware(sim, tmp_path, 60, kill_after_rows=(150, signal.SIGTERM),
                                            until=lambda msgs: sum(isinstance(m, Sensor) for m in msgs) >= 5)
    assert rc == 128 + signal.SIGTERM
    assert log.complete and log.end["reason"] == "interrupted" and log.end["signal"] == "SIGTERM"
    assert log.events[-1]["kind"] == "stop" and log.events[-1]["signal"] == "SIGTERM"
    d = log.data
    assert d["code1"].max() > 0 and len(d["seq"]) < 1000  # it was commanding pressure, and stopped early
    sensors = [m for m in after if isinstance(m, Sensor)]
    assert sensors and all((m.sp1, m.sp2) == (0, 0) for m in sensors), sensors[:3]
    assert sensors[0].ack == 0 and d["seq"][-1] > 0  # zeroed by the bridge's zero commands
