"""A serial hand on a pseudo-terminal: answers exactly as the device would, with the
simulated hand as its physics.

:class:`Emulator` opens a pty, links a path of the user's choosing to its slave side and
serves it from a thread (``with Emulator(...) as emu:`` in tests, ``handctl emulate`` in a
terminal). Behind it, :class:`EmulatedHand` turns the pulses it receives into servo
commands of a :class:`~handctl.hardware.sim.backend.SimHand` and the simulated currents back
into ADC counts through the sensor model.

Choices, and why:

* **Lock-step time.** The physics advances one control period (1 / the profile's
  ``rate_hz``) per SET_TARGETS or READ_SENSORS frame (firmware) or per Set Target(s)
  command (Maestro), and ``device_ms`` is the simulated clock. A grasp is then the same
  whether the host paces itself in wall-clock time, as it must on a real hand, or runs as
  fast as the line allows (tests, benchmarks), and a slow machine cannot make the physics
  miss a period. Watchdogs and timeouts, which are about the host, use wall-clock time.
* **Line timing.** A pty moves bytes instantly; the emulator holds each reply until the
  request and the reply would have crossed a real line at ``baudrate`` (10 bits a byte), so
  loop rates measured over it are those of the real line.
* **No guard in the device.** Pulses go to the simulated servos without passing the
  simulated hand's own :class:`~handctl.hardware.safety.SafetyGuard` (the host's guard is
  the one under test); every pulse vector received is kept in :attr:`EmulatedHand.received`.
* **Ground truth by extension.** A real hand cannot say whether a finger touches the object
  or how far the object slid; the emulator answers an extra request for that (firmware type
  0x60, Maestro byte 0xE0; see docs/serial.md) so the source's hold test and undergrasp
  count work over the line. A real device refuses the request, and the host then runs no
  hold test.
"""

from __future__ import annotations

import math
import os
import random
import select
import struct
import termios
import threading
import time
import tty
from collections import deque
from collections.abc import Collection
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from handctl.calibration.model import ServoRange
from handctl.errors import HandctlError
from handctl.hardware.serial import drivers
from handctl.hardware.serial import maestro as mp
from handctl.hardware.serial.drivers import Placement
from handctl.hardware.serial.layout import (
    MAESTRO_CHANNELS,
    bits_from_pads,
    maestro_channels,
    wire_layout,
)
from handctl.hardware.serial.protocol import (
    Configure,
    FaultCode,
    Flag,
    FrameDecoder,
    MsgType,
    NakReason,
    PayloadError,
    Pong,
    Sensors,
    Status,
    encode_frame,
)
from handctl.objects import ObjectSpec
from handctl.profile import HandProfile
from handctl.units import in_to_m

PROTOCOLS = ("firmware", "maestro")


# ---------------------------------------------------------------------- faults
@dataclass
class Faults:
    """Injected faults. Times of ``disconnect_after_s``/``reset_after_s`` are device time
    (s of simulated time since the emulator started); probabilities are per byte."""

    disconnect_after_s: float | None = None
    reconnect_after_s: float = 0.5
    """Wall-clock pause before the link comes back after a disconnect (a replug)."""
    drop: float = 0.0
    corrupt: float = 0.0
    delay_s: float = 0.0
    reset_after_s: float | None = None
    stall: set[str] = field(default_factory=set)
    stuck: set[str] = field(default_factory=set)

    def describe(self) -> list[str]:
        out = []
        if self.disconnect_after_s is not None:
            out.append(f"disconnect after {self.disconnect_after_s:g} s")
        if self.reset_after_s is not None:
            out.append(f"device reset after {self.reset_after_s:g} s")
        if self.drop:
            out.append(f"drop {self.drop:g} of bytes")
        if self.corrupt:
            out.append(f"corrupt {self.corrupt:g} of bytes")
        if self.delay_s:
            out.append(f"delay replies {1000 * self.delay_s:g} ms")
        out += [f"stalled servo {m}" for m in sorted(self.stall)]
        out += [f"stuck sensor {m}" for m in sorted(self.stuck)]
        return out


FAULT_HELP = (
    "disconnect-after=2s, reset-after=3s, drop=0.01, corrupt=0.01, delay=20ms, "
    "stall=MOTOR, stuck-sensor=MOTOR"
)


_UNITS_S = {"ms": 1e-3, "s": 1.0, "": 1.0}


