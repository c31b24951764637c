"""The serial hand: a :class:`~handctl.hardware.base.HandBackend` over a serial port.

One control cycle is one write and one read: :meth:`SerialHand._step` converts the safety
guard's commands (servo degrees) to pulse widths through the calibration, sends them all in
one frame, and turns the reply's ADC counts into volts, current and torque with the
calibration's current model (the same model the simulated hand's sensors use). Commands
reach :meth:`_send` only through :meth:`HandBackend.command`, so the guard clamps every
pulse that goes on the wire; the firmware is configured to refuse pulses outside the
profile's limits as a second line of defence (one range for all servos, from the smallest to
the largest pulse of any motor's limits: the widest motor's travel, not each finger's).

Time: the backend clock is the control tick (``t_s = k / rate_hz``). With ``pace`` (the
default) each cycle waits for its wall-clock slot, as a real hand needs; without it cycles
run as fast as the line allows, which only a lock-step device (the emulator) may be driven
with.

Losing the hand: a cycle with no valid reply is resent twice; a third silence, a port error
or a device reset raises :class:`~handctl.hardware.serial.transport.HandLinkError` (an
``OSError``, which the grasp runner records in the result). The next :meth:`reset` or
:meth:`open` reconnects.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Collection, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

from handctl.calibration.model import PULSE_LIMITS_US, Calibration
from handctl.errors import HandctlError
from handctl.hardware.base import HandBackend, HandReading, MotorReading
from handctl.hardware.serial import drivers
from handctl.hardware.serial.layout import pads_from_bits, wire_layout
from handctl.hardware.serial.protocol import FaultCode, Flag
from handctl.hardware.serial.transport import HandLinkError, Transport
from handctl.profile import HandProfile
from handctl.units import lbin_to_nm

if TYPE_CHECKING:
    from handctl.hardware.sim.backend import SimHand
    from handctl.objects import ObjectSpec
    from handctl.plugins import BackendOptions

PROTOCOLS = ("firmware", "maestro")
BASE_REPLY_TIMEOUT_S = 0.02
"""Time a device may take to answer, on top of the bytes' time on the line (s)."""

SENSOR_PLAUSIBLE_STALLS = 2.0
"""A sensed current beyond this many times the motor's stall current (its servos' stall
current times their number), either sign, is no servo's: the sensor is unpowered,
disconnected or shorted (an ACS712 with no supply reads 0 V, -13.5 A on the 5 A part)."""

SENSOR_FAULT_READS = 3
"""Readings in a row, within one cycle, that must all be implausible before the hand is
given up: one garbled reply (a Maestro's replies carry no CRC) is read again instead."""

EMULATOR_REPLY_TIMEOUT_S = 0.25
"""Per attempt, when the device is ``handctl emulate`` (it answered the emulator extension)
and no ``reply_timeout_ms`` was given (s): its lock-step physics is not a real-time board."""


MAX_REPLY_TIMEOUT_MS = 10_000.0
"""The longest per-attempt reply deadline ``reply_timeout_ms`` may set (ms): beyond it a hand
that stopped answering is not found lost for minutes (the default is about 27 ms)."""


def _reply_timeout_s(value: object) -> float:
    """``reply_timeout_ms`` from ``--backend-option`` (a string) or a plan (a number), in
    seconds; one line unless it is a deadline: a finite number of ms above 0, at most
    :data:`MAX_REPLY_TIMEOUT_MS` (0 or less lost the link at the first cycle; inf never)."""
    ms = math.nan
    if isinstance(value, str):
        with contextlib.suppress(ValueError):
            ms = float(value.strip())
    elif isinstance(value, int | float) and not isinstance(value, bool):
        ms = float(value)
    if not (math.isfinite(ms) and 0 < ms <= MAX_REPLY_TIMEOUT_MS):
        raise HandctlError(
            f"backend option reply_timeout_ms {value!r}: allowed a number of ms above 0, up "
            f"to {MAX_REPLY_TIMEOUT_MS:g} (the time the hand may take to answer each cycle)"
        )
    return ms / 1000


