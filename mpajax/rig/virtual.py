"""The virtual rig: the Arduino firmware and the physical plant behind a pseudo-terminal.

Plant: the mechanics of ``plant_vector_field`` (Eqs. 1-5, the simulator's own code, in float64 Python floats)
with each MPA's pressure following its regulator set-point through a first-order lag,
P_i' = (P_set,i - P_i) / tau (tau = virtual.regulator_tau, 50 ms by default: the ITV1050 settles in
about 0.1 s), all four states integrated by fixed-step RK4 at virtual.plant_rate (1 kHz).
Firmware: the same protocol, a hello frame at boot and on request, sensor frames at timing.sample_rate
with the counts quantised as the firmware sums 4 ADC conversions (plus Gaussian noise), and the 200 ms
watchdog that vents (0 set-point) when no valid command arrives.

Rig time runs ``speed`` times faster than the wall clock; commands are applied at the rig time they
arrive. Fault injection: garbage bursts, truncated frames, dropped frames, a stall (no more frames), and
the lies and failures of ``FaultPlan`` (duplicates, stale frames, a frozen clock, a seq jump, a load cell at
its rail, a leaking MPA).
"""

from __future__ import annotations

import errno
import gc
import json
import math
import os
import select
import time
import tty
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np

from .._dynamics import plant_vector_field
from .._params import Params, host_params
from .config import RigConfig
from .protocol import (
    FLAG_BOOT,
    FLAG_CLAMPED,
    FLAG_VENTED,
    WATCHDOG_MS,
    Command,
    Decoder,
    Hello,
    HelloRequest,
    Sensor,
    encode,
)

__all__ = ["Plant", "VirtualFirmware", "VirtualRig", "FaultPlan", "open_pty", "attribute_snapshot"]


def _plain(params: Params) -> Params:
    """The same parameters with every numeric leaf a Python float (NumPy dispatch, no JAX at run time)."""
    return host_params(params)[0]


def attribute_snapshot(params: Params) -> SimpleNamespace:
    """A read-only stand-in for ``params`` with every field and property of its three modules as a plain
    attribute. The physics functions only read attributes, so they give bit-identical results on it
    (a test checks), faster: equinox's attribute lookup would dominate the plant's step."""
    def flat(mod):
        d = {f: getattr(mod, f) for f in mod.__dataclass_fields__}
        for cls in type(mod).__mro__:
            d.update({k: getattr(mod, k) for k, v in vars(cls).items() if isinstance(v, property) and k not in d})
        # NumPy scalars (a property computed in NumPy) as Python floats: the same values, and the plant's
        # float arithmetic stays in Python floats (_xp.SCALAR)
        return SimpleNamespace(**{k: float(v) if isinstance(v, np.floating) else v for k, v in d.items()})

    return SimpleNamespace(pendulum=flat(params.pendulum), mpa=flat(params.mpa), controller=flat(params.controller))


