"""TEST DOUBLE: a pure-Python stand-in for a hand, for unit tests of pure logic.

:class:`FakeHand` is NOT a model of any hand and must never be used outside tests (the
simulated hand lives in ``handctl.hardware.sim``). It exists so the controllers, the runner
and the safety guard can be tested fast, deterministically and without pybullet, against the
few behaviours they depend on:

* each motor's finger meets an object at a configurable contact angle (or never); its load
  torque is ``stiffness * max(0, position - contact)``, and the servo cannot close past the
  point where that load reaches its stall torque;
* a servo follows its command at a speed limit, optionally with a deadband (it then moves in
  jumps when the command creeps, as hobby servos do, restarting from rest each time);
* the sensed torque goes through the profile's current-sensor path: no-load current plus
  load / torque constant, plus an inrush spike on the first readings after the motor starts
  from rest, plus optional Gaussian noise, quantised by a 10-bit ADC (0.185 V/A, 5.3 lb-in/A:
  one count is about 0.14 lb-in) and turned back into torque with the profile's calibration;
* the object is "held" when at least two fingers touch it with more than half their grip
  torque (threshold, or teach torque for unsensed motors); its displacement after the string
  is released is then 0 mm, else 50 mm.
"""

from __future__ import annotations

import math
import random
from collections.abc import Iterable, Mapping

from handctl.hardware.base import HandBackend, HandReading, MotorReading
from handctl.profile import HandProfile
from handctl.units import lbin_to_nm, nm_to_lbin

GRAVITY_DOWN = (0.0, 0.0, -1.0)


DROPPED_MM = 1000.0
"""Where a dropped object is (mm from where it was held): gone, out of any hand."""


