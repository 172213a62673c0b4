"""The serial bridge: sensor frames in, Eqs. 6-7 in float64 NumPy, set-points out, every sample logged.

The loop is paced by the firmware's sensor frames; dt comes from their timestamps. Each frame goes through
``sample.SampleStep`` (sequence and clock checks, counts -> SI, plausibility checks, one ``controller_step``,
the set-point rules, the log row); the loop writes the row, then the command. Any fault, the end of the run,
a stop request (every catchable signal that would end the process, through ``StopRequest``; Ctrl-C) or any
exception: zero pressure is commanded first, then the stop is logged; the caller closes the port.
"""

from __future__ import annotations

import gc
import math
import signal
import sys
import time
from dataclasses import dataclass, field

from .._oscillator import controller_step
from .._params import Params
from .config import RigConfig
from .protocol import Command, Decoder, Hello, HelloRequest, Sensor, encode
from .runlog import LogError, RunLog
from .sample import RigController, SampleStep, hello_fault

__all__ = ["RigController", "BridgeResult", "BridgeError", "StopRequest", "run_bridge", "open_port",
           "wait_for_hello", "command_zero", "stop_signals", "signal_name", "NOT_STOP_SIGNALS"]

# Signals a stop handler does not take: SIGKILL and SIGSTOP cannot be caught; the CPU's own faults (SIGSEGV,
# SIGBUS, SIGILL, SIGFPE) would run the faulting instruction again after a handler returns; the rest do not
# end a process by default (ignored, or a job-control stop).
NOT_STOP_SIGNALS = ("SIGKILL", "SIGSTOP", "SIGSEGV", "SIGBUS", "SIGILL", "SIGFPE", "SIGCHLD", "SIGCONT", "SIGURG",
                    "SIGWINCH", "SIGTSTP", "SIGTTIN", "SIGTTOU")


def stop_signals() -> list[int]:
    """Every signal that ``StopRequest`` takes: each one this platform has whose default action ends the
    process (terminate or core dump; the real-time signals too), less ``NOT_STOP_SIGNALS``. That includes
    SIGPIPE and SIGXFSZ, which Python ignores (so that a write fails instead): a reader of stdout or stderr
    that goes away, or ``kill -PIPE``, stops the run as any other signal does."""
    if not hasattr(signal, "valid_signals"):
        return [s for s in (getattr(signal, "SIGINT", None), getattr(signal, "SIGTERM", None)) if s is not None]
    skip = {int(getattr(signal, n)) for n in NOT_STOP_SIGNALS if hasattr(signal, n)}
    return sorted(int(s) for s in signal.valid_signals() if int(s) not in skip)


def signal_name(signum: int) -> str:
    """``SIGTERM``; a real-time signal as ``SIGRTMIN+3``."""
    try:
        return signal.Signals(signum).name
    except ValueError:
        lo = getattr(signal, "SIGRTMIN", None)
        return f"SIGRTMIN+{signum - lo}" if lo is not None and signum > lo else f"signal {signum}"


class BridgeError(RuntimeError):
    """The bridge could not start (no hello frame): one line saying why."""


class StopRequest:
    """A stop asked for from outside the loop (a signal): the loop polls ``signum`` at every read (at most
    10 ms apart) and stops as it would on Ctrl-C, commanding zero first. ``install`` routes every signal of
    ``stop_signals()`` here (main thread only), also one the parent set to be ignored (``nohup``: a hang-up
    still stops the run, safely), and returns a function that puts the previous handlers back.

    A flag, not an exception raised from the handler: an exception could land between a log row and its
    command, or inside the zero commands; the flag is only read where stopping is clean. Later signals
    while stopping are recorded and ignored, so a second Ctrl-C cannot cut the zero commands short."""

    def __init__(self):
        self.signum: int | None = None

    def __call__(self, signum, frame=None) -> None:
        if self.signum is None:
            self.signum = signum

    @property
    def name(self) -> str | None:
        return None if self.signum is None else signal_name(self.signum)

    def install(self):
        import threading

        if threading.current_thread() is not threading.main_thread():  # only the main thread may; the
            return lambda: None  # loop still stops on KeyboardInterrupt and commands zero on every exit
        old = {}
        for s in stop_signals():
            try:
                old[s] = signal.signal(s, self)
            except (OSError, ValueError, RuntimeError):  # one this platform or Python does not let us take
                pass

        def restore():
            for s, h in old.items():
                signal.signal(s, h if h is not None else signal.SIG_DFL)

        return restore


