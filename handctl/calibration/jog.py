"""``handctl calibrate jog``: find each servo's pulse widths at its open and closed limits.

A hobby servo's pulse map (``calibrate servo --range MOTOR=US_AT_MIN:US_AT_MAX``) is found by
moving the servo a few microseconds at a time and watching the finger: the pulse at which it
is fully open is the one for the profile's ``min_deg``, the pulse at which it is fully closed
the one for ``max_deg``. This module is that session, one typed line per step, over the
serial backend:

* the motors being jogged may travel as far as their present pulse map reaches the servo's
  pulse limits (500..2500 us), past the profile's range (that range is what is being
  found); the safety guard is made so when the backend is made (``jog_motors``), and every
  move still goes through it: the per-period step limit, the torque cut-off (a finger that
  presses on something stops closing) and stall release (a servo pushing on its own stop
  for 0.25 s is let go, back to open);
* the control loop keeps running while the user thinks, so the board's watchdog never
  relaxes the servos between two lines;
* nothing is written until ``write``; ``quit``, Ctrl-D or Ctrl-C leave the file as it was.
"""

from __future__ import annotations

import math
import queue
import threading
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, TextIO

from handctl.calibration.model import MIN_SPAN_US, PULSE_LIMITS_US, CalibrationError
from handctl.units import nm_to_lbin

if TYPE_CHECKING:
    from handctl.hardware.serial.backend import SerialHand

SETTLE_MARGIN_S = 0.2
"""Time (s) a move is given past the servo's travel at its profile speed (and its start-up
inrush) before its torque is reported: a servo still moving draws more than one at rest."""

JOG_SPEED_US_S = 300.0
"""How fast a jog moves a servo (us of pulse per second; about 27 deg/s on a standard
servo, a fifth of an MG996R's speed): slowly enough that the torque cut-off, checked every
control period, holds a finger within a period's step (6 us) of where its torque reaches
the cut-off."""

HELP = (
    "jog: +/- (one step), +N/-N (N us), N (go to N us); mark: open (this pulse is the "
    "motor's open limit, its min angle), closed (its closed limit, max angle); next, "
    "reset (open the hand), stop (during a move: stay where it got to), write (save the "
    "marks and end), quit (end, write nothing), help"
)


@dataclass
class JogResult:
    """What a session ended with: ``marks[motor] = {"open": us, "closed": us}`` for every
    motor marked, and whether the user asked to write them."""

    marks: dict[str, dict[str, float]] = field(default_factory=dict)
    reason: str = ""
    """How it ended: "write", "quit", "end of input", "cannot read the input: WHY" or
    "interrupted"."""

    @property
    def write(self) -> bool:
        """Whether the session ended with ``write``."""
        return self.reason == "write"

    def complete(self) -> dict[str, tuple[float, float]]:
        """``(us at min_deg, us at max_deg)`` per motor with both marks."""
        return {
            name: (m["open"], m["closed"])
            for name, m in self.marks.items()
            if "open" in m and "closed" in m
        }


def parse_step(text: str, default_us: float) -> tuple[str, float] | None:
    """A jog line as ``("by", us)`` or ``("to", us)``; None when it is not a jog.

    ``+``/``-`` move one ``default_us`` step, ``+N``/``-N`` N us, a bare number goes to that
    pulse width (us). CalibrationError names a number that is not one."""
    t = text.strip().lower().removesuffix("us").strip()
    if t in ("+", "-"):
        return ("by", default_us if t == "+" else -default_us)
    if not t or not (t[0].isdigit() or t[0] in "+-."):
        return None
    try:
        value = float(t)
    except ValueError:
        raise CalibrationError(
            f"{text.strip()!r} is not a pulse width; give +N or -N (us to move) or N (us to go to)"
        ) from None
    if not math.isfinite(value):
        raise CalibrationError(f"{text.strip()!r} is not a pulse width (us)")
    return ("by", value) if t[0] in "+-" else ("to", value)


