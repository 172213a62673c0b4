"""The rig's binary serial protocol (hardware/PROTOCOL.md is the reference; rig_protocol.c the C twin).

A frame on the wire is COBS(body) + 0x00, where body = type (u8) | seq (u16) | payload | crc (u16),
little-endian, and crc = CRC-16/CCITT-FALSE over type, seq and payload. The type byte carries the
protocol version in its high nibble. COBS leaves 0x00 only as the delimiter, so a receiver that lost
its place resynchronises at the next zero byte.

:class:`Decoder` splits a byte stream into frames and never raises: every chunk between delimiters
that is not a valid frame is dropped and counted by cause.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field

from cobs import cobs

from .crc import crc16

__all__ = [
    "VERSION", "HELLO", "SENSOR", "COMMAND", "HELLO_REQUEST", "WATCHDOG_MS", "SAMPLE_PERIOD_US",
    "FLAG_VENTED", "FLAG_CLAMPED", "FLAG_LATE", "FLAG_BOOT", "MAX_BODY",
    "Hello", "Sensor", "Command", "HelloRequest", "encode", "Decoder", "DecoderStats",
]

VERSION = 1
# Frame types (low nibble of the type byte).
HELLO, SENSOR, COMMAND, HELLO_REQUEST = 0x1, 0x2, 0x3, 0x4
WATCHDOG_MS = 200  # firmware vents (0 set-point) after this long without a valid command
SAMPLE_PERIOD_US = 10_000  # default sensor frame period, 100 Hz
# Sensor-frame flag bits.
FLAG_VENTED = 0x01  # set-points forced to 0 by the watchdog since the last command
FLAG_CLAMPED = 0x02  # the last command asked for more than the DAC's full scale
FLAG_LATE = 0x04  # the firmware missed its sample slot (loop overran)
FLAG_BOOT = 0x08  # first sensor frame after reset

_HEAD = struct.Struct("<BH")
_CRC = struct.Struct("<H")
MAX_BODY = 64  # longest valid body; longer chunks are overruns
_MAX_CHUNK = MAX_BODY + MAX_BODY // 254 + 2


@dataclass(frozen=True)
class Hello:
    """Rig -> PC on boot and on request: who the firmware is and how it runs."""

    fw_version: int = 0x0100
    sample_period_us: int = SAMPLE_PERIOD_US
    watchdog_ms: int = WATCHDOG_MS
    adc_max: int = 4092  # largest raw sensor count (4 x 10-bit conversions summed)
    dac_max: int = 1023  # largest set-point code (Timer1 10-bit PWM)
    reset_flags: int = 0  # AVR MCUSR at boot (power-on, external, brown-out, watchdog)
    TYPE = HELLO
    FMT = struct.Struct("<HHHHHB")


@dataclass(frozen=True)
class Sensor:
    """Rig -> PC every sample period: raw counts, the set-points in force and the firmware's state."""

    t_us: int  # firmware micros() at the sample, wraps at 2^32
    lc1: int  # load cell 1, raw counts
    lc2: int  # load cell 2
    pot: int  # potentiometer
    mon1: int  # regulator 1 monitor output
    mon2: int  # regulator 2 monitor output
    sp1: int = 0  # set-point code applied to regulator 1 at the sample
    sp2: int = 0
    ack: int = 0  # heartbeat of the last valid command received
    flags: int = 0
    rx_errors: int = 0  # bad frames the firmware received (saturates at 255)
    TYPE = SENSOR
    FMT = struct.Struct("<IHHHHHHHHBB")


@dataclass(frozen=True)
class Command:
    """PC -> rig: the two set-point codes and a heartbeat (the seq of the sensor frame it answers).

    Every valid command feeds the firmware's 200 ms watchdog.
    """

    sp1: int
    sp2: int
    heartbeat: int = 0
    TYPE = COMMAND
    FMT = struct.Struct("<HHH")


