"""Hobby position servos and the current sensors on them, as numpy arrays over motors.

Pure models with no simulator in them, so they can be tested and reused (the serial
emulator drives the same models).

Servo (MG996R class): a proportional position loop; the horn moves toward its command at
``w = duty * w_max * (1 - load / stall)`` (a DC motor's linear torque-speed line, with the
drive duty proportional to the error up to saturation), stalls when the load reaches the
stall torque, and does not respond to an error inside half its deadband, so
it settles up to ``deadband/2`` short of a command and steps in jumps when the command creeps.
Commands are taken at the servo frame rate. The current it draws is the no-load current plus
the load torque over its torque constant, plus a brief inrush when the motor starts from rest.

Current sensor (ACS712 + 10-bit ADC): ``v = zero + sensitivity * i + noise``, quantised to ADC
counts. The controller turns counts back into torque with the profile's calibration, which
need not match the physical part exactly (that is what calibration is for).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from handctl.profile import SERVO_TRAVEL_DEG, HandProfile
from handctl.units import lbin_to_nm


@dataclass
class ServoBank:
    """State of every servo of a hand; angles in servo degrees, torques in N*m."""

    profile: HandProfile

    SAT_ERR_DEG = 10.0
    """Position error (deg) at which the servo's amplifier saturates (full speed and torque)."""

    def __post_init__(self) -> None:
        motors = self.profile.motors
        servos = [self.profile.servos[m.servo] for m in motors]
        gang = np.array([m.servos for m in motors], dtype=float)
        self.names = [m.name for m in motors]
        self.rest_deg = np.array([m.rest_deg for m in motors])
        self.stall_nm = np.array([s.stall_torque_nm for s in servos]) * gang
        self.w_max = np.array([s.max_speed_deg_s for s in servos])
        self.half_band = np.array([s.deadband_deg / 2 for s in servos])
        # Ganged servos share the load and their supply currents add (one sensor reads the
        # sum): n * no-load + load / kt, where kt is one servo's. Scaling kt by the gang as
        # well drew half the current a shared load takes.
        self.no_load_a = np.array([s.no_load_current_a for s in servos]) * gang
        self.kt_nm_per_a = np.array([lbin_to_nm(s.torque_lbin_per_a) for s in servos])
        self.inrush_a = np.array([s.inrush_current_a for s in servos]) * gang
        self.inrush_s = np.array([s.inrush_s for s in servos])
        self.frame_s = np.array([1.0 / s.frame_hz for s in servos])
        self.reset()

    def reset(self) -> None:
        n = len(self.names)
        self.horn = self.rest_deg.copy()
        self.command = self.rest_deg.copy()
        self.latched = self.rest_deg.copy()
        self.moving = np.zeros(n, dtype=bool)
        self.inrush_left = np.zeros(n)
        self.inrush_amp = np.zeros(n)
        self.next_frame = np.zeros(n)
        self._next_due = 0.0
        self._idle = False
        self._inrush_on = False
        self.t = 0.0

    def set_commands(self, commands: np.ndarray) -> None:
        """New commands (deg); each servo takes its command at its next frame.

        A servo knows only its own travel (:data:`SERVO_TRAVEL_DEG`), not the profile's
        range: that range is the host's to keep (its safety guard), and a device without one,
        the serial emulator behind a miscalibrated or jogging host, drives the horn past it,
        the finger's stops and tendon then pushing back as a real hand's do."""
        self.command = np.clip(commands, *SERVO_TRAVEL_DEG)

    def advance(self, dt: float, load_nm: np.ndarray, substeps: int = 1) -> np.ndarray:
        """Move every horn for ``dt`` seconds against ``load_nm`` (>0 resists closing).

        Returns the horn angles (deg) at the end of each of ``substeps`` equal parts of
        ``dt`` (shape ``substeps x motors``), for a physics engine that steps finer than the
        servo frame. Speed and stall are decided from the load at the start of the period,
        as a hobby servo's amplifier acts once per 20 ms command pulse.
        """
        start = self.horn.copy()
        self.t += dt
        if self.t >= self._next_due - 1e-12:
            due = self.t >= self.next_frame - 1e-12
            if (self.latched[due] != self.command[due]).any():
                self._idle = False
            self.latched[due] = self.command[due]
            self.next_frame[due] += self.frame_s[due]
            self._next_due = float(self.next_frame.min())
        if self._inrush_on:
            np.maximum(self.inrush_left - dt, 0.0, out=self.inrush_left)
            self._inrush_on = bool(self.inrush_left.any())
        if self._idle:
            # Nothing moves and no new command arrived: the horns cannot change.
            return np.broadcast_to(start, (substeps, start.size))
        err = self.latched - self.horn
        abs_err = np.abs(err)
        # The servo's amplifier drives in proportion to the error (saturating at SAT_ERR_DEG)
        # and not at all inside the deadband; once moving it drives until the error is small.
        duty = np.minimum(abs_err * (1.0 / self.SAT_ERR_DEG), 1.0)
        starting = abs_err > self.half_band
        starting &= ~self.moving
        if starting.any():
            # Inrush: a motor starting from rest draws a brief surge, larger for a harder start.
            self.inrush_amp[starting] = self.inrush_a[starting] * duty[starting]
            self.inrush_left[starting] = self.inrush_s[starting]
            self._inrush_on = True
        self.moving = (self.moving | starting) & (abs_err > 0.25 * self.half_band)
        # Load resisting the direction of motion slows the horn along the torque-speed line.
        resisting = np.maximum(load_nm * np.sign(err), 0.0)
        speed = duty * self.w_max * np.maximum(1.0 - resisting / self.stall_nm, 0.0)
        step = np.copysign(np.minimum(abs_err, speed * dt), err) * self.moving
        self.horn = start + step
        if not self.moving.any():
            self._idle = True
        fractions = np.arange(1, substeps + 1, dtype=float)[:, None] / substeps
        return start + fractions * step

    @property
    def idle(self) -> bool:
        """No horn is moving and no new command is waiting."""
        return self._idle

    def current_a(self, load_nm: np.ndarray) -> np.ndarray:
        """True supply current (A): no-load + |load| / kt, capped at stall, plus inrush."""
        load = np.minimum(np.abs(load_nm), self.stall_nm)
        inrush = np.where(self.inrush_left > 0, self.inrush_amp, 0.0)
        return self.no_load_a + load / self.kt_nm_per_a + inrush