class Plant:
    """Pendulum + MPAs (``plant_vector_field``) + regulator lag, fixed-step RK4. State: theta (rad),
    theta' (rad/s), P1, P2 (Pa, in the MPAs)."""

    def __init__(self, params: Params, tau: float, rate: float):
        self.params, self.coeffs = host_params(params)  # S1..S4 once, not per call
        self._p = attribute_snapshot(self.params)
        self.tau = float(tau)
        self.h = 1.0 / float(rate)
        self.y = (0.0, 0.0, 0.0, 0.0)
        self.resets = 0

    def _f(self, y, u1, u2):
        th_d, th_dd, _, _ = plant_vector_field(y[0], y[1], y[2], y[3], self._p, self.coeffs)  # Eqs. 1-5
        return float(th_d), float(th_dd), (u1 - y[2]) / self.tau, (u2 - y[3]) / self.tau  # regulator lag

    def step(self, u1: float, u2: float) -> None:
        """One RK4 step of h with the set-points (Pa) held."""
        h, y = self.h, self.y
        k1 = self._f(y, u1, u2)
        k2 = self._f(tuple(a + 0.5 * h * b for a, b in zip(y, k1, strict=True)), u1, u2)
        k3 = self._f(tuple(a + 0.5 * h * b for a, b in zip(y, k2, strict=True)), u1, u2)
        k4 = self._f(tuple(a + h * b for a, b in zip(y, k3, strict=True)), u1, u2)
        y = tuple(a + h / 6.0 * (b + 2 * c + 2 * d + e) for a, b, c, d, e in zip(y, k1, k2, k3, k4, strict=True))
        if not all(math.isfinite(v) for v in y) or abs(y[0]) > math.pi:
            y = (0.0, 0.0, 0.0, 0.0)  # the model left its domain: put the pendulum back at rest
            self.resets += 1
        self.y = y

    def tensions(self) -> tuple[float, float]:
        _, _, f1, f2 = plant_vector_field(*self.y, self._p, self.coeffs)
        return float(f1), float(f2)


class VirtualFirmware:
    """What the Uno sketch does with commands and its watchdog (rig_firmware.ino), in rig time (s)."""

    def __init__(self, dac_max: int, watchdog_s: float = WATCHDOG_MS / 1000):
        self.dac_max = dac_max
        self.watchdog_s = watchdog_s
        self.sp = [0, 0]
        self.ack = 0
        self.last_cmd: float | None = None
        self.flags = FLAG_BOOT | FLAG_VENTED
        self.vents = 0

    def command(self, t: float, cmd: Command) -> None:
        clamped = cmd.sp1 > self.dac_max or cmd.sp2 > self.dac_max
        self.sp = [min(cmd.sp1, self.dac_max), min(cmd.sp2, self.dac_max)]
        self.ack = cmd.heartbeat
        self.last_cmd = t
        self.flags = (self.flags & ~(FLAG_VENTED | FLAG_CLAMPED)) | (FLAG_CLAMPED if clamped else 0)

    def tick(self, t: float) -> None:
        """The watchdog: no valid command for watchdog_s -> both set-points 0."""
        if self.last_cmd is not None and t - self.last_cmd >= self.watchdog_s and not self.flags & FLAG_VENTED:
            self.sp = [0, 0]
            self.flags |= FLAG_VENTED
            self.vents += 1


# The faults' sizes: what a lying sender does, chosen so the bridge's checks must catch each one.
SEQ_JUMP = 30000  # a forward seq jump, far beyond any count of frames lost in transit
STALE_LAG = 10  # a stale frame is the one sent this many frames earlier, again, bit for bit
MAX_INJECTED_RECORDS = 10000  # Stats.injected keeps the first this many faults (a long run stays small)
MAX_LATE_S = 0.05  # s: a sample slot this far behind the wall clock re-anchors the schedule instead of bursting


@dataclass
class FaultPlan:
    garbage: float = 0.0  # probability per sensor frame of a garbage burst (then a delimiter) before it
    truncate: float = 0.0  # probability per sensor frame of a cut-short copy (then a delimiter) before it
    drop: float = 0.0  # probability per sensor frame that it is not sent (its seq is used up)
    stall_after: float | None = None  # s of rig time after the first command: then no more frames are sent
    # A lying sender (the bridge must drop, or fault and vent):
    duplicate: float = 0.0  # probability per sensor frame that it is sent twice (bit-identical)
    stale: float = 0.0  # probability per sensor frame that the frame sent STALE_LAG before it is sent again first
    freeze_after: float | None = None  # s after the first command: t_us stops advancing (frames keep coming)
    seq_jump_after: float | None = None  # s after the first command: seq jumps forward by SEQ_JUMP, once
    rail_after: float | None = None  # s after the first command: load cell 1 reads 0 counts (disconnected)
    leak_after: float | None = None  # s after the first command: MPA 1 loses its pressure (a leak, a burst MPA
    # or no supply): its regulator drives it towards 0 whatever the set-point; the monitor reads what is there
    # Faults are injected only once a client drives the rig (after its first command), so that a test
    # can account for each one.


