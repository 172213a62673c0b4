"""The serial bridge: sensor frames in, Eqs. 6-7 in float64 NumPy, set-points out, every sample logged.

The loop is paced by the firmware's sensor frames; dt comes from their timestamps. Each sample:
counts -> SI with the config's calibration, the angle check, one ``controller_step`` (the same function
the simulator scans in JAX), the set-point safety rules, one command frame, one flushed log row.
Any fault, the end of the run, or Ctrl-C: zero pressure is commanded, then the port is closed.
"""

from __future__ import annotations

import gc
import math
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from .._oscillator import controller_step
from .._params import Controller, Params
from .config import RigConfig
from .protocol import FLAG_BOOT, Command, Decoder, Hello, HelloRequest, Sensor, encode
from .runlog import RunLog
from .safety import angle_fault, safe_setpoints

__all__ = ["RigController", "BridgeResult", "BridgeError", "run_bridge", "open_port", "wait_for_hello"]


class BridgeError(RuntimeError):
    """The bridge could not start (no hello frame): one line saying why."""


class RigController:
    """The rig's controller state (phi1, phi2) advanced by ``controller_step`` in float64 NumPy.

    Each sample k advances Eq. 6 over the interval dt_k that ended with it, using that sample's
    tensions and angle (held constant across the interval), then gives Eq. 7's pressures.
    """

    def __init__(self, ctrl: Controller, phi1: float | None = None, phi2: float = 0.0, step=controller_step):
        # Plain floats, so the namespace dispatch picks NumPy even if ctrl came from a JAX computation.
        self.ctrl = Controller(omega=float(ctrl.omega), sigma=float(ctrl.sigma), A=float(ctrl.A),
                               phi0=float(ctrl.phi0))
        self.phi1 = np.float64(self.ctrl.phi0 if phi1 is None else phi1)
        self.phi2 = np.float64(phi2)
        self._step = step

    def step(self, f1, f2, theta, dt):
        """Eqs. 6-7: returns (phi1, phi2, P1, P2) after the sample (P in Pa)."""
        phi1, phi2, P1, P2 = self._step(self.ctrl, self.phi1, self.phi2, np.float64(f1), np.float64(f2),
                                        np.float64(theta), np.float64(dt))
        self.phi1, self.phi2 = phi1, phi2
        return phi1, phi2, P1, P2


@dataclass
class BridgeResult:
    reason: str  # "completed", "fault", "interrupted"
    fault: str | None
    samples: int
    counters: dict = field(default_factory=dict)
    zero_confirmed: bool = False

    @property
    def exit_code(self) -> int:
        return {"completed": 0, "fault": 1, "interrupted": 130}[self.reason]


def open_port(port: str, config: RigConfig):
    """Open the serial port (pyserial). Raises OSError-derived serial.SerialException on failure."""
    import serial

    timeout = min(0.01, config["timing"]["sensor_timeout"] / 4)
    return serial.Serial(port, baudrate=config["serial"]["baudrate"], timeout=timeout, write_timeout=0.5)


def wait_for_hello(ser, config: RigConfig, clock=time.monotonic) -> Hello:
    """Wait for the firmware's hello (opening the port resets an Uno), then flush the input.

    If none came by ``hello_request_after`` s, ask for one every 0.25 s (boards that do not reset,
    and the virtual rig). Raises BridgeError after ``hello_timeout`` s.
    """
    s = config["serial"]
    dec = Decoder()
    start = clock()
    next_request = start + s["hello_request_after"]
    seq = 0
    while clock() - start < s["hello_timeout"]:
        for _, msg in dec.feed(ser.read(max(1, ser.in_waiting))):
            if isinstance(msg, Hello):
                ser.reset_input_buffer()
                return msg
        if clock() >= next_request:
            ser.write(encode(HelloRequest(), seq))
            seq += 1
            next_request = clock() + 0.25
    raise BridgeError(f"no hello frame from {ser.port} within {s['hello_timeout']:g} s: is the rig firmware "
                      "flashed and is this its port (or the path virtual-rig printed)?")


class _Status:
    """The live status line on stderr (rewritten in place on a terminal, one line a second otherwise)."""

    def __init__(self, stream):
        self.stream = stream
        self.tty = bool(stream) and hasattr(stream, "isatty") and stream.isatty()
        self.period = 0.25 if self.tty else 1.0
        self.last = -math.inf

    def show(self, now, text, force=False):
        if self.stream is None or (not force and now - self.last < self.period):
            return
        self.last = now
        self.stream.write(("\r" + text + "\x1b[K") if self.tty else text + "\n")
        self.stream.flush()

    def done(self):
        if self.stream is not None and self.tty:
            self.stream.write("\n")
            self.stream.flush()


