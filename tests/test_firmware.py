"""The firmware in firmware/: its avr-gcc build, its protocol core on the host, and the built
image running in simavr.

Frames are made and read here by a small encoder written from docs/serial-protocol.md, with
Python's own CRC-CCITT (``binascii.crc_hqx``), so the firmware is checked against the document
and not against itself. The protocol core (firmware/fw_core.c) is compiled by the host's gcc
into a shared library and driven through ctypes on a simulated clock; the same source in the
AVR image is then checked over simavr's UART, with pulse widths measured on the servo pins.
"""

from __future__ import annotations

import binascii
import ctypes
import itertools
import random
import statistics
import struct
import subprocess
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

FIRMWARE = Path(__file__).resolve().parent.parent / "firmware"
ELF = FIRMWARE / "build" / "uno" / "firmware.elf"
HEX = FIRMWARE / "build" / "uno" / "firmware.hex"
CORE_LIB = FIRMWARE / "build" / "host" / "libfwcore.so"
SIMAVR = FIRMWARE / "build" / "host" / "fw_simavr"

PING, SET_TARGETS, READ_SENSORS, CONFIGURE, GET_STATUS = 0x01, 0x02, 0x03, 0x04, 0x05
PONG, SENSORS, ACK, STATUS, FAULT, NAK = 0x81, 0x82, 0x84, 0x85, 0x8E, 0x8F
FLAG_WATCHDOG, FLAG_RELAXED, FLAG_CONFIGURED, FLAG_OVERRUN = 1, 2, 4, 8


# --- an independent encoder and decoder -------------------------------------------------


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE: crc_hqx is the non-reflected 0x1021 CRC with a caller's init."""
    return binascii.crc_hqx(data, 0xFFFF)


def frame(kind: int, seq: int, payload: bytes = b"") -> bytes:
    body = bytes([kind, seq, len(payload)]) + payload
    return b"\xa5\x5a" + body + struct.pack("<H", crc16(body))


def targets(seq: int, pulses: list[int]) -> bytes:
    return frame(SET_TARGETS, seq, struct.pack(f"<{len(pulses)}H", *pulses))


def configure(
    seq: int,
    n_servos: int = 8,
    n_analog: int = 8,
    watchdog_ms: int = 500,
    action: int = 1,
    sample_hz: int = 500,
    pulse_min: int = 500,
    pulse_max: int = 2500,
) -> bytes:
    payload = struct.pack(
        "<BBHBHHH", n_servos, n_analog, watchdog_ms, action, sample_hz, pulse_min, pulse_max
    )
    return frame(CONFIGURE, seq, payload)


@dataclass
class Frame:
    kind: int
    seq: int
    payload: bytes


def decode(stream: bytes) -> list[Frame]:
    """Every well-formed frame in a byte stream; anything else is a test failure."""
    frames, i = [], 0
    while i < len(stream):
        assert stream[i : i + 2] == b"\xa5\x5a", f"garbage at {i}: {stream[i:].hex()}"
        kind, seq, n = stream[i + 2], stream[i + 3], stream[i + 4]
        assert n <= 64
        body = stream[i + 2 : i + 5 + n]
        (crc,) = struct.unpack_from("<H", stream, i + 5 + n)
        assert crc == crc16(body), f"bad CRC in {stream[i : i + 7 + n].hex()}"
        frames.append(Frame(kind, seq, stream[i + 5 : i + 5 + n]))
        i += 7 + n
    return frames


@dataclass
class Sensors:
    device_ms: int
    flags: int
    counts: list[int]
    pads: int


def sensors(f: Frame, n_analog: int = 8) -> Sensors:
    assert f.kind == SENSORS, f
    assert len(f.payload) == 4 + 1 + 2 * n_analog + 1
    ms, flags = struct.unpack_from("<IB", f.payload)
    counts = list(struct.unpack_from(f"<{n_analog}H", f.payload, 5))
    return Sensors(ms, flags, counts, f.payload[-1])


def status(f: Frame) -> dict[str, int]:
    assert f.kind == STATUS, f
    frames, errors, trips, flags, last = struct.unpack("<HHHBB", f.payload)
    return {
        "rx_frames": frames,
        "rx_errors": errors,
        "trips": trips,
        "flags": flags,
        "last_fault": last,
    }


