"""The Pololu Maestro compact protocol, as pure bytes in and out.

For users with an off-the-shelf Maestro servo controller instead of handctl's firmware. The
commands handctl uses (Pololu Maestro user's guide, "Serial servo commands"):

* Set Target ``0x84, channel, low7, high7``: target in quarter-microseconds (0 = pulses off);
* Set Multiple Targets ``0x9F, count, first channel, (low7, high7) * count`` (Mini Maestro);
* Get Position ``0x90, channel`` -> 2 bytes, low byte first: on a channel configured as an
  input, the input's value, 0..1023 for 0..5 V on the analog channels (0..11) and exactly 0 or
  1023 on the digital ones;
* Get Errors ``0xA1`` -> 2 bytes, low first: the error bits, which it then clears.

With the Maestro's "Enable CRC" serial setting each command is followed by one CRC-7 byte
(polynomial x^7 + x^3 + 1, bits taken least significant first, i.e. 0x91 in the manual's
reflected form, start value 0); a command with a bad CRC is ignored and raises the CRC error
bit. The Maestro's serial timeout (a device setting, not a command) raises the timeout error
bit when no valid command has come for that long; handctl reads the errors every cycle.

Command bytes have their top bit set, data bytes never, so a parser resynchronises on the
next command byte after anything it rejects. Replies carry no framing: the host knows how
many bytes it asked for and treats a short reply as a lost cycle.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntEnum

SET_TARGET = 0x84
SET_SPEED = 0x87
SET_ACCELERATION = 0x89
GET_POSITION = 0x90
GET_MOVING_STATE = 0x93
SET_MULTIPLE_TARGETS = 0x9F
GET_ERRORS = 0xA1
GO_HOME = 0xA2
SIM_QUERY = 0xE0
"""Emulator extension (not a Maestro command: a real Maestro flags a protocol error and
answers nothing, which is how the host learns it talks to real hardware)."""

TARGET_MAX_QUS = (1 << 14) - 1
"""Largest target the 2 x 7 data bits carry (quarter-microseconds)."""
INPUT_MAX = 1023


class MaestroError(IntEnum):
    """Bits of the Get Errors reply."""

    SERIAL_SIGNAL = 1 << 0
    SERIAL_OVERRUN = 1 << 1
    SERIAL_BUFFER_FULL = 1 << 2
    SERIAL_CRC = 1 << 3
    SERIAL_PROTOCOL = 1 << 4
    SERIAL_TIMEOUT = 1 << 5
    SCRIPT_STACK = 1 << 6
    SCRIPT_CALL_STACK = 1 << 7
    SCRIPT_PROGRAM_COUNTER = 1 << 8


def describe_errors(bits: int) -> str:
    """The names of the error bits set in ``bits`` (``'none'`` when clear)."""
    names = [e.name.lower().replace("_", " ") for e in MaestroError if bits & e]
    return ", ".join(names) or "none"


def crc7(data: bytes) -> int:
    """The Maestro's CRC-7 of ``data`` (0x83 0x01 -> 0x17, the manual's example)."""
    crc = 0
    for byte in data:
        crc ^= byte
        for _ in range(8):
            if crc & 1:
                crc ^= 0x91
            crc >>= 1
    return crc


def with_crc(packet: bytes, crc: bool) -> bytes:
    """``packet`` followed by its CRC-7 byte when the Maestro has CRC enabled."""
    return packet + bytes((crc7(packet),)) if crc else packet


def _split(value: int) -> bytes:
    if not 0 <= value <= TARGET_MAX_QUS:
        raise ValueError(f"value {value} outside 0..{TARGET_MAX_QUS}")
    return bytes((value & 0x7F, (value >> 7) & 0x7F))


def _channel(channel: int) -> int:
    if not 0 <= channel <= 0x7F:
        raise ValueError(f"channel {channel} outside 0..127")
    return channel


def set_target(channel: int, target_qus: int, *, crc: bool = False) -> bytes:
    """Set Target: ``target_qus`` in quarter-microseconds (6000 = 1500 us; 0 = off)."""
    return with_crc(bytes((SET_TARGET, _channel(channel))) + _split(target_qus), crc)


def set_multiple_targets(first: int, targets_qus: Sequence[int], *, crc: bool = False) -> bytes:
    """Set Multiple Targets on ``len(targets_qus)`` consecutive channels from ``first``."""
    if not 1 <= len(targets_qus) <= 24:
        raise ValueError(f"{len(targets_qus)} targets; 1..24 allowed")
    body = bytes((SET_MULTIPLE_TARGETS, len(targets_qus), _channel(first)))
    return with_crc(body + b"".join(_split(t) for t in targets_qus), crc)


def get_position(channel: int, *, crc: bool = False) -> bytes:
    """Get Position of ``channel`` (its input value when it is an input)."""
    return with_crc(bytes((GET_POSITION, _channel(channel))), crc)


def get_errors(*, crc: bool = False) -> bytes:
    """Get Errors: reply is the error bits, which the Maestro then clears."""
    return with_crc(bytes((GET_ERRORS,)), crc)


def decode_u16(reply: bytes) -> int:
    """A 2-byte reply, low byte first."""
    if len(reply) != 2:
        raise ValueError(f"reply of {len(reply)} bytes, expected 2")
    return reply[0] | reply[1] << 8


def encode_u16(value: int) -> bytes:
    return bytes((value & 0xFF, (value >> 8) & 0xFF))


def us_to_qus(pulse_us: float) -> int:
    """Pulse width (us) to the Maestro's quarter-microsecond units."""
    return round(pulse_us * 4)