def run_bridge(ser, config: RigConfig, params: Params, duration: float, log: RunLog, *,
               hello: Hello | None = None, step=controller_step, status=sys.stderr,
               clock=time.monotonic) -> BridgeResult:
    """Run the control loop on an open port until ``duration`` s of rig time, a fault, or Ctrl-C.

    The port is left open; the caller closes it (after this function has commanded zero).
    """
    cfg = config
    ctl = RigController(params.controller, step=step)
    dec = Decoder()
    dec.reset(resync=True)  # the flush may have cut a frame: start at the next delimiter
    p_max = cfg.p_max_pa
    t_max = cfg["timing"]["sensor_timeout"]
    th_lo, th_hi = cfg["safety"]["theta_min"], cfg["safety"]["theta_max"]
    bar = _Status(status)
    st = {"samples": 0, "missed": 0, "tx": 0, "t": 0.0, "us": 0, "prev_seq": None, "prev_us": None}
    fault = None
    reason = "completed"
    # The full garbage collections of a process that has imported JAX take tens of ms: freeze what exists
    # now so that the loop's collections only scan the loop's own objects.
    gc.collect()
    gc.freeze()
    ser.reset_input_buffer()  # then start from fresh frames, not a backlog from the time spent here
    last_rx = t_start = clock()
    if hello is not None and hello.dac_max != cfg["dac"]["max_code"]:
        fault = (f"the firmware's DAC full scale is {hello.dac_max} but the config's dac.max_code is "
                 f"{cfg['dac']['max_code']}: fix the config before running")

    def handle(seq: int, m: Sensor):
        nonlocal fault
        if st["prev_seq"] is None:
            dt = 0.0
        elif m.flags & FLAG_BOOT:
            fault = "the firmware restarted during the run (boot flag in a sensor frame)"
            dt = 0.0
        else:
            st["missed"] += (seq - st["prev_seq"] - 1) % 65536
            dus = (m.t_us - st["prev_us"]) % 2**32  # micros() wraps every 71.6 min
            st["us"] += dus
            dt = dus * 1e-6
            if dt > t_max:
                fault = f"sensor frames {dt * 1e3:.0f} ms apart by the firmware clock (limit {t_max * 1e3:.0f} ms)"
        st["prev_seq"], st["prev_us"] = seq, m.t_us
        st["t"] = st["us"] * 1e-6  # from the integer clock: no drift from summing dt
        f1, f2 = cfg.tension(1, m.lc1), cfg.tension(2, m.lc2)
        theta = cfg.angle(m.pot)
        pm1, pm2 = cfg.monitor_pressure(m.mon1), cfg.monitor_pressure(m.mon2)
        phi1, phi2, P1, P2 = ctl.step(f1, f2, theta, dt)  # Eqs. 6-7
        p1, p2, why = safe_setpoints(P1, P2, p_max)
        why = why or angle_fault(theta, th_lo, th_hi)
        if why is not None or fault is not None:
            fault = fault or why
            p1 = p2 = 0.0
        c1, c2 = cfg.code_for(p1), cfg.code_for(p2)
        st["samples"] += 1
        # Row first, then the command: a killed bridge never leaves a command on the wire without its row.
        log.row(seq=seq, t=st["t"], dt=dt, t_us=m.t_us, wall=clock() - t_start, theta=theta, f1=f1, f2=f2,
                p1_ctrl=P1, p2_ctrl=P2,
                p1_cmd=cfg.pressure_for(c1), p2_cmd=cfg.pressure_for(c2), p1_meas=pm1, p2_meas=pm2,
                phi1=phi1, phi2=phi2, lc1=m.lc1, lc2=m.lc2, pot=m.pot, mon1=m.mon1, mon2=m.mon2,
                code1=c1, code2=c2, fw_sp1=m.sp1, fw_sp2=m.sp2, fw_flags=m.flags, missed=st["missed"],
                bad=dec.stats.bad, fault=fault is not None)
        ser.write(encode(Command(c1, c2, seq), st["tx"]))
        st["tx"] += 1
        bar.show(clock(), f"t {st['t']:7.2f} s  theta {theta:+.3f} rad  f {f1:6.1f} {f2:6.1f} N  "
                          f"P {p1 / 1e6:.3f} {p2 / 1e6:.3f} MPa  phi {float(phi1 - phi2):+.3f} rad  "
                          f"frames {dec.stats.frames} bad {dec.stats.bad} missed {st['missed']}")

    try:
        while fault is None:
            data = ser.read(max(1, ser.in_waiting))
            for seq, msg in dec.feed(data):
                if isinstance(msg, Sensor):
                    handle(seq, msg)
                    # After handling: time the bridge spent on a batch is not silence of the rig.
                    last_rx = clock()
                    if fault is not None or st["t"] >= duration:
                        break
            if fault is None and st["t"] >= duration:
                break
            if fault is None and clock() - last_rx > t_max:
                fault = f"no sensor frame for {t_max * 1e3:.0f} ms"
    except KeyboardInterrupt:
        reason = "interrupted"
    except OSError as e:  # serial.SerialException is an OSError
        fault = f"serial port error: {e}"
    except Exception as e:  # any other failure is a fault too: zero pressure before it propagates as a result
        fault = f"internal error: {type(e).__name__}: {e}"
    if fault is not None:
        reason = "fault"
        log.event("fault", t=st["t"], message=fault)
    confirmed = command_zero(ser, dec, st["tx"])
    counters = {"samples": st["samples"], "missed": st["missed"], "commands": st["tx"],
                **{k: v for k, v in vars(dec.stats).items()}, "bad": dec.stats.bad}
    log.event("stop", reason=reason, zero_confirmed=confirmed)
    bar.show(clock(), f"t {st['t']:7.2f} s  stopped ({reason}{': ' + fault if fault else ''}); "
                      f"frames {dec.stats.frames} bad {dec.stats.bad} missed {st['missed']}", force=True)
    bar.done()
    return BridgeResult(reason, fault, st["samples"], counters, confirmed)


def command_zero(ser, dec: Decoder, seq: int, repeats: int = 3, confirm_s: float = 0.15) -> bool:
    """Send zero set-points (a few times, in case one is lost), wait for them to leave, and report
    whether a sensor frame then showed both regulators at 0. Never raises."""
    try:
        for i in range(repeats):
            ser.write(encode(Command(0, 0, 0), seq + i))
        ser.flush()
    except (OSError, ValueError):
        return False
    deadline = time.monotonic() + confirm_s
    try:
        while time.monotonic() < deadline:
            for _, m in dec.feed(ser.read(max(1, ser.in_waiting))):
                if isinstance(m, Sensor) and m.sp1 == 0 and m.sp2 == 0:
                    return True
    except (OSError, ValueError, KeyboardInterrupt):
        pass
    return False
