"""The backend contract every hand implements.

A backend is a hand that takes motor commands and reports sensor readings, one control
period at a time. Controllers never talk to a backend directly: the runner calls
:meth:`HandBackend.step` to advance one period and read the sensors, hands the reading to the
controller, and sends what the controller asks through :meth:`HandBackend.command`, which
passes every command through the profile's :class:`~handctl.hardware.safety.SafetyGuard`
before the backend sees it. That is the one place limits are enforced; a backend subclass
implements only :meth:`_send`, so no command can reach a motor around it.

Time comes from the backend (simulated or wall-clock), never from ``sleep`` in a controller.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import TracebackType

from handctl.errors import HandctlError
from handctl.hardware.safety import SafetyGuard
from handctl.profile import HandProfile


@dataclass(frozen=True, slots=True)
class MotorReading:
    """What one motor reports in one control period.

    Hobby servos give no position feedback, so ``command_deg`` is the command the servo was
    last sent (servo degrees). ``current_a`` and ``torque_nm`` come from the motor's current
    sensor through its calibration (None when the motor has no sensor); ``pads`` are the
    binary QTC pad flags on the motor's finger (empty when it has none).
    """

    command_deg: float
    current_a: float | None = None
    torque_nm: float | None = None
    pads: tuple[bool, ...] = ()


@dataclass(frozen=True, slots=True)
class HandReading:
    """All motors' readings at backend time ``t_s`` (seconds since the backend's reset)."""

    t_s: float
    motors: Mapping[str, MotorReading]
    released: frozenset[str] = field(default_factory=frozenset)
    """Motors the safety layer has released (stall protection) and holds open."""


class HandBackend(ABC):
    """A hand: commands in, readings out, one control period at a time.

    Subclasses implement :meth:`_open`, :meth:`_close`, :meth:`_send`, :meth:`_step` and
    :meth:`_reset`. Nothing touches hardware in ``__init__``: use the backend as a context
    manager, or call :meth:`open` first.
    """

    name: str = "abstract"

    def __init__(
        self,
        profile: HandProfile,
        *,
        jog_limits_deg: Mapping[str, tuple[float, float]] | None = None,
    ) -> None:
        """``jog_limits_deg``: only for ``handctl calibrate jog`` (see :class:`SafetyGuard`)."""
        self.profile = profile
        self.safety = SafetyGuard(profile, jog_limits_deg)
        self._motor_names = frozenset(profile.motor_names)
        self._last: HandReading | None = None
        self._opened = False

    # -- lifecycle ---------------------------------------------------------------------
    def open(self) -> None:
        """Connect to the hand (start the simulator, open the port)."""
        if not self._opened:
            self._open()
            self._opened = True
            self.reset()

    def close(self) -> None:
        """Disconnect; safe to call twice."""
        if self._opened:
            self._opened = False
            self._close()

    def __enter__(self) -> HandBackend:
        self.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def reset(self) -> HandReading:
        """Open the hand, zero the clock and the safety state; returns the first reading."""
        self.safety.reset()
        self._reset()
        rest = {m.name: m.rest_deg for m in self.profile.motors}
        self._send(rest)
        self._last = self._checked(self._step())
        return self._last

    # -- the control cycle ---------------------------------------------------------------
    @property
    def control_period_s(self) -> float:
        """Length of one control period (s): the profile's control rate."""
        return 1.0 / self.profile.control.rate_hz

    @property
    def last_reading(self) -> HandReading:
        if self._last is None:
            raise RuntimeError("backend not opened")
        return self._last

    def command(self, targets: Mapping[str, float]) -> dict[str, float]:
        """Send motor targets (servo degrees); unlisted motors keep their last command.

        Returns the commands actually applied, after the safety layer clamped them.
        """
        applied = self.safety.filter(targets, self.last_reading)
        self._send(applied)
        return applied

    def step(self) -> HandReading:
        """Advance one control period and read every sensor."""
        previous = self.last_reading
        pending = self.safety.ramp(previous)
        if pending:
            self._send(pending)
        reading = self._checked(self._step(), after_s=previous.t_s)
        released = self.safety.observe(reading)
        if released:
            self._send({name: self.profile.motor(name).rest_deg for name in released})
        if self.safety.released:
            reading = HandReading(reading.t_s, reading.motors, frozenset(self.safety.released))
        self._last = reading
        return reading

    def _checked(self, reading: HandReading, *, after_s: float | None = None) -> HandReading:
        """``reading``, if it has every motor of the profile and no other, and a finite
        clock later than ``after_s`` (the previous reading's, s; None after a reset, which
        restarts the clock); else one HandctlError naming what is wrong.

        A controller waits for readings of every motor it drives: one left out (a plugin's
        ``_step`` that skips a motor) held stage 1 until the runner's time limit, 60 s, and
        ended in "did not finish", which names the controller instead of the backend.
        """
        t = reading.t_s
        if not math.isfinite(t) or (after_s is not None and not t > after_s):
            # The stall release, the cut-off's inrush allowance, the step limit's periods and
            # the runner's time limit all run on this clock: standing still (or NaN) it
            # released no stalled motor, and a grasp never ended.
            after = "" if after_s is None else f" after one at {after_s!r} s"
            raise HandctlError(
                f"backend {self.name!r} gave a reading at {t!r} s{after}: a backend's _step "
                "advances its clock (s since reset, finite) by one control period each call"
            )
        got = reading.motors.keys()
        if got == self._motor_names:
            return reading
        missing = [n for n in self.profile.motor_names if n not in got]
        unknown = sorted(str(n) for n in got if n not in self._motor_names)
        what = []
        if missing:
            what.append(f"no reading of motor(s) {', '.join(missing)}")
        if unknown:
            what.append(f"readings of motor(s) {', '.join(unknown)} not in the profile")
        raise HandctlError(
            f"backend {self.name!r} gave {' and '.join(what)} (profile {self.profile.name} "
            f"has {', '.join(self.profile.motor_names)}): a backend's _step reads every "
            "motor of its profile, by the profile's names"
        )

    # -- optional capabilities (ground truth a simulator has and real hardware lacks) ------
    def contacts(self) -> Mapping[str, bool] | None:
        """Per motor: does its finger touch the object now? None if the backend cannot tell."""
        return None

    def load_torques_nm(self) -> Mapping[str, float] | None:
        """Per motor: true load torque at the servo (N*m), if the backend knows it."""
        return None

    # A backend that holds an object on a "string" (the simulated hand) can run the source's
    # hold test: release the string, then watch the object relative to the hand.
    @property
    def has_object(self) -> bool:
        """True when an object hangs in the hand and the hold test can be run."""
        return False

    def release_object(self) -> None:
        """Cut the string: from now on only the hand holds the object."""
        raise NotImplementedError(f"backend {self.name} cannot release an object")

    def object_displacement_mm(self) -> float:
        """Distance the object moved relative to the hand since it was released (mm)."""
        raise NotImplementedError(f"backend {self.name} does not track an object")

    def set_gravity(self, direction: tuple[float, float, float]) -> None:
        """Point gravity (9.81 m/s^2) along ``direction`` in the hand frame (shake test)."""
        raise NotImplementedError(f"backend {self.name} cannot change gravity")

    # -- for subclasses --------------------------------------------------------------------
    @abstractmethod
    def _open(self) -> None: ...

    @abstractmethod
    def _close(self) -> None: ...

    @abstractmethod
    def _reset(self) -> None: ...

    @abstractmethod
    def _send(self, commands: Mapping[str, float]) -> None:
        """Deliver already-checked commands (servo degrees) to the motors."""

    @abstractmethod
    def _step(self) -> HandReading: ...
