"""What the person at the keyboard is doing, as pure logic: commands and readings in, actions out.

Nothing here draws or reads keys (see :mod:`handctl_keyboard.screen`), and nothing moves a
motor: every move is a :class:`~handctl.modality.MotorCommand` the host sends through the
backend's safety guard, so the profile's limits, step limit and torque cut-off hold whatever
the person types. Angles are servo degrees (higher closes), torques N*m, times seconds of
backend time.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from handctl.control.controllers import TorqueDetector
from handctl.modality import (
    Action,
    MotorCommand,
    OpenHand,
    Quit,
    SaveGrasp,
    Stop,
    UndoSave,
)
from handctl.units import lbin_to_nm

if TYPE_CHECKING:
    from handctl.hardware.base import HandReading, MotorReading
    from handctl.objects import ObjectSpec
    from handctl.profile import HandProfile, Motor

ACTIVE_MARGIN_DEG = 2.0
"""An unsensed motor closed more than this past its rest angle counts as active when saved
(nothing else tells whether it presses on the object)."""

CLAMP_TOLERANCE_DEG = 0.01
"""A command applied this much away from what was asked was changed by the safety guard."""

SAVE_SETTLE_S = 1.0
"""Longest a save typed right after a move waits for the hand's commands to settle (s)."""


@dataclass
class _Closing:
    """A motor creeping closed until contact, since ``started_s`` (s); ``held`` counts the
    periods in a row the safety guard kept it from closing further."""

    started_s: float
    held: int = 0


@dataclass
class MotorView:
    """One motor's row on the screen."""

    name: str
    finger: str
    angle_deg: float
    min_deg: float
    max_deg: float
    torque_nm: float | None
    threshold_nm: float | None
    pads: tuple[bool, ...]
    contact: bool
    closing: bool
    released: bool


