"""The handctl firmware protocol (docs/serial-protocol.md), as pure bytes in and out.

Nothing here touches a port: :func:`encode_frame` builds a frame, :class:`FrameDecoder` turns
a byte stream (any chunking, with noise, drops and garbage) back into frames, resynchronising
on the next ``A5 5A`` after anything it rejects and counting every rejection. The message
codecs below pack and unpack the payloads of the protocol's table. The serial backend, the
emulator and the tests all use these same functions, so both ends agree by construction and
the golden-frame tests pin them to the document.
"""

from __future__ import annotations

import binascii
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntEnum

SYNC = b"\xa5\x5a"
HEADER_LEN = 5
"""SYNC0, SYNC1, type, seq, len."""
CRC_LEN = 2
MAX_PAYLOAD = 64
FRAME_TIMEOUT_S = 0.050
"""A frame not completed within this time of its first byte is dropped (s)."""
PROTOCOL_VERSION = 1
MAX_SERVOS = 8
MAX_ANALOG = 8
ADC_MAX = 1023


class MsgType(IntEnum):
    """Frame types; host->device below 0x80, device->host from 0x80."""

    PING = 0x01
    SET_TARGETS = 0x02
    READ_SENSORS = 0x03
    CONFIGURE = 0x04
    GET_STATUS = 0x05
    PONG = 0x81
    SENSORS = 0x82
    ACK = 0x84
    STATUS = 0x85
    FAULT = 0x8E
    NAK = 0x8F
    # Emulator extension (docs/serial-protocol.md, "Emulator extension"): the firmware NAKs
    # these as unknown types, which is how the host learns it talks to a real device.
    SIM_QUERY = 0x60
    SIM_REPLY = 0xE0


class Flag(IntEnum):
    """Bits of the ``flags`` byte of SENSORS and STATUS."""

    WATCHDOG = 1 << 0
    RELAXED = 1 << 1
    CONFIGURED = 1 << 2
    ADC_OVERRUN = 1 << 3


class FaultCode(IntEnum):
    WATCHDOG = 1
    RESET = 2
    PULSE_RANGE = 3
    RX_OVERFLOW = 4