class FakeHand(HandBackend):
    """TEST DOUBLE of a hand (see the module docstring). Angles servo deg, torques N*m.

    ``contact_deg``: per motor, the command angle at which its finger meets the object
    (missing or None: never). ``stiffness_lbin_per_deg``: load torque rise past contact, one
    value or per motor. ``noise_lbin``: standard deviation of the sensed torque noise.
    ``inrush_samples``: readings that carry the inrush after a start from rest (a 30 ms pulse
    spans up to two 20 ms readings); 0 disables it. ``deadband_deg``: servo deadband (0: the
    servo tracks every change). ``report_truth``: whether :meth:`load_torques_nm` answers.
    ``drop_when_gravity``: gravity directions in which the held object slips out anyway (to
    exercise the shake test).
    """

    name = "fake"

    def __init__(
        self,
        profile: HandProfile,
        *,
        contact_deg: Mapping[str, float | None] | None = None,
        stiffness_lbin_per_deg: float | Mapping[str, float] = 0.15,
        noise_lbin: float = 0.0,
        inrush_samples: int = 2,
        deadband_deg: float = 0.0,
        speed_deg_s: float | None = None,
        seed: int = 0,
        with_object: bool = True,
        report_truth: bool = True,
        drop_when_gravity: Iterable[tuple[float, float, float]] = (),
    ) -> None:
        super().__init__(profile)
        self.contact_deg: dict[str, float | None] = {m.name: None for m in profile.motors}
        for name, angle in (contact_deg or {}).items():
            profile.motor(name)
            self.contact_deg[name] = angle
        if isinstance(stiffness_lbin_per_deg, Mapping):
            self.stiffness = {
                m.name: float(stiffness_lbin_per_deg.get(m.name, 0.15)) for m in profile.motors
            }
        else:
            self.stiffness = {m.name: float(stiffness_lbin_per_deg) for m in profile.motors}
        self.noise_lbin = noise_lbin
        self.inrush_samples = inrush_samples
        self.deadband_deg = deadband_deg
        self.seed = seed
        self.with_object = with_object
        self.report_truth = report_truth
        self.drop_when_gravity = {tuple(float(x) for x in d) for d in drop_when_gravity}
        self._speed = {
            m.name: speed_deg_s or profile.servos[m.servo].max_speed_deg_s for m in profile.motors
        }
        self.t = 0.0
        self.position: dict[str, float] = {}
        self.command_deg: dict[str, float] = {}
        self.steps = 0

    # -- HandBackend -------------------------------------------------------------------
    def _open(self) -> None:
        pass

    def _close(self) -> None:
        pass

    def _reset(self) -> None:
        self._rng = random.Random(self.seed)
        self.t = 0.0
        self.steps = 0
        self.position = {m.name: m.rest_deg for m in self.profile.motors}
        self.command_deg = dict(self.position)
        self._engaged = {m.name: False for m in self.profile.motors}
        self._moved_prev = {m.name: False for m in self.profile.motors}
        self._inrush_left = {m.name: 0 for m in self.profile.motors}
        self._object_released = False
        self.gravity = GRAVITY_DOWN

    def _send(self, commands: Mapping[str, float]) -> None:
        self.command_deg.update(commands)

    def _step(self) -> HandReading:
        dt = self.control_period_s
        self.t += dt
        self.steps += 1
        motors: dict[str, MotorReading] = {}
        for m in self.profile.motors:
            name = m.name
            self._move(name, dt)
            true_nm = self.true_torque_nm(name)
            if m.sensor is None:
                motors[name] = MotorReading(command_deg=self.command_deg[name])
                continue
            current_a, torque_nm = self._sense(name, true_nm)
            motors[name] = MotorReading(
                command_deg=self.command_deg[name], current_a=current_a, torque_nm=torque_nm
            )
        return HandReading(self.t, motors)

    # -- the model -----------------------------------------------------------------------
    def _move(self, name: str, dt: float) -> None:
        pos, cmd = self.position[name], self.command_deg[name]
        err = cmd - pos
        if self.deadband_deg > 0:
            half = self.deadband_deg / 2
            if not self._engaged[name] and abs(err) > half:
                self._engaged[name] = True
            go = self._engaged[name]
        else:
            go = abs(err) > 1e-12
        step = 0.0
        if go:
            limit = self._speed[name] * dt
            step = min(max(err, -limit), limit)
            contact = self.contact_deg[name]
            if step > 0 and contact is not None:
                # The servo cannot close past the angle where the load reaches its stall torque.
                servo = self.profile.servos[self.profile.motor(name).servo]
                stall_lbin = servo.stall_torque_lbin * self.profile.motor(name).servos
                blocked_at = contact + stall_lbin / self.stiffness[name]
                step = max(0.0, min(step, blocked_at - pos))
        self.position[name] = pos + step
        if self.deadband_deg > 0 and abs(cmd - self.position[name]) <= self.deadband_deg / 8:
            self._engaged[name] = False
        moved = abs(step) > 1e-12
        if moved and not self._moved_prev[name]:
            self._inrush_left[name] = self.inrush_samples
        self._moved_prev[name] = moved

    def _sense(self, name: str, true_nm: float) -> tuple[float, float]:
        motor = self.profile.motor(name)
        servo = self.profile.servos[motor.servo]
        sensor = self.profile.sensors[motor.sensor]  # type: ignore[index]
        cal = sensor.calibration
        current = servo.no_load_current_a + nm_to_lbin(true_nm) / servo.torque_lbin_per_a
        current = min(current, servo.stall_current_a)
        if self._inrush_left[name] > 0:
            self._inrush_left[name] -= 1
            current += servo.inrush_current_a
        volts = sensor.zero_v + sensor.sensitivity_v_per_a * current
        if self.noise_lbin > 0:
            sigma_v = self.noise_lbin / servo.torque_lbin_per_a * sensor.sensitivity_v_per_a
            volts += self._rng.gauss(0.0, sigma_v)
        full_scale = 2**sensor.adc_bits - 1
        lsb = sensor.adc_vref_v / full_scale
        counts = min(max(round(volts / lsb), 0), full_scale)
        est_a = (counts * lsb - cal.zero_v) / cal.sensitivity_v_per_a
        est_nm = lbin_to_nm((est_a - cal.no_load_current_a) * cal.torque_lbin_per_a)
        return est_a, est_nm

    def true_torque_nm(self, name: str) -> float:
        """Noise-free load torque at motor ``name``'s servo (N*m)."""
        contact = self.contact_deg[name]
        if contact is None:
            return 0.0
        motor = self.profile.motor(name)
        stall = self.profile.servos[motor.servo].stall_torque_lbin * motor.servos
        lbin = min(self.stiffness[name] * max(0.0, self.position[name] - contact), stall)
        return lbin_to_nm(lbin)

    def grip_nm(self, name: str) -> float | None:
        """Torque (N*m) at which a finger grips: its threshold, else its teach torque."""
        motor = self.profile.motor(name)
        if motor.threshold_nm is not None:
            return motor.threshold_nm
        if motor.teach_torque_lbin is not None:
            return lbin_to_nm(motor.teach_torque_lbin)
        return None

    def gripping(self) -> list[str]:
        """Motors whose finger touches with more than half its grip torque now."""
        out = []
        for name in self.position:
            grip = self.grip_nm(name)
            if grip is not None and self.true_torque_nm(name) > 0.5 * grip:
                out.append(name)
        return out

    # -- optional capabilities -----------------------------------------------------------
    def contacts(self) -> Mapping[str, bool]:
        return {
            name: contact is not None and self.command_deg[name] >= contact
            for name, contact in self.contact_deg.items()
        }

    def load_torques_nm(self) -> Mapping[str, float] | None:
        if not self.report_truth:
            return None
        return {name: self.true_torque_nm(name) for name in self.position}

    @property
    def has_object(self) -> bool:
        return self.with_object

    def release_object(self) -> None:
        self._object_released = True

    def object_displacement_mm(self) -> float:
        if not self._object_released:
            return 0.0
        if len(self.gripping()) < 2 or self.gravity in self.drop_when_gravity:
            return DROPPED_MM
        return 0.0

    def set_gravity(self, direction: tuple[float, float, float]) -> None:
        norm = math.sqrt(sum(x * x for x in direction))
        if norm == 0:
            raise ValueError("gravity direction must be non-zero")
        self.gravity = tuple(float(x) / norm for x in direction)  # type: ignore[assignment]
