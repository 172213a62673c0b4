"""Rig protocol: CRC variant, COBS, frame round trips, and a decoder that resynchronises and counts."""

import math

import numpy as np
import pytest
from cobs import cobs

from mpajax.rig.crc import CRC16_CHECK, crc16
from mpajax.rig.protocol import (
    Command,
    Decoder,
    Hello,
    HelloRequest,
    Sensor,
    encode,
)

# Also in hardware/firmware/test/test_protocol.c: the C encoder must give the same bytes.
SHARED_VECTOR = "0c12020104030201e803d00702080103fc0f0103ff03060305075bb400"
SHARED_SENSOR = Sensor(0x01020304, 1000, 2000, 2048, 0, 4092, 0, 1023, 0x0300, 0x05, 7)


def test_crc16_is_ccitt_false_by_its_check_value():
    assert crc16(b"123456789") == CRC16_CHECK == 0x29B1
    assert crc16(b"") == 0xFFFF
    assert crc16(b"6789", crc16(b"12345")) == 0x29B1  # running checksum


def _old_table():
    out = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
        out.append(crc & 0xFFFF)
    return tuple(out)


_OLD_TABLE = _old_table()


def _crc16_old(data: bytes, crc: int = 0xFFFF) -> int:
    """The hand-written table CRC that mpajax.rig.crc had before it used binascii.crc_hqx."""
    for b in data:
        crc = ((crc << 8) & 0xFFFF) ^ _OLD_TABLE[((crc >> 8) ^ b) & 0xFF]
    return crc


def test_crc16_equals_the_old_table_version_on_random_buffers():
    rng = np.random.default_rng(17)
    for n in [*range(0, 70), *rng.integers(70, 4096, size=30)]:
        data = rng.integers(0, 256, size=int(n), dtype=np.uint8).tobytes()
        init = int(rng.integers(0, 65536))
        assert crc16(data) == _crc16_old(data)
        assert crc16(data, init) == _crc16_old(data, init)


def test_shared_vector():
    assert encode(SHARED_SENSOR, 0x0102).hex() == SHARED_VECTOR
    assert Decoder().feed(bytes.fromhex(SHARED_VECTOR)) == [(0x0102, SHARED_SENSOR)]


def test_cobs_round_trip_and_no_zero_on_the_wire():
    rng = np.random.default_rng(0)
    for n in [0, 1, 253, 254, 255, 600, *rng.integers(0, 100, 200)]:
        data = bytes(rng.choice([0, 1, 2, 255, 7], size=int(n)))
        enc = cobs.encode(data)
        assert b"\x00" not in enc and cobs.decode(enc) == data


def _random_frames(rng, n):
    out = []
    for _ in range(n):
        k = rng.integers(4)
        if k == 0:
            msg = Sensor(int(rng.integers(2**32)), *(int(x) for x in rng.integers(0, 4093, 5)),
                         int(rng.integers(1024)), int(rng.integers(1024)), int(rng.integers(65536)),
                         int(rng.integers(256)), int(rng.integers(256)))
        elif k == 1:
            msg = Command(int(rng.integers(1024)), int(rng.integers(1024)), int(rng.integers(65536)))
        elif k == 2:
            msg = Hello(reset_flags=int(rng.integers(256)))
        else:
            msg = HelloRequest()
        out.append((int(rng.integers(65536)), msg))
    return out


def test_every_frame_type_round_trips_and_seq_wraps():
    frames = _random_frames(np.random.default_rng(1), 300) + [(0xFFFF, Command(1, 2, 3))]
    wire = b"".join(encode(m, s) for s, m in frames)
    dec = Decoder()
    assert dec.feed(wire) == frames
    assert dec.stats.frames == len(frames) and dec.stats.bad == 0
    assert Decoder().feed(encode(Command(0, 0), 0x1_0005))[0][0] == 5  # seq is 16 bits


