"""One sample of the rig's loop, the same for the serial bridge and the in-process virtual-rig log maker.

``SampleStep.frame(seq, sensor)`` takes one decoded sensor frame and does everything the PC does with it
except the I/O: the sequence and clock checks (a duplicate or stale frame is dropped and counted, a frozen,
slow, fast or jumping clock or sequence is a fault), counts -> SI with the config's calibration, the
plausibility checks (counts at the ADC rails, tensions and angle outside the configured ranges), one
``controller_step`` (Eqs. 6-7), the set-point rules (quantise, then clamp to the largest DAC code at or
below ``safety.p_max``; a non-finite output is a fault) and the log row. ``mpajax.rig.bridge.run_bridge`` and
``mpajax.rig.virtual_log`` both call it, so the safety rules exist once. A fault latches: that frame
and every later one get zero set-points. Watchdog vents reported by the firmware are counted here too
(``vent_summary`` gives the same numbers from a log).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .._oscillator import controller_step
from .._params import Controller
from .config import P_REGULATOR_MAX_MPA, RigConfig
from .protocol import FLAG_BOOT, FLAG_VENTED, Hello, Sensor

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

__all__ = ["RigController", "SampleStep", "Sample", "setpoint_code", "sensor_fault", "hello_fault",
           "vented_mask", "vent_summary", "CLOCK_WINDOW", "CLOCK_RATIO"]

CLOCK_WINDOW = 10  # frames: the firmware clock over this many seq steps must match the sample period...
CLOCK_RATIO = 2.0  # ...to within this factor either way (a LATE resync or a frame sent late stays inside it)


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


def setpoint_code(p_pa, cfg: RigConfig) -> tuple[int, str | None]:
    """The DAC code for a controller pressure (Pa) and a fault message or None.

    Quantise first (nearest code), then clamp to [0, ``cfg.p_max_code``], the largest code whose set-point
    is at or below ``safety.p_max``: the command is never above p_max, whatever the calibration. A
    non-finite pressure gives code 0 and a fault. The clamp alone is not a fault (2A > p_max is warned
    about when a run starts).
    """
    p = float(p_pa)
    if not math.isfinite(p):
        return 0, f"controller output not finite ({p!r} Pa): commanded 0"
    return min(cfg.code_for(max(p, 0.0)), cfg.p_max_code), None


def sensor_fault(m: Sensor, cfg: RigConfig, f1: float, f2: float, theta: float) -> str | None:
    """A message if a load cell or the potentiometer is at an ADC rail (0 or adc.max_count: saturated,
    disconnected or shorted) or beyond it, or its value is outside the configured range, else None."""
    top = cfg["adc"]["max_count"]
    for name, c in (("load cell 1", m.lc1), ("load cell 2", m.lc2), ("potentiometer", m.pot)):
        if c <= 0 or c >= top:
            where = "at the rail" if c in (0, top) else f"beyond the ADC's full scale {top}"
            return (f"{name} reads {c} counts, {where} (saturated, disconnected or shorted; allowed 1 .. "
                    f"{top - 1}): stopped")
    s = cfg["safety"]
    for i, f in ((1, f1), (2, f2)):
        if not (math.isfinite(f) and s["tension_min"] <= f <= s["tension_max"]):
            return (f"load cell {i} reads {f:.1f} N, outside [safety.tension_min, safety.tension_max] = "
                    f"[{s['tension_min']:g}, {s['tension_max']:g}] N: stopped")
    if not (math.isfinite(theta) and s["theta_min"] <= theta <= s["theta_max"]):
        return (f"angle {theta:.3f} rad outside the safe range [{s['theta_min']:g}, {s['theta_max']:g}] rad: "
                "stopped")
    return None


def pressure_range_fault(i: int, p_meas: float, cfg: RigConfig) -> str | None:
    """A message if regulator ``i``'s monitor reads a pressure outside the sensor's range (0 .. 0.9 MPa, the
    ITV1050's monitor) by more than ``safety.pressure_tolerance`` (a disconnected or faulty monitor), else None."""
    tol = 1e6 * cfg["safety"]["pressure_tolerance"]
    top = 1e6 * P_REGULATOR_MAX_MPA
    if math.isfinite(p_meas) and -tol <= p_meas <= top + tol:
        return None
    return (f"regulator {i}'s monitor reads {p_meas / 1e3:.1f} kPa, outside its 0 .. {top / 1e3:.0f} kPa range by more "
            f"than safety.pressure_tolerance = {tol / 1e3:g} kPa (monitor disconnected or faulty): stopped")


def hello_fault(hello: Hello, cfg: RigConfig) -> str | None:
    """A message if the firmware's hello does not match the config (DAC and ADC full scale, sample period)."""
    if hello.dac_max != cfg["dac"]["max_code"]:
        return (f"the firmware's DAC full scale is {hello.dac_max} but the config's dac.max_code is "
                f"{cfg['dac']['max_code']}: fix the config before running")
    if hello.adc_max != cfg["adc"]["max_count"]:
        return (f"the firmware's ADC full scale is {hello.adc_max} but the config's adc.max_count is "
                f"{cfg['adc']['max_count']}: fix the config before running")
    period = 1e6 / cfg["timing"]["sample_rate"]
    if abs(hello.sample_period_us - period) > 0.01 * period:
        return (f"the firmware samples every {hello.sample_period_us} us but the config's timing.sample_rate "
                f"is {cfg['timing']['sample_rate']:g} Hz ({period:.0f} us): fix the config before running")
    return None


@dataclass
class Sample:
    """What one accepted frame gave: the log row, the two codes to send, and the fault (None if fine)."""

    row: dict
    codes: tuple[int, int]
    fault: str | None


class SampleStep:
    """The per-sample step of the rig's loop (module docstring); holds the controller and the counters.

    Sequence and clock rules, for a frame after the first (d = seq step mod 2^16, dus = clock step mod 2^32):
    a frame with the BOOT flag is a fault (the firmware restarted); else d = 0 is a duplicate and d >= 2^15
    a stale (older) frame: dropped and counted, nothing else changes. A new frame is a fault if more than
    ``timing.max_seq_gap`` frames were lost before it (d - 1), if its clock did not advance (dus = 0, or
    backwards: dus >= 2^31), if dus > ``timing.sensor_timeout``, or if over the last ``CLOCK_WINDOW`` seq
    steps the clock advanced less than 1/``CLOCK_RATIO`` or more than ``CLOCK_RATIO`` times the sample
    period per step (a clock frozen in small steps, or racing).
    A frame that fails them does not advance t or ``missed``.
    """

    def __init__(self, cfg: RigConfig, ctrl: Controller, *, step=controller_step):
        self.cfg = cfg
        self.ctl = RigController(ctrl, step=step)
        self.period_us = 1e6 / cfg["timing"]["sample_rate"]
        self.samples = self.missed = self.duplicates = self.stale = 0
        self.vented = self.vent_events = 0
        self.fault: str | None = None
        self._prev: tuple[int, int] | None = None  # (seq, t_us) of the last accepted frame
        self._us = 0  # firmware time since the first sample, us (integer: no drift from summing dt)
        self._steps = 0  # seq steps since the first sample
        self._window: deque = deque()  # (steps, us) of recent accepted frames
        self._commanded = False  # a frame without VENTED has been seen: from then on VENTED is a vent
        self._was_vented = False
        self._p_off_since: list[float | None] = [None, None]  # t at which each regulator went out of tolerance

    @property
    def t(self) -> float:
        return self._us / 1e6  # correctly rounded: the t of an exact schedule is exact

    def _sequence(self, seq: int, m: Sensor) -> tuple[str | None, int, int]:
        """(fault, seq steps, clock step in us) of a new frame; the counters are not touched."""
        cfg = self.cfg["timing"]
        pseq, pus = self._prev
        d = (seq - pseq) % 65536
        dus = (m.t_us - pus) % 2**32
        if d - 1 > cfg["max_seq_gap"]:
            return (f"sensor frame seq jumped from {pseq} to {seq}: {d - 1} frames missing at once (limit "
                    f"timing.max_seq_gap = {cfg['max_seq_gap']})"), d, dus
        if dus == 0 or dus >= 2**31:
            return (f"the sensor clock did not advance (t_us {pus} -> {m.t_us} from seq {pseq} to {seq}): "
                    "frozen or running backwards"), d, dus
        if dus * 1e-6 > cfg["sensor_timeout"]:
            return (f"sensor frames {dus * 1e-3:.0f} ms apart by the firmware clock (limit "
                    f"{cfg['sensor_timeout'] * 1e3:.0f} ms)"), d, dus
        steps, us = self._steps + d, self._us + dus
        while self._window and steps - self._window[0][0] > CLOCK_WINDOW:
            self._window.popleft()
        if self._window and steps - self._window[0][0] >= CLOCK_WINDOW // 2:
            s0, u0 = self._window[0]
            ratio = (us - u0) / ((steps - s0) * self.period_us)
            if not 1 / CLOCK_RATIO <= ratio <= CLOCK_RATIO:
                return (f"the sensor clock advanced {(us - u0) * 1e-3:.1f} ms over {steps - s0} frames, "
                        f"{ratio:.2g} x the {self.period_us * 1e-3:g} ms sample period (allowed "
                        f"{1 / CLOCK_RATIO:g} .. {CLOCK_RATIO:g} x): frozen, slow or racing"), d, dus
        return None, d, dus

    def frame(self, seq: int, m: Sensor, *, wall: float = 0.0, bad: int = 0) -> Sample | None:
        """Handle one sensor frame: None if it was dropped (duplicate or stale), else the Sample."""
        cfg = self.cfg
        dt = 0.0
        why = None
        if self._prev is not None and m.flags & FLAG_BOOT:  # whatever its seq: a restart starts a new seq space
            why = "the firmware restarted during the run (boot flag in a sensor frame)"
        elif self._prev is not None:
            d = (seq - self._prev[0]) % 65536
            if d == 0:
                self.duplicates += 1
                return None
            if d >= 32768:
                self.stale += 1
                return None
            why, d, dus = self._sequence(seq, m)
            if why is None:
                self.missed += d - 1
                self._us += dus
                self._steps += d
                dt = dus / 1e6
        if why is None:
            self._prev = (seq, m.t_us)
            self._window.append((self._steps, self._us))
        f1, f2 = cfg.tension(1, m.lc1), cfg.tension(2, m.lc2)
        theta = cfg.angle(m.pot)
        p_meas = (cfg.monitor_pressure(m.mon1), cfg.monitor_pressure(m.mon2))
        why = why or sensor_fault(m, cfg, f1, f2, theta) or self._pressure_fault(m, p_meas)
        phi1, phi2, P1, P2 = self.ctl.step(f1, f2, theta, dt)  # Eqs. 6-7
        (c1, w1), (c2, w2) = setpoint_code(P1, cfg), setpoint_code(P2, cfg)
        why = why or w1 or w2
        first = self.fault is None and why is not None
        if first:
            self.fault = why
        if self.fault is not None:
            c1 = c2 = 0
        self.samples += 1
        vent = bool(m.flags & FLAG_VENTED)
        if not vent:
            self._commanded = True
        elif self._commanded:
            self.vented += 1
            self.vent_events += not self._was_vented
        self._was_vented = vent
        row = dict(seq=seq, t=self.t, dt=dt, t_us=m.t_us, wall=wall, theta=theta, f1=f1, f2=f2,
                   p1_ctrl=float(P1), p2_ctrl=float(P2), p1_cmd=cfg.pressure_for(c1), p2_cmd=cfg.pressure_for(c2),
                   p1_meas=p_meas[0], p2_meas=p_meas[1],
                   phi1=float(phi1), phi2=float(phi2), lc1=m.lc1, lc2=m.lc2, pot=m.pot, mon1=m.mon1, mon2=m.mon2,
                   code1=c1, code2=c2, fw_sp1=m.sp1, fw_sp2=m.sp2, fw_flags=m.flags, missed=self.missed, bad=bad,
                   fault=self.fault is not None)
        return Sample(row, (c1, c2), why if first else None)

    def _pressure_fault(self, m: Sensor, p_meas: tuple[float, float]) -> str | None:
        """The monitor readings' plausibility: each within its sensor's range (``pressure_range_fault``), and
        not further than ``safety.pressure_tolerance`` from the set-point the firmware reports in force
        (``sp1``, ``sp2``: vents and clamping included) for longer than ``safety.pressure_error_time`` of rig
        time at a stretch. The regulator's own lag (about 0.1 s) stays far inside that; a leak, a burst MPA, a
        lost supply or a stuck regulator does not."""
        s = self.cfg["safety"]
        tol, hold = 1e6 * s["pressure_tolerance"], s["pressure_error_time"]
        for i, p, sp in ((1, p_meas[0], m.sp1), (2, p_meas[1], m.sp2)):
            why = pressure_range_fault(i, p, self.cfg)
            if why:
                return why
            want = self.cfg.pressure_for(sp)
            if abs(p - want) <= tol:
                self._p_off_since[i - 1] = None
                continue
            since = self._p_off_since[i - 1]
            if since is None:
                self._p_off_since[i - 1] = self.t
            elif self.t - since > hold:
                return (f"regulator {i} measures {p / 1e3:.1f} kPa against its set-point {want / 1e3:.1f} kPa, more "
                        f"than safety.pressure_tolerance = {tol / 1e3:g} kPa off for {self.t - since:.2f} s (limit "
                        f"safety.pressure_error_time = {hold:g} s): a leak, a burst MPA, no supply or a stuck "
                        "regulator: stopped")
        return None

    def counters(self) -> dict:
        """The run's counters and its vent summary (``vent_summary``'s keys)."""
        return {"samples": self.samples, "missed": self.missed, "duplicates": self.duplicates, "stale": self.stale,
                **_vent_dict(self.vented, self.vent_events, self.samples, self.cfg)}


def vented_mask(fw_flags) -> np.ndarray:
    """Samples the firmware reports vented by its command watchdog: VENTED after the first sample without
    it (from reset until the first command lands the firmware reports VENTED too; that is not a vent)."""
    flags = np.asarray(fw_flags).astype(np.int64)
    v = (flags & FLAG_VENTED) != 0
    ok = np.flatnonzero(~v)
    if ok.size == 0:
        return np.zeros(v.shape, bool)
    v[: ok[0]] = False
    return v


def _vent_dict(vented: int, events: int, samples: int, cfg: RigConfig) -> dict:
    limit = cfg["safety"]["max_vented_share"]
    share = vented / samples if samples else 0.0
    degraded = share > limit
    why = (f"{vented} of {samples} samples ({100 * share:.1f} %) vented by the firmware's watchdog in {events} "
           f"vent(s), more than safety.max_vented_share = {100 * limit:g} %: the bridge's commands came "
           "late, so the run is not the controller's" if degraded else None)
    return {"vented": vented, "vent_events": events, "vented_share": share, "degraded": degraded,
            "degraded_why": why}


def vent_summary(fw_flags: ArrayLike, cfg: RigConfig) -> dict:
    """From a log's ``fw_flags``: vented samples, vent events, their share, and whether the run is degraded
    (share > ``safety.max_vented_share``) with the reason. The bridge's live counters give the same."""
    v = vented_mask(fw_flags)
    events = int(np.sum(v[1:] & ~v[:-1]) + (v[0] if v.size else 0))
    return _vent_dict(int(v.sum()), events, int(v.size), cfg)
