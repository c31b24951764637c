"""The one place motor commands are limited.

Every command any controller, teach session or plugin sends goes through
:meth:`SafetyGuard.filter` inside :meth:`HandBackend.command`; there is no other path to a
motor. It enforces, per motor:

* the profile's angle range (``min_deg`` to ``max_deg``), or, in a guard made for
  ``calibrate jog`` only, the wider range a motor's uncalibrated pulse map reaches (see
  ``jog_limits_deg``: fixed when the guard is made, never by a command);
* a largest change per control period (``safety.max_step_deg``): a larger jump is remembered
  and ramped toward, one step per period, by :meth:`SafetyGuard.ramp`;
* a torque cut-off: once a sensed motor's estimated torque (the median of its last three
  readings, so a start-up inrush spike does not trip it) reaches ``safety.torque_cutoff_lbin``
  it may not be commanded further closed (higher angle). A command it holds back for longer
  than a start-up inrush lasts (``control.inrush_ignore_s``) is refused, not deferred: were
  it ramped toward later, the finger would lurch on by up to a step limit whenever the
  noisy torque dipped, squeezing harder each time. A controller that keeps asking
  (stage 2) is let on again once the torque has fallen;
* stall protection: a sensed motor drawing stall-level current for longer than
  ``safety.stall_release_s`` is released to its open angle and held there until reset;
* a sensed motor whose reading has no torque, or a non-finite one (NaN compares false with
  the cut-off), is not closed: neither the cut-off nor the median could act on it; nor is
  one whose reading has no finite current, which the stall release could not act on.

What the guard cannot check is whether a reading is true: the current calibration that
makes it is checked when it loads (``HandProfile.sensing_blind_spot``).
"""

from __future__ import annotations

import math
import statistics
from collections import deque
from collections.abc import Mapping
from types import MappingProxyType
from typing import TYPE_CHECKING

from handctl.errors import CommandError
from handctl.profile import STALL_FRACTION
from handctl.units import lbin_to_nm

if TYPE_CHECKING:
    from handctl.hardware.base import HandReading, MotorReading
    from handctl.profile import HandProfile, Motor