def _flag(value: object) -> bool:
    """A setting from ``--backend-option`` (a string) or a plan (a bool) as a bool."""
    if isinstance(value, str):
        key = value.strip().lower()
        if key in ("1", "true", "yes", "on", "realtime"):
            return True
        if key in ("0", "false", "no", "off", "free"):
            return False
        raise HandctlError(f"backend option value {value!r}: allowed true or false")
    return bool(value)


@dataclass(frozen=True, slots=True)
class SensedCurrent:
    """One current sensor's reading: ``volts`` at the ADC, ``amps`` through the
    calibration, ``limit_a`` the most its motor's servos can draw (either sign)."""

    motor: str
    volts: float
    amps: float
    limit_a: float

    @property
    def plausible(self) -> bool:
        """Within what a servo can draw (NaN is not)."""
        return abs(self.amps) <= self.limit_a


class SensorFault(HandLinkError):
    """A current sensor reads what no servo can draw: the torque cut-off and stall release
    of its motor are blind, so the cycle is not used (an ``OSError``, as a lost link: a grasp
    ends with its ``error`` set)."""


class SerialHand(HandBackend):
    """A hand on a serial port, speaking ``protocol`` ("firmware" or "maestro")."""

    name = "serial"

    def __init__(
        self,
        profile: HandProfile,
        port: str,
        *,
        protocol: str = "firmware",
        baudrate: int = 115200,
        calibration: Calibration | None = None,
        pace: bool = True,
        reply_timeout_s: float | None = None,
        maestro_crc: bool = False,
        connect_timeout_s: float | None = None,
        jog_motors: Collection[str] = (),
    ) -> None:
        """``jog_motors``: only for ``handctl calibrate jog``: motors that may travel as far
        as their pulse map reaches the servo's pulse limits (``PULSE_LIMITS_US``), past the
        profile's range, to find where their real limits lie (the safety guard's
        ``jog_limits_deg``; the step limit, torque cut-off and stall release stay on)."""
        calib = calibration or Calibration.blank(profile, "default")
        jog: dict[str, tuple[float, float]] = {}
        for name in jog_motors:
            servo = calib.servo_range(profile.motor(name).name)
            jog[name] = (
                servo.us_to_angle(PULSE_LIMITS_US[0]),
                servo.us_to_angle(PULSE_LIMITS_US[1]),
            )
        super().__init__(profile, jog_limits_deg=jog)
        if protocol not in PROTOCOLS:
            raise HandctlError(f"unknown serial protocol {protocol!r}; allowed: firmware, maestro")
        if baudrate <= 0:
            raise HandctlError(f"--baud {baudrate}: must be a positive bit rate")
        self.layout = wire_layout(profile)
        self.port = port
        self.protocol = protocol
        self.baudrate = baudrate
        self.calibration = calib
        self.pace = pace
        self.maestro_crc = maestro_crc
        self.connect_timeout_s = connect_timeout_s
        """How long the board may take to answer after the port opens (None: 3 s)."""
        self._reply_timeout_given = reply_timeout_s is not None
        self.reply_timeout_s = (
            reply_timeout_s if reply_timeout_s is not None else self.default_reply_timeout_s()
        )
        self.maestro_crc = maestro_crc
        self.transport = Transport(port, baudrate)
        self.driver: drivers.Driver | None = None
        self._commands = {m.name: m.rest_deg for m in profile.motors}
        self._servo = [self.calibration.servo_range(n) for n in self.layout.servos]
        self._sensor_model = []
        self._sensor_limit_a: list[float] = []
        """Per analog input: the largest current (A, either sign) its motor can draw."""
        for name in self.layout.sensors:
            m = profile.motor(name)
            assert m.sensor is not None
            model = profile.sensors[m.sensor]
            cal = self.calibration.current_cal(profile, name)
            assert cal is not None
            self._sensor_model.append(
                (
                    model.adc_vref_v / (2**model.adc_bits - 1),
                    cal.zero_v,
                    cal.sensitivity_v_per_a,
                    cal.no_load_current_a,
                    lbin_to_nm(cal.torque_lbin_per_a),
                )
            )
            stall_a = profile.servos[m.servo].stall_current_a * m.servos
            self._sensor_limit_a.append(SENSOR_PLAUSIBLE_STALLS * stall_a)
        self._tick = 0
        self._t0 = 0.0
        self._lost = False
        self._faults_read = 0
        """How many of the driver's recorded FAULTs :meth:`_step` has looked at."""
        self._sim: drivers.SimInfo | None = None
        self._kinematics: SimHand | None = None
        self.ground_truth = False
        """When True (and the emulator is behind the port), :meth:`load_torques_nm` asks the
        emulator for the true loads, one extra request per cycle: what the simulated
        operator of ``teach --auto`` feels. Off by default: a grasp stays one write and one
        read per cycle."""
        self.cycles = 0
        self.last_sample: drivers.DeviceSample | None = None
        self.wire_log: list[tuple[int, ...]] | None = None
        """When a list, every pulse vector written (for tests and benchmarks)."""

    @classmethod
    def from_options(cls, profile: HandProfile, options: BackendOptions) -> SerialHand:
        """A serial hand for the host's options; ``extra`` takes
        :data:`handctl.hardware.serial.OPTION_KEYS`."""
        from handctl.calibration.model import load_calibration

        if not options.port:
            raise HandctlError(
                "the serial backend needs --port: a device path (/dev/ttyACM0), the link "
                "`handctl emulate` made, or a URL such as socket://host:port"
            )
        extra = dict(options.extra)
        # "" too is a name to load (and refuse): read as none, `--calibration "$CAL"` with
        # CAL unset drove the hand on the standard servo map, a mirrored servo the wrong way.
        calibration = (
            None if options.calibration is None else load_calibration(options.calibration, profile)
        )
        timeout_ms = extra.get("reply_timeout_ms")
        return cls(
            profile,
            options.port,
            protocol=(options.protocol or "firmware").strip().lower(),
            baudrate=int(options.baudrate),
            calibration=calibration,
            pace=_flag(extra.get("pace", True)),
            reply_timeout_s=None if timeout_ms is None else _reply_timeout_s(timeout_ms),
            maestro_crc=_flag(extra.get("crc", False)),
        )

    def cycle_bytes(self) -> tuple[int, int]:
        """Bytes written and read per control cycle with this hand's layout."""
        from handctl.hardware.serial.layout import maestro_channels
        from handctl.hardware.serial.protocol import frame_size, sensors_payload_len

        n, a = len(self.layout.servos), len(self.layout.sensors)
        if self.protocol == "firmware":
            return frame_size(2 * n), frame_size(sensors_payload_len(a))
        sensors, pads = maestro_channels(self.layout)
        crc = 1 if self.maestro_crc else 0
        reads = len(sensors) + len(pads) + 1  # every input, then Get Errors
        return 3 + 2 * n + crc + 2 * (len(sensors) + len(pads)) + reads * crc + 1, 2 * reads

    def default_reply_timeout_s(self) -> float:
        """Per attempt: the cycle's bytes on the line (10 bits each) plus 20 ms. Three
        attempts at 115200 baud take 81 ms, inside the 100 ms a lost link must be found in."""
        tx, rx = self.cycle_bytes()
        return BASE_REPLY_TIMEOUT_S + 1.5 * 10 * (tx + rx) / self.baudrate

    # -- lifecycle ---------------------------------------------------------------------
    def pulse_range_us(self) -> tuple[int, int]:
        """Smallest and largest pulse any motor may be sent inside its limits (us)."""
        pulses = []
        for name, servo in zip(self.layout.servos, self._servo, strict=True):
            lo, hi = self.safety.limits[name]  # the profile's, or a jog's (see __init__)
            pulses += [servo.angle_to_us(lo), servo.angle_to_us(hi)]
        # The pulses go out rounded (pulses_us); floating-point noise in the map (1929.9999...
        # for 1930) must not widen the firmware's range by a microsecond each way.
        return math.floor(min(pulses) + 1e-6), math.ceil(max(pulses) - 1e-6)

    def _connect(self) -> None:
        self.transport.open()
        try:
            if self.protocol == "firmware":
                self.driver = drivers.FirmwareDriver(
                    self.transport, self.layout, self.reply_timeout_s
                )
            else:
                self.driver = drivers.MaestroDriver(
                    self.transport, self.layout, self.reply_timeout_s, crc=self.maestro_crc
                )
            self._faults_read = 0  # a new driver's list
            if self.connect_timeout_s is not None:
                self.driver.connect_timeout_s = self.connect_timeout_s
            self.driver.connect(self.pulse_range_us())
            self._sim = drivers.sim_info(self.driver)
            if self._sim is not None:
                self._check_emulated_hand()
                if not self._reply_timeout_given:
                    # The emulator steps a physics simulation before it answers (5 to 6 ms
                    # of CPU per cycle while fingers press on an object), and on a busy
                    # machine it waits for a core: a board's deadline would call a slow
                    # simulation a lost link. A real board keeps the tight default.
                    self.reply_timeout_s = max(self.reply_timeout_s, EMULATOR_REPLY_TIMEOUT_S)
                    self.driver.reply_timeout_s = self.reply_timeout_s
            if not self.pace and self._sim is None:
                # Unpaced, a real hand's servos would move in real time while the
                # controller's clock ran several times faster: only lock-step may go free.
                raise HandctlError(
                    f"--pace free is only for the lock-step emulator; the hand on {self.port} "
                    "is a real device: use --pace realtime"
                )
        except HandLinkError as exc:
            self.transport.close()
            raise HandctlError(f"cannot talk to the hand on {self.port}: {exc}") from None
        except BaseException:
            self.transport.close()
            raise
        self._lost = False

    def _check_emulated_hand(self) -> None:
        """HandctlError (one line) when the emulator behind the port emulates another hand.

        The firmware takes any hand's CONFIGURE, so a host with H1's profile drives an
        emulated H2 without a complaint: fingers, sensors and the load query then belong to
        other motors, and the result is nonsense. A real board cannot say which hand is
        wired to it; the emulator can (SIM_HAND)."""
        assert self.driver is not None
        hand = drivers.sim_hand(self.driver)
        if hand is None:
            return  # an emulator that does not say: nothing to compare
        name, digest = hand
        if digest == self.profile.digest[: 2 * drivers.HAND_DIGEST_BYTES]:
            return
        mine = self.profile.name
        if name == mine:
            raise HandctlError(
                f"the emulator on {self.port} emulates a hand {name} whose profile differs "
                f"from that of --hand {self.profile.source_path or mine} (another file or "
                "version): start the emulator with the same --hand"
            )
        raise HandctlError(
            f"the emulator on {self.port} emulates hand {name}, not {mine}: give --hand "
            f"{name}, or start the emulator with --hand {mine}"
        )

    def open(self) -> None:
        """Connect, configure and take the first reading; one line if the hand won't talk."""
        try:
            super().open()
        except HandLinkError as exc:
            self.close()
            raise HandctlError(f"cannot talk to the hand on {self.port}: {exc}") from None
        except BaseException:
            self.close()  # nothing left half-open
            raise

    def reset(self) -> HandReading:
        """Open the hand (reconnecting first if the link was lost); one line if it won't talk.

        Only a link lost *during* a grasp stays an ``OSError`` (the runner records it)."""
        try:
            return super().reset()
        except SensorFault as exc:
            self._lost = True
            raise HandctlError(str(exc)) from None
        except HandLinkError as exc:
            self._lost = True
            raise HandctlError(f"cannot talk to the hand on {self.port}: {exc}") from None

    def _open(self) -> None:
        self._connect()

    def _close(self) -> None:
        self.transport.close()
        self.driver = None
        if self._kinematics is not None:
            self._kinematics.close()
            self._kinematics = None

    def _reset(self) -> None:
        if self._lost or not self.transport.is_open:
            self.transport.close()
            self._connect()
        self._commands = {m.name: m.rest_deg for m in self.profile.motors}
        if self._sim is not None:
            assert self.driver is not None
            info = drivers.sim_info(self.driver, drivers.SIM_RESET)
            if info is None:
                raise HandLinkError(f"the emulator on {self.port} did not reset its scene")
            self._sim = info
        self._tick = 0
        self._t0 = time.monotonic()

    # -- the control cycle ---------------------------------------------------------------
    def _send(self, commands: Mapping[str, float]) -> None:
        # Buffered: the one write of the cycle happens in _step.
        self._commands.update(commands)

    def pulses_us(self) -> tuple[int, ...]:
        """The pulse widths (us) the current commands go out as."""
        return tuple(
            round(servo.angle_to_us(self._commands[name]))
            for name, servo in zip(self.layout.servos, self._servo, strict=True)
        )

    def _step(self) -> HandReading:
        if self.driver is None:
            raise HandLinkError(f"port {self.port} is not open")
        period = self.control_period_s
        if self.pace:
            wait = self._t0 + self._tick * period - time.monotonic()
            if wait > 0:
                time.sleep(wait)
        pulses = self.pulses_us()
        if self.wire_log is not None:
            self.wire_log.append(pulses)
        sample = self._exchange(pulses)
        # The flag rides on one SENSORS reply only; if that one was lost on the line, the
        # resent cycle's reply has none, but the FAULT 1 sent at the trip was read (during
        # this cycle or a query since the last) and is there to see.
        faults = self.driver.faults[self._faults_read :]
        self._faults_read = len(self.driver.faults)
        tripped = sample.flags & Flag.WATCHDOG or any(
            code == FaultCode.WATCHDOG for code, _ in faults
        )
        if self._tick > 0 and tripped:
            # The firmware went unfed for its watchdog period (the host stalled) and let the
            # servos go limp, or a Maestro's serial timeout turned them off: whatever the hand
            # does now is not what the controller asked, so the grasp must end as an error
            # rather than be scored. A trip in the first cycle after reset only covers the
            # idle time before it and harms nothing: the reset drives the servos again.
            if self.protocol == "maestro":
                raise HandLinkError(
                    f"the Maestro on {self.port} timed out on serial input and turned its "
                    "servos off"
                )
            ms = self.driver.watchdog_ms
            period_ms = f"{ms} ms " if ms else ""
            raise HandLinkError(
                f"the hand on {self.port} tripped its {period_ms}watchdog (no command reached "
                "it in time: this computer stalled) and its servos went limp"
            )
        for _ in range(SENSOR_FAULT_READS - 1):
            if self._implausible_sensor(sample) is None:
                break
            # Read again at once (same pulses): a garbled reply passes, a dead sensor stays.
            sample = self._exchange(pulses)
        fault = self._implausible_sensor(sample)
        if fault is not None:
            # An unpowered or unplugged sensor reads far below any current (0 V), so the
            # torque cut-off and stall release would never fire and the finger would press
            # at full stall force: stop rather than drive a motor nothing watches.
            self._lost = True
            raise SensorFault(fault)
        self.cycles += 1
        t = self._tick * period
        self._tick += 1
        return self._reading(t, sample)

    @contextlib.contextmanager
    def unpowered(self) -> Iterator[SerialHand]:
        """Connected and configured, every servo left unpowered, closed on leaving: to read
        the sensors and pads of a hand that must not move yet (``calibrate check``, before
        any calibration says which way its servos turn). Read with :meth:`relaxed_sample`;
        nothing here powers a servo, unlike :meth:`open`, which drives the hand open. Nor
        does connecting stop one: the firmware's CONFIGURE keeps a pulse inside its range
        (one a board not reset by opening its port was still sending), and a Maestro keeps
        its startup pulses; the first relaxed sample turns every one off.
        One line (HandctlError) if the device does not answer."""
        try:
            self._connect()
            yield self
        finally:
            self._close()

    def device(self) -> dict[str, object]:
        """What answers on the port (connected): ``kind`` ``firmware``, ``maestro`` or
        ``emulator`` (handctl emulate, either protocol), and for the firmware its
        ``firmware`` version and ``protocol`` version."""
        pong = self.driver.pong if self.driver is not None else None
        return {
            "kind": "emulator" if self._sim is not None else self.protocol,
            "firmware": None if pong is None else f"{pong.fw_major}.{pong.fw_minor}",
            "protocol": None if pong is None else pong.protocol_version,
        }

    def relaxed_sample(self) -> drivers.DeviceSample:
        """One cycle with every servo's pulses off, for calibrating sensor zeros.

        Turning pulses off is the one command that bypasses the safety guard: it moves
        nothing (an unpowered hobby servo only goes limp) and cannot exceed any limit.
        The next :meth:`reset` powers the hand again at its open angles.
        """
        if self.driver is None:
            raise HandLinkError(f"port {self.port} is not open")
        return self._exchange([0] * len(self.layout.servos))

    def _exchange(self, pulses: Sequence[int]) -> drivers.DeviceSample:
        """One write and its reply (kept as :attr:`last_sample`); a failed one marks the
        link lost, so the next :meth:`reset` reconnects."""
        assert self.driver is not None
        try:
            sample = self.driver.exchange(pulses)
        except OSError:
            self._lost = True
            raise
        self.last_sample = sample
        return sample

    def sensor_currents(self, sample: drivers.DeviceSample) -> list[SensedCurrent]:
        """Each current sensor's reading in ``sample``, in wire order: the motor, volts at
        the ADC, the current (A) through this calibration's zero and gain, and the largest
        current (A, either sign) its motor's servos can draw (``SENSOR_PLAUSIBLE_STALLS``
        times their stall current)."""
        return [
            SensedCurrent(name, counts * lsb, (counts * lsb - zero) / sens, limit_a)
            for name, counts, (lsb, zero, sens, _, _), limit_a in zip(
                self.layout.sensors,
                sample.counts,
                self._sensor_model,
                self._sensor_limit_a,
                strict=True,
            )
        ]

    def _implausible_sensor(self, sample: drivers.DeviceSample) -> str | None:
        """What is wrong with the first sensed current of ``sample`` that no servo of its
        motor can draw (beyond ``SENSOR_PLAUSIBLE_STALLS`` x its stall current, A); None if
        every one is plausible."""
        for c in self.sensor_currents(sample):
            if not c.plausible:
                return (
                    f"the current sensor of motor {c.motor} on {self.port} reads "
                    f"{c.volts:.2f} V ({c.amps:+.1f} A), beyond the +-{c.limit_a:g} A its "
                    "servo can draw: it is unpowered, unplugged or shorted, and the torque "
                    "cut-off and stall release cannot see that motor: check its supply, "
                    "ground and output wires (docs/serial.md, Wiring)"
                )
        return None

    def _reading(self, t: float, sample: drivers.DeviceSample) -> HandReading:
        sensed: dict[str, tuple[float, float]] = {}
        for name, counts, (lsb, zero, sens, no_load, kt) in zip(
            self.layout.sensors, sample.counts, self._sensor_model, strict=True
        ):
            amps = (counts * lsb - zero) / sens
            sensed[name] = (amps, (amps - no_load) * kt)
        pads = pads_from_bits(self.layout, sample.pad_bits)
        motors = {}
        for name in self.layout.servos:
            amps_torque = sensed.get(name)
            motors[name] = MotorReading(
                command_deg=float(self._commands[name]),
                current_a=None if amps_torque is None else amps_torque[0],
                torque_nm=None if amps_torque is None else amps_torque[1],
                pads=pads.get(name, ()),
            )
        return HandReading(t_s=t, motors=motors)

    # -- the emulator's ground truth (none on a real device) ----------------------------
    @property
    def emulated(self) -> bool:
        """True when the device answered the emulator extension."""
        return self._sim is not None

    @property
    def has_object(self) -> bool:
        return self._sim is not None and self._sim.has_object

    @property
    def places_objects(self) -> bool:
        """True when :meth:`load_object` can work: the emulator over the firmware protocol
        (a real hand has no way to place an object; the Maestro's extension channel carries
        no placement)."""
        return self._sim is not None and bool(self.driver and self.driver.place_chunk)

    @contextlib.contextmanager
    def _on_link(self) -> Iterator[None]:
        """Around a request to the emulator outside the control cycle (placing, releasing,
        the object's displacement, contacts, loads): a link lost there is marked lost as
        one in the cycle is, so the next :meth:`reset` reconnects (it failed once first)."""
        try:
            yield
        except OSError:
            self._lost = True
            raise

    def load_object(
        self,
        spec: ObjectSpec,
        height_m: float,
        *,
        mass_kg: float | None = None,
        friction: float | None = None,
        offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> None:
        """Have the emulator hang ``spec`` with its lowest point ``height_m`` (m) below the
        index, as :meth:`SimHand.load_object` does (mass in kg, offset in m), and from now on
        at every :meth:`reset`. One line (HandctlError) on a real device, which cannot place
        anything, or if the emulator refuses the object (too large for the hand)."""
        if self._sim is None:
            raise HandctlError(
                f"the hand on {self.port} cannot place objects: put the object in the hand "
                "yourself (only the emulator places objects; teach a real hand with "
                "--modality, or grasp with --angles, --model or --pattern taught)"
            )
        if not self.places_objects:
            raise HandctlError(
                f"the emulated Maestro on {self.port} cannot place objects (its extension "
                "channel carries no placement); emulate with --protocol firmware for "
                "teach --auto and batch runs"
            )
        assert self.driver is not None
        placement = drivers.Placement(
            spec,
            float(height_m),
            mass_kg,
            friction,
            tuple(float(v) for v in offset_m),  # type: ignore[arg-type]
        )
        with self._on_link():
            info = drivers.sim_place(self.driver, placement)
        if info is None:
            raise HandLinkError(f"the emulator on {self.port} did not answer a placement")
        self._sim = info
        if info.error:
            raise HandctlError(f"the emulator on {self.port} cannot place {spec.id}: {info.error}")

    def load_torques_nm(self) -> Mapping[str, float] | None:
        """True load per motor (N*m) from the emulator with :attr:`ground_truth` on; None
        otherwise (a real hand knows only its sensed currents)."""
        if not self.ground_truth or self._sim is None or self.driver is None:
            return None
        names = list(self.profile.motor_names)
        with self._on_link():
            loads = drivers.sim_loads(self.driver, len(names))
        return dict(zip(names, loads, strict=True))

    def aim_angle(self, motor: str, z_m: float) -> float:
        """The angle (servo deg) of ``motor`` that puts its fingertip nearest height ``z_m``
        (m), from the profile's kinematics alone, as :meth:`SimHand.aim_angle` finds it: a
        real hand has no model of itself, so a kinematic copy of the profile's hand answers
        (nothing is stepped; it is built on first use and closed with the port)."""
        if self._kinematics is None:
            from handctl.hardware.sim.backend import SimHand

            self._kinematics = SimHand(self.profile)
            self._kinematics.open()
        return self._kinematics.aim_angle(motor, z_m)

    def release_object(self) -> None:
        if not self.has_object:
            raise HandctlError(f"the hand on {self.port} cannot release an object")
        assert self.driver is not None
        with self._on_link():
            info = drivers.sim_info(self.driver, drivers.SIM_RELEASE)
        if info is None:
            raise HandLinkError("the emulator did not answer the release request")

    def object_displacement_mm(self) -> float:
        if not self.has_object:
            raise HandctlError(f"the hand on {self.port} does not track an object")
        assert self.driver is not None
        with self._on_link():
            return drivers.sim_object(self.driver).displacement_mm

    def contacts(self) -> Mapping[str, bool] | None:
        if not self.has_object or self.driver is None:
            return None
        try:
            with self._on_link():
                bits = drivers.sim_object(self.driver).contact_bits
        except OSError:
            return None
        return {name: bool(bits >> i & 1) for i, name in enumerate(self.layout.servos)}
