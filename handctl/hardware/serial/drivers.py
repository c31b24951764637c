"""One control cycle per protocol: write the pulses, read the sensors, in one write and one read.

A driver knows its protocol's bytes and timing and nothing of angles or torques: it takes
pulse widths (us) and returns raw :class:`DeviceSample` values. :class:`FirmwareDriver`
speaks handctl's own framed protocol; :class:`MaestroDriver` the Pololu Maestro's compact
protocol. Both also speak the emulator extension (see docs/serial.md) when the device on
the other end answers it, and fall back cleanly when it does not.
"""

from __future__ import annotations

import json
import math
import struct
import time
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from handctl.errors import HandctlError
from handctl.hardware.serial import maestro as mp
from handctl.hardware.serial.layout import WireLayout, maestro_channels
from handctl.hardware.serial.protocol import (
    PROTOCOL_VERSION,
    Configure,
    FaultCode,
    Flag,
    Frame,
    FrameDecoder,
    MsgType,
    NakReason,
    PayloadError,
    Pong,
    Sensors,
    encode_frame,
    encode_set_targets,
)
from handctl.hardware.serial.transport import HandLinkError, Transport
from handctl.objects import SHAPES, ObjectSpec

SIM_INFO = 0
SIM_RESET = 1
SIM_RELEASE = 2
SIM_OBJECT = 3
SIM_PLACE_PART = 4
SIM_PLACE = 5
SIM_LOADS = 6
SIM_HAND = 7
"""Emulator extension sub-commands (the byte after SIM_QUERY). SIM_PLACE_PART carries part
of a placement (JSON, see :func:`encode_placement`); SIM_PLACE carries its last part and
hangs the object. SIM_LOADS asks for the true load torque per motor (f64 N*m each, profile
order: 8 motors fill a frame's 64 bytes exactly), what the simulated operator feels.
SIM_HAND asks which hand profile the emulator emulates (see :func:`sim_hand_payload`)."""
PLACE_MAX_BYTES = 4096
"""Longest placement the emulator buffers (bytes of JSON)."""
CONNECT_TIMEOUT_S = 3.0
"""How long a board may take to answer its first ping after the port opens (s)."""
SIM_TIMEOUT_S = {
    SIM_INFO: 0.5,
    SIM_RESET: 3.0,
    SIM_RELEASE: 1.0,
    SIM_OBJECT: 1.0,
    SIM_PLACE_PART: 1.0,
    SIM_PLACE: 5.0,  # a mesh is read and its collision shape built
    SIM_LOADS: 0.5,
    SIM_HAND: 0.5,
}
"""The emulator's physics may take a while to reset a scene; a real device refuses at once
(firmware NAK) or stays silent (Maestro), so only the first probe waits."""


@dataclass(frozen=True, slots=True)
class DeviceSample:
    """One cycle's raw readings: ADC counts per analog input, pad bits, device clock."""

    counts: tuple[int, ...]
    pad_bits: int
    device_ms: int | None = None
    flags: int = 0


@dataclass(frozen=True, slots=True)
class SimInfo:
    """What the emulator extension reports: whether an object hangs in the hand, and why
    the request failed (``error``, empty when it did not)."""

    has_object: bool
    error: str = ""

    @classmethod
    def decode(cls, payload: bytes) -> SimInfo:
        if len(payload) < 2 or payload[0] != 1:
            raise PayloadError(f"emulator reply {payload.hex()} is not version 1 info")
        return cls(bool(payload[1]), payload[2:].decode("utf-8", "replace"))


INFO_ERROR_MAX = 62
"""Bytes of error text an info reply carries: 2 + 62 fills a firmware frame (64)."""


def sim_info_payload(has_object: bool, error: str = "") -> bytes:
    """An info reply: ``u8 version (1), u8 has_object``, then any error text (UTF-8)."""
    text = error.encode("utf-8")[:INFO_ERROR_MAX]
    return bytes((1, int(has_object))) + text


@dataclass(frozen=True, slots=True)
class Placement:
    """An object to hang in the emulated hand: its spec, the height of its lowest point below
    the index (m), and the trial's mass (kg), friction and offset (m) where they override the
    spec's (None: the spec's, then the profile's scene defaults, as the simulated hand does)."""

    spec: ObjectSpec
    height_m: float
    mass_kg: float | None = None
    friction: float | None = None
    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)


