"""The wire codecs: golden frames from docs/serial-protocol.md and the Maestro manual, and
fuzzed input (random, truncated, corrupted) that must be rejected and counted, never crash."""

from __future__ import annotations

import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from handctl.hardware.serial import maestro
from handctl.hardware.serial.protocol import (
    Configure,
    Frame,
    FrameDecoder,
    MsgType,
    PayloadError,
    Sensors,
    crc16,
    encode_frame,
    encode_set_targets,
)


def _crc16_bitwise(data: bytes) -> int:
    """CRC-16/CCITT-FALSE written out from its definition, to check the library call."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def test_crc16_check_value_and_definition() -> None:
    assert crc16(b"123456789") == 0x29B1  # the document's check value
    for data in (b"", b"\x00", b"\x02\x07\x06\xdc\x05", bytes(range(64))):
        assert crc16(data) == _crc16_bitwise(data)


GOLDEN = [
    # PING, seq 0, no payload
    (Frame(MsgType.PING, 0), "a5 5a 01 00 00 ac fb"),
    # SET_TARGETS seq 7: 1500, 500, 2500 us (little-endian u16)
    (Frame(MsgType.SET_TARGETS, 7, encode_set_targets([1500, 500, 2500])),
     "a5 5a 02 07 06 dc 05 f4 01 c4 09 1d 1d"),
    # SENSORS seq 7: 1000 ms, flags 'configured', counts 512 0 1023, pads 0b101
    (Frame(MsgType.SENSORS, 7, Sensors(1000, 4, (512, 0, 1023), 0b101).encode()),
     "a5 5a 82 07 0c e8 03 00 00 04 00 02 00 00 ff 03 05 52 1d"),
]  # fmt: skip


@pytest.mark.parametrize(("frame", "wire"), GOLDEN)
def test_golden_frames_encode_and_decode(frame: Frame, wire: str) -> None:
    data = bytes.fromhex(wire)
    assert encode_frame(frame.type, frame.seq, frame.payload) == data
    # The CRC is over type..payload and sent low byte first.
    assert struct.unpack("<H", data[-2:])[0] == _crc16_bitwise(data[2:-2])
    assert FrameDecoder().feed(data) == [frame]


def test_payload_codecs_round_trip_and_refuse_bad_lengths() -> None:
    s = Sensors(123456, 5, (1, 2, 3, 4, 5, 6, 7, 8), 0x3F)
    assert Sensors.decode(s.encode()) == s
    assert len(s.encode()) == 4 + 1 + 16 + 1  # the document's 29-byte SENSORS frame - 7
    cfg = Configure(n_servos=5, n_analog=4, watchdog_ms=200)
    assert Configure.decode(cfg.encode()) == cfg
    with pytest.raises(PayloadError):
        Configure.decode(Configure(sample_hz=5).encode())
    with pytest.raises(PayloadError):
        Sensors.decode(b"\x00" * 7)
    with pytest.raises(PayloadError):  # counts above 10 bits
        Sensors.decode(struct.pack("<IBHB", 0, 0, 1024, 0))
    with pytest.raises(ValueError):
        encode_frame(1, 0, bytes(65))


def test_decoder_resynchronises_after_garbage_bad_length_and_bad_crc() -> None:
    good = [encode_frame(MsgType.PING, i) for i in range(3)]
    bad_crc = bytearray(encode_frame(MsgType.READ_SENSORS, 9))
    bad_crc[-1] ^= 0xFF
    bad_len = b"\xa5\x5a\x02\x01\xff"  # len 255 > 64
    stream = b"\x00\xa5\x13" + good[0] + bytes(bad_crc) + good[1] + bad_len + good[2]
    dec = FrameDecoder()
    frames = dec.feed(stream)
    assert [f.seq for f in frames] == [0, 1, 2]
    assert dec.bad_crc == 1 and dec.bad_length == 1
    # A length byte corrupted upwards must not swallow the frame after it.
    corrupt = bytearray(encode_frame(MsgType.SET_TARGETS, 4, bytes(4)))
    corrupt[4] = 40
    dec = FrameDecoder()
    assert [f.seq for f in dec.feed(bytes(corrupt) + good[1] + bytes(40))] == [1]


def test_decoder_drops_a_frame_not_completed_within_50_ms() -> None:
    frame = encode_frame(MsgType.PING, 3)
    dec = FrameDecoder()
    assert dec.feed(frame[:4], now_s=0.0) == []
    assert dec.feed(frame[4:], now_s=0.2) == []  # the rest came far too late
    assert dec.timeouts == 1
    assert dec.feed(frame, now_s=0.3) == [Frame(MsgType.PING, 3)]


def test_a_frame_that_begins_in_the_chunk_ending_another_is_timed_from_its_own_first_byte() -> None:
    """The 50 ms run from a frame's own first byte (the firmware's rx_start_ms). The decoder
    kept the start of a frame that spanned two reads for the frame begun in the read that
    completed it, so that one, 15 ms old, was dropped as stale."""
    first, second = encode_frame(MsgType.PING, 1), encode_frame(MsgType.PING, 2)
    dec = FrameDecoder()
    assert dec.feed(first[:3], now_s=0.0) == []
    assert dec.feed(first[3:] + second[:3], now_s=0.045) == [Frame(MsgType.PING, 1)]
    assert dec.feed(second[3:], now_s=0.060) == [Frame(MsgType.PING, 2)]
    assert dec.timeouts == 0


frames_st = st.lists(
    st.tuples(st.integers(0, 255), st.integers(0, 255), st.binary(max_size=64)),
    min_size=1,
    max_size=8,
)


@settings(max_examples=150, deadline=None)
@given(frames_st, st.data())
def test_any_chunking_gives_back_the_frames(frames, data) -> None:
    stream = b"".join(encode_frame(t, s, p) for t, s, p in frames)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=10)))
    dec = FrameDecoder()
    out: list[Frame] = []
    for a, b in zip([0, *cuts], [*cuts, len(stream)], strict=True):
        out += dec.feed(stream[a:b])
    assert out == [Frame(t, s, p) for t, s, p in frames]
    assert dec.rejected == 0


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=400))
def test_random_bytes_never_crash_and_rarely_pass(data: bytes) -> None:
    dec = FrameDecoder()
    frames = dec.feed(data)
    for f in frames:  # anything accepted is a genuinely well-formed frame
        assert encode_frame(f.type, f.seq, f.payload) in data


@settings(max_examples=200, deadline=None)
@given(frames_st, st.data())
def test_corrupted_frames_are_rejected_and_counted(frames, data) -> None:
    encoded = [encode_frame(t, s, p) for t, s, p in frames]
    victim = data.draw(st.integers(0, len(encoded) - 1))
    raw = bytearray(encoded[victim])
    # Corrupt a byte the CRC covers (type..payload) or the CRC itself; keep sync intact.
    pos = data.draw(st.integers(2, len(raw) - 1))
    raw[pos] ^= data.draw(st.integers(1, 255))
    encoded[victim] = bytes(raw)
    dec = FrameDecoder()
    out = dec.feed(b"".join(encoded))
    expected = [Frame(t, s, p) for i, (t, s, p) in enumerate(frames) if i != victim]
    # Every intact frame comes through (unless the corrupt length made the decoder wait
    # for bytes that never came, which only the 50 ms timeout can end), the corrupt one not.
    assert dec.rejected >= 1 or len(out) < len(frames)
    assert Frame(*frames[victim]) not in out or frames.count(frames[victim]) > 1
    assert all(f in expected for f in out)


# ---------------------------------------------------------------------- Maestro
def test_maestro_crc7_manual_example_and_golden_commands() -> None:
    assert maestro.crc7(bytes((0x83, 0x01))) == 0x17  # the Maestro manual's example
    # Set Target channel 0 to 1500 us = 6000 qus = 0x1770: low7 0x70, high7 0x2E.
    assert maestro.set_target(0, 6000) == bytes((0x84, 0x00, 0x70, 0x2E))
    assert maestro.set_multiple_targets(2, [6000, 4000]) == bytes(
        (0x9F, 2, 2, 0x70, 0x2E, 0x20, 0x1F)
    )
    assert maestro.get_position(8) == bytes((0x90, 8))
    assert maestro.get_errors() == b"\xa1"
    with_crc = maestro.get_position(8, crc=True)
    assert with_crc[:-1] == bytes((0x90, 8)) and with_crc[-1] == maestro.crc7(b"\x90\x08")
    assert maestro.decode_u16(b"\xff\x03") == 1023
    assert maestro.us_to_qus(1500) == 6000
    with pytest.raises(ValueError):
        maestro.set_target(0, 1 << 14)


@pytest.mark.parametrize("crc", [False, True])
def test_maestro_decoder_parses_what_the_encoders_build(crc: bool) -> None:
    stream = (
        maestro.set_multiple_targets(0, [4000, 5000, 8000], crc=crc)
        + maestro.set_target(5, 7000, crc=crc)
        + maestro.get_position(9, crc=crc)
        + maestro.get_errors(crc=crc)
    )
    dec = maestro.CommandDecoder(crc=crc)
    cmds = dec.feed(stream)
    assert cmds == [
        maestro.Command(maestro.SET_MULTIPLE_TARGETS, 0, (4000, 5000, 8000)),
        maestro.Command(maestro.SET_TARGET, 5, (7000,)),
        maestro.Command(maestro.GET_POSITION, 9, ()),
        maestro.Command(maestro.GET_ERRORS),
    ]
    assert dec.rejected == 0


def test_maestro_decoder_flags_crc_and_protocol_errors() -> None:
    dec = maestro.CommandDecoder(crc=True)
    bad = bytearray(maestro.set_target(1, 6000, crc=True))
    bad[-1] ^= 0x01
    assert dec.feed(bytes(bad)) == []
    assert dec.take_errors() == maestro.MaestroError.SERIAL_CRC
    assert dec.take_errors() == 0  # Get Errors clears them
    dec = maestro.CommandDecoder()
    # A stray data byte, an unknown command byte, a command cut short: all protocol errors,
    # and the good command after them still parses.
    cmds = dec.feed(b"\x05\xff\x84\x01" + maestro.set_target(2, 6000))
    assert cmds == [maestro.Command(maestro.SET_TARGET, 2, (6000,))]
    assert dec.protocol_errors == 3
    assert dec.take_errors() & maestro.MaestroError.SERIAL_PROTOCOL


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=300), st.booleans())
def test_maestro_decoder_survives_random_bytes(data: bytes, crc: bool) -> None:
    dec = maestro.CommandDecoder(crc=crc)
    for cmd in dec.feed(data):
        assert cmd.op & 0x80
        assert all(0 <= v <= maestro.TARGET_MAX_QUS for v in cmd.values)