@dataclass(frozen=True, slots=True)
class Command:
    """One command as a Maestro parsed it: ``op`` byte, channel (or None), data values.

    ``values`` are the 14-bit targets of Set Target(s), the raw data of other commands.
    """

    op: int
    channel: int | None = None
    values: tuple[int, ...] = ()


_FIXED_DATA = {
    SET_TARGET: 3,
    SET_SPEED: 3,
    SET_ACCELERATION: 3,
    GET_POSITION: 1,
    GET_MOVING_STATE: 0,
    GET_ERRORS: 0,
    GO_HOME: 0,
    SIM_QUERY: 1,
}


class CommandDecoder:
    """The device side: parse the host's byte stream into :class:`Command` objects.

    Counts ``protocol_errors`` (a data byte outside a command, an unknown command byte, a
    command cut short by the next command byte) and ``crc_errors``, and keeps their bits in
    ``errors`` until :meth:`take_errors` (what Get Errors reports), as the Maestro does.
    """

    def __init__(self, *, crc: bool = False) -> None:
        self.crc = crc
        self._buf = bytearray()
        self.protocol_errors = 0
        self.crc_errors = 0
        self.commands = 0
        self.errors = 0

    @property
    def rejected(self) -> int:
        return self.protocol_errors + self.crc_errors

    def take_errors(self) -> int:
        bits, self.errors = self.errors, 0
        return bits

    def _need(self) -> int | None:
        """Data bytes the command in the buffer needs (None: not known yet)."""
        op = self._buf[0]
        if op == SET_MULTIPLE_TARGETS:
            if len(self._buf) < 2:
                return None
            return 2 + 2 * self._buf[1]
        return _FIXED_DATA[op]

    def feed(self, data: bytes) -> list[Command]:
        out: list[Command] = []
        for byte in data:
            if byte & 0x80:
                if self._buf:  # the previous command was cut short
                    self._protocol_error()
                if byte not in _FIXED_DATA and byte != SET_MULTIPLE_TARGETS:
                    self._protocol_error()
                    continue
                self._buf = bytearray((byte,))
            elif not self._buf:
                self._protocol_error()
                continue
            else:
                self._buf.append(byte)
            need = self._need()
            if need is None:
                continue
            if self._buf[0] == SET_MULTIPLE_TARGETS and not 1 <= self._buf[1] <= 24:
                self._protocol_error()
                self._buf.clear()
                continue
            total = 1 + need + (1 if self.crc else 0)
            if len(self._buf) < total:
                continue
            packet = bytes(self._buf)
            self._buf.clear()
            if self.crc:
                if crc7(packet[:-1]) != packet[-1]:
                    self.crc_errors += 1
                    self.errors |= MaestroError.SERIAL_CRC
                    continue
                packet = packet[:-1]
            out.append(self._command(packet))
            self.commands += 1
        return out

    def _protocol_error(self) -> None:
        self.protocol_errors += 1
        self.errors |= MaestroError.SERIAL_PROTOCOL
        self._buf.clear()

    @staticmethod
    def _command(packet: bytes) -> Command:
        op = packet[0]
        if op == SET_TARGET:
            return Command(op, packet[1], (packet[2] | packet[3] << 7,))
        if op == SET_MULTIPLE_TARGETS:
            pairs = packet[3:]
            values = tuple(pairs[i] | pairs[i + 1] << 7 for i in range(0, len(pairs), 2))
            return Command(op, packet[2], values)
        if len(packet) > 1:
            return Command(op, packet[1], tuple(packet[2:]))
        return Command(op)