def encode_placement(p: Placement) -> bytes:
    """A placement as compact JSON (ASCII). Floats go as Python's shortest round-trip repr,
    so the emulator hangs exactly the object the simulated hand would."""
    s = p.spec
    doc = {
        "id": s.id,
        "shape": s.shape,
        "length_m": s.length_m,
        "diameter_m": s.diameter_m,
        "spec_mass_kg": s.mass_kg,
        "spec_friction": s.friction,
        # The emulator reads the mesh itself: it must see the same file (same machine).
        "mesh": None if s.mesh_path is None else str(Path(s.mesh_path).resolve()),
        "role": s.role,
        "height_m": p.height_m,
        "mass_kg": p.mass_kg,
        "friction": p.friction,
        "offset_m": list(p.offset_m),
    }
    return json.dumps(doc, separators=(",", ":"), ensure_ascii=True).encode("ascii")


def decode_placement(data: bytes) -> Placement | None:
    """The inverse of :func:`encode_placement`; JSON ``null`` empties the hand. ValueError,
    TypeError or KeyError for anything malformed."""
    doc = json.loads(data.decode("ascii"))
    if doc is None:
        return None
    if doc["shape"] not in SHAPES:
        raise ValueError(f"shape {doc['shape']!r}")

    def num(key: str, *, optional: bool = False) -> float | None:
        v = doc[key]
        if v is None and optional:
            return None
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ValueError(f"{key} {v!r} is not a finite number")
        return float(v)

    offset = doc["offset_m"]
    if not (isinstance(offset, list) and len(offset) == 3):
        raise ValueError(f"offset_m {offset!r} is not three numbers")
    spec = ObjectSpec(
        id=str(doc["id"]),
        shape=doc["shape"],
        length_m=num("length_m"),  # type: ignore[arg-type]
        diameter_m=num("diameter_m"),  # type: ignore[arg-type]
        mass_kg=num("spec_mass_kg", optional=True),
        friction=num("spec_friction", optional=True),
        mesh_path=None if doc["mesh"] is None else Path(doc["mesh"]),
        role=str(doc.get("role", "custom")),
    )
    return Placement(
        spec,
        num("height_m"),  # type: ignore[arg-type]
        num("mass_kg", optional=True),
        num("friction", optional=True),
        tuple(float(v) for v in offset),  # type: ignore[arg-type]
    )


@dataclass(frozen=True, slots=True)
class SimObject:
    displacement_mm: float
    contact_bits: int

    @classmethod
    def decode(cls, payload: bytes) -> SimObject:
        if len(payload) != 6:
            raise PayloadError(f"emulator object reply of {len(payload)} bytes")
        mm, bits = struct.unpack("<fH", payload)
        return cls(mm, bits)


class Driver(ABC):
    """A protocol's control cycle over an open :class:`Transport`."""

    def __init__(self, transport: Transport, layout: WireLayout, reply_timeout_s: float) -> None:
        self.tx = transport
        self.layout = layout
        self.reply_timeout_s = reply_timeout_s
        self.retries = 2
        """A cycle with no reply is sent twice more before the link counts as lost: a
        dropped byte must not end a grasp, and three timeouts still fit in 100 ms."""
        self.rejected = 0
        """Replies dropped (bad CRC, short, stale) over the session."""
        self.lost_cycles = 0
        self.faults: list[tuple[int, int]] = []
        self.connect_timeout_s = CONNECT_TIMEOUT_S
        self.watchdog_ms = 0
        """The watchdog period (ms) the device was configured with (0: none or off)."""

    @abstractmethod
    def connect(self, pulse_range_us: tuple[int, int]) -> None:
        """Check who answers, configure it; HandctlError (one line) if it is not our device."""

    @abstractmethod
    def exchange(self, pulses_us: Sequence[int]) -> DeviceSample:
        """One control cycle; HandLinkError once the device stops answering."""

    @abstractmethod
    def sim(self, sub: int, args: bytes = b"") -> bytes | None:
        """An emulator extension request; None from a real device (it does not answer)."""

    place_chunk = 0
    """Argument bytes one extension request may carry (0: placing is not possible)."""

    pong: Pong | None = None
    """What the firmware said of itself when it connected (None for a Maestro)."""

    def _lost(self, what: str) -> HandLinkError:
        ms = round(1000 * self.reply_timeout_s * (self.retries + 1))
        return HandLinkError(f"no reply from the hand on {self.tx.port} to {what} within {ms} ms")


class _NoReply(Exception):
    pass