@dataclass
class Stats:
    frames_sent: int = 0
    dropped: int = 0
    garbage_bursts: int = 0
    truncated: int = 0
    duplicates: int = 0
    stale: int = 0
    tx_overflow: int = 0
    hellos: int = 0
    commands: int = 0
    rx_bad: int = 0
    vents: int = 0
    late: int = 0
    plant_resets: int = 0
    stalled: bool = False
    t_rig: float = 0.0
    max_sp: list = field(default_factory=lambda: [0, 0])
    sp_final: list = field(default_factory=lambda: [0, 0])  # set-point codes in force when serving ended
    injected: list = field(default_factory=list)  # [seq of the frame it preceded, kind], the first
    # MAX_INJECTED_RECORDS


def open_pty() -> tuple[int, int, str]:
    """A raw pseudo-terminal: (master fd, slave fd, slave path). The slave stays open here so the
    line settings persist and writes never fail with EIO between clients."""
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    return master, slave, os.ttyname(slave)


class VirtualRig:
    def __init__(self, params: Params, config: RigConfig, *, speed: float = 1.0, seed: int = 0,
                 faults: FaultPlan | None = None, record=None, micros_start: int = 0):
        v, t, a = config["virtual"], config["timing"], config["adc"]
        self.cfg = config
        self.plant = Plant(params, v["regulator_tau"], v["plant_rate"])
        self.rate = v["plant_rate"]
        self.frame_ticks = max(1, round(v["plant_rate"] / t["sample_rate"]))
        self.speed = float(speed)
        self.rng = np.random.default_rng(seed)
        self.faults = faults or FaultPlan()
        self.fw = VirtualFirmware(config["dac"]["max_code"])
        self.hello = Hello(sample_period_us=round(1e6 * self.frame_ticks / self.rate), adc_max=a["max_count"],
                           dac_max=config["dac"]["max_code"], reset_flags=0x01)
        self.record = record  # text file: one line per valid command received
        self.micros_start = int(micros_start)
        self.decoder = Decoder()
        self.stats = Stats()
        self.tick = 0
        self.seq = 0
        self.tx_seq_hello = 0
        self.t_first_cmd: float | None = None
        self._recent: list[bytes] = []  # the last STALE_LAG frames (for stale copies)
        self._frozen_us: int | None = None
        self._jumped = False

    # -- the plant and sensors ---------------------------------------------------------------
    def _advance(self, target_tick: int) -> None:
        while self.tick < target_tick:
            self.fw.tick(self.tick / self.rate)
            u1, u2 = (self.cfg.pressure_for(c) for c in self.fw.sp)
            if self._after(self.faults.leak_after):
                u1 = 0.0
            self.plant.step(u1, u2)
            self.tick += 1

    def _counts(self, value: float, noise: float) -> int:
        c = value + (self.rng.normal(0.0, noise) if noise > 0 else 0.0)
        return int(min(max(round(c), 0), self.cfg["adc"]["max_count"]))

    def sensor_frame(self) -> Sensor:
        cfg, v = self.cfg, self.cfg["virtual"]
        theta, _, p1, p2 = self.plant.y
        f1, f2 = self.plant.tensions()
        lc = [self._counts(f / cfg[f"load_cell_{i}"]["newton_per_count"] + cfg[f"load_cell_{i}"]["zero_count"],
                           v["load_cell_noise"]) for i, f in ((1, f1), (2, f2))]
        pot = cfg["potentiometer"]
        r, a = cfg["regulator"], cfg["adc"]
        mon = [self._counts((p / 1e6 / r["monitor_mpa_per_volt"] + r["monitor_zero_volt"]) / a["volts_per_count"],
                            v["monitor_noise"]) for p in (p1, p2)]
        t_us = (self.micros_start + round(self.tick * 1e6 / self.rate)) % 2**32
        if self._after(self.faults.freeze_after):
            self._frozen_us = t_us if self._frozen_us is None else self._frozen_us
            t_us = self._frozen_us
        if self._after(self.faults.rail_after):
            lc[0] = 0
        flags = self.fw.flags
        self.fw.flags &= ~FLAG_BOOT
        return Sensor(t_us, lc[0], lc[1], self._counts(theta / pot["rad_per_count"] + pot["zero_count"],
                                                       v["pot_noise"]), mon[0], mon[1], self.fw.sp[0],
                      self.fw.sp[1], self.fw.ack, flags, min(self.decoder.stats.bad, 255))

    def _after(self, s: float | None) -> bool:
        """Whether ``s`` s of rig time have passed since the first command (a fault's start)."""
        return s is not None and self.t_first_cmd is not None and self.tick / self.rate - self.t_first_cmd >= s

    # -- the wire ------------------------------------------------------------------------------
    def _write(self, fd: int, data: bytes) -> None:
        try:
            n = os.write(fd, data)
            if n < len(data):
                self.stats.tx_overflow += 1  # the UART would lose these bytes too
        except BlockingIOError:
            self.stats.tx_overflow += 1
        except OSError as e:
            if e.errno != errno.EIO:
                raise

    def _frame_bytes(self) -> bytes:
        """The bytes sent at a sample slot (with any injected faults), and the seq used up."""
        f, rng, st = self.faults, self.rng, self.stats
        if self._after(f.seq_jump_after) and not self._jumped:
            self._jumped = True
            self.seq = (self.seq + SEQ_JUMP) & 0xFFFF
            st.injected.append([self.seq, "seq_jump"])
        seq = self.seq
        wire = encode(self.sensor_frame(), seq)
        self.seq = (seq + 1) & 0xFFFF
        out = b""
        active = self.t_first_cmd is not None

        def note(kind):
            if len(st.injected) < MAX_INJECTED_RECORDS:
                st.injected.append([seq, kind])

        if active and f.garbage and rng.random() < f.garbage:
            # Non-zero random bytes then a delimiter: exactly one bad chunk, the real frame stays intact.
            out += bytes(rng.integers(1, 256, size=int(rng.integers(1, 40)), dtype=np.uint8)) + b"\x00"
            st.garbage_bursts += 1
            note("garbage")
        if active and f.truncate and rng.random() < f.truncate:
            out += wire[:int(rng.integers(1, len(wire) - 1))] + b"\x00"
            st.truncated += 1
            note("truncate")
        if active and f.stale and len(self._recent) == STALE_LAG and rng.random() < f.stale:
            out += self._recent[0]  # the frame of seq - STALE_LAG again, bit for bit
            st.stale += 1
            note("stale")
        if active and f.drop and rng.random() < f.drop:
            st.dropped += 1
            note("drop")
        else:
            out += wire
            st.frames_sent += 1
            if active and f.duplicate and rng.random() < f.duplicate:
                out += wire
                st.duplicates += 1
                note("duplicate")
        self._recent = [*self._recent[-(STALE_LAG - 1):], wire]
        return out

    def _on_bytes(self, fd: int, data: bytes, t_now_tick: int) -> None:
        for seq, msg in self.decoder.feed(data):
            if isinstance(msg, Command):
                self._advance(t_now_tick)
                if self.t_first_cmd is None:
                    self.t_first_cmd = self.tick / self.rate
                self.fw.command(self.tick / self.rate, msg)
                self.stats.commands += 1
                self.stats.max_sp = [max(self.stats.max_sp[0], msg.sp1), max(self.stats.max_sp[1], msg.sp2)]
                if self.record is not None:
                    self.record.write(f"{self.tick / self.rate!r},{seq},{msg.sp1},{msg.sp2},{msg.heartbeat}\n")
                    self.record.flush()
            elif isinstance(msg, HelloRequest):
                self._send_hello(fd)

    def _send_hello(self, fd: int) -> None:
        self._write(fd, encode(self.hello, self.tx_seq_hello))
        self.tx_seq_hello += 1
        self.stats.hellos += 1

    def serve(self, fd: int, should_stop=lambda: False) -> Stats:
        """Play the rig on ``fd`` (the pty master) until ``should_stop()`` or KeyboardInterrupt."""
        # Full collections (tens of ms with JAX imported) stay out of the real-time loop: what exists now is
        # frozen, so the loop's collections scan only its own objects. Not collected first: in a large
        # process (a test worker holding millions of JAX objects) a full collection takes seconds and, from a
        # thread, stops every other thread as long (a bridge in that process missed its 3 s hello).
        gc.freeze()
        try:
            return self._serve(fd, should_stop)
        finally:
            gc.unfreeze()

    def _serve(self, fd: int, should_stop) -> Stats:
        st = self.stats
        ticks_per_wall = self.rate * self.speed
        w0 = time.monotonic()
        frame_tick = 0
        self._send_hello(fd)  # the boot hello
        try:
            while not should_stop():
                now = time.monotonic()
                due = w0 + frame_tick / ticks_per_wall
                if now >= due:
                    if now - due > MAX_LATE_S:  # fell behind (a loaded machine): re-anchor, do not burst
                        w0 += now - due
                        st.late += 1
                    self._advance(frame_tick)
                    stall = (self.faults.stall_after is not None and self.t_first_cmd is not None
                             and self.tick / self.rate - self.t_first_cmd >= self.faults.stall_after)
                    st.stalled = st.stalled or stall
                    if not stall:
                        self._write(fd, self._frame_bytes())
                    frame_tick += self.frame_ticks
                    # As the firmware's receive interrupt does: commands are taken at every sample even while
                    # the loop is behind its schedule, so a starved rig still feeds its watchdog and starts its
                    # faults on time.
                    self._receive(fd, 0.0, frame_tick, ticks_per_wall, w0)
                    continue
                if self._receive(fd, due - now, frame_tick, ticks_per_wall, w0) == "no client":
                    time.sleep(max(0.0, due - time.monotonic()))
        except KeyboardInterrupt:
            pass
        self._drain(fd, frame_tick, ticks_per_wall, w0)
        st.rx_bad = self.decoder.stats.bad
        st.vents = self.fw.vents
        st.plant_resets = self.plant.resets
        st.t_rig = self.tick / self.rate
        st.sp_final = list(self.fw.sp)
        return st

    def _receive(self, fd: int, timeout: float, frame_tick: int, ticks_per_wall: float, w0: float) -> str:
        """Read what the client sent within ``timeout`` s and act on it: "read", "idle" or "no client"."""
        if not select.select([fd], [], [], timeout)[0]:
            return "idle"
        try:
            data = os.read(fd, 4096)
        except BlockingIOError:
            return "idle"
        except OSError as e:  # EIO: no client has the port open
            if e.errno != errno.EIO:
                raise
            return "no client"
        if not data:
            return "idle"
        t_tick = min(int((time.monotonic() - w0) * ticks_per_wall), frame_tick)
        self._on_bytes(fd, data, max(t_tick, self.tick))
        return "read"

    def _drain(self, fd: int, frame_tick: int, ticks_per_wall: float, w0: float) -> None:
        """Take the commands already on the wire when serving stops (a client's last zero commands), as the
        firmware would have before its next sample."""
        try:
            while self._receive(fd, 0.0, frame_tick, ticks_per_wall, w0) == "read":
                pass
        except (OSError, KeyboardInterrupt):
            return

    def stats_json(self) -> str:
        return json.dumps(vars(self.stats))