@dataclass
class TeachState:
    """The keyboard session's state machine.

    ``close_deg_per_s`` is how fast "close finger" creeps (servo deg/s); it stops each motor
    at contact: a sensed motor when its torque is confirmed at its threshold (the same
    inrush-proof :class:`~handctl.control.controllers.TorqueDetector` the event-based
    controller uses), any motor when a pad on its finger fires, or at its limit.
    """

    profile: HandProfile
    object: ObjectSpec | str | None = None
    height_in: float | None = None
    close_deg_per_s: float = 25.0
    selected: int = 0
    message: str = ""
    saved: list[int] = field(default_factory=list)
    _closing: dict[str, _Closing] = field(default_factory=dict)
    _sent: dict[str, float] = field(default_factory=dict)
    """Targets asked in this control period (several keys may arrive in one)."""
    _to_check: dict[str, float] = field(default_factory=dict)
    """Targets asked in the previous period, checked against what the guard applied."""
    _torques: dict[str, deque[float]] = field(default_factory=dict)
    _detectors: dict[str, TorqueDetector] = field(default_factory=dict)
    _confirmed: dict[str, bool] = field(default_factory=dict)
    _touched: dict[str, float] = field(default_factory=dict)
    """Motors "close" stopped at contact, and the angle (deg) they stopped at."""
    _moved: bool = False
    """A key asked for a move in this control period (the reading does not show it yet)."""
    _prev_pose: dict[str, float] = field(default_factory=dict)
    """Every motor's command (deg) in the previous period's reading."""
    _save_wait: int | None = None
    """Periods a save has waited for the hand to settle; None: no save waiting."""
    _quit_after_save: bool = False
    _saving: dict[str, float] | None = None
    """The pose (deg) of the save the host is storing now."""
    _last_saved: tuple[int, dict[str, float]] | None = None
    """The id and pose (deg) of this session's last save still stored."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.close_deg_per_s) and self.close_deg_per_s > 0):
            raise ValueError(
                f"close speed {self.close_deg_per_s!r} deg/s: allowed a positive number"
            )
        control = self.profile.control
        for m in self.profile.motors:
            if m.sensor is None or m.threshold_nm is None:
                continue
            servo = self.profile.servos[m.servo]
            # The spike gate spans the servo's start-up inrush, as in the event controller. The
            # detector is fed all session, so its window is the gate's baseline whenever the
            # servo restarts (a creeping command restarts it at every deadband step).
            spans = math.floor(servo.inrush_s * control.rate_hz + 1e-9) + 1
            self._detectors[m.name] = TorqueDetector(
                m.threshold_nm,
                filter_samples=control.filter_samples,
                confirm_samples=control.confirm_samples,
                max_spike_samples=spans,
            )

    # -- what the screen shows ---------------------------------------------------------
    @property
    def motor(self) -> Motor:
        """The selected motor."""
        return self.profile.motors[self.selected]

    @property
    def moving(self) -> list[str]:
        """Motors creeping closed now."""
        return list(self._closing)

    def view(self, reading: HandReading) -> list[MotorView]:
        """One row per motor, in profile order."""
        rows = []
        for m in self.profile.motors:
            mr = reading.motors[m.name]
            rows.append(
                MotorView(
                    name=m.name,
                    finger=m.finger,
                    angle_deg=mr.command_deg,
                    min_deg=m.min_deg,
                    max_deg=m.max_deg,
                    torque_nm=self._smoothed(m.name),
                    threshold_nm=m.threshold_nm,
                    pads=tuple(mr.pads),
                    contact=self._in_contact(m, mr),
                    closing=m.name in self._closing,
                    released=m.name in reading.released,
                )
            )
        return rows

    # -- input ---------------------------------------------------------------------------
    def handle(self, command: str, reading: HandReading) -> list[Action]:
        """Actions for one key command (see :mod:`handctl_keyboard.keys`). The message
        line answers the last key: any command clears it, and says its own if it has one."""
        motors = self.profile.motors
        # "no motor 9" stayed on screen under every jog and selection after it, as if each
        # had failed too.
        self.message = ""
        if command == "next":
            self.selected = (self.selected + 1) % len(motors)
        elif command == "prev":
            self.selected = (self.selected - 1) % len(motors)
        elif command.startswith("select:"):
            index = int(command.split(":", 1)[1]) - 1
            if 0 <= index < len(motors):
                self.selected = index
            else:
                self.message = f"no motor {index + 1}: this hand has {len(motors)}"
        elif command.startswith("unbound:"):
            key = command.split(":", 1)[1]
            self.message = f"key {key} does nothing here: see the key list below"
        elif command.startswith("jog"):
            self._moved = True
            return self._jog(float(command[3:]), reading)
        elif command == "close":
            self._start_closing(reading)
        elif command == "open":
            finger = self.motor.finger
            names = [m for m in motors if m.finger == finger]
            for m in names:
                self._closing.pop(m.name, None)
                self._sent.pop(m.name, None)
            self.message = f"opening finger {finger}"
            self._moved = True
            return [MotorCommand({m.name: m.rest_deg for m in names})]
        elif command == "open-hand":
            self._closing.clear()
            self._sent.clear()
            self.message = "opening the hand"
            self._moved = True
            return [OpenHand()]
        elif command == "stop":
            self._closing.clear()
            self._sent.clear()
            self.message = "stopped"
            self._moved = True
            return [Stop()]
        elif command == "save":
            return self._save(reading)
        elif command == "undo":
            return [UndoSave()]
        elif command == "quit":
            if self._save_wait is not None:
                self._quit_after_save = True  # "sq" typed together: save, then quit
                return []
            return [Quit()]
        return []

    def tick(self, reading: HandReading) -> list[Action]:
        """Actions for one control period: the next step of every closing motor."""
        self._sense(reading)
        # This reading shows what the guard made of the previous period's commands.
        checked, self._to_check = self._to_check, {}
        self._report_clamps(reading, checked)
        actions = self._creep(reading, checked)
        self._to_check, self._sent = self._sent, {}
        if self._save_wait is not None:
            limit = round(SAVE_SETTLE_S * self.profile.control.rate_hz)
            if (not self._moved and self._settled(reading)) or self._save_wait >= limit:
                self._save_wait = None
                actions.extend(self._save_now(reading))
                if self._quit_after_save:
                    actions.append(Quit())
            else:
                self._save_wait += 1
        self._prev_pose = _pose(reading)
        self._moved = False
        return actions

    def _sense(self, reading: HandReading) -> None:
        ignore_s = self.profile.control.inrush_ignore_s
        for name, mr in reading.motors.items():
            if mr.torque_nm is None:
                continue
            self._torques.setdefault(name, deque(maxlen=3)).append(mr.torque_nm)
            detector = self._detectors.get(name)
            if detector is None:
                continue
            closing = self._closing.get(name)
            # Readings right after a close starts carry the servo's inrush: not fed, as in
            # the event controller (the older samples stay as the gate's baseline).
            if closing is not None and reading.t_s - closing.started_s < ignore_s:
                continue
            self._confirmed[name] = detector.push(mr.torque_nm)

    def _creep(self, reading: HandReading, checked: Mapping[str, float]) -> list[Action]:
        """The next step of every motor closing to contact."""
        if not self._closing:
            return []
        step = self.close_deg_per_s / self.profile.control.rate_hz  # deg per control period
        targets: dict[str, float] = {}
        for name in list(self._closing):
            motor, mr = self.profile.motor(name), reading.motors[name]
            why = self._closing_done(motor, mr, self._closing[name], checked.get(name))
            if why is not None:
                del self._closing[name]
                if why.startswith("contact"):
                    self._touched[name] = mr.command_deg
                self.message = f"{name}: {why} at {mr.command_deg:.1f}°"
                continue
            targets[name] = min(motor.max_deg, mr.command_deg + step)
        if not targets:
            return []
        self._sent.update(targets)
        return [MotorCommand(targets)]

    def notify(self, kind: str, data: Mapping[str, Any]) -> None:
        """Show what the host did with a save or undo."""
        if kind == "saved":
            self.saved.append(int(data["id"]))
            if self._saving is not None:
                self._last_saved = (int(data["id"]), self._saving)
            self._saving = None
            self.message = (
                f"saved grasp #{data['id']} ({data.get('object')} at {data.get('height_in'):g} in)"
            )
        elif kind == "undo":
            gid = data.get("deleted")
            if gid is None:
                self.message = "nothing to undo: no grasp saved in this session"
            else:
                if gid in self.saved:
                    self.saved.remove(gid)
                if self._last_saved is not None and self._last_saved[0] == gid:
                    self._last_saved = None  # saving the same pose again stores it again
                self.message = f"deleted grasp #{gid}"
        elif kind == "undo-failed":
            self.message = f"not undone: {data.get('reason', '')}; u to try again"
        elif kind == "save-failed":
            self._saving = None
            self.message = f"not saved: {data.get('reason', '')}; s to try again"
        elif kind == "say":
            self.message = str(data.get("text", ""))

    # -- internals -----------------------------------------------------------------------
    def _jog(self, delta: float, reading: HandReading) -> list[Action]:
        motor = self.motor
        self._closing.pop(motor.name, None)  # a jog takes the motor over from "close"
        base = self._sent.get(motor.name, reading.motors[motor.name].command_deg)
        target = base + delta
        self._sent[motor.name] = target
        return [MotorCommand({motor.name: target})]

    def _start_closing(self, reading: HandReading) -> None:
        motor = self.motor
        # An aimed motor (thumb abduction) is positioned, not closed onto the object: "close"
        # on a finger leaves it where the person aimed it, unless it is the one selected.
        names = (
            [motor]
            if motor.teach_aim
            else [m for m in self.profile.motors if m.finger == motor.finger and not m.teach_aim]
        )
        for m in names:
            detector = self._detectors.get(m.name)
            if detector is not None:
                detector.rearm()  # confirm contact afresh, keep the baseline
            self._confirmed[m.name] = False
            self._closing[m.name] = _Closing(reading.t_s)
        self.message = f"closing {', '.join(m.name for m in names)} to contact"

    def _closing_done(
        self, motor: Motor, mr: MotorReading, state: _Closing, asked: float | None
    ) -> str | None:
        """Why a closing motor stops now, or None to keep closing."""
        if self._confirmed.get(motor.name):
            return "contact (torque at threshold)"
        if any(mr.pads):
            return "contact (pad)"
        if mr.command_deg >= motor.max_deg - CLAMP_TOLERANCE_DEG:
            return "limit reached"
        if asked is not None and mr.command_deg < asked - CLAMP_TOLERANCE_DEG:
            # One held period is the guard riding out an inrush spike; several in a row are
            # the torque cut-off for good.
            state.held += 1
            if state.held >= self.profile.control.confirm_samples:
                return "held by the torque cut-off"
        else:
            state.held = 0
        return None

    def _report_clamps(self, reading: HandReading, checked: Mapping[str, float]) -> None:
        """Tell the person when the safety guard changed a jog (limit or torque cut-off)."""
        for name, asked in checked.items():
            if name in self._closing:
                continue
            mr = reading.motors[name]
            applied = mr.command_deg
            if abs(applied - asked) <= CLAMP_TOLERANCE_DEG:
                continue
            motor = self.profile.motor(name)
            goal = min(max(asked, motor.min_deg), motor.max_deg)  # where the guard will take it
            limit = f"limit {motor.min_deg:g}..{motor.max_deg:g}°"
            step = f"step limit {self.profile.safety.max_step_deg:g}°/period"
            held = f"{name}: asked {asked:.1f}°, held at {applied:.1f}°"
            if name in reading.released:
                self.message = f"{held} (released by stall protection)"
            elif asked > applied and self._at_cutoff(name):
                cutoff = self.profile.safety.torque_cutoff_lbin
                self.message = f"{held} (torque cut-off {cutoff:g} lb-in)"
            elif abs(applied - goal) <= CLAMP_TOLERANCE_DEG:
                self.message = f"{held} ({limit})"
            elif goal != asked:
                # Still ramping to the limit: "held at" the first step said it stopped there.
                self.message = f"{name}: asked {asked:.1f}°, going to {goal:.1f}° ({limit}, {step})"
            else:
                self.message = f"{name}: asked {asked:.1f}°, going there ({step})"

    def _at_cutoff(self, name: str) -> bool:
        torque = self._smoothed(name)
        return torque is not None and torque >= lbin_to_nm(self.profile.safety.torque_cutoff_lbin)

    def _smoothed(self, name: str) -> float | None:
        """The torque shown (N*m): the detector's inrush-gated average, else the last three."""
        detector = self._detectors.get(name)
        if detector is not None and detector.filtered_nm is not None:
            return detector.filtered_nm
        history = self._torques.get(name)
        return sum(history) / len(history) if history else None

    def _in_contact(self, motor: Motor, mr: MotorReading) -> bool:
        torque = self._smoothed(motor.name)
        pressed = (
            torque is not None and motor.threshold_nm is not None and torque >= motor.threshold_nm
        )
        return pressed or any(mr.pads)

    def active(self, reading: HandReading) -> tuple[str, ...]:
        """Motors that hold the object now: any "close" stopped at contact and that has not
        moved since, sensed ones at half their threshold or more (the host's rule), any
        with a pad firing, and unsensed ones closed past their rest."""
        out = []
        for m in self.profile.motors:
            mr = reading.motors[m.name]
            torque = self._smoothed(m.name)
            touched = self._touched.get(m.name)
            if touched is not None and abs(mr.command_deg - touched) <= CLAMP_TOLERANCE_DEG:
                # Stopped on the object, it still presses on it. Its torque reading settles
                # once the servo holds (on a serial hand I fell to 0.06 of a 0.16 N*m
                # threshold within a second), so a later save left it out of the grasp.
                out.append(m.name)
            elif any(mr.pads):
                out.append(m.name)
            elif m.threshold_nm is not None and torque is not None and m.sensor is not None:
                if torque >= 0.5 * m.threshold_nm:
                    out.append(m.name)
            elif not m.teach_aim and mr.command_deg > m.rest_deg + ACTIVE_MARGIN_DEG:
                out.append(m.name)
        return tuple(out)

    def _save(self, reading: HandReading) -> list[Action]:
        if self.object is None or self.height_in is None:
            self.message = "nothing to save against: start the session with --object and --height"
            return []
        self.message = "saving..."
        if not self._moved and self._settled(reading):
            return self._save_now(reading)
        # A move typed just before (fast typing, "Ks", or keys pasted) is not in this
        # reading yet: saved now, the grasp had the pose from before it.
        self._save_wait = 0
        return []

    def _settled(self, reading: HandReading) -> bool:
        """No command changed since the previous period, but those of motors closing."""
        return bool(self._prev_pose) and all(
            abs(mr.command_deg - self._prev_pose.get(name, math.nan)) <= CLAMP_TOLERANCE_DEG
            for name, mr in reading.motors.items()
            if name not in self._closing
        )

    def _save_now(self, reading: HandReading) -> list[Action]:
        obj, height_in = self.object, self.height_in
        if obj is None or height_in is None:
            return []  # _save said so
        pose = _pose(reading)
        last = self._last_saved
        if last is not None and all(
            abs(pose[name] - deg) <= CLAMP_TOLERANCE_DEG for name, deg in last[1].items()
        ):
            # Pressed twice, it stored the same grasp twice. The pose is what the person
            # sets; the torques' noise would make every save look new.
            self.message = f"already saved (no change since grasp #{last[0]})"
            return []
        self._saving = pose
        return [
            SaveGrasp(
                obj,
                height_in,
                angles=pose,
                active=self.active(reading),
                taught_by="keyboard",
            )
        ]


def _pose(reading: HandReading) -> dict[str, float]:
    """Every motor's command (servo deg) in ``reading``: the angles a save stores."""
    return {name: mr.command_deg for name, mr in reading.motors.items()}