@dataclass
class BridgeResult:
    reason: str  # "completed", "fault", "interrupted"
    fault: str | None
    samples: int
    counters: dict = field(default_factory=dict)
    zero_confirmed: bool = False
    signal: str | None = None  # the signal that stopped the run ("SIGTERM"), None for Ctrl-C or no signal
    signum: int | None = None  # its number

    @property
    def exit_code(self) -> int:
        if self.reason == "interrupted" and self.signum is not None:
            return 128 + self.signum  # the shell's convention: 143 for SIGTERM
        return {"completed": 0, "fault": 1, "interrupted": 130}[self.reason]


def open_port(port: str, config: RigConfig):
    """Open the serial port (pyserial). Raises OSError-derived serial.SerialException on failure."""
    import serial

    timeout = min(0.01, config["timing"]["sensor_timeout"] / 4)
    return serial.Serial(port, baudrate=config["serial"]["baudrate"], timeout=timeout, write_timeout=0.5)


def wait_for_hello(ser, config: RigConfig, clock=time.monotonic, stop: StopRequest | None = None) -> Hello:
    """Wait for the firmware's hello (opening the port resets an Uno), then flush the input.

    If none came by ``hello_request_after`` s, ask for one every 0.25 s (boards that do not reset,
    and the virtual rig). Raises BridgeError after ``hello_timeout`` s, or at once on a stop request.
    """
    s = config["serial"]
    dec = Decoder()
    start = clock()
    next_request = start + s["hello_request_after"]
    seq = 0
    while clock() - start < s["hello_timeout"]:
        if stop is not None and stop.signum is not None:
            raise BridgeError(f"stopped by {stop.name} while waiting for the hello frame")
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
        self._put(("\r" + text + "\x1b[K") if self.tty else text + "\n")

    def done(self):
        if self.stream is not None and self.tty:
            self._put("\n")

    def _put(self, text):
        try:
            self.stream.write(text)
            self.stream.flush()
        except (OSError, ValueError):  # stderr is gone (a closed pipe, a hung-up terminal): not a fault of
            self.stream = None  # the run; the signal that usually comes with it (SIGPIPE, SIGHUP) stops it


def run_bridge(ser, config: RigConfig, params: Params, duration: float, log: RunLog, *,
               hello: Hello | None = None, step=controller_step, status=sys.stderr,
               clock=time.monotonic, stop: StopRequest | None = None) -> BridgeResult:
    """Run the control loop on an open port until ``duration`` s of rig time, a fault, a stop request or
    Ctrl-C. Whatever ends it (an exception too), zero pressure is commanded before anything is logged.

    The port is left open; the caller closes it (after this function has commanded zero).
    """
    cfg = config
    ss = SampleStep(cfg, params.controller, step=step)
    dec = Decoder()
    dec.reset(resync=True)  # the flush may have cut a frame: start at the next delimiter
    t_max = cfg["timing"]["sensor_timeout"]
    bar = _Status(status)
    # The full garbage collections of a process that has imported JAX take tens of ms: freeze what exists
    # now so that the loop's collections only scan the loop's own objects (unfrozen at the end). Not collected
    # first: in a large process (a test worker) that takes seconds, and stops the process's other threads.
    gc.freeze()
    try:
        return _run_loop(ser, cfg, duration, log, ss, dec, t_max, bar, hello, clock, stop)
    finally:
        gc.unfreeze()