def parse_duration(text: str, what: str) -> float:
    """``2s``, ``250ms`` or a bare number of seconds; HandctlError naming ``what``."""
    t = text.strip().lower()
    unit = "ms" if t.endswith("ms") else "s" if t.endswith("s") else ""
    try:
        value = float(t[: len(t) - len(unit)]) * _UNITS_S[unit]
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value >= 0):
        raise HandctlError(f"{what}={text}: a duration such as 2s or 250ms is allowed")
    return value


def _probability(text: str, what: str) -> float:
    try:
        p = float(text)
    except ValueError:
        p = math.nan
    if not 0.0 <= p <= 1.0:
        raise HandctlError(f"--fault {what}={text}: a probability per byte 0..1 is allowed")
    return p


def parse_faults(specs: list[str], profile: HandProfile) -> Faults:
    """``--fault`` values into :class:`Faults`; one line naming the bad one otherwise."""
    faults = Faults()
    for spec in specs:
        key, sep, value = (s.strip() for s in spec.partition("="))
        key = key.lower()
        if not sep or not value:
            raise HandctlError(f"--fault {spec!r} is not NAME=VALUE; allowed: {FAULT_HELP}")
        if key == "disconnect-after":
            faults.disconnect_after_s = parse_duration(value, f"--fault {key}")
        elif key == "reset-after":
            faults.reset_after_s = parse_duration(value, f"--fault {key}")
        elif key == "drop":
            faults.drop = _probability(value, key)
        elif key == "corrupt":
            faults.corrupt = _probability(value, key)
        elif key == "delay":
            faults.delay_s = parse_duration(value, f"--fault {key}")
        elif key in ("stall", "stuck-sensor"):
            by_lower = {n.lower(): n for n in profile.motor_names}
            # An unknown motor -> one line naming the allowed ones.
            motor = profile.motor(by_lower.get(value.lower(), value)).name
            if key == "stuck-sensor":
                if profile.motor(motor).sensor is None:
                    sensed = ", ".join(m.name for m in profile.motors if m.sensor)
                    raise HandctlError(
                        f"--fault stuck-sensor={value}: motor {motor} has no current sensor; "
                        f"sensed motors: {sensed}"
                    )
                faults.stuck.add(motor)
            else:
                faults.stall.add(motor)
        else:
            raise HandctlError(f"unknown --fault {key!r}; allowed: {FAULT_HELP}")
    return faults


def _check_motors(profile: HandProfile, names: Collection[str], option: str) -> None:
    unknown = sorted(set(names) - set(profile.motor_names))
    if unknown:
        raise HandctlError(
            f"{option} {unknown[0]!r}: no such motor; allowed: {', '.join(profile.motor_names)}"
        )