class JogSession:
    """Jog ``motors`` of a serial hand one at a time; lines from ``lines``, messages to ``say``.

    ``backend`` must have been made with ``jog_motors`` covering ``motors`` and be open."""

    def __init__(
        self,
        backend: SerialHand,
        motors: list[str],
        *,
        step_us: float,
        say: Callable[[str], None],
    ) -> None:
        self.backend = backend
        self.profile = backend.profile
        self.motors = motors
        self.step_us = step_us
        self.say = say
        self.result = JogResult()
        self._i = 0
        self._report_at: float | None = None
        self._asked_us: float | None = None
        self._target_us: float | None = None

    # -- what the motor is doing -----------------------------------------------------------
    @property
    def motor(self) -> str:
        return self.motors[self._i]

    def pulse_us(self) -> float:
        """The pulse width (us) the jogged motor's applied command goes out as."""
        servo = self.backend.calibration.servo_range(self.motor)
        return servo.angle_to_us(self.backend.safety.commands[self.motor])

    def status(self) -> str:
        """One line: the motor, its pulse, its torque against the cut-off, and why it is not
        where it was asked to go, if it is not."""
        name = self.motor
        reading = self.backend.last_reading.motors.get(name)
        cutoff = self.profile.safety.torque_cutoff_lbin
        line = f"{name}: {self.pulse_us():.0f} us"
        if reading is not None and reading.torque_nm is not None:
            line += f", torque {nm_to_lbin(reading.torque_nm):.2f} lb-in (cut-off {cutoff:g} lb-in)"
        if name in self.backend.safety.released:
            line += (
                "; RELEASED: it drew stall current (pushing on its stop or on something), so "
                "the guard sent it back open; `reset` opens the hand and lets it move again"
            )
        elif self._asked_us is not None and abs(self._asked_us - self.pulse_us()) >= 1.0:
            line += (
                f"; held at {self.pulse_us():.0f} us, not {self._asked_us:.0f}: its torque "
                "reached the cut-off while it moved (the finger presses on its stop or on "
                "something; at rest it reads less)"
            )
        marks = self.result.marks.get(name, {})
        if marks:
            line += "; marked " + ", ".join(f"{k} {v:.0f} us" for k, v in sorted(marks.items()))
        return line

    # -- one line ----------------------------------------------------------------------------
    def handle(self, line: str) -> bool:
        """Act on one typed line; False when the session ends."""
        text = line.strip()
        word = text.lower()
        if not text:
            self.say(self.status())
            return True
        try:
            step = parse_step(text, self.step_us)
        except CalibrationError as exc:
            self.say(str(exc))
            return True
        if step is not None:
            kind, us = step
            self._move(self.pulse_us() + us if kind == "by" else us)
            return True
        if word in ("open", "o", "closed", "close", "c"):
            key = "open" if word.startswith("o") else "closed"
            self._mark(key)
        elif word in ("next", "n"):
            self._next()
            if self._i >= len(self.motors):
                self.say("every motor jogged: `write` saves the marks, `quit` drops them")
                self._i = len(self.motors) - 1
        elif word in ("reset", "r"):
            self.backend.reset()
            self._asked_us = None
            self.say(f"hand reset (every motor open): {self.status()}")
        elif word in ("write", "w"):
            done = self.result.complete()
            half = sorted(set(self.result.marks) - set(done))
            if not done:
                self.say("nothing to write: mark a motor `open` and `closed` first (or `quit`)")
                return True
            if half:
                self.say(f"not written for {', '.join(half)}: only one limit marked")
            self.result.reason = "write"
            return False
        elif word == "stop":
            self.say(f"nothing is moving: {self.status()}")
        elif word in ("quit", "q", "exit"):
            self.result.reason = "quit"
            return False
        elif word in ("help", "h", "?"):
            self.say(HELP)
        else:
            self.say(f"unknown jog command {text!r}; {HELP}")
        return True

    def _move(self, us: float) -> None:
        lo, hi = PULSE_LIMITS_US
        if not lo <= us <= hi:
            clipped = min(max(us, lo), hi)
            self.say(f"{us:.0f} us is outside a servo's {lo:g}..{hi:g} us; going to {clipped:g}")
            us = clipped
        self._asked_us = us
        self._target_us = us
        self._report_at = None

    def _advance(self) -> None:
        """One control period of a move: the command steps toward the target at
        :data:`JOG_SPEED_US_S`; once there, or once the guard holds it, the move ends and
        its status is reported when the servo has had time to come to rest."""
        assert self._target_us is not None
        name = self.motor
        current = self.pulse_us()
        diff = self._target_us - current
        if abs(diff) >= 0.5 and name not in self.backend.safety.released:
            step = JOG_SPEED_US_S * self.backend.control_period_s
            ask = current + math.copysign(min(abs(diff), step), diff)
            servo = self.backend.calibration.servo_range(name)
            self.backend.command({name: servo.us_to_angle(ask)})
            if abs(self.pulse_us() - ask) < 0.5:
                return  # on its way
            # Not applied: the torque cut-off holds a closing finger.
        m = self.profile.motor(name)
        self._target_us = None
        self._report_at = (
            self.backend.last_reading.t_s + self.profile.servos[m.servo].inrush_s + SETTLE_MARGIN_S
        )

    def _mark(self, key: str) -> None:
        name = self.motor
        if name in self.backend.safety.released:
            self.say(f"{name} was released by the guard; `reset` and jog it back before marking")
            return
        us = round(self.pulse_us(), 2)
        marks = self.result.marks.setdefault(name, {})
        other = marks.get("closed" if key == "open" else "open")
        if other is not None and abs(other - us) < MIN_SPAN_US:
            self.say(
                f"{key} at {us:.0f} us is within {MIN_SPAN_US:g} us of the other mark "
                f"({other:.0f} us): jog the finger to its {key} limit first"
            )
            return
        marks[key] = us
        motor = self.profile.motor(name)
        angle = motor.min_deg if key == "open" else motor.max_deg
        self.say(f"{name}: {key} limit ({angle:g} deg) at {us:.0f} us")
        if "open" in marks and "closed" in marks:
            self.say(f"{name} done; `next` for the next motor, `write` to save")

    def _next(self) -> None:
        name = self.motor
        marks = self.result.marks.get(name, {})
        if len(marks) < 2:
            self.say(f"{name}: left as it was (needs both an open and a closed mark)")
        self._i += 1
        if self._i < len(self.motors):
            self._asked_us = None
            self.say(f"now {self.status()}")

    # -- the loop ----------------------------------------------------------------------------
    def run(self, lines: Iterable[str]) -> JogResult:
        """Step the hand every control period, acting on each line as it arrives, until a
        line ends the session or ``lines`` does. Ctrl-C ends it writing nothing."""
        inbox: queue.Queue[str | None] = queue.Queue()
        failed: list[str] = []

        def reader() -> None:
            try:
                for line in lines:
                    inbox.put(line)
            except (OSError, ValueError) as exc:
                # A terminal hung up (EIO), a stream closed under it: the session ends as
                # at the end of the input, saying why, not in a thread's traceback.
                failed.append(str(exc) or type(exc).__name__)
            finally:
                inbox.put(None)

        threading.Thread(target=reader, name="jog-input", daemon=True).start()
        pending: deque[str | None] = deque()
        self.say(f"jogging {', '.join(self.motors)}; {HELP}")
        blind = [n for n in self.motors if self.profile.motor(n).sensor is None]
        if blind:
            # No current, so neither the cut-off nor stall release can act on these.
            self.say(
                f"{', '.join(blind)}: no current sensor, so no torque cut-off or stall "
                "release: only you can stop the servo at the finger's stop (small steps)"
            )
        self.say(f"now {self.status()}")
        try:
            while True:
                # The line is polled between periods: a servo board relaxes its servos when
                # the host stops sending (its watchdog), so the loop never waits on a person.
                if self._target_us is not None:
                    self._advance()
                self.backend.step()
                while True:  # take what was typed meanwhile
                    try:
                        pending.append(inbox.get_nowait())
                    except queue.Empty:
                        break
                if self._target_us is not None:
                    stops = [p for p in pending if p is not None and p.strip().lower() == "stop"]
                    if stops:
                        # The one line that acts during a move: the servo stays where its
                        # command has got to (a finger straining, a move asked too far).
                        pending.remove(stops[0])
                        self._target_us = None
                        # Where it stopped is now what was asked: the status after it said
                        # "held ... its torque reached the cut-off" of a free finger.
                        self._asked_us = None
                        self._report_at = self.backend.last_reading.t_s
                        self.say(f"stopped at {self.pulse_us():.0f} us")
                    continue  # a move under way: the next line waits for it
                if self._report_at is not None:
                    if self.backend.last_reading.t_s < self._report_at:
                        # The servo is coming to rest: the next line waits for it, so a mark
                        # typed (or piped) after a move marks where the servo stopped.
                        continue
                    self._report_at = None
                    self.say(self.status())
                if not pending:
                    continue
                line = pending.popleft()
                if line is None:
                    self.result.reason = (
                        f"cannot read the input: {failed[0]}" if failed else "end of input"
                    )
                    break
                if not self.handle(line):
                    break
        except KeyboardInterrupt:
            self.result.reason = "interrupted"
        return self.result


def stdin_lines(stream: TextIO) -> Iterable[str]:
    """Lines of ``stream`` (a terminal or a script) as they come."""
    while True:
        line = stream.readline()
        if not line:
            return
        yield line