@dataclass(frozen=True)
class HelloRequest:
    """PC -> rig: answer with a hello frame (for boards the port open does not reset)."""

    TYPE = HELLO_REQUEST
    FMT = struct.Struct("<")


_KINDS = {k.TYPE: k for k in (Hello, Sensor, Command, HelloRequest)}


def encode(msg: Hello | Sensor | Command | HelloRequest, seq: int) -> bytes:
    """The wire bytes of one frame: COBS(type | seq | payload | crc) + 0x00.

    Raises ValueError for a field that does not fit its type (a non-finite or out-of-range value
    must never be turned into a set-point silently).
    """
    values = [getattr(msg, f) for f in msg.__dataclass_fields__]
    for name, v in zip(msg.__dataclass_fields__, values, strict=True):
        if isinstance(v, float) and not math.isfinite(v):
            raise ValueError(f"{type(msg).__name__}.{name} = {v!r}: frame fields must be finite integers")
    try:
        body = _HEAD.pack((VERSION << 4) | msg.TYPE, seq & 0xFFFF) + msg.FMT.pack(*values)
    except struct.error as e:
        raise ValueError(f"{type(msg).__name__}: a field is out of range or not an integer ({e})") from None
    return cobs.encode(body + _CRC.pack(crc16(body))) + b"\x00"


@dataclass
class DecoderStats:
    frames: int = 0  # valid frames decoded
    cobs_errors: int = 0  # chunk is not valid COBS (garbage, or a frame cut short)
    length_errors: int = 0  # decodes, but too short or the wrong length for its type (truncated)
    crc_errors: int = 0
    type_errors: int = 0  # unknown version or frame type
    overruns: int = 0  # no delimiter within the longest valid frame: bytes dropped to the next 0x00
    bytes_in: int = 0

    @property
    def bad(self) -> int:
        return self.cobs_errors + self.length_errors + self.crc_errors + self.type_errors + self.overruns


@dataclass
class Decoder:
    """Byte stream -> frames. ``feed(data)`` returns a list of (seq, message); it never raises."""

    stats: DecoderStats = field(default_factory=DecoderStats)
    _buf: bytearray = field(default_factory=bytearray)
    _skipping: bool = False  # inside an overrun: drop bytes up to the next delimiter

    def reset(self, resync: bool = False) -> None:
        """Forget any partial frame. With ``resync`` (after flushing the port's input, which may have
        cut a frame), also drop the bytes up to the next delimiter without counting them."""
        self._buf.clear()
        self._skipping = resync

    def feed(self, data: bytes) -> list[tuple[int, object]]:
        self.stats.bytes_in += len(data)
        out = []
        start = 0
        while True:
            end = data.find(b"\x00", start)
            piece = data[start:] if end < 0 else data[start:end]
            if not self._skipping:
                self._buf += piece
                if len(self._buf) > _MAX_CHUNK:
                    self.stats.overruns += 1
                    self._buf.clear()
                    self._skipping = True
            if end < 0:
                return out
            if self._skipping:
                self._skipping = False
            elif self._buf:
                msg = self._parse(bytes(self._buf))
                if msg is not None:
                    out.append(msg)
                self._buf.clear()
            start = end + 1

    def _parse(self, chunk: bytes):
        s = self.stats
        try:
            body = cobs.decode(chunk)
        except cobs.DecodeError:
            s.cobs_errors += 1
            return None
        if len(body) < _HEAD.size + _CRC.size:
            s.length_errors += 1
            return None
        payload, (crc,) = body[:-_CRC.size], _CRC.unpack(body[-_CRC.size:])
        if crc16(payload) != crc:
            s.crc_errors += 1
            return None
        type_byte, seq = _HEAD.unpack_from(payload)
        kind = _KINDS.get(type_byte & 0x0F)
        if type_byte >> 4 != VERSION or kind is None:
            s.type_errors += 1
            return None
        if len(payload) - _HEAD.size != kind.FMT.size:
            s.length_errors += 1
            return None
        s.frames += 1
        return seq, kind(*kind.FMT.unpack_from(payload, _HEAD.size))