# ---------------------------------------------------------------------- physics
class EmulatedHand:
    """The simulated hand behind the emulator: pulses in, ADC counts and pad bits out."""

    def __init__(
        self,
        profile: HandProfile,
        *,
        obj: ObjectSpec | None = None,
        height_in: float | None = None,
        seed: int = 0,
        zero_drift_v: float = 0.0,
        faults: Faults | None = None,
        mirrored: Collection[str] = (),
    ) -> None:
        """``mirrored``: motors whose servos are mounted mirrored (a longer pulse turns
        them back toward open), as InMoov hands mount some; the host drives them right only
        with a calibration whose range for them falls (``calibrate servo --range
        T3=2500:500``)."""
        from handctl.hardware.sim.backend import SimHand

        self.profile = profile
        self.layout = wire_layout(profile)
        self.placement: Placement | None = (
            None if obj is None or height_in is None else Placement(obj, in_to_m(height_in))
        )
        """What hangs in the hand at every scene reset: the ``--object`` the emulator was
        started with, or the last object the host placed (SIM_PLACE)."""
        self._place_buf = bytearray()
        self.faults = faults or Faults()
        _check_motors(profile, mirrored, "--mirrored")
        standard = ServoRange()
        flipped = ServoRange(standard.deg_lo, standard.us_hi, standard.deg_hi, standard.us_lo)
        self.mirrored = frozenset(mirrored)
        self.servo_maps = [
            flipped if name in self.mirrored else standard for name in profile.motor_names
        ]
        """Each emulated servo's physical pulse map, in motor order (a standard 180 degree
        servo, mirrored for the ``mirrored`` motors)."""
        self.sim = SimHand(profile, seed=seed, zero_drift_v=zero_drift_v)
        self.sim.open()
        self.received: deque[tuple[int, ...]] = deque(maxlen=500_000)
        """Every pulse vector (us; 0 = off) the host sent, in order."""
        self.names = list(profile.motor_names)
        self.relaxed = set(self.names)
        self._stuck: dict[int, float] = {}
        stall = [profile.servos[m.servo].stall_current_a * m.servos for m in profile.motors]
        self._stall_a = np.array(stall)
        self.counts = self._sample()
        self.pad_bits = 0
        self.reset_scene()

    def close(self) -> None:
        self.sim.close()

    @property
    def time_s(self) -> float:
        return self.sim.time_s

    def reset_scene(self) -> None:
        """Open the hand and hang the object again (the emulator's SIM_RESET).

        HandctlError if the placement cannot be hung (too large for the hand); the hand is
        then open and empty."""
        elapsed = self.sim.time_s
        self.sim.reset()
        self._t_offset = getattr(self, "_t_offset", 0.0) + elapsed
        p = self.placement
        try:
            if p is not None:
                self.sim.load_object(
                    p.spec, p.height_m, mass_kg=p.mass_kg, friction=p.friction, offset_m=p.offset_m
                )
        finally:
            self.counts = self._sample()

    def place(self, placement: Placement | None) -> str:
        """Hang ``placement`` now and at every scene reset (None: an empty hand); the error
        text ('' when placed) is what the host is told.

        The object is hung into the hand as it stands, without resetting it, as the simulated
        hand's ``load_object`` does after its reset: the same sequence of physics steps, so a
        trial over the line starts from the state a simulated one does."""
        self.placement = placement
        try:
            if placement is None:
                self.reset_scene()
            else:
                p = placement
                self.sim.load_object(
                    p.spec, p.height_m, mass_kg=p.mass_kg, friction=p.friction, offset_m=p.offset_m
                )
        except HandctlError as exc:
            self.placement = None
            self.reset_scene()  # an open, empty hand: nothing half placed
            # A reply frame has room for about 60 bytes: the host names the object, so send
            # the reason only, up to its first clause.
            text = str(exc)
            if placement is not None and text.startswith(f"object {placement.spec.id} "):
                text = text[len(f"object {placement.spec.id} ") :]
            return text.split(";")[0].strip()
        return ""

    @property
    def device_s(self) -> float:
        """Simulated time since the emulator started (s), across scene resets."""
        return self._t_offset + self.sim.time_s

    def apply(self, pulses_us: list[int], *, from_host: bool = True) -> None:
        """New pulses for the servos in profile order (0 = stop pulsing: the servo goes limp).

        ``from_host`` pulses came off the wire and are kept in :attr:`received`; the
        device's own changes (a relax by the watchdog, a reconfiguration) are not."""
        if from_host:
            self.received.append(tuple(pulses_us))
        commands: dict[str, float] = {}
        horns = self.sim.servos.horn
        for i, (name, p) in enumerate(zip(self.names, pulses_us, strict=False)):
            if p == 0:
                self.relaxed.add(name)
                commands[name] = float(horns[i])  # an unpowered servo does not drive
                continue
            self.relaxed.discard(name)
            commands[name] = self.servo_maps[i].us_to_angle(p)
        # Straight to the servos: the device has no handctl safety guard.
        self.sim._send(commands)
        for name in self.faults.stall:
            i = self.names.index(name)
            self.sim.servos.horn[i] = self._stall_horn(i)

    def _stall_horn(self, i: int) -> float:
        held = getattr(self, "_stall_at", {})
        self._stall_at = held
        return held.setdefault(i, float(self.sim.servos.horn[i]))

    def relax_all(self) -> None:
        self.apply([0] * len(self.names), from_host=False)

    def step(self) -> None:
        """One control period of physics, then sample the sensors."""
        reading = self.sim._step()
        for name in self.faults.stall:
            i = self.names.index(name)
            self.sim.servos.horn[i] = self._stall_horn(i)
        self.counts = self._sample()
        self.pad_bits = bits_from_pads(
            self.layout, {n: mr.pads for n, mr in reading.motors.items()}
        )

    def _sample(self) -> list[int]:
        servos = self.sim.servos
        current = servos.current_a(self.sim._load).copy()
        for i, name in enumerate(self.names):
            if name in self.relaxed:
                current[i] = 0.0
            elif name in self.faults.stall:
                blocked = abs(servos.command[i] - servos.horn[i]) > servos.half_band[i]
                current[i] = self._stall_a[i] if blocked else current[i]
        counts = [int(c) for c in self.sim.sensors.sample_counts(current)]
        for j, name in enumerate(self.layout.sensors):
            if name in self.faults.stuck:
                counts[j] = int(self._stuck.setdefault(j, counts[j]))
        return counts

    # -- the emulator extension -------------------------------------------------------
    def sim_request(self, sub: int, args: bytes = b"") -> bytes | None:
        """The reply payload to extension request ``sub`` with its argument bytes; None for
        a request the emulator does not know (the device NAKs it)."""
        if sub == drivers.SIM_PLACE_PART:
            # A placement longer than one frame comes in parts, the last one as SIM_PLACE.
            if len(self._place_buf) + len(args) > drivers.PLACE_MAX_BYTES:
                self._place_buf.clear()
                return drivers.sim_info_payload(self.sim.has_object, "placement too long")
            self._place_buf += args
            return drivers.sim_info_payload(self.sim.has_object)
        if sub == drivers.SIM_PLACE:
            text = bytes(self._place_buf + args)
            self._place_buf.clear()
            try:
                placement = drivers.decode_placement(text)
            except (ValueError, TypeError, KeyError, HandctlError) as exc:
                return drivers.sim_info_payload(self.sim.has_object, f"bad placement: {exc}")
            error = self.place(placement)
            return drivers.sim_info_payload(self.sim.has_object, error)
        if args:
            return None  # the other requests take no arguments
        if sub == drivers.SIM_HAND:
            return drivers.sim_hand_payload(self.profile.name, self.profile.digest)
        if sub == drivers.SIM_LOADS:
            loads = self.sim.load_torques_nm() or {}
            return struct.pack(f"<{len(self.names)}d", *(loads.get(n, 0.0) for n in self.names))
        if sub == drivers.SIM_RESET:
            self.reset_scene()
        elif sub == drivers.SIM_RELEASE:
            if self.sim.has_object:
                self.sim.release_object()
        elif sub == drivers.SIM_OBJECT:
            if not self.sim.has_object:
                return struct.pack("<fH", math.nan, 0)
            contacts = self.sim.contacts() or {}
            bits = sum(1 << i for i, n in enumerate(self.names) if contacts.get(n))
            return struct.pack("<fH", self.sim.object_displacement_mm(), bits)
        elif sub != drivers.SIM_INFO:
            return None
        return drivers.sim_info_payload(self.sim.has_object)


