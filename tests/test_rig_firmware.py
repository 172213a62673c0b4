"""The firmware's portable C protocol core: host unit tests, agreement with the Python side, AVR build."""

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from cobs import cobs

from mpajax.rig.crc import crc16
from mpajax.rig.protocol import Command, Decoder, Hello, HelloRequest, Sensor, encode

FIRMWARE = Path(__file__).resolve().parents[1] / "hardware" / "firmware"
needs_gcc = pytest.mark.skipif(shutil.which("gcc") is None or shutil.which("make") is None,
                               reason="gcc and make are needed for the host build of the C core")


def _make(*targets, build):
    return subprocess.run(["make", "-C", str(FIRMWARE), *targets, f"BUILD={build}"], capture_output=True,
                          text=True, timeout=120)


@pytest.fixture(scope="module")
def frame_tool(tmp_path_factory):
    if shutil.which("gcc") is None or shutil.which("make") is None:
        pytest.skip("gcc and make are needed for the host build of the C core")
    build = tmp_path_factory.mktemp("fw")
    r = _make("tools", build=build)
    assert r.returncode == 0, r.stdout + r.stderr
    tool = build / "frame_tool"

    def run(*args):
        out = subprocess.run([str(tool), *map(str, args)], capture_output=True, text=True, timeout=30, check=True)
        return out.stdout.split("\n")[:-1]

    return run


@needs_gcc
def test_host_c_unit_tests_pass(tmp_path):
    r = _make("test", build=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    assert " 0 failures" in r.stdout


def test_c_crc_matches_python(frame_tool):
    assert frame_tool("crc", b"123456789".hex()) == ["29b1"]
    rng = np.random.default_rng(0)
    for n in (1, 7, 64, 300):
        data = bytes(rng.integers(0, 256, n, dtype=np.uint8))
        assert frame_tool("crc", data.hex()) == [f"{crc16(data):04x}"]


def _as_line(seq, m):
    if isinstance(m, Sensor):
        return "sensor " + " ".join(map(str, [seq, m.t_us, m.lc1, m.lc2, m.pot, m.mon1, m.mon2, m.sp1, m.sp2,
                                              m.ack, m.flags, m.rx_errors]))
    if isinstance(m, Command):
        return f"command {seq} {m.sp1} {m.sp2} {m.heartbeat}"
    if isinstance(m, Hello):
        return "hello " + " ".join(map(str, [seq, m.fw_version, m.sample_period_us, m.watchdog_ms, m.adc_max,
                                             m.dac_max, m.reset_flags]))
    return f"request {seq}"


def test_python_frames_decode_in_c_and_c_frames_decode_in_python(frame_tool):
    rng = np.random.default_rng(1)
    msgs = [(7, Sensor(2**32 - 1, 0, 4092, 2048, 819, 4095, 1023, 0, 65535, 0x0F, 255)),
            (65535, Command(1023, 0, 42)), (0, Hello(reset_flags=3)), (9, HelloRequest())]
    msgs += [(int(rng.integers(65536)), Command(*(int(x) for x in rng.integers(0, 1024, 2)), int(rng.integers(65536))))
             for _ in range(20)]
    wire = b"".join(encode(m, s) for s, m in msgs)
    assert frame_tool("decode", wire.hex()) == [_as_line(s, m) for s, m in msgs] + [f"stats {len(msgs)} 0 0 0 0 0"]
    s = msgs[0][1]
    c_wire = frame_tool("encode", "sensor", 7, s.t_us, s.lc1, s.lc2, s.pot, s.mon1, s.mon2, s.sp1, s.sp2, s.ack,
                        s.flags, s.rx_errors)[0]
    assert c_wire == encode(s, 7).hex()
    assert frame_tool("encode", "command", 65535, 1023, 0, 42)[0] == encode(Command(1023, 0, 42), 65535).hex()
    assert frame_tool("encode", "hello", 0, 0x0100, 10000, 200, 4092, 1023, 3)[0] == encode(Hello(reset_flags=3),
                                                                                             0).hex()
    assert frame_tool("encode", "request", 9)[0] == encode(HelloRequest(), 9).hex()


def test_c_and_python_decoders_agree_on_a_corrupted_stream(frame_tool):
    """Garbage (with zeros), truncated frames, flipped bits and overruns: same frames, same counts by cause."""
    rng = np.random.default_rng(2)
    parts = []
    for i in range(150):
        good = encode(Sensor(i * 10000, *(int(x) for x in rng.integers(0, 4093, 5))), i)
        k = rng.integers(6)
        if k == 0:
            parts.append(bytes(rng.integers(0, 256, int(rng.integers(1, 60)), dtype=np.uint8)))
        elif k == 1:
            parts.append(good[:int(rng.integers(1, len(good) - 1))] + b"\x00")
        elif k == 2:
            b = bytearray(good)
            j = int(rng.integers(0, len(b) - 1))
            b[j] = (b[j] ^ (1 << int(rng.integers(8)))) or 1
            parts.append(bytes(b))
        elif k == 3:
            parts.append(b"\x5a" * int(rng.integers(60, 200)))
        elif k == 4:
            body = bytes([0x15, 0, 0, 1, 2])  # unknown type 5
            parts.append(cobs.encode(body + crc16(body).to_bytes(2, "little")) + b"\x00")
        parts.append(good)
    stream = b"".join(parts)
    dec = Decoder()
    py = dec.feed(stream)
    s = dec.stats
    expected = [_as_line(q, m) for q, m in py]
    expected.append(f"stats {s.frames} {s.cobs_errors} {s.length_errors} {s.crc_errors} {s.type_errors} {s.overruns}")
    assert frame_tool("decode", stream.hex()) == expected
    assert s.bad > 50 and s.frames > 100 and min(s.cobs_errors, s.crc_errors, s.overruns, s.type_errors) > 0


@pytest.mark.skipif(shutil.which("avr-gcc") is None or not Path("/usr/share/arduino/Arduino.mk").exists(),
                    reason="gcc-avr, avr-libc, arduino-core-avr and arduino-mk are needed for the AVR build")
def test_avr_firmware_builds(tmp_path):
    r = _make("avr", build=tmp_path)
    assert r.returncode == 0, (r.stdout + r.stderr)[-3000:]
    hexfile = tmp_path / "avr" / "rig_firmware.hex"
    assert hexfile.is_file() and hexfile.stat().st_size > 1000
    size = subprocess.run(["avr-size", str(tmp_path / "avr" / "rig_firmware.elf")], capture_output=True, text=True)
    text = int(size.stdout.split("\n")[1].split()[0])
    assert text < 32256  # fits the ATmega328P with the Uno's bootloader