class SafetyGuard:
    """Clamps commands to a profile's limits and watches for stalls."""

    STALL_FRACTION = STALL_FRACTION
    """Current above this fraction of the servo's stall current counts as stalling (the
    profile's :data:`~handctl.profile.STALL_FRACTION`, which calibrations are checked
    against: one that cannot read it is refused at load)."""

    @property
    def limits(self) -> Mapping[str, tuple[float, float]]:
        """Per motor the angle range commands are clamped to (servo degrees); read only."""
        return self._limits

    @property
    def cutoff_nm(self) -> float:
        """The torque cut-off (N*m at the servo): the profile's ``torque_cutoff_lbin``."""
        return self._cutoff_nm

    def __init__(
        self,
        profile: HandProfile,
        jog_limits_deg: Mapping[str, tuple[float, float]] | None = None,
    ) -> None:
        """``jog_limits_deg``: for ``handctl calibrate jog`` only, per motor the angles
        (servo degrees, low and high) its pulse map sends as the servo's pulse limits. The
        profile's range is what a calibrated servo may reach; finding that range means
        jogging past it, so a jog guard lets those motors travel as far as the servo's
        pulses go, with the step limit, torque cut-off and stall release all still on. The
        limits are fixed here, when the backend is made: no command can widen them."""
        self.profile = profile
        limits = {m.name: (m.min_deg, m.max_deg) for m in profile.motors}
        for name, (a, b) in (jog_limits_deg or {}).items():
            m = profile.motor(name)
            limits[m.name] = (min(a, b, m.min_deg), max(a, b, m.max_deg))
        # Read-only from here on: code holding the guard (a plugin backend's, say) that set
        # ``limits["I"] = (0, 500)`` would widen a joint range for every command after.
        self._limits: Mapping[str, tuple[float, float]] = MappingProxyType(limits)
        self._cutoff_nm = lbin_to_nm(profile.safety.torque_cutoff_lbin)
        self.released: set[str] = set()
        self.clamped: list[tuple[float, str, float, float]] = []
        """(time, motor, asked, applied) for every command the guard changed."""
        self._commands: dict[str, float] = {}
        self._requested: dict[str, float] = {}
        self._stall_since: dict[str, float] = {}
        self._torques: dict[str, deque[float]] = {}
        self._observed_t: float | None = None
        self._fresh: set[str] = set()
        self._period_t: float | None = None
        self._period_base: dict[str, float] = {}
        self._held_since: dict[str, float] = {}
        self.inrush_s = profile.control.inrush_ignore_s
        """How long the cut-off may hold a command before it refuses it (s): the window
        in which a motor's start-up inrush reads as torque (the profile's
        ``control.inrush_ignore_s``)."""

    def reset(self) -> None:
        self.released.clear()
        self.clamped.clear()
        self._stall_since.clear()
        self._requested.clear()
        self._torques.clear()
        self._observed_t = None
        self._fresh.clear()
        self._period_t = None
        self._period_base = {}
        self._held_since.clear()
        self._commands = {m.name: m.rest_deg for m in self.profile.motors}

    @property
    def commands(self) -> Mapping[str, float]:
        """The last applied command of every motor (servo degrees)."""
        return self._commands

    def filter(self, targets: Mapping[str, float], reading: HandReading) -> dict[str, float]:
        """Return the commands that may be applied for ``targets`` given the latest reading."""
        self._fresh.update(targets)
        return self._apply(targets, reading)

    def _torque(self, name: str, reading: HandReading) -> float | None:
        mr = reading.motors.get(name)
        if mr is None or mr.torque_nm is None:
            return None
        history = list(self._torques.get(name, ()))
        if reading.t_s != self._observed_t:
            history = [*history[-2:], mr.torque_nm]
        return statistics.median(history) if history else mr.torque_nm

    def _apply(self, targets: Mapping[str, float], reading: HandReading) -> dict[str, float]:
        # All or nothing: what a command changes is gathered first and kept only once every
        # motor of it has passed. A CommandError for its second motor (unknown, NaN, not
        # closable) used to leave the first one's angle recorded as applied though it was
        # never sent: the step limit and the cut-off then judged the next command from where
        # the motor was not (a close at the cut-off passed for an opening).
        applied: dict[str, float] = {}
        requested: dict[str, float | None] = {}
        held: dict[str, float | None] = {}
        clamped: list[tuple[float, str, float, float]] = []
        if reading.t_s != self._period_t:
            self._period_t = reading.t_s
            self._period_base = {}
        max_step = self.profile.safety.max_step_deg
        for name, asked in targets.items():
            motor = self.profile.motor(name)  # unknown motor -> CommandError
            lo, hi = self.limits[motor.name]
            asked_f = float(asked)
            if asked_f != asked_f:  # NaN
                raise CommandError(f"motor {name}: command is NaN; allowed {lo:g}..{hi:g} deg")
            last = self._commands.get(name, motor.rest_deg)
            # The step limit is per control period, not per call: many commands within one
            # period all step from where the motor was when the period began.
            base = self._period_base.setdefault(name, last)
            value = min(max(asked_f, lo), hi)
            goal = value
            value = min(max(value, base - max_step), base + max_step)
            if name in self.released:
                value = motor.rest_deg
            refused = False
            # A hold lasts while the motor is asked to close on: a command that does not
            # close it ends it, so a later close held only by a start's inrush is not
            # refused as if the motor had been pressing since the first hold.
            held[name] = None
            if value > last:
                torque = self._torque(name, reading)
                self._check_readable(motor, reading.motors.get(name), torque)
                if torque is not None and torque >= self.cutoff_nm:
                    value = last
                    since = self._held_since.get(name, reading.t_s)
                    held[name] = since
                    # Held past a start's inrush (which two readings can carry, enough to
                    # move the median), the torque is a real load: the command is refused.
                    refused = reading.t_s - since > self.inrush_s
            if goal != asked_f:
                clamped.append((reading.t_s, name, asked_f, goal))
            requested[name] = goal if value != goal and not refused else None
            applied[name] = value
        self._commands.update(applied)
        for store, changes in ((self._requested, requested), (self._held_since, held)):
            for name, v in changes.items():
                if v is None:
                    store.pop(name, None)
                else:
                    store[name] = v
        self.clamped.extend(clamped)
        return applied

    def _check_readable(self, motor: Motor, mr: MotorReading | None, torque: float | None) -> None:
        """CommandError unless the cut-off and the stall release can act on closing
        ``motor``: a reading torque that is NaN or infinite (NaN compares false with the
        cut-off: the finger would close as if unloaded), a sensed motor whose reading has
        none (a backend leaving it out, a plugin that reads no sensors, would switch the
        cut-off off without a word: the finger would squeeze at full force), or one whose
        reading has no finite current (the stall release would never see it stall)."""
        name = motor.name
        if mr is not None and mr.torque_nm is not None and not math.isfinite(mr.torque_nm):
            raise CommandError(
                f"motor {name}: its reading has no finite torque ({mr.torque_nm!r} "
                "N*m): the torque cut-off cannot act, so it is not closed; a backend "
                "reports finite current_a and torque_nm for every sensed motor"
            )
        if torque is None and motor.sensor is not None:
            raise CommandError(
                f"motor {name} has current sensor {motor.sensor!r} in profile "
                f"{self.profile.name}, but its reading has no torque: the torque "
                "cut-off cannot act, so it is not closed; a backend reports "
                "current_a and torque_nm for every sensed motor (docs/plugins.md)"
            )
        current = None if mr is None else mr.current_a
        if motor.sensor is not None and (current is None or not math.isfinite(current)):
            # The stall release reads the current (observe): with None, or a NaN that
            # compares false with the stall current, it could never release this motor.
            raise CommandError(
                f"motor {name}: its reading has no finite current ({current!r} A): the "
                "stall release cannot act, so it is not closed; a backend reports finite "
                "current_a and torque_nm for every sensed motor (docs/plugins.md)"
            )

    def ramp(self, reading: HandReading) -> dict[str, float]:
        """Next step toward commands the step limit held back; empty when none are pending.

        Called once per control period; a motor commanded in this period has had its step.
        """
        pending = {n: v for n, v in self._requested.items() if n not in self._fresh}
        self._fresh.clear()
        return self._apply(pending, reading) if pending else {}

    def observe(self, reading: HandReading) -> set[str]:
        """Watch currents for stalls; returns motors newly released in this reading."""
        newly: set[str] = set()
        self._observed_t = reading.t_s
        for name, mr in reading.motors.items():
            # A non-finite torque is kept out of the median (it would make it meaningless);
            # closing on such a reading is refused in _apply.
            if mr.torque_nm is not None and math.isfinite(mr.torque_nm):
                self._torques.setdefault(name, deque(maxlen=3)).append(mr.torque_nm)
            if mr.current_a is None or name in self.released:
                continue
            motor = self.profile.motor(name)
            # A sensor on ganged servos reads their summed current: the gang stalls at n
            # times one servo's stall current (one servo's released a pair at half load).
            stall_a = self.profile.servos[motor.servo].stall_current_a * motor.servos
            if mr.current_a >= self.STALL_FRACTION * stall_a:
                since = self._stall_since.setdefault(name, reading.t_s)
                if reading.t_s - since >= self.profile.safety.stall_release_s:
                    self.released.add(name)
                    newly.add(name)
                    self._commands[name] = self.profile.motor(name).rest_deg
            else:
                self._stall_since.pop(name, None)
        return newly