def test_decoder_handles_byte_by_byte_and_split_feeds():
    frames = _random_frames(np.random.default_rng(2), 50)
    wire = b"".join(encode(m, s) for s, m in frames)
    dec = Decoder()
    got = [f for b in wire for f in dec.feed(bytes([b]))]
    assert got == frames


def test_garbage_truncated_and_bad_crc_are_skipped_and_counted():
    good = encode(Command(10, 20, 30), 1)
    bad_crc = bytearray(cobs.decode(good[:-1]))
    bad_crc[4] ^= 0xFF
    stream = (b"\x11\x22\x33\x44\x55\x00"  # garbage then a delimiter
              + good[:7] + b"\x00"  # a frame cut short
              + cobs.encode(bytes(bad_crc)) + b"\x00"  # bad CRC
              + b"\x00\x00"  # empty chunks are just delimiters
              + good)
    dec = Decoder()
    assert dec.feed(stream) == [(1, Command(10, 20, 30))]
    s = dec.stats
    assert s.bad == 3 and s.crc_errors >= 1 and s.frames == 1


def test_wrong_version_type_and_length_are_counted_by_cause():
    def frame(body: bytes) -> bytes:
        return cobs.encode(body + crc16(body).to_bytes(2, "little")) + b"\x00"

    dec = Decoder()
    out = dec.feed(frame(bytes([0x23, 0, 0]) + b"\x00" * 6)  # version 2
                   + frame(bytes([0x19, 0, 0]))  # unknown type 9
                   + frame(bytes([0x13, 0, 0]) + b"\x00" * 5)  # command payload one byte short
                   + b"\x01\x01\x00")  # decodes to 1 byte: too short for any frame
    assert out == []
    assert (dec.stats.type_errors, dec.stats.length_errors) == (2, 2)


def test_overrun_is_counted_once_and_the_next_frame_decodes():
    good = encode(Sensor(1, 2, 3, 4, 5, 6), 9)
    dec = Decoder()
    assert dec.feed(b"\x55" * 500 + good + good) == [(9, Sensor(1, 2, 3, 4, 5, 6))]
    assert dec.stats.overruns == 1 and dec.stats.bad == 1


def test_resync_property_random_garbage_never_raises_and_never_loses_a_good_frame():
    rng = np.random.default_rng(3)
    for trial in range(200):
        frames = _random_frames(rng, int(rng.integers(1, 20)))
        parts, n_good = [], 0
        for seq, msg in frames:
            junk = bytes(rng.integers(0, 256, size=int(rng.integers(0, 80)), dtype=np.uint8))
            parts += [junk, b"\x00", encode(msg, seq)]
            n_good += 1
        stream = b"".join(parts)
        dec = Decoder()
        cuts = np.sort(rng.integers(0, len(stream), size=5))
        got = []
        for a, b in zip([0, *cuts], [*cuts, len(stream)], strict=True):
            got += dec.feed(stream[a:b])
        # Every good frame survives, in order; garbage may (very rarely) contain an extra valid frame.
        it = iter(got)
        assert all(any(g == f for g in it) for f in frames), trial
        assert dec.stats.frames == len(got)


def test_decoder_never_raises_on_arbitrary_bytes():
    rng = np.random.default_rng(4)
    dec = Decoder()
    for _ in range(300):
        dec.feed(bytes(rng.integers(0, 256, size=int(rng.integers(0, 200)), dtype=np.uint8)))
    assert dec.stats.bytes_in > 0


def test_resync_reset_drops_the_first_partial_chunk_without_counting():
    good = encode(Command(1, 2, 3), 4)
    dec = Decoder()
    dec.reset(resync=True)
    assert dec.feed(good[5:] + good) == [(4, Command(1, 2, 3))]
    assert dec.stats.bad == 0


@pytest.mark.parametrize("value", [math.nan, math.inf, -1, 65536, 1.5])
def test_encode_refuses_values_that_do_not_fit(value):
    with pytest.raises(ValueError, match="Command"):
        encode(Command(value, 0), 0)
