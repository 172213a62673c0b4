"""CRC-16/CCITT-FALSE, the frame check of the rig protocol (hardware/PROTOCOL.md).

poly 0x1021, init 0xFFFF, no reflection, no final XOR; check value over b"123456789" = 0x29B1.
The firmware's rig_protocol.c computes the same (both sides pin it by the check value).
"""

from __future__ import annotations

__all__ = ["crc16", "CRC16_CHECK"]

CRC16_CHECK = 0x29B1  # crc16(b"123456789")


def _table() -> tuple[int, ...]:
    out = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
        out.append(crc & 0xFFFF)
    return tuple(out)


_TABLE = _table()


def crc16(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE of ``data`` (pass ``crc`` to continue a running checksum)."""
    for b in data:
        crc = ((crc << 8) & 0xFFFF) ^ _TABLE[((crc >> 8) ^ b) & 0xFF]
    return crc