# --- building -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def build() -> str:
    """``make -C firmware`` (the .hex and its size check), the host library, the simavr harness."""
    result = subprocess.run(
        ["make", "-C", str(FIRMWARE), "firmware", "host", "simavr"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return result.stdout


def test_build_produces_a_hex_that_fits_the_uno(build: str) -> None:
    assert HEX.stat().st_size > 0 and HEX.read_text().startswith(":")
    line = next(ln for ln in build.splitlines() if ln.startswith("firmware uno:"))
    flash, max_flash, ram, max_ram = map(int, [line.split()[i] for i in (3, 5, 9, 11)])
    assert (max_flash, max_ram) == (32256, 2048)  # the Uno's boards.txt limits
    assert 0 < flash < max_flash and 0 < ram < max_ram - 256


def test_mega_builds_from_the_same_sources(build: str) -> None:
    result = subprocess.run(
        ["make", "-C", str(FIRMWARE), "firmware", "BOARD=mega"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    assert "firmware mega: flash" in result.stdout
    assert (FIRMWARE / "build" / "mega" / "firmware.hex").stat().st_size > 0


def test_unknown_board_is_refused_by_name() -> None:
    result = subprocess.run(
        ["make", "-C", str(FIRMWARE), "BOARD=due"], capture_output=True, text=True, timeout=60
    )
    assert result.returncode != 0
    assert "BOARD=due is not supported; use uno, nano, nano-old or mega" in result.stderr


# --- the protocol core on the host --------------------------------------------------------


class Core:
    """fw_core.c through ctypes: bytes in, frames out, on a clock the test sets."""

    lib: ctypes.CDLL | None = None

    def __init__(self, reset_flags: int = 0) -> None:
        if Core.lib is None:
            lib = ctypes.CDLL(str(CORE_LIB))
            lib.fw_state_size.restype = ctypes.c_size_t
            lib.fw_crc16.restype = ctypes.c_uint16
            lib.fw_crc16.argtypes = [ctypes.c_char_p, ctypes.c_size_t]
            lib.fw_init.argtypes = [ctypes.c_void_p, ctypes.c_uint8]
            lib.fw_rx_bytes.argtypes = [
                ctypes.c_void_p,
                ctypes.c_char_p,
                ctypes.c_size_t,
                ctypes.c_uint32,
            ]
            lib.fw_poll.argtypes = [ctypes.c_void_p, ctypes.c_uint32]
            lib.fw_add_sample.argtypes = [
                ctypes.c_void_p,
                ctypes.POINTER(ctypes.c_uint16),
                ctypes.c_uint8,
            ]
            lib.fw_adc_overrun.argtypes = [ctypes.c_void_p]
            lib.fw_rx_overflow.argtypes = [ctypes.c_void_p]
            lib.fw_output_pulse.argtypes = [ctypes.c_void_p, ctypes.c_uint8]
            lib.fw_output_pulse.restype = ctypes.c_uint16
            lib.fw_tx_take.argtypes = [ctypes.c_void_p, ctypes.c_char_p, ctypes.c_size_t]
            lib.fw_tx_take.restype = ctypes.c_size_t
            for name in ("fw_rx_frames", "fw_rx_errors", "fw_watchdog_trips"):
                getattr(lib, name).argtypes = [ctypes.c_void_p]
                getattr(lib, name).restype = ctypes.c_uint16
            Core.lib = lib
        self.lib = Core.lib
        self.state = ctypes.create_string_buffer(self.lib.fw_state_size())
        self.lib.fw_init(self.state, reset_flags)
        self.now = 0

    def send(self, data: bytes, at_ms: int | None = None) -> list[Frame]:
        """Feed bytes (at the current time, or at ``at_ms``) and return the frames sent back."""
        if at_ms is not None:
            self.now = at_ms
        self.lib.fw_rx_bytes(self.state, data, len(data), self.now)
        return self.take()

    def poll(self, at_ms: int) -> list[Frame]:
        self.now = at_ms
        self.lib.fw_poll(self.state, at_ms)
        return self.take()

    def take(self) -> list[Frame]:
        out = ctypes.create_string_buffer(256)
        n = self.lib.fw_tx_take(self.state, out, 256)
        return decode(out.raw[:n])

    def sample(self, counts: list[int], pads: int = 0) -> None:
        arr = (ctypes.c_uint16 * 8)(*counts, *([0] * (8 - len(counts))))
        self.lib.fw_add_sample(self.state, arr, pads)

    def pulses(self) -> list[int]:
        return [self.lib.fw_output_pulse(self.state, i) for i in range(8)]

    @property
    def rx_errors(self) -> int:
        return self.lib.fw_rx_errors(self.state)

    @property
    def rx_frames(self) -> int:
        return self.lib.fw_rx_frames(self.state)

    def one(self, data: bytes) -> Frame:
        replies = self.send(data)
        assert len(replies) == 1, replies
        return replies[0]


@pytest.fixture
def core(build: str) -> Core:
    c = Core(reset_flags=0x01)
    (reset,) = c.take()
    assert (reset.kind, reset.seq, reset.payload) == (FAULT, 0, bytes([2, 0x01]))
    return c


def test_crc_is_ccitt_false(build: str) -> None:
    c = Core()
    assert c.lib.fw_crc16(b"123456789", 9) == 0x29B1  # the catalogued check value
    rng = random.Random(6)
    for n in (0, 1, 2, 7, 64, 69):
        data = bytes(rng.randrange(256) for _ in range(n))
        assert c.lib.fw_crc16(data, n) == crc16(data)


def test_ping_answers_version_and_echoes_seq(core: Core) -> None:
    for seq in (0, 1, 200, 255):
        reply = core.one(frame(PING, seq))
        assert (reply.kind, reply.seq) == (PONG, seq)
        assert reply.payload == bytes([1, 1, 0, 8, 8])  # protocol 1, fw 1.0, 8 servos, 8 analog


def test_set_targets_applies_pulses_and_answers_sensors(core: Core) -> None:
    assert core.pulses() == [0] * 8  # limp until the host commands
    pulses = [1500, 500, 2500, 0, 1200, 1800, 900, 2100]
    reply = core.one(targets(9, pulses))
    assert reply.seq == 9
    s = sensors(reply)
    assert core.pulses() == pulses
    assert s.flags & FLAG_RELAXED == 0 and s.flags & FLAG_CONFIGURED == 0
    core.one(targets(10, [0] * 8))
    assert core.pulses() == [0] * 8
    assert sensors(core.one(frame(READ_SENSORS, 11))).flags & FLAG_RELAXED


def test_sensors_report_the_mean_since_the_last_reply(core: Core) -> None:
    for k in range(3):
        core.sample([100 + 100 * k + ch for ch in range(8)], pads=0b101)
    core.sample([1023] * 8, pads=0b010)
    s = sensors(core.one(frame(READ_SENSORS, 1)))
    # (100 + 200 + 300 + 3 ch + 1023) / 4, rounded half up (channel 0: 405.75 -> 406)
    assert s.counts == [(1623 + 3 * ch + 2) // 4 for ch in range(8)]
    assert s.pads == 0b010  # the latest pads, not a mix
    # no new sample: the last mean again, not zeros
    assert sensors(core.one(frame(READ_SENSORS, 2))).counts == s.counts
    core.sample([7] * 8)
    assert sensors(core.one(frame(READ_SENSORS, 3))).counts == [7] * 8


def test_adc_overrun_is_flagged_once(core: Core) -> None:
    core.lib.fw_adc_overrun(core.state)
    assert sensors(core.one(frame(READ_SENSORS, 1))).flags & FLAG_OVERRUN
    assert not sensors(core.one(frame(READ_SENSORS, 2))).flags & FLAG_OVERRUN


def test_configure_changes_counts_and_is_acknowledged(core: Core) -> None:
    core.one(targets(1, [1500] * 8))
    ack = core.one(configure(2, n_servos=5, n_analog=3, pulse_min=1000, pulse_max=2000))
    assert (ack.kind, ack.seq, ack.payload) == (ACK, 2, bytes([CONFIGURE]))
    assert core.pulses() == [1500] * 5 + [0] * 3  # servos beyond the count stop
    nak = core.one(targets(3, [1500] * 8))
    assert (nak.kind, nak.payload) == (NAK, bytes([SET_TARGETS, 1]))
    s = sensors(core.one(targets(4, [1100] * 5)), n_analog=3)
    assert s.flags & FLAG_CONFIGURED
    assert core.pulses()[:5] == [1100] * 5
    # the new range is enforced: 2100 was fine before, not now
    fault, reply = core.send(targets(5, [1100, 2100, 1100, 1100, 1100]))
    assert (fault.kind, fault.payload) == (FAULT, bytes([3, 1]))
    assert reply.kind == SENSORS and core.pulses()[1] == 1100


@pytest.mark.parametrize(
    "bad",
    [
        {"n_servos": 0},
        {"n_servos": 9},
        {"n_analog": 9},
        {"action": 2},
        {"sample_hz": 9},
        {"sample_hz": 1001},
        {"pulse_min": 99},
        {"pulse_max": 3001},
        {"pulse_min": 1500, "pulse_max": 1500},
    ],
)
def test_configure_out_of_range_is_refused_and_changes_nothing(
    core: Core, bad: dict[str, int]
) -> None:
    nak = core.one(configure(7, **bad))
    assert (nak.kind, nak.seq, nak.payload) == (NAK, 7, bytes([CONFIGURE, 3]))
    # still the defaults: 8 servos, 500..2500 us, not configured
    s = sensors(core.one(targets(8, [2500] * 8)))
    assert not s.flags & FLAG_CONFIGURED
    assert core.rx_errors == 1


def test_configure_with_a_wrong_length_is_refused(core: Core) -> None:
    nak = core.one(frame(CONFIGURE, 1, configure(0)[5:-2][:10]))  # 10 of 11 bytes
    assert nak.payload == bytes([CONFIGURE, 1])


def test_out_of_range_pulse_is_refused_and_that_servo_keeps_its_pulse(core: Core) -> None:
    core.one(targets(1, [1500] * 8))
    replies = core.send(targets(2, [1000, 1000, 2501, 1000, 499, 1000, 1000, 1000]))
    # one FAULT 3 per refused servo, then the cycle's SENSORS reply, all with the request's seq
    assert [(f.kind, f.seq, f.payload) for f in replies[:2]] == [
        (FAULT, 2, bytes([3, 2])),
        (FAULT, 2, bytes([3, 4])),
    ]
    assert sensors(replies[2]).flags & FLAG_RELAXED == 0 and len(replies) == 3
    assert core.pulses() == [1000, 1000, 1500, 1000, 1500, 1000, 1000, 1000]
    st_ = status(core.one(frame(GET_STATUS, 3)))
    assert st_["last_fault"] == 3 and st_["rx_errors"] == 0


def test_unknown_type_and_bad_lengths_get_a_nak_and_are_counted(core: Core) -> None:
    assert core.one(frame(0x06, 4)).payload == bytes([0x06, 2])
    assert core.one(frame(0x81, 5)).payload == bytes([0x81, 2])  # a device->host type
    assert core.one(frame(PING, 6, b"\x00")).payload == bytes([PING, 1])
    assert core.one(targets(7, [1500] * 7)).payload == bytes([SET_TARGETS, 1])
    st_ = status(core.one(frame(GET_STATUS, 8)))
    # refused frames are errors, and frames with a good CRC all the same
    assert st_["rx_errors"] == 4 and st_["rx_frames"] == 5


def test_bad_crc_bad_length_and_truncation_are_dropped_counted_and_resynchronised(
    core: Core,
) -> None:
    good = frame(PING, 1)
    bad_crc = bytearray(targets(2, [1500] * 8))
    bad_crc[-1] ^= 0x40
    assert core.send(bytes(bad_crc)) == []
    assert core.pulses() == [0] * 8  # nothing from the damaged frame was applied
    assert core.rx_errors == 1
    flipped = bytearray(targets(2, [1500] * 8))
    flipped[9] ^= 0x01  # a payload bit
    assert core.send(bytes(flipped)) == [] and core.rx_errors == 2
    # len 65: refused at the header, and the good frame right behind it is still found
    replies = core.send(b"\xa5\x5a\x01\x03\x41" + good)
    assert [(f.kind, f.seq) for f in replies] == [(PONG, 1)]
    assert core.rx_errors == 3
    # a truncated frame followed at once by a good one: the good one is found inside it
    replies = core.send(targets(3, [1500] * 8)[:11] + targets(4, [1400] * 8))
    assert [(f.kind, f.seq) for f in replies] == [(SENSORS, 4)]
    assert core.pulses() == [1400] * 8 and core.rx_errors == 4
    # a truncated frame and silence: dropped 50 ms after its first byte
    assert core.send(targets(5, [1600] * 8)[:10], at_ms=1000) == []
    core.poll(1050)
    assert core.rx_errors == 4  # still in time
    core.poll(1051)
    assert core.rx_errors == 5
    replies = core.send(targets(6, [1600] * 8), at_ms=1052)
    assert [(f.kind, f.seq) for f in replies] == [(SENSORS, 6)]
    # noise with sync bytes but no frame never answers and is no frame to count
    assert core.send(b"\x00\xa5\x00\x5a\xa5\xa5\xff") == []
    st_ = status(core.one(frame(GET_STATUS, 7)))
    assert st_["rx_errors"] == 5
    assert st_["rx_frames"] == core.rx_frames == 4  # PING 1, SENSORS 4, 6, this STATUS
    # a header claiming 16 bytes swallows a PING; at the timeout the PING is found in it
    assert core.send(targets(8, [1600] * 8)[:5] + frame(PING, 9), at_ms=2000) == []
    replies = core.poll(2051)
    assert [(f.kind, f.seq) for f in replies] == [(PONG, 9)] and core.rx_errors == 6
    # a sync byte left alone is a frame that never came: counted at its timeout
    core.send(b"\xa5", at_ms=3000)
    core.poll(3051)
    assert core.rx_errors == 7


def test_frame_split_across_calls_and_slow_bytes_within_50_ms(core: Core) -> None:
    data = targets(1, [1700] * 8)
    for k, b in enumerate(data):
        replies = core.send(bytes([b]), at_ms=2000 + 2 * k)  # 46 ms from first to last
    assert [(f.kind, f.seq) for f in replies] == [(SENSORS, 1)]
    assert core.rx_errors == 0


def test_watchdog_is_armed_by_the_first_frame(core: Core) -> None:
    assert core.poll(10_000) == []  # nothing to guard before the host has spoken


def test_watchdog_relaxes_once_and_the_next_frame_clears_it(core: Core) -> None:
    core.send(targets(1, [1500] * 8), at_ms=100)
    assert core.poll(599) == [] and core.pulses() == [1500] * 8
    (fault,) = core.poll(600)  # default 500 ms
    assert (fault.kind, fault.seq, fault.payload) == (FAULT, 0, bytes([1, 1]))
    assert core.pulses() == [0] * 8
    assert core.poll(700) == [] and core.poll(5000) == []  # once per trip
    s = sensors(core.one(frame(READ_SENSORS, 2)))
    assert s.flags & FLAG_WATCHDOG and s.flags & FLAG_RELAXED
    assert core.pulses() == [0] * 8  # cleared: no jump back to the old targets
    assert not sensors(core.one(frame(READ_SENSORS, 3))).flags & FLAG_WATCHDOG
    st_ = status(core.one(frame(GET_STATUS, 4)))
    assert st_["trips"] == 1 and st_["last_fault"] == 1
    # re-armed by the frame at 5000: trips again 500 ms later
    assert core.poll(5499) == []
    assert [f.payload for f in core.poll(5500)] == [bytes([1, 1])]


def test_watchdog_hold_keeps_pulses_and_zero_turns_it_off(core: Core) -> None:
    core.one(configure(1, watchdog_ms=120, action=0))
    core.one(targets(2, [1300] * 8))
    assert core.poll(119) == []
    (fault,) = core.poll(120)
    assert fault.payload == bytes([1, 0])
    assert core.pulses() == [1300] * 8
    core.one(configure(3, watchdog_ms=0))
    assert core.poll(60_000) == []


def test_rx_overflow_is_reported_as_fault_4(core: Core) -> None:
    core.lib.fw_rx_overflow(core.state)
    (fault,) = core.take()
    assert (fault.kind, fault.payload) == (FAULT, bytes([4, 0]))


@settings(
    max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(noise=st.binary(max_size=300), split=st.integers(min_value=1, max_value=40))
def test_random_bytes_never_crash_and_every_reply_is_well_formed(
    build: str, noise: bytes, split: int
) -> None:
    c = Core()
    c.take()
    out: list[Frame] = []
    for i in range(0, len(noise), split):
        out += c.send(noise[i : i + split], at_ms=i)
    # every reply decodes (decode asserts), and answers only what had a good CRC
    assert all(f.kind in (PONG, SENSORS, ACK, STATUS, FAULT, NAK) for f in out)
    # the core still works afterwards
    (pong,) = c.send(b"\x00" * 80 + frame(PING, 77), at_ms=len(noise) + 100)
    assert (pong.kind, pong.seq) == (PONG, 77)


@settings(max_examples=200, deadline=None)
@given(
    pulses=st.lists(st.integers(min_value=500, max_value=2500), min_size=8, max_size=8),
    pos=st.integers(min_value=2, max_value=22),
    bit=st.integers(min_value=0, max_value=7),
)
def test_any_single_bit_flip_is_rejected(build: str, pulses: list[int], pos: int, bit: int) -> None:
    c = Core()
    c.take()
    data = bytearray(targets(1, pulses))
    data[pos] ^= 1 << bit
    replies = c.send(bytes(data))
    # a flip in len can leave the frame waiting for bytes; time it out
    replies += c.poll(1000)
    assert [f for f in replies if f.kind != NAK] == []
    assert c.pulses() == [0] * 8
    assert c.rx_errors >= 1


def _comparable(f: Frame) -> tuple[int, int, bytes]:
    """A reply as both ends must agree on it: a SENSORS payload's clock and counts come
    from different sensors (the core's test samples, the emulator's physics), so only its
    length and flags count."""
    if f.kind == SENSORS:
        return f.kind, f.seq, bytes([len(f.payload), f.payload[4]])
    return f.kind, f.seq, f.payload


def test_the_emulator_answers_the_same_bytes_as_the_firmware(build: str) -> None:
    """docs/serial-protocol.md: the emulator answers the firmware protocol exactly as the
    firmware does. The same byte stream, on the same clock, goes to fw_core.c and to the
    emulator's device; every reply must match. It did not: the emulator answered PING,
    READ_SENSORS and GET_STATUS carrying a payload (the firmware NAKs them, reason 1),
    GET_STATUS cleared the watchdog flag that only SENSORS clears, a device reset kept the
    STATUS counters (the firmware starts them at 0), and a frame found inside a timed-out
    one was answered only when the next bytes came (the firmware's poll finds it)."""
    from handctl.hardware.serial.emulator import EmulatedHand, FirmwareDevice
    from handctl.hardware.serial.protocol import FrameDecoder
    from handctl.profile import load_profile

    hand = EmulatedHand(load_profile("H2"))  # 8 motors: the firmware's default servo count
    try:
        core = Core(reset_flags=0x01)
        dev = FirmwareDevice(hand, extensions=False)
        assert core.take() == decode(dev.boot_message())

        def emulated(replies: list[bytes]) -> list[Frame]:
            dec = FrameDecoder()
            return [Frame(f.type, f.seq, f.payload) for r in replies for f in dec.feed(r)]

        def same(data: bytes, at_ms: int) -> list[Frame]:
            got = core.send(data, at_ms=at_ms)
            want = emulated(dev.handle(data, at_ms / 1000))
            assert [_comparable(f) for f in want] == [_comparable(f) for f in got], data.hex()
            return got

        def poll(at_ms: int) -> None:
            alarm = dev.watchdog(at_ms / 1000)
            assert decode(alarm) == core.poll(at_ms)

        t = 10
        script = [
            frame(PING, 1, b"\x00"),
            frame(READ_SENSORS, 2, b"\x00"),
            frame(GET_STATUS, 3, b"\x00\x00"),
            frame(0x06, 4),
            frame(0x60, 5, b"\x00"),  # the emulator extension, refused as by a real board
            configure(6, n_analog=4, pulse_min=600, pulse_max=2400),
            configure(7, n_analog=9),
            configure(8, n_analog=4)[:-3] + configure(8, n_analog=4)[-2:],  # 10 of 11 bytes
            targets(9, [1500] * 8),
            targets(10, [1500] * 7),
            targets(11, [1000, 2401, 1000, 599, 0, 1000, 1000, 1000]),
            targets(12, [1500] * 8)[:11] + targets(13, [1400] * 8),
            frame(GET_STATUS, 14),
        ]
        for data in script:
            same(data, t)
            t += 5
        # a header claiming 16 bytes swallows a PING: found at the 50 ms timeout, unasked
        same(targets(20, [1600] * 8)[:5] + frame(PING, 21), t)
        poll(t + 50)
        poll(t + 51)
        t += 60
        # the watchdog: FAULT 1 once; STATUS shows the trip and leaves the flag to SENSORS
        poll(t + 499)
        poll(t + 500)
        (st1,) = same(frame(GET_STATUS, 15), t + 510)
        assert status(st1)["flags"] & FLAG_WATCHDOG
        (s,) = same(frame(READ_SENSORS, 16), t + 520)
        assert sensors(s, 4).flags & FLAG_WATCHDOG
        (st2,) = same(frame(GET_STATUS, 17), t + 530)
        assert not status(st2)["flags"] & FLAG_WATCHDOG
        # a reset: FAULT 2, the defaults again and the counters from 0
        core.lib.fw_init(core.state, 0x01)
        dev.power_on()
        assert core.take() == decode(dev.boot_message())
        (st3,) = same(frame(GET_STATUS, 18), t + 600)
        assert status(st3)["rx_frames"] == 1 and status(st3)["rx_errors"] == 0
        same(targets(19, [1500] * 8), t + 610)
    finally:
        hand.close()


# --- the built image in simavr ------------------------------------------------------------


@dataclass
class SimRun:
    rx: list[tuple[int, int]]  # (time us, byte)
    pulses: dict[int, list[tuple[int, int]]]  # pin -> [(start us, width us)]
    adc: list[tuple[int, int]]  # (time us, channel) of each conversion

    def frames_after(self, t_us: int) -> list[Frame]:
        return decode(bytes(b for t, b in self.rx if t >= t_us))

    def first_byte_after(self, t_us: int) -> int:
        return next(t for t, _ in self.rx if t >= t_us)


def simulate(script: list[tuple[int, str]], end_us: int) -> SimRun:
    """Run firmware.elf in simavr with ``(time us, command)`` lines; see host/fw_simavr.c."""
    lines = [f"{t} {cmd}" for t, cmd in sorted(script, key=lambda x: x[0])]
    lines.append(f"{end_us} end")
    result = subprocess.run(
        [str(SIMAVR), str(ELF)],
        input="\n".join(lines) + "\n",
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    rx: list[tuple[int, int]] = []
    pulses: dict[int, list[tuple[int, int]]] = {}
    adc: list[tuple[int, int]] = []
    for line in result.stdout.splitlines():
        parts = line.split()
        if parts[0] == "rx":
            rx.append((int(parts[1]), int(parts[2], 16)))
        elif parts[0] == "pulse":
            pulses.setdefault(int(parts[1]), []).append((int(parts[2]), int(parts[3])))
        elif parts[0] == "adc":
            adc.append((int(parts[1]), int(parts[2])))
        elif parts[0] == "stop":
            assert parts[2] == "end", line  # not crashed
    return SimRun(rx, pulses, adc)


def send(t_us: int, data: bytes) -> tuple[int, str]:
    return (t_us, f"send {data.hex()}")


BYTE_US = 10 / 115200 * 1e6  # 8N1


def test_simavr_protocol_over_the_uart(build: str) -> None:
    """Reset fault, PING, CONFIGURE, damaged frames and STATUS over simavr's UART at 115200."""
    bad_crc = bytearray(frame(PING, 3))
    bad_crc[-2] ^= 0xFF
    script = [
        send(100_000, frame(PING, 1)),
        send(120_000, configure(2, n_servos=8, n_analog=2, watchdog_ms=1000)),
        send(140_000, bytes(bad_crc)),
        send(160_000, b"\xa5\x5a\x01\x03\x50" + frame(PING, 4)),  # bad length, then a PING
        send(180_000, frame(GET_STATUS, 5)),
        send(200_000, frame(0x33, 6)),
    ]
    run = simulate(script, 230_000)
    boot = run.frames_after(0)[0]
    assert boot.kind == FAULT and boot.payload[0] == 2  # reset, with MCU flags
    replies = run.frames_after(100_000)
    assert [(f.kind, f.seq) for f in replies] == [
        (PONG, 1),
        (ACK, 2),
        (PONG, 4),
        (STATUS, 5),
        (NAK, 6),
    ]
    assert replies[0].payload == bytes([1, 1, 0, 8, 8])
    assert status(replies[3]) == {
        "rx_frames": 4,
        "rx_errors": 2,
        "trips": 0,
        "flags": FLAG_CONFIGURED | FLAG_RELAXED,
        "last_fault": 2,
    }
    # the reply starts within two byte times of the request's last byte
    request_end = 100_000 + len(frame(PING, 1)) * BYTE_US
    assert run.first_byte_after(100_000) - request_end < 2 * BYTE_US + 100


def test_simavr_servo_pulses_adc_pads_and_watchdog(build: str) -> None:
    pulses = [1000, 1100, 1250, 1500, 1750, 2000, 2250, 0]
    mv = [0, 625, 1250, 2500, 3300, 4000, 4500, 5000]
    script = [(0, f"adc {ch} {v}") for ch, v in enumerate(mv)]
    script += [
        # pad 0 (D10) pressed: pulled to ground, after setup() has set its pull-up
        (10_000, "pin B 2 0"),
        send(50_000, targets(1, pulses)),
        send(150_000, targets(2, [*pulses[:6], 2600, 1500])),  # servo 6 refused
        send(250_000, frame(READ_SENSORS, 3)),
        # silence from here: the default 500 ms watchdog relaxes the servos at ~750 ms
    ]
    run = simulate(script, 900_000)
    replies = run.frames_after(50_000)
    assert [(f.kind, f.seq) for f in replies[:4]] == [
        (SENSORS, 1),
        (FAULT, 2),
        (SENSORS, 2),
        (SENSORS, 3),
    ]
    assert replies[1].payload == bytes([3, 6])
    s = sensors(replies[3])
    # ADC counts of each voltage (5 V reference, 10 bits), averaged over the samples
    for ch, v in enumerate(mv):
        assert abs(s.counts[ch] - v * 1023 / 5000) <= 1.0, (ch, s.counts)
    assert s.pads == 0b0001
    assert 240 <= s.device_ms <= 260
    # pulse widths on pins 2..9, measured between the two commands and after the second
    between = {pin: [w for t, w in p if 60_000 < t < 150_000] for pin, p in run.pulses.items()}

    # Typical width within 1 us; the worst within 6 us, when the pulse's end waits for
    # another interrupt (millis, UART, ADC) to finish: well inside a servo's deadband.
    def close(widths: list[int], want: int) -> bool:
        return (
            len(widths) >= 4
            and abs(statistics.median(widths) - want) <= 1
            and all(abs(w - want) <= 6 for w in widths)
        )

    for i, want in enumerate(pulses[:7]):
        assert close(between[2 + i], want), (i, between[2 + i])
    assert not between.get(9)  # servo 7 at 0: no pulses
    later = {pin: [w for t, w in p if 160_000 < t < 700_000] for pin, p in run.pulses.items()}
    assert close(later[8], 2250)  # refused: kept its 2250 us
    assert close(later[9], 1500)  # accepted in the same frame
    starts = [t for t, _ in run.pulses[2] if t < 700_000]
    periods = [b - a for a, b in itertools.pairwise(starts)]
    assert all(abs(p - 20_000) <= 50 for p in periods)  # 50 Hz frames
    # watchdog: FAULT 1 (relax) 500 ms after the last frame, then no more pulses
    fault_frames = [f for f in run.frames_after(700_000) if f.kind == FAULT]
    assert [f.payload for f in fault_frames] == [bytes([1, 1])]
    trip_us = next(t for t, _ in run.rx if t > 700_000)
    last_frame_end = 250_000 + len(frame(READ_SENSORS, 3)) * BYTE_US
    assert abs(trip_us - last_frame_end - 500_000) <= 2_000  # millis() ticks in ~1 ms steps
    assert all(t < trip_us for p in run.pulses.values() for t, _ in p)


@pytest.mark.parametrize(("sample_hz", "n_analog"), [(1000, 8), (900, 8), (125, 3)])
def test_simavr_samples_at_the_configured_rate_without_overrun(
    build: str, sample_hz: int, n_analog: int
) -> None:
    """Sweeps over the configured channels at sample_hz, while frames come and go; eight
    conversions of ~107 us fit the 1 ms period of the fastest rate."""
    script = [(0, f"adc {ch} {1000 + 400 * ch}") for ch in range(8)]
    script += [send(50_000, configure(1, n_analog=n_analog, sample_hz=sample_hz))]
    script += [send(60_000 + 10_000 * k, frame(READ_SENSORS, 2 + k)) for k in range(20)]
    run = simulate(script, 270_000)
    replies = [sensors(f, n_analog) for f in run.frames_after(50_000) if f.kind == SENSORS]
    assert len(replies) == 20
    for s in replies:
        assert not s.flags & FLAG_OVERRUN
        want = [(1000 + 400 * ch) * 1023 / 5000 for ch in range(n_analog)]
        assert all(abs(c - w) <= 1 for c, w in zip(s.counts, want, strict=True))
    window = [ch for t, ch in run.adc if 70_000 <= t < 270_000]
    assert set(window) == set(range(n_analog))  # only the configured channels
    sweeps = window.count(0)
    assert abs(sweeps - sample_hz * 0.2) <= 1.5, sweeps  # 200 ms of sampling


# --- handctl's serial backend against the firmware image ---------------------------------


@pytest.fixture
def simavr_port(build: str, tmp_path: Path) -> Iterator[str]:
    """The firmware in simavr behind a pseudo-terminal, with fixed sensor voltages."""
    link = tmp_path / "hand"
    volts = {0: 2500, 1: 2700, 2: 2500, 3: 2500}  # 2.5 V is zero current on an ACS712
    args = [str(SIMAVR), str(ELF), "--pty", str(link), "--seconds", "60"]
    for ch, mv in volts.items():
        args += ["--adc", f"{ch}={mv}"]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        while line.startswith("Loaded"):
            line = proc.stdout.readline()
        assert line.startswith("pty "), line + proc.stderr.read()
        yield str(link)
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_serial_backend_passes_conformance_on_the_firmware_in_simavr(simavr_port: str) -> None:
    """The same check the simulated hand and the emulator pass, against the real image."""
    from handctl.hardware.conformance import check_backend
    from handctl.hardware.serial.backend import SerialHand
    from handctl.profile import load_profile

    profile = load_profile("H2")
    # simavr runs at about real time only on an idle core: a board's reply timeout would
    # measure this machine's load, not the firmware
    timeout_s = 0.5
    check_backend(lambda: SerialHand(profile, simavr_port, reply_timeout_s=timeout_s))

    hand = SerialHand(profile, simavr_port, reply_timeout_s=timeout_s)
    hand.open()
    try:
        hand.reset()
        assert not hand.emulated  # the firmware NAKs the emulator's extension
        for _ in range(3):
            hand.command({"I": 40.0})
            reading = hand.step()
        sample = hand.last_sample
        assert sample is not None and sample.flags & FLAG_CONFIGURED
        # 2.5 V and 2.7 V on a 5 V, 10-bit ADC: counts as the AVR converts them
        assert sample.counts == (511, 552, 511, 511)
        m, i = reading.motors["M"], reading.motors["I"]
        assert m.current_a is not None and i.current_a is not None
        assert m.current_a - i.current_a == pytest.approx(0.2 / 0.185, abs=0.02)
        assert reading.motors["I"].command_deg == pytest.approx(40.0)
    finally:
        hand.close()