def _run_loop(ser, cfg, duration, log, ss, dec, t_max, bar, hello, clock, stop) -> BridgeResult:
    tx = 0
    fault = None
    reason = "completed"
    confirmed = False
    try:
        ser.reset_input_buffer()  # then start from fresh frames, not a backlog from the time spent here
        last_rx = t_start = clock()
        if hello is not None:
            fault = hello_fault(hello, cfg)
        while fault is None:
            if stop is not None and stop.signum is not None:
                reason = "interrupted"
                break
            data = ser.read(max(1, ser.in_waiting))
            for seq, msg in dec.feed(data):
                if not isinstance(msg, Sensor):
                    continue
                s = ss.frame(seq, msg, wall=clock() - t_start, bad=dec.stats.bad)
                if s is None:  # a duplicate or stale frame: dropped, counted, and it does not count as news
                    continue
                fault = s.fault
                # Row first, then the command: a killed bridge never leaves a command on the wire without its row.
                log.row(**s.row)
                ser.write(encode(Command(*s.codes, seq), tx))
                tx += 1
                # After handling: time the bridge spent on a batch is not silence of the rig.
                last_rx = clock()
                r = s.row
                bar.show(last_rx, f"t {r['t']:7.2f} s  theta {r['theta']:+.3f} rad  f {r['f1']:6.1f} {r['f2']:6.1f} N  "
                                  f"P {r['p1_cmd'] / 1e6:.3f} {r['p2_cmd'] / 1e6:.3f} MPa  "
                                  f"phi {r['phi1'] - r['phi2']:+.3f} rad  frames {dec.stats.frames} "
                                  f"bad {dec.stats.bad} missed {ss.missed} vented {ss.vented}")
                if fault is not None or ss.t >= duration:
                    break
            if fault is None and ss.t >= duration:
                break
            if fault is None and clock() - last_rx > t_max:
                dropped = ss.duplicates + ss.stale
                fault = f"no sensor frame for {t_max * 1e3:.0f} ms" + (
                    f" ({dropped} duplicate or stale frames dropped)" if dropped else "")
    except KeyboardInterrupt:
        reason = "interrupted"
    except LogError as e:  # the run log cannot be written (full disk, file too large): no row, no command
        fault = str(e)
    except OSError as e:  # serial.SerialException is an OSError
        fault = f"serial port error: {e}"
    except Exception as e:  # any other failure is a fault too: zero pressure before it propagates as a result
        fault = f"internal error: {type(e).__name__}: {e}"
    finally:
        # First of all, whatever happened above: zero pressure.
        confirmed = command_zero(ser, dec, tx)
    if fault is not None:
        reason = "fault"
    signum = stop.signum if stop is not None and reason == "interrupted" else None
    sig = None if signum is None else signal_name(signum)
    counters = {**ss.counters(), "commands": tx, **vars(dec.stats), "bad": dec.stats.bad}
    try:
        if fault is not None:
            log.event("fault", t=ss.t, message=fault)
        log.event("stop", reason=reason, signal=sig, zero_confirmed=confirmed, t=ss.t)
    except (OSError, ValueError):
        pass  # the log is gone (disk full, closed): the zero commands went out regardless
    vent = f" vented {ss.vented}" + (" DEGRADED" if counters["degraded"] else "")
    bar.show(clock(), f"t {ss.t:7.2f} s  stopped ({reason}{': ' + fault if fault else ''}); "
                      f"frames {dec.stats.frames} bad {dec.stats.bad} missed {ss.missed}{vent}", force=True)
    bar.done()
    return BridgeResult(reason, fault, ss.samples, counters, confirmed, sig, signum)


def command_zero(ser, dec: Decoder, seq: int, repeats: int = 3, confirm_s: float = 1.0) -> bool:
    """Send zero set-points (a few times, in case one is lost), wait for them to leave, and report
    whether a sensor frame then showed both regulators at 0 (waiting up to ``confirm_s`` s of wall time:
    on a loaded machine the next frames can take a while to be read). Never raises."""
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