class CurrentSensors:
    """ACS712-style sensors plus ADC on the motors that have one; NaN elsewhere."""

    def __init__(self, profile: HandProfile, rng: np.random.Generator, zero_drift_v: float = 0.0):
        self.rng = rng
        self.index = [i for i, m in enumerate(profile.motors) if m.sensor is not None]
        sensors = [profile.sensors[profile.motors[i].sensor] for i in self.index]  # type: ignore[index]
        self.zero_v = np.array([s.zero_v for s in sensors]) + zero_drift_v
        self.sens = np.array([s.sensitivity_v_per_a for s in sensors])
        self.sigma_v = np.array([s.noise_vpp_v / 6.0 for s in sensors])  # p-p ~ 6 sigma
        self.lsb_v = np.array([s.adc_vref_v / (2**s.adc_bits - 1) for s in sensors])
        self.vref = np.array([s.adc_vref_v for s in sensors])
        cal = []
        for i in self.index:
            c = profile.current_calibration(profile.motors[i].name)
            assert c is not None  # index holds the sensed motors only
            cal.append(c)
        self.cal_zero = np.array([c.zero_v for c in cal])
        self.cal_sens = np.array([c.sensitivity_v_per_a for c in cal])
        self.cal_no_load = np.array([c.no_load_current_a for c in cal])
        self.cal_kt = np.array([lbin_to_nm(c.torque_lbin_per_a) for c in cal])

    def sample_counts(self, current_a: np.ndarray) -> np.ndarray:
        """ADC counts for the true currents of the sensed motors."""
        v = self.zero_v + self.sens * current_a[self.index]
        v = v + self.rng.normal(0.0, 1.0, size=v.shape) * self.sigma_v
        return np.clip(np.rint(v / self.lsb_v), 0, np.rint(self.vref / self.lsb_v))

    def counts_to_current(self, counts: np.ndarray) -> np.ndarray:
        """Calibrated current (A) from ADC counts."""
        return (counts * self.lsb_v - self.cal_zero) / self.cal_sens

    def current_to_torque(self, current_a: np.ndarray) -> np.ndarray:
        """Calibrated motor torque (N*m) from current, after removing the no-load bias."""
        return (current_a - self.cal_no_load) * self.cal_kt