# ---------------------------------------------------------------------- devices
class FirmwareDevice:
    """handctl's firmware, as docs/serial-protocol.md specifies it."""

    def __init__(self, hand: EmulatedHand, *, extensions: bool = True) -> None:
        self.hand = hand
        self.extensions = extensions
        """False: NAK the emulator extension as an unknown type, as the real firmware does."""
        self.power_on()

    def power_on(self) -> None:
        # A reset starts everything again, as fw_init does: counters, a half-received frame.
        self.decoder = FrameDecoder()
        self.rx_frames = 0
        self.rx_errors = 0
        self.watchdog_trips = 0
        self.config = Configure()
        self.configured = False
        self.pulses = [0] * self.config.n_servos
        self.flags_pending = 0
        self.last_fault = 0
        self.tripped = False
        self.armed = False
        """The watchdog is armed by the first valid frame after reset."""
        self.last_valid = time.monotonic()
        self.hand.relax_all()

    def boot_message(self) -> bytes:
        """FAULT 2 (reset), sent once after power-up; detail = power-on reset flag."""
        self.last_fault = FaultCode.RESET
        return encode_frame(MsgType.FAULT, 0, bytes((FaultCode.RESET, 0x01)))

    def watchdog(self, now: float) -> bytes:
        """Time passing with no byte received (the firmware's ``fw_poll``): what it sends.

        First the frame timeout: a partial frame older than 50 ms is dropped and the bytes
        after its first are parsed again, so a frame that began inside it is answered now,
        not when the next bytes arrive. Then the watchdog (FAULT 1, once per trip)."""
        found = b"".join(self.handle(b"", now)) if self.decoder.pending else b""
        wd = self.config.watchdog_ms
        if not wd or not self.armed or self.tripped or now - self.last_valid < wd / 1000:
            return found
        self.tripped = True
        self.watchdog_trips += 1
        self.flags_pending |= Flag.WATCHDOG
        self.last_fault = FaultCode.WATCHDOG
        if self.config.watchdog_action == 1:
            self.pulses = [0] * self.config.n_servos
            self.hand.relax_all()
        return found + encode_frame(
            MsgType.FAULT, 0, bytes((FaultCode.WATCHDOG, self.config.watchdog_action))
        )

    def _flags(self, *, sensors: bool = False) -> int:
        """The flags byte; the watchdog bit reads "since the last SENSORS", so only a
        SENSORS reply (``sensors``) clears it, not a STATUS."""
        flags = self.flags_pending
        if sensors:
            self.flags_pending = 0
        if all(p == 0 for p in self.pulses):
            flags |= Flag.RELAXED
        if self.configured:
            flags |= Flag.CONFIGURED
        return flags

    def _sensors(self, seq: int) -> bytes:
        n = self.config.n_analog
        counts = (list(self.hand.counts) + [0] * n)[:n]
        ms = round(1000 * self.hand.device_s)
        payload = Sensors(ms, self._flags(sensors=True), tuple(counts), self.hand.pad_bits).encode()
        return encode_frame(MsgType.SENSORS, seq, payload)

    def handle(self, data: bytes, now: float) -> list[bytes]:
        replies: list[bytes] = []
        before = self.decoder.rejected
        frames = self.decoder.feed(data, now)
        self.rx_errors += self.decoder.rejected - before
        for f in frames:
            self.rx_frames += 1
            self.last_valid = now
            self.tripped = False
            self.armed = True

            def nak(reason: int, f=f) -> bytes:
                self.rx_errors += 1  # a refused frame counts as an error (STATUS)
                return encode_frame(MsgType.NAK, f.seq, bytes((f.type, reason)))

            if f.type in (MsgType.PING, MsgType.READ_SENSORS, MsgType.GET_STATUS) and f.payload:
                replies.append(nak(NakReason.BAD_LENGTH))  # these carry no payload
            elif f.type == MsgType.PING:
                replies.append(encode_frame(MsgType.PONG, f.seq, Pong().encode()))
            elif f.type == MsgType.SET_TARGETS:
                n = self.config.n_servos
                if len(f.payload) != 2 * n:
                    replies.append(nak(NakReason.BAD_LENGTH))
                    continue
                asked = list(struct.unpack(f"<{n}H", f.payload))
                for i, p in enumerate(asked):
                    lo, hi = self.config.pulse_min_us, self.config.pulse_max_us
                    if p != 0 and not lo <= p <= hi:
                        # Second line of defence: refuse, keep the last pulse, report it.
                        replies.append(
                            encode_frame(MsgType.FAULT, f.seq, bytes((FaultCode.PULSE_RANGE, i)))
                        )
                        self.last_fault = FaultCode.PULSE_RANGE
                        asked[i] = self.pulses[i] if i < len(self.pulses) else 0
                self.pulses = asked
                self.hand.apply(asked)
                self.hand.step()
                replies.append(self._sensors(f.seq))
            elif f.type == MsgType.READ_SENSORS:
                self.hand.step()
                replies.append(self._sensors(f.seq))
            elif f.type == MsgType.CONFIGURE:
                try:
                    cfg = Configure.decode(f.payload)
                except PayloadError:
                    bad_len = len(f.payload) != 11
                    reason = NakReason.BAD_LENGTH if bad_len else NakReason.OUT_OF_RANGE
                    replies.append(nak(reason))
                    continue
                self.config = cfg
                self.configured = True
                # Servos beyond n_servos, and pulses the new range refuses, stop pulsing.
                kept = (self.pulses + [0] * cfg.n_servos)[: cfg.n_servos]
                self.pulses = [p if cfg.pulse_min_us <= p <= cfg.pulse_max_us else 0 for p in kept]
                pad = [0] * (len(self.hand.names) - len(self.pulses))
                self.hand.apply(self.pulses + pad, from_host=False)
                replies.append(encode_frame(MsgType.ACK, f.seq, bytes((f.type,))))
            elif f.type == MsgType.GET_STATUS:
                status = Status(
                    self.rx_frames, self.rx_errors, self.watchdog_trips, self._flags(),
                    self.last_fault,
                )  # fmt: skip
                replies.append(encode_frame(MsgType.STATUS, f.seq, status.encode()))
            elif f.type == MsgType.SIM_QUERY and self.extensions and f.payload:
                answer = self.hand.sim_request(f.payload[0], f.payload[1:])
                if answer is None:
                    replies.append(nak(NakReason.OUT_OF_RANGE))
                else:
                    replies.append(encode_frame(MsgType.SIM_REPLY, f.seq, answer))
            else:
                replies.append(nak(NakReason.UNKNOWN_TYPE))
        return replies


