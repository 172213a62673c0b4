"""CRC-16/CCITT-FALSE, the frame check of the rig protocol (hardware/PROTOCOL.md).

poly 0x1021, init 0xFFFF, no reflection, no final XOR; check value over b"123456789" = 0x29B1.
The standard library's ``binascii.crc_hqx`` is this CRC (the one of BinHex 4, MSB first, no final XOR)
with the initial value as its second argument; it runs in C. The firmware's rig_protocol.c computes the
same (both sides pin it by the check value).
"""

from __future__ import annotations

from binascii import crc_hqx

__all__ = ["crc16", "CRC16_CHECK"]

CRC16_CHECK = 0x29B1  # crc16(b"123456789")


def crc16(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE of ``data`` (pass ``crc`` to continue a running checksum)."""
    return crc_hqx(data, crc)
