"""The glove's wire protocol: one ASCII line per reading, checksummed (pure bytes in, frames
out; no I/O here).

A frame, NMEA style::

    $G,<seq>,<v_thumb>,<v_index>,<v_middle>,<v_ring>,<v_pinky>*<CS>\\r\\n

``seq`` counts readings 0..65535 and wraps (a gap is a frame lost on the way); the five
values are strip voltages in volts (``0.000`` .. ``9.999``, three decimals); ``CS`` is two
hex digits, the XOR of every byte between ``$`` and ``*``. A line ends with ``\\r\\n``,
``\\n`` or ``\\r`` alone (boards differ: Arduino's ``println`` sends ``\\r\\n``, some
only ``\\r``). A line longer than :data:`MAX_LINE` bytes, a wrong checksum, a wrong field
count, a value that is not a finite voltage in range, or bytes that are not ASCII make the
frame *bad*: it is skipped and counted, and reading goes on with the next ``$``. Nothing a
glove (or noise on the wire) sends can make the parser raise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

N_SENSORS = 5
MAX_LINE = 96
"""Longest frame accepted (bytes); a real one is about 45."""
MAX_VOLTS = 10.0
SEQ_MOD = 65536
HEX_DIGITS = frozenset("0123456789abcdefABCDEF")


@dataclass(frozen=True)
class GloveFrame:
    """One reading: ``seq`` and the five strip voltages (V), thumb to pinky."""

    seq: int
    volts: tuple[float, ...]


def checksum(body: bytes) -> int:
    """XOR of the bytes of ``body`` (what lies between ``$`` and ``*``)."""
    cs = 0
    for b in body:
        cs ^= b
    return cs


def encode_frame(seq: int, volts: tuple[float, ...] | list[float]) -> bytes:
    """The bytes of one frame (``seq`` taken modulo 65536; voltages clamped to 0..9.999 V)."""
    if len(volts) != N_SENSORS:
        raise ValueError(f"a frame carries {N_SENSORS} voltages, not {len(volts)}")
    values = ",".join(f"{min(max(float(v), 0.0), MAX_VOLTS - 0.001):.3f}" for v in volts)
    body = f"G,{seq % SEQ_MOD},{values}".encode("ascii")
    return b"$" + body + b"*" + f"{checksum(body):02X}".encode("ascii") + b"\r\n"


@dataclass
class ParserStats:
    """What the parser has seen: good ``frames``, ``bad`` frames by reason, ``lost`` frames
    (gaps in ``seq``), and ``junk_bytes`` outside any frame."""

    frames: int = 0
    bad: dict[str, int] = field(default_factory=dict)
    lost: int = 0
    junk_bytes: int = 0

    @property
    def bad_frames(self) -> int:
        return sum(self.bad.values())

    def to_json(self) -> dict[str, object]:
        return {
            "frames": self.frames,
            "bad_frames": self.bad_frames,
            "bad_by_reason": dict(sorted(self.bad.items())),
            "lost_frames": self.lost,
            "junk_bytes": self.junk_bytes,
        }


class FrameParser:
    """Turns a byte stream, fed in chunks of any size, into frames; never raises."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self._in_frame = False
        self._last_seq: int | None = None
        self.stats = ParserStats()

    def feed(self, data: bytes) -> list[GloveFrame]:
        """Parse ``data`` (appended to what came before); return the complete good frames."""
        out: list[GloveFrame] = []
        for byte in bytes(data):
            if byte == 0x24:  # '$': a frame starts (an unfinished one before it was cut off)
                if self._in_frame:
                    self._bad("truncated")
                self._buf.clear()
                self._in_frame = True
                continue
            if not self._in_frame:
                if byte not in (0x0D, 0x0A):
                    self.stats.junk_bytes += 1
                continue
            # '\r' or '\n' ends the line: a board that sends '\r' alone had every frame
            # run on into the next '$' and counted "truncated". The '\n' of a '\r\n' then
            # falls outside any frame, where line ends are not junk.
            if byte in (0x0D, 0x0A):
                frame = self._parse(bytes(self._buf))
                self._buf.clear()
                self._in_frame = False
                if frame is not None:
                    out.append(frame)
                continue
            self._buf.append(byte)
            if len(self._buf) > MAX_LINE:
                self._bad("too long")
                self._buf.clear()
                self._in_frame = False
        return out

    def resync(self) -> None:
        """Forget the frame in progress and the last ``seq``: the caller dropped input on
        purpose (old readings), so the gap that follows is not frames lost on the wire."""
        self._buf.clear()
        self._in_frame = False
        self._last_seq = None

    def _bad(self, reason: str) -> None:
        self.stats.bad[reason] = self.stats.bad.get(reason, 0) + 1

    def _parse(self, line: bytes) -> GloveFrame | None:
        body, star, cs_text = line.rpartition(b"*")
        if not star:
            self._bad("no checksum")
            return None
        try:
            text = body.decode("ascii")
            cs_str = cs_text.decode("ascii")
        except UnicodeDecodeError:
            self._bad("not ascii")
            return None
        # A '*' with no digits after it, or not hex ones, is a checksum fault: counted "not
        # ascii" it pointed at the baud rate, not at the sketch's checksum.
        if (
            len(cs_str) != 2
            or not all(c in HEX_DIGITS for c in cs_str)
            or int(cs_str, 16) != checksum(body)
        ):
            self._bad("checksum")
            return None
        fields = text.split(",")
        if len(fields) != 2 + N_SENSORS or fields[0] != "G":
            self._bad("fields")
            return None
        try:
            seq = int(fields[1])
            volts = tuple(float(f) for f in fields[2:])
        except ValueError:
            self._bad("number")
            return None
        if not 0 <= seq < SEQ_MOD or not all(
            math.isfinite(v) and 0.0 <= v < MAX_VOLTS for v in volts
        ):
            self._bad("range")
            return None
        if self._last_seq is not None:
            gap = (seq - self._last_seq - 1) % SEQ_MOD
            # A gap of nearly a whole wrap is a glove restarting its count, not 65 k losses.
            if gap < SEQ_MOD // 2:
                self.stats.lost += gap
        self._last_seq = seq
        self.stats.frames += 1
        return GloveFrame(seq, volts)