class MaestroDevice:
    """A Pololu Mini Maestro 24 with servos on 0..n-1, sensors and pads on inputs after them.

    Its channel ranges are taken as configured for 180 degree servos (500..2500 us; the
    factory default is 992..2000 us, which a user widens in the Maestro Control Center).
    ``serial_timeout_s`` is the Maestro's serial timeout setting (0 = off, its default).
    """

    MIN_QUS = 2000
    MAX_QUS = 10000

    def __init__(
        self,
        hand: EmulatedHand,
        *,
        crc: bool = False,
        serial_timeout_s: float = 0.0,
        extensions: bool = True,
    ):
        self.hand = hand
        self.extensions = extensions
        self.decoder = mp.CommandDecoder(crc=crc)
        self.sensor_ch, self.pad_ch = maestro_channels(hand.layout)
        self.serial_timeout_s = serial_timeout_s
        self.power_on()

    def power_on(self) -> None:
        self.targets = [0] * MAESTRO_CHANNELS
        self.last_valid = time.monotonic()
        self.timed_out = False
        self.hand.relax_all()

    def boot_message(self) -> bytes:
        return b""  # a Maestro announces nothing

    def watchdog(self, now: float) -> bytes:
        t = self.serial_timeout_s
        if t and not self.timed_out and now - self.last_valid >= t:
            self.timed_out = True
            self.decoder.errors |= mp.MaestroError.SERIAL_TIMEOUT
            self.targets = [0] * len(self.targets)
            self.hand.relax_all()
        return b""

    def _position(self, channel: int) -> int:
        if channel in self.sensor_ch:
            return self.hand.counts[self.sensor_ch.index(channel)]
        if channel in self.pad_ch:
            k = self.pad_ch.index(channel)
            return mp.INPUT_MAX if self.hand.pad_bits >> k & 1 else 0
        return self.targets[channel] if channel < len(self.targets) else 0

    def handle(self, data: bytes, now: float) -> list[bytes]:
        replies: list[bytes] = []
        n = len(self.hand.names)
        for cmd in self.decoder.feed(data):
            self.last_valid = now
            self.timed_out = False
            if cmd.op in (mp.SET_TARGET, mp.SET_MULTIPLE_TARGETS):
                assert cmd.channel is not None
                for k, v in enumerate(cmd.values):
                    ch = cmd.channel + k
                    if ch < len(self.targets):
                        # The Maestro clamps a target to the channel's range; 0 means off.
                        self.targets[ch] = 0 if v == 0 else min(max(v, self.MIN_QUS), self.MAX_QUS)
                raw = [self.targets[i] for i in range(n)]
                self.hand.apply([round(q / 4) for q in raw])
                self.hand.step()
            elif cmd.op == mp.GET_POSITION:
                assert cmd.channel is not None
                replies.append(mp.encode_u16(self._position(cmd.channel)))
            elif cmd.op == mp.GET_ERRORS:
                replies.append(mp.encode_u16(self.decoder.take_errors()))
            elif cmd.op == mp.GO_HOME:
                self.targets = [0] * len(self.targets)
                self.hand.relax_all()
            elif cmd.op == mp.SIM_QUERY and not self.extensions:
                # A real Maestro does not know the byte: a protocol error, and no reply.
                self.decoder.errors |= mp.MaestroError.SERIAL_PROTOCOL
            elif cmd.op == mp.SIM_QUERY:
                answer = self.hand.sim_request(cmd.channel or 0) or b""
                replies.append(bytes((len(answer),)) + answer)
        return replies