class FirmwareDriver(Driver):
    """handctl's framed protocol (docs/serial-protocol.md)."""

    def __init__(self, transport: Transport, layout: WireLayout, reply_timeout_s: float) -> None:
        super().__init__(transport, layout, reply_timeout_s)
        self.decoder = FrameDecoder()
        self._seq = 0
        self._connected = False

    def _request(self, msg_type: int, payload: bytes, expect: int, timeout_s: float) -> Frame:
        self._seq = (self._seq + 1) & 0xFF
        seq = self._seq
        self.tx.write(encode_frame(msg_type, seq, payload))
        deadline = time.monotonic() + timeout_s
        while True:
            data = self.tx.read_some(deadline)
            now = time.monotonic()
            if not data and now >= deadline:
                raise _NoReply
            before = self.decoder.rejected
            frames = self.decoder.feed(data, now)
            self.rejected += self.decoder.rejected - before
            for frame in frames:
                if frame.type == MsgType.FAULT:
                    self._fault(frame)
                elif frame.seq != seq:
                    self.rejected += 1  # a late reply to an earlier request
                elif frame.type in (expect, MsgType.NAK):
                    return frame

    def _fault(self, frame: Frame) -> None:
        code, detail = (frame.payload + b"\0\0")[:2]
        self.faults.append((code, detail))
        if code == FaultCode.RESET and self._connected:
            raise HandLinkError(
                f"the hand on {self.tx.port} reset (FAULT 2, reset flags 0x{detail:02x}); "
                "its servos went limp"
            )

    def connect(self, pulse_range_us: tuple[int, int]) -> None:
        self._connected = False
        pong = None
        # Opening the port resets an Uno or Nano (DTR), and its bootloader waits about 1.5 s
        # before the sketch runs: keep pinging for a while before giving up.
        give_up = time.monotonic() + self.connect_timeout_s
        while time.monotonic() < give_up:
            try:
                frame = self._request(MsgType.PING, b"", MsgType.PONG, 0.3)
            except _NoReply:
                continue
            if frame.type == MsgType.PONG:
                try:
                    pong = Pong.decode(frame.payload)
                except PayloadError:
                    continue
                break
        if pong is None:
            raise HandctlError(
                f"no handctl firmware answers on {self.tx.port} (check the port, --baud "
                f"{self.tx.baudrate}, and that the board runs firmware/; a Pololu Maestro "
                "needs --protocol maestro)"
            )
        if pong.protocol_version != PROTOCOL_VERSION:
            raise HandctlError(
                f"the firmware on {self.tx.port} speaks protocol {pong.protocol_version}; "
                f"this handctl speaks {PROTOCOL_VERSION}"
            )
        n, a = len(self.layout.servos), len(self.layout.sensors)
        if n > pong.max_servos or a > pong.max_analog:
            raise HandctlError(
                f"the board on {self.tx.port} drives {pong.max_servos} servos and "
                f"{pong.max_analog} analog inputs; the hand needs {n} and {a}"
            )
        cfg = Configure(
            n_servos=n,
            n_analog=a,
            pulse_min_us=pulse_range_us[0],
            pulse_max_us=pulse_range_us[1],
        )
        ack: Frame | None = None
        for _ in range(3):  # a garbled frame on a noisy line is worth another try
            try:
                ack = self._request(MsgType.CONFIGURE, cfg.encode(), MsgType.ACK, 0.3)
                break
            except _NoReply:
                continue
        if ack is None:
            raise HandctlError(f"the board on {self.tx.port} did not acknowledge CONFIGURE")
        if ack.type != MsgType.ACK:
            raise HandctlError(
                f"the board on {self.tx.port} refused CONFIGURE {cfg} (NAK {ack.payload.hex()})"
            )
        self._connected = True
        self.pong = pong
        self.watchdog_ms = cfg.watchdog_ms

    def exchange(self, pulses_us: Sequence[int]) -> DeviceSample:
        payload = encode_set_targets(pulses_us)
        for _ in range(self.retries + 1):
            try:
                frame = self._request(
                    MsgType.SET_TARGETS, payload, MsgType.SENSORS, self.reply_timeout_s
                )
            except _NoReply:
                self.lost_cycles += 1
                continue
            if frame.type == MsgType.NAK:
                if frame.payload[1:2] == bytes((NakReason.BAD_LENGTH,)):
                    # The count of pulses is the one CONFIGURE set: a board that takes
                    # another count has lost that configuration (it reset, FAULT 2 unseen).
                    raise HandLinkError(
                        f"the hand on {self.tx.port} lost its configuration (it reset; it "
                        f"refused {len(pulses_us)} pulses); its servos went limp"
                    )
                raise HandLinkError(f"the hand refused SET_TARGETS (NAK {frame.payload.hex()})")
            try:
                s = Sensors.decode(frame.payload)
            except PayloadError:
                self.rejected += 1
                continue
            if not s.flags & Flag.CONFIGURED:
                # Before the count of inputs: a board that reset answers with its default 8,
                # which would pass for a garbled reply and end as "no reply".
                raise HandLinkError(
                    f"the hand on {self.tx.port} lost its configuration (it reset); its "
                    "servos went limp"
                )
            if len(s.counts) != len(self.layout.sensors):
                self.rejected += 1
                continue
            return DeviceSample(s.counts, s.pad_bits, s.device_ms, s.flags)
        raise self._lost("SET_TARGETS")

    place_chunk = 63  # a frame's 64 payload bytes less the sub-command byte

    def sim(self, sub: int, args: bytes = b"") -> bytes | None:
        try:
            frame = self._request(
                MsgType.SIM_QUERY, bytes((sub,)) + args, MsgType.SIM_REPLY, SIM_TIMEOUT_S[sub]
            )
        except _NoReply:
            return None
        return frame.payload if frame.type == MsgType.SIM_REPLY else None