class NakReason(IntEnum):
    BAD_LENGTH = 1
    UNKNOWN_TYPE = 2
    OUT_OF_RANGE = 3


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final xor).

    The standard library's ``binascii.crc_hqx`` is exactly this CRC given init 0xFFFF.
    """
    return binascii.crc_hqx(data, 0xFFFF)


@dataclass(frozen=True, slots=True)
class Frame:
    """One decoded frame: its type byte, sequence number and payload."""

    type: int
    seq: int
    payload: bytes = b""


def encode_frame(msg_type: int, seq: int, payload: bytes = b"") -> bytes:
    """The bytes of one frame; ValueError for a payload over 64 bytes or a byte out of range."""
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"payload of {len(payload)} bytes; at most {MAX_PAYLOAD}")
    if not (0 <= msg_type <= 0xFF and 0 <= seq <= 0xFF):
        raise ValueError(f"type {msg_type} and seq {seq} must be bytes (0..255)")
    body = bytes((msg_type, seq, len(payload))) + payload
    return SYNC + body + struct.pack("<H", crc16(body))


class FrameDecoder:
    """Incremental frame decoder: feed bytes as they arrive, get the complete frames back.

    Rejected input is counted, never raised: ``bad_crc`` (a CRC mismatch), ``bad_length``
    (len > 64), ``timeouts`` (a frame not completed within ``timeout_s`` of its first byte,
    when :meth:`feed` is given the time) and ``skipped_bytes`` (bytes outside any frame).
    After a rejected frame the decoder resynchronises on the next ``A5 5A`` after its first
    sync byte, so a corrupted length cannot swallow the frames behind it.
    """

    def __init__(self, timeout_s: float = FRAME_TIMEOUT_S) -> None:
        self.timeout_s = timeout_s
        self._buf = bytearray()
        self._started: float | None = None
        self.frames = 0
        self.bad_crc = 0
        self.bad_length = 0
        self.timeouts = 0
        self.skipped_bytes = 0

    @property
    def rejected(self) -> int:
        """Frames dropped for any reason (the firmware's ``rx_errors``)."""
        return self.bad_crc + self.bad_length + self.timeouts

    @property
    def pending(self) -> bool:
        """True while bytes of a frame not yet complete are held (the timeout may drop them)."""
        return bool(self._buf)

    def clear(self) -> None:
        """Forget any partial frame (after a reconnect); counters are kept."""
        self._buf.clear()
        self._started = None

    def feed(self, data: bytes, now_s: float | None = None) -> list[Frame]:
        """Add received bytes (``now_s``: receive time, for the 50 ms frame timeout)."""
        if (
            now_s is not None
            and self._started is not None
            and self._buf
            and now_s - self._started > self.timeout_s
        ):
            # The partial frame in hand is stale: drop it, then hunt again from its byte 1.
            self.timeouts += 1
            del self._buf[:1]
            self._started = None
            self._hunt()
        self._buf += data
        out: list[Frame] = []
        while True:
            self._hunt()
            buf = self._buf
            if len(buf) < HEADER_LEN:
                break
            length = buf[4]
            if length > MAX_PAYLOAD:
                self.bad_length += 1
                del buf[:1]
                continue
            total = HEADER_LEN + length + CRC_LEN
            if len(buf) < total:
                break
            body = bytes(buf[2 : HEADER_LEN + length])
            (crc,) = struct.unpack_from("<H", buf, HEADER_LEN + length)
            if crc != crc16(body):
                self.bad_crc += 1
                del buf[:1]
                continue
            out.append(Frame(body[0], body[1], body[3:]))
            self.frames += 1
            del buf[:total]
            # Whatever follows began in this chunk, not with the frame just taken: it is
            # timed from now (below), as the firmware times each frame from its own first byte.
            self._started = None
        if self._buf:
            if self._started is None and now_s is not None:
                self._started = now_s
        else:
            self._started = None
        return out

    def _hunt(self) -> None:
        """Drop bytes before the next SYNC (keeping a trailing A5 that may start one)."""
        buf = self._buf
        at = buf.find(SYNC)
        if at < 0:
            keep = 1 if buf[-1:] == SYNC[:1] else 0
            drop = len(buf) - keep
        else:
            drop = at
        if drop:
            self.skipped_bytes += drop
            del buf[:drop]
            self._started = None


# ---------------------------------------------------------------------- message payloads
class PayloadError(ValueError):
    """A well-framed payload whose length or values do not fit its type."""


def encode_set_targets(pulses_us: Sequence[int]) -> bytes:
    """SET_TARGETS payload: one u16 pulse width (us) per servo; 0 relaxes a servo."""
    if not 1 <= len(pulses_us) <= MAX_SERVOS:
        raise ValueError(f"{len(pulses_us)} servos; 1..{MAX_SERVOS} allowed")
    return struct.pack(f"<{len(pulses_us)}H", *pulses_us)


def decode_set_targets(payload: bytes, n_servos: int) -> tuple[int, ...]:
    if len(payload) != 2 * n_servos:
        raise PayloadError(f"SET_TARGETS of {len(payload)} bytes for {n_servos} servos")
    return struct.unpack(f"<{n_servos}H", payload)


@dataclass(frozen=True, slots=True)
class Sensors:
    """A SENSORS reply: device clock (ms), flags, ADC counts per analog input, pad bits."""

    device_ms: int
    flags: int
    counts: tuple[int, ...]
    pad_bits: int

    def encode(self) -> bytes:
        n = len(self.counts)
        return struct.pack(
            f"<IB{n}HB", self.device_ms & 0xFFFFFFFF, self.flags, *self.counts, self.pad_bits
        )

    @classmethod
    def decode(cls, payload: bytes) -> Sensors:
        n, odd = divmod(len(payload) - 6, 2)
        if odd or not 0 <= n <= MAX_ANALOG:
            raise PayloadError(f"SENSORS payload of {len(payload)} bytes")
        ms, flags, *rest = struct.unpack(f"<IB{n}HB", payload)
        counts = tuple(rest[:n])
        if any(c > ADC_MAX for c in counts):
            raise PayloadError(f"SENSORS counts {counts} above {ADC_MAX}")
        return cls(ms, flags, counts, rest[n])


@dataclass(frozen=True, slots=True)
class Configure:
    """CONFIGURE payload (defaults: the firmware's state after reset)."""

    n_servos: int = 8
    n_analog: int = 8
    watchdog_ms: int = 500
    watchdog_action: int = 1
    sample_hz: int = 500
    pulse_min_us: int = 500
    pulse_max_us: int = 2500

    _FMT = "<BBHBHHH"

    def encode(self) -> bytes:
        return struct.pack(
            self._FMT,
            self.n_servos,
            self.n_analog,
            self.watchdog_ms,
            self.watchdog_action,
            self.sample_hz,
            self.pulse_min_us,
            self.pulse_max_us,
        )

    @classmethod
    def decode(cls, payload: bytes) -> Configure:
        if len(payload) != struct.calcsize(cls._FMT):
            raise PayloadError(f"CONFIGURE payload of {len(payload)} bytes")
        cfg = cls(*struct.unpack(cls._FMT, payload))
        cfg.check()
        return cfg

    def check(self) -> None:
        """PayloadError for a value outside the ranges of the protocol table."""
        ok = (
            1 <= self.n_servos <= MAX_SERVOS
            and 0 <= self.n_analog <= MAX_ANALOG
            and self.watchdog_action in (0, 1)
            and 10 <= self.sample_hz <= 1000
            and 100 <= self.pulse_min_us < self.pulse_max_us <= 3000
        )
        if not ok:
            raise PayloadError(f"CONFIGURE values out of range: {self}")


@dataclass(frozen=True, slots=True)
class Pong:
    protocol_version: int = PROTOCOL_VERSION
    fw_major: int = 1
    fw_minor: int = 0
    max_servos: int = MAX_SERVOS
    max_analog: int = MAX_ANALOG

    def encode(self) -> bytes:
        return bytes(
            (self.protocol_version, self.fw_major, self.fw_minor, self.max_servos, self.max_analog)
        )

    @classmethod
    def decode(cls, payload: bytes) -> Pong:
        if len(payload) != 5:
            raise PayloadError(f"PONG payload of {len(payload)} bytes")
        return cls(*payload)


@dataclass(frozen=True, slots=True)
class Status:
    rx_frames: int
    rx_errors: int
    watchdog_trips: int
    flags: int
    last_fault: int

    _FMT = "<HHHBB"

    def encode(self) -> bytes:
        return struct.pack(
            self._FMT,
            self.rx_frames & 0xFFFF,
            self.rx_errors & 0xFFFF,
            self.watchdog_trips & 0xFFFF,
            self.flags,
            self.last_fault,
        )

    @classmethod
    def decode(cls, payload: bytes) -> Status:
        if len(payload) != struct.calcsize(cls._FMT):
            raise PayloadError(f"STATUS payload of {len(payload)} bytes")
        return cls(*struct.unpack(cls._FMT, payload))


def two_bytes(payload: bytes, what: str) -> tuple[int, int]:
    """The (code, detail) of FAULT or (type, reason) of NAK."""
    if len(payload) != 2:
        raise PayloadError(f"{what} payload of {len(payload)} bytes")
    return payload[0], payload[1]


def frame_size(payload_len: int) -> int:
    """Bytes on the wire for a frame with ``payload_len`` payload bytes."""
    return HEADER_LEN + payload_len + CRC_LEN


def sensors_payload_len(n_analog: int) -> int:
    return 4 + 1 + 2 * n_analog + 1