# ---------------------------------------------------------------------- the pty server
_RATES = {
    getattr(termios, name): int(name[1:])
    for name in dir(termios)
    if name[:1] == "B" and name[1:].isdigit() and name != "B0"  # B0 is "hang up"
}
"""termios speed constants -> bits/s: the rates whose mismatch the emulator can tell."""

SPIN_S = 0.001
"""The last stretch of a line-timing wait is spun, not slept: a shared VM's sleep overshoots
by about a millisecond, a fifth of a whole cycle at 115200 baud."""


def _sleep_until(due: float) -> None:
    wait = due - time.monotonic()
    if wait > SPIN_S:
        time.sleep(wait - SPIN_S)
    while time.monotonic() < due:
        pass


class Emulator:
    """Serve an emulated hand on a pseudo-terminal linked at ``link``, from a thread."""

    def __init__(
        self,
        profile: HandProfile,
        link: str | Path,
        *,
        protocol: str = "firmware",
        obj: ObjectSpec | None = None,
        height_in: float | None = None,
        faults: Faults | None = None,
        seed: int = 0,
        baudrate: int = 115200,
        line_timing: bool = True,
        crc: bool = False,
        serial_timeout_s: float = 0.0,
        zero_drift_v: float = 0.0,
        extensions: bool = True,
        mirrored: Collection[str] = (),
    ) -> None:
        """``extensions=False`` answers no emulator extension request, as a real device: the
        host then runs no hold test and cannot place objects (tests of that path).
        ``mirrored``: motors whose servos are mounted mirrored (see :class:`EmulatedHand`)."""
        if protocol not in PROTOCOLS:
            raise HandctlError(f"unknown protocol {protocol!r}; allowed: {', '.join(PROTOCOLS)}")
        if faults is not None and faults.reset_after_s is not None and protocol == "maestro":
            raise HandctlError(
                "--fault reset-after: a Maestro reports no reset over its compact protocol; "
                "use it with --protocol firmware"
            )
        _check_motors(profile, mirrored, "--mirrored")  # before a pty is opened
        self.profile = profile
        self.link = Path(link)
        if self.link.exists() and not self.link.is_symlink():
            raise HandctlError(f"--link {str(self.link)!r} exists and is not a link; remove it")
        from handctl.outfiles import check_parent_dir

        check_parent_dir(self.link, what="--link")
        if self.link.is_symlink() and self.link.exists():
            # A link to a pty that is open belongs to a running emulator (one killed outright
            # leaves a link to a pty that is gone, which is replaced): taking it over would
            # send the host to this hand unseen, and that one would remove ours when stopped.
            raise HandctlError(
                f"--link {str(self.link)!r} already leads to {os.readlink(self.link)}, which "
                "is open (another emulator serving it?): stop that one, pick another --link, "
                "or remove the link if nothing serves it"
            )
        self._pty_name = ""
        """The pty our link leads to (while plugged): only that link is ours to remove."""
        self.protocol = protocol
        self.faults = faults or Faults()
        self.baudrate = baudrate
        self.line_timing = line_timing
        self._rng = random.Random(seed)
        self._init = dict(
            obj=obj,
            height_in=height_in,
            seed=seed,
            zero_drift_v=zero_drift_v,
            mirrored=tuple(mirrored),
        )
        self._crc = crc
        self._serial_timeout_s = serial_timeout_s
        self.extensions = extensions
        self.hand: EmulatedHand | None = None
        self.device: FirmwareDevice | MaestroDevice | None = None
        self._master = -1
        self._slave = -1
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.ready = threading.Event()
        self.disconnected_at: float | None = None
        """Wall time (time.monotonic) the injected disconnect happened."""
        self.reset_at: float | None = None
        self.bytes_in = 0
        self.bytes_out = 0
        self.error: BaseException | None = None
        self.misclocked_bytes = 0
        """Bytes the host sent at another bit rate than ``baudrate`` (dropped: garbage to a
        real UART); :attr:`host_baud` is the rate they came at."""
        self.host_baud: int | None = None

    # -- lifecycle ---------------------------------------------------------------------
    def start(self) -> Emulator:
        self.hand = EmulatedHand(self.profile, faults=self.faults, **self._init)  # type: ignore[arg-type]
        if self.protocol == "firmware":
            self.device = FirmwareDevice(self.hand, extensions=self.extensions)
        else:
            self.device = MaestroDevice(
                self.hand,
                crc=self._crc,
                serial_timeout_s=self._serial_timeout_s,
                extensions=self.extensions,
            )
        self._plug()
        self._thread = threading.Thread(target=self._serve, name="handctl-emulator", daemon=True)
        self._thread.start()
        self.ready.set()
        return self

    def stop(self) -> None:
        self._stop.set()
        # Not started if start() was interrupted between making the thread and starting it
        # (a SIGTERM right after the link appeared): joining it would raise RuntimeError.
        if self._thread is not None and self._thread.ident is not None:
            self._thread.join(timeout=5)
        self._unplug()
        if self.hand is not None:
            self.hand.close()
            self.hand = None

    def __enter__(self) -> Emulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def wait(self) -> None:
        """Block until stopped (Ctrl-C in ``handctl emulate``)."""
        while self._thread is not None and self._thread.is_alive():
            self._thread.join(0.2)
        if self.error is not None:
            raise self.error

    @property
    def received(self) -> deque[tuple[int, ...]]:
        assert self.hand is not None
        return self.hand.received

    def _plug(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no line discipline, before the host opens it
        self._master, self._slave = master, slave
        name = os.ttyname(slave)
        if self.link.is_symlink():
            self.link.unlink()
        os.symlink(name, self.link)
        self._pty_name = name
        assert self.device is not None
        boot = self.device.boot_message()
        if boot:
            os.write(master, boot)

    def _unplug(self) -> None:
        for fd in (self._master, self._slave):
            if fd >= 0:
                os.close(fd)
        self._master = self._slave = -1
        if self.link.is_symlink() and os.readlink(self.link) == self._pty_name:
            self.link.unlink()
        self._pty_name = ""

    def _line_rate(self) -> int | None:
        """The bit rate the host set on the line (bits/s); None when it cannot be told (a
        rate termios has no constant for)."""
        try:
            speed = termios.tcgetattr(self._slave)[4]
        except (termios.error, OSError):
            return None
        return _RATES.get(speed)

    # -- the device loop ---------------------------------------------------------------
    def _mangle(self, data: bytes) -> bytes:
        f = self.faults
        if not (f.drop or f.corrupt):
            return data
        out = bytearray()
        for b in data:
            if f.drop and self._rng.random() < f.drop:
                continue
            if f.corrupt and self._rng.random() < f.corrupt:
                b ^= 1 << self._rng.randrange(8)
            out.append(b)
        return bytes(out)

    def _serve(self) -> None:
        try:
            self._loop()
        except BaseException as exc:  # reported by wait(); a thread must not die silently
            self.error = exc

    def _loop(self) -> None:
        assert self.device is not None and self.hand is not None
        dev, hand, f = self.device, self.hand, self.faults
        byte_s = 10.0 / self.baudrate
        rx_started: float | None = None
        rx_bytes = 0
        while not self._stop.is_set():
            if self._master < 0:
                time.sleep(0.01)
                continue
            ready, _, _ = select.select([self._master], [], [], 0.01)
            now = time.monotonic()
            alarm = dev.watchdog(now)
            if alarm:
                os.write(self._master, alarm)
            if f.disconnect_after_s is not None and hand.device_s >= f.disconnect_after_s:
                f.disconnect_after_s = None  # once: the replugged link stays up
                self.disconnected_at = time.monotonic()  # before: the host may be quicker
                self._unplug()
                time.sleep(f.reconnect_after_s)
                dev.power_on()
                self._plug()
                continue
            if f.reset_after_s is not None and hand.device_s >= f.reset_after_s:
                f.reset_after_s = None
                self.reset_at = now
                dev.power_on()
                os.write(self._master, dev.boot_message())
            if not ready:
                continue
            try:
                data = os.read(self._master, 4096)
            except OSError:
                continue
            self.bytes_in += len(data)
            rate = self._line_rate()
            if rate is not None and rate != self.baudrate and self.baudrate in _RATES.values():
                # A pty moves bytes at any rate; a real UART at another rate than the
                # host's sees framing errors and garbage, and answers nothing.
                self.misclocked_bytes += len(data)
                self.host_baud = rate
                continue
            if rx_started is None:
                rx_started = now  # the request's first byte: the line time counts from here
            rx_bytes += len(data)
            replies = dev.handle(self._mangle(data), now)
            if not replies:
                continue
            reply = b"".join(replies)
            started, received = rx_started, rx_bytes
            rx_started, rx_bytes = None, 0
            if self.line_timing:
                # Hold the reply until request and reply would have crossed a real line.
                due = started + byte_s * (received + len(reply))
                _sleep_until(due)
            if f.delay_s:
                time.sleep(f.delay_s)
            out = self._mangle(reply)
            try:
                os.write(self._master, out)
            except OSError:
                continue
            self.bytes_out += len(out)