class MaestroDriver(Driver):
    """A Pololu Mini Maestro in its compact protocol (CRC-7 optional)."""

    def __init__(
        self, transport: Transport, layout: WireLayout, reply_timeout_s: float, *, crc: bool
    ) -> None:
        super().__init__(transport, layout, reply_timeout_s)
        self.crc = crc
        self.sensor_ch, self.pad_ch = maestro_channels(layout)
        self.error_bits_seen = 0
        reads = b"".join(mp.get_position(c, crc=crc) for c in self.sensor_ch + self.pad_ch)
        self._reads = reads + mp.get_errors(crc=crc)
        self._reply_len = 2 * (len(self.sensor_ch) + len(self.pad_ch) + 1)
        self._rx = bytearray()

    def _read_exactly(self, n: int, timeout_s: float) -> bytes:
        """``n`` bytes, or fewer if the deadline passes; bytes beyond ``n`` wait in
        ``_rx`` for the next read (a read may return more than was asked for)."""
        deadline = time.monotonic() + timeout_s
        buf = self._rx
        while len(buf) < n:
            data = self.tx.read_some(deadline)
            if not data and time.monotonic() >= deadline:
                break
            buf += data
        out = bytes(buf[:n])
        del buf[:n]
        return out

    def _discard(self) -> None:
        self._rx.clear()
        self.tx.discard_input()

    def connect(self, pulse_range_us: tuple[int, int]) -> None:
        self._discard()
        self.tx.write(mp.get_errors(crc=self.crc))
        reply = self._read_exactly(2, 0.3)
        if len(reply) != 2:
            raise HandctlError(
                f"no Pololu Maestro answers on {self.tx.port} (check the port, --baud "
                f"{self.tx.baudrate}, the Maestro's serial mode and its CRC setting)"
            )
        if self.crc:
            # A Maestro with CRC off answers the command and then takes its CRC byte for a
            # stray data byte: a protocol error, which the next Get Errors reports (the first
            # one cleared whatever came before). Its commands would run unchecked.
            self.tx.write(mp.get_errors(crc=True))
            again = self._read_exactly(2, 0.3)
            if len(again) == 2 and mp.decode_u16(again) & mp.MaestroError.SERIAL_PROTOCOL:
                raise HandctlError(
                    f"the Maestro on {self.tx.port} takes the CRC byte after each command for "
                    "a protocol error: its 'Enable CRC' is off; run without --crc, or enable "
                    "CRC in the Maestro Control Center"
                )

    def exchange(self, pulses_us: Sequence[int]) -> DeviceSample:
        targets = [mp.us_to_qus(p) for p in pulses_us]
        packet = mp.set_multiple_targets(0, targets, crc=self.crc) + self._reads
        for _ in range(self.retries + 1):
            self.tx.write(packet)
            reply = self._read_exactly(self._reply_len, self.reply_timeout_s)
            if self._rx:
                # More than was asked for: a late reply is mixed in, nothing lines up.
                self.rejected += 1
                self._discard()
                continue
            if len(reply) != self._reply_len:
                # A byte was lost one way or the other: the replies no longer line up.
                self.lost_cycles += 1
                self._discard()
                continue
            values = [mp.decode_u16(reply[i : i + 2]) for i in range(0, len(reply), 2)]
            errors = values.pop()
            self.error_bits_seen |= errors
            if errors & (mp.MaestroError.SERIAL_CRC | mp.MaestroError.SERIAL_PROTOCOL):
                self.rejected += 1  # it dropped a corrupted command of ours
            if any(v > mp.INPUT_MAX for v in values):
                self.rejected += 1
                self._discard()
                continue
            counts = tuple(values[: len(self.sensor_ch)])
            pads = values[len(self.sensor_ch) :]
            bits = sum(1 << k for k, v in enumerate(pads) if v >= mp.INPUT_MAX // 2)
            # The serial timeout turned the servos off: the firmware's watchdog flag, for the
            # backend to judge (a timeout that covers only the idle time before a reset is
            # harmless; the bit stays set until this Get Errors, however long ago it fired).
            timed_out = errors & mp.MaestroError.SERIAL_TIMEOUT
            return DeviceSample(counts, bits, flags=Flag.WATCHDOG if timed_out else 0)
        raise self._lost("Set Multiple Targets")

    def sim(self, sub: int, args: bytes = b"") -> bytes | None:
        if args:
            return None  # the Maestro channel carries one sub-command byte, no arguments
        self._discard()
        self.tx.write(mp.with_crc(bytes((mp.SIM_QUERY, sub)), self.crc))
        head = self._read_exactly(1, SIM_TIMEOUT_S[sub])
        if not head:
            # A real Maestro flagged a protocol error and said nothing; clear the flag.
            self.tx.write(mp.get_errors(crc=self.crc))
            self._read_exactly(2, 0.3)
            return None
        body = self._read_exactly(head[0], 0.5)
        return body if len(body) == head[0] else None


def sim_info(driver: Driver, sub: int = SIM_INFO, args: bytes = b"") -> SimInfo | None:
    payload = driver.sim(sub, args)
    if payload is None:
        return None
    try:
        return SimInfo.decode(payload)
    except PayloadError:
        return None


def sim_place(driver: Driver, placement: Placement | None) -> SimInfo | None:
    """Hang ``placement`` in the emulated hand (None empties it); None when the device does
    not answer (a real one) or its channel cannot carry a placement."""
    if not driver.place_chunk:
        return None
    data = b"null" if placement is None else encode_placement(placement)
    n = driver.place_chunk
    parts = [data[i : i + n] for i in range(0, len(data), n)]
    for part in parts[:-1]:
        if sim_info(driver, SIM_PLACE_PART, part) is None:
            return None
    return sim_info(driver, SIM_PLACE, parts[-1])


HAND_DIGEST_BYTES = 8
"""Bytes of the profile's SHA-256 digest a SIM_HAND reply carries: enough to tell hands apart."""


def sim_hand_payload(name: str, digest_hex: str) -> bytes:
    """A SIM_HAND reply: ``u8 version (1)``, the first 8 bytes of the profile digest, then
    the profile's name (UTF-8, up to 55 bytes: the reply fills at most a frame's 64)."""
    digest = bytes.fromhex(digest_hex)[:HAND_DIGEST_BYTES]
    return bytes((1,)) + digest + name.encode("utf-8")[: 63 - HAND_DIGEST_BYTES]


def sim_hand(driver: Driver) -> tuple[str, str] | None:
    """The emulated hand's profile name and digest prefix (hex); None when the device does
    not say (a real one, or an emulator from before SIM_HAND)."""
    payload = driver.sim(SIM_HAND)
    if payload is None or len(payload) < 1 + HAND_DIGEST_BYTES or payload[0] != 1:
        return None
    digest = payload[1 : 1 + HAND_DIGEST_BYTES].hex()
    return payload[1 + HAND_DIGEST_BYTES :].decode("utf-8", "replace"), digest


def sim_loads(driver: Driver, n_motors: int) -> tuple[float, ...]:
    """The emulator's true load torque per motor (N*m, profile order)."""
    payload = driver.sim(SIM_LOADS)
    if payload is None or len(payload) != 8 * n_motors:
        raise HandLinkError("the emulator did not answer a load query")
    return struct.unpack(f"<{n_motors}d", payload)


def sim_object(driver: Driver) -> SimObject:
    payload = driver.sim(SIM_OBJECT)
    if payload is None:
        raise HandLinkError("the emulator did not answer an object query")
    try:
        obj = SimObject.decode(payload)
    except PayloadError as exc:
        # A reply of the wrong size is the stream out of step (on the Maestro channel, which
        # has no sequence numbers, a late answer to an earlier query): the link, not a bug.
        raise HandLinkError(f"the emulator's object reply was garbled ({exc})") from exc
    if math.isnan(obj.displacement_mm):
        return SimObject(0.0, obj.contact_bits)
    return obj
