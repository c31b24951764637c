"""Grasp controllers: pure state machines over hand readings.

A controller never sleeps and never talks to a backend. The runner
(:func:`handctl.control.runner.run_grasp`) calls :meth:`Controller.reset` with the first
reading, then :meth:`Controller.update` once per control tick with the newest reading; the
controller answers with the motor commands (servo degrees) for the next tick. Its clock is
``reading.t_s`` minus the ``t_s`` it was reset at, so event times are seconds since the
grasp began, whatever clock the backend keeps.

Three controllers:

* :class:`OpenLoopController`: the source's kinematic-only grasp (every motor follows its
  cubic to the plan's target on the profile's staggered schedule, thumb first).
* :class:`EventBasedController`: the source's two-stage controller (its Figure 5.4). Stage 1
  is the open-loop motion, but a sensed motor whose torque reaches its threshold stops there
  (no overgrasp). Stage 2 closes every active sensed finger that reached its target below
  threshold by a small step per tick until its torque reaches the threshold (no undergrasp),
  or, if it meets nothing, until its limit, where it is flagged as a faulty activation and,
  optionally, opened again.
* :class:`AutoTeachController`: the simulated operator who jogged the servos one at a time
  until the object was held, producing a training pattern.

Torques are N*m, angles servo degrees, times seconds.
"""

from __future__ import annotations

import dataclasses
import math
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Iterable, Mapping
from enum import Enum
from typing import Any

from handctl.control.plan import Event, EventKind, GraspPlan, StopReason
from handctl.control.trajectory import Cubic
from handctl.errors import CommandError
from handctl.hardware.base import HandReading, MotorReading
from handctl.profile import HandProfile, Motor
from handctl.units import lbin_to_nm

_EPS_T = 1e-9
"""Slack on time comparisons: backend clocks are sums of float periods (4.0 may be 3.9999...)."""
_EPS_DEG = 1e-6
REOPEN_TIMEOUT_S = 2.0
"""Give up waiting for a reopening motor's command to reach its open angle this long after
its travel time (a backend whose readings do not echo the applied command must not hang the
grasp)."""


# ---------------------------------------------------------------------------------------
class TorqueDetector:
    """Decides, one sample per control tick, when a motor's torque has reached a threshold.

    Each layer answers a way a hobby servo with a Hall current sensor fools a naive
    comparison:

    * **spike gate**: a sample more than ``gate_nm`` above the current moving average is held
      back, for at most ``max_spike_samples`` consecutive ticks. A servo draws an inrush
      (about 1.5 A, some 8 lb-in of apparent torque) for ~30 ms each time it starts from rest,
      which at 50 Hz touches one or two samples; a moving average of three would carry such a
      spike above every threshold for three ticks, long enough to "confirm" it. A level that
      persists longer than the gate's patience is real and is let through.
    * **moving average** over the last ``filter_samples`` accepted samples, against the ADC's
      quantisation and ~0.1 lb-in noise. :attr:`filtered_nm` is None until the window is full.
    * **confirmation**: both the filtered and the raw torque at or above the threshold on
      ``confirm_samples`` consecutive accepted ticks. Requiring the raw sample too means no
      single sample of any size can confirm, even one that slips past the gate.

    All values N*m.
    """

    __slots__ = (
        "_count",
        "_grace",
        "_spikes",
        "_window",
        "confirm_samples",
        "filter_samples",
        "filtered_nm",
        "gate_nm",
        "max_spike_samples",
        "peak_nm",
        "threshold_nm",
    )

    def __init__(
        self,
        threshold_nm: float,
        *,
        filter_samples: int = 3,
        confirm_samples: int = 3,
        gate_nm: float | None = None,
        max_spike_samples: int = 2,
    ) -> None:
        if filter_samples < 1 or confirm_samples < 1:
            raise ValueError("filter_samples and confirm_samples must be at least 1")
        self.threshold_nm = float(threshold_nm)
        self.filter_samples = int(filter_samples)
        self.confirm_samples = int(confirm_samples)
        # A rise larger than the whole threshold within one tick is not a finger meeting an
        # object at grasp speed (a few hundredths of N*m per tick); it is an inrush.
        self.gate_nm = float(threshold_nm if gate_nm is None else gate_nm)
        self.max_spike_samples = max(0, int(max_spike_samples))
        self._window: deque[float] = deque(maxlen=self.filter_samples)
        self._count = 0
        self._spikes = 0
        self._grace = 0
        self.filtered_nm: float | None = None
        self.peak_nm: float | None = None

    def reset(self) -> None:
        """Forget everything (a new grasp)."""
        self._window.clear()
        self._count = 0
        self._spikes = 0
        self._grace = 0
        self.filtered_nm = None
        self.peak_nm = None

    def rearm(self) -> None:
        """Restart the confirmation (a motor starts moving) but keep the filter's history,
        which is the baseline the spike gate compares against."""
        self._count = 0
        self._spikes = 0
        self._grace = 0

    @property
    def confirmed(self) -> bool:
        return self._count >= self.confirm_samples

    def push(self, torque_nm: float) -> bool:
        """Feed one raw sample (N*m); True once the threshold is confirmed. A non-finite
        sample is skipped, not counted either way (NaN in the window made the filtered
        torque and the peak NaN, and infinite samples confirmed the threshold)."""
        if not math.isfinite(torque_nm):
            return self._count >= self.confirm_samples
        window = self._window
        if self._grace:
            self._grace -= 1
        elif window and torque_nm - sum(window) / len(window) > self.gate_nm:
            if self._spikes < self.max_spike_samples:
                # Held back, not counted either way: a confirmation in progress under a
                # spike resumes after it.
                self._spikes += 1
                return self._count >= self.confirm_samples
            # It outlasted the gate's patience: a real level change. Let the window catch up
            # with it rather than gating it again next tick.
            self._grace = self.filter_samples - 1
        self._spikes = 0
        window.append(torque_nm)
        if len(window) == self.filter_samples:
            filtered = sum(window) / self.filter_samples
            self.filtered_nm = filtered
            if self.peak_nm is None or filtered > self.peak_nm:
                self.peak_nm = filtered
            if filtered >= self.threshold_nm and torque_nm >= self.threshold_nm:
                self._count += 1
            else:
                self._count = 0
        return self._count >= self.confirm_samples


def _detector_for(profile: HandProfile, motor: Motor, threshold_nm: float) -> TorqueDetector:
    """A detector with the profile's filter settings and a spike gate sized to the servo's
    inrush: a pulse of ``inrush_s`` touches at most floor(inrush_s * rate) + 1 samples."""
    servo = profile.servos[motor.servo]
    spans = math.floor(servo.inrush_s * profile.control.rate_hz + 1e-9) + 1
    return TorqueDetector(
        threshold_nm,
        filter_samples=profile.control.filter_samples,
        confirm_samples=profile.control.confirm_samples,
        max_spike_samples=spans,
    )


def _checked_thresholds(
    profile: HandProfile, thresholds_nm: Mapping[str, float] | None
) -> dict[str, float]:
    """``thresholds_nm`` (N*m per motor) as a dict, once every name is a motor of
    ``profile`` and every value a positive finite torque; else one CommandError naming it.

    The profile refuses a threshold of 0 or below (idle noise would confirm it at once) and a
    NaN one (it never confirms: every active finger closed to its limit, called faulty);
    an override must not bring them back."""
    out: dict[str, float] = {}
    for name, value in (thresholds_nm or {}).items():
        profile.motor(name)  # unknown motor -> CommandError naming the allowed ones
        torque = float(value)
        if not (math.isfinite(torque) and torque > 0):
            raise CommandError(
                f"threshold {torque!r} N*m for motor {name}: allowed a positive finite torque"
            )
        out[name] = torque
    return out


REGRIP_FRACTION = 0.5
"""A finger stopped by torque whose filtered torque later falls below this fraction of its
threshold has lost its grip (see :class:`EventBasedController`). Far below the threshold so
that sensor noise (~0.1 lb-in against thresholds of 0.54 lb-in and up) never triggers it."""

REGRIP_LIMIT = 3
"""Regrips allowed per finger and grasp. An object settles in steps as one finger after
another closes on it, and a finger can lose it more than once (the pinky on a sphere at
3.5 in: at its threshold, then pressing 0.1 N after the ring finger regripped); the bound
keeps a finger that keeps losing an object sliding away from pushing it round the palm."""


# ---------------------------------------------------------------------------------------
class Controller(ABC):
    """A grasp controller: a pure state machine from readings to motor commands.

    Contract (what the runner relies on):

    * :meth:`reset` starts a grasp at ``reading.t_s``;
    * :meth:`update` is called once per control tick and returns commands (servo degrees)
      for the next tick; motors whose command does not change may be left out;
    * :attr:`done` turns True once there is nothing left to do (the runner then runs the
      hold test);
    * :attr:`events` are the timestamped events so far (seconds since reset);
    * :meth:`outcomes` gives, per motor, ``stopped_by`` ("target", "torque", "limit" or
      None), ``faulty_activation`` and the ``peak_torque_nm``/``torque_nm`` the controller
      saw (filtered, N*m; None for a motor without a current sensor).
    """

    name: str = "controller"

    def __init__(self) -> None:
        self.events: list[Event] = []

    @abstractmethod
    def reset(self, reading: HandReading) -> None:
        """Start a grasp; ``reading`` is the hand as it is now (open)."""

    @abstractmethod
    def update(
        self, reading: HandReading, truth: Mapping[str, float] | None = None
    ) -> dict[str, float]:
        """One control tick: the newest reading (and, from a simulator, the true load torque
        per motor in N*m) in; commands (servo degrees) out."""

    @property
    @abstractmethod
    def done(self) -> bool:
        """True once the controller has nothing left to do."""

    @abstractmethod
    def outcomes(self) -> dict[str, dict[str, Any]]:
        """Per motor: stopped_by, faulty_activation, peak_torque_nm, torque_nm."""

    @property
    def expected_duration_s(self) -> float | None:
        """About how long (s) the controller will run, at most, for progress bars; None if
        it cannot tell."""
        return None

    def _event(self, t: float, motor: str, kind: EventKind, detail: str = "") -> None:
        self.events.append(Event(t, motor, kind, detail))


class _Phase(Enum):
    WAIT = "wait"  # before its cubic (or, teaching, before its turn)
    CUBIC = "cubic"  # following its cubic
    AT_TARGET = "at-target"  # cubic finished; may still enter stage 2
    STAGE2 = "stage2"  # closing step by step towards its threshold
    CLOSING = "closing"  # being taught: closing step by step towards its teach torque
    REOPEN = "reopen"  # going back to its open angle after a faulty activation
    STOPPED = "stopped"  # finished


class _MotorState:
    """One motor's bookkeeping inside a controller (angles deg, times s since reset)."""

    __slots__ = (
        "active",
        "bias_n",
        "bias_nm",
        "cmd",
        "cubic",
        "detector",
        "dirty",
        "faulty",
        "held_ticks",
        "limit_ticks",
        "max_deg",
        "move_t",
        "moves",
        "name",
        "open_deg",
        "phase",
        "phase_t",
        "regrips",
        "reopen_until",
        "sent",
        "speed_deg_s",
        "stopped_by",
        "target_deg",
        "target_torque_nm",
        "truth_hits",
    )

    def __init__(
        self, name: str, open_deg: float, target_deg: float, max_deg: float, speed_deg_s: float
    ) -> None:
        self.name = name
        self.speed_deg_s = speed_deg_s
        self.reopen_until = 0.0
        self.open_deg = open_deg
        self.target_deg = target_deg
        self.max_deg = max_deg
        self.cmd = open_deg
        self.sent = open_deg
        """The last command handed to the runner (deg)."""
        self.cubic: Cubic | None = None
        self.moves = abs(target_deg - open_deg) > _EPS_DEG
        self.detector: TorqueDetector | None = None
        self.phase = _Phase.WAIT
        self.phase_t = 0.0
        self.move_t: float | None = None
        self.stopped_by: StopReason | None = None
        self.faulty = False
        self.active = False
        self.limit_ticks = 0
        self.held_ticks = 0
        """Stage-2 ticks in a row the safety layer has held the finger short of its command."""
        self.regrips = 0
        """How many times the finger closed again after losing its grip."""
        self.dirty = False
        self.target_torque_nm: float | None = None
        self.truth_hits = 0
        self.bias_nm = 0.0
        """Mean sensed torque at rest (N*m), subtracted by a taring controller."""
        self.bias_n = 0

    def outcome(self) -> dict[str, Any]:
        det = self.detector
        return {
            "stopped_by": self.stopped_by,
            "faulty_activation": self.faulty,
            "peak_torque_nm": None if det is None else det.peak_nm,
            "torque_nm": None if det is None else det.filtered_nm,
        }


def _speed(profile: HandProfile, motor: Motor) -> float:
    return profile.servos[motor.servo].max_speed_deg_s


def _begin_reopen(st: _MotorState, t: float) -> None:
    # Hobby servos report no position: wait out the travel at full speed before calling the
    # finger open, so the hold test does not start with a finger still swinging.
    st.reopen_until = t + abs(st.cmd - st.open_deg) / st.speed_deg_s
    st.cmd = st.open_deg
    st.dirty = True
    st.phase = _Phase.REOPEN
    st.phase_t = t


def _reopened(st: _MotorState, mr: MotorReading, t: float) -> bool:
    if t - st.reopen_until > REOPEN_TIMEOUT_S:
        return True
    return abs(mr.command_deg - st.open_deg) <= _EPS_DEG and t + _EPS_T >= st.reopen_until


def _commands(states: Iterable[_MotorState]) -> dict[str, float]:
    """This tick's commands: motors whose wanted angle changed since it was last sent, and
    motors that just stopped or turned, sent even when unchanged so the safety guard drops
    whatever it was still ramping towards for them. A wanted angle the guard could not apply
    at once (step limit, torque cut-off) is not sent again: the guard ramps towards it
    itself, and sending it every tick as well would move the motor twice per period."""
    out: dict[str, float] = {}
    for st in states:
        if st.dirty or abs(st.cmd - st.sent) > _EPS_DEG:
            out[st.name] = st.cmd
            st.sent = st.cmd
            st.dirty = False
    return out


def _open_angle(reading: HandReading, motor: Motor) -> float:
    mr = reading.motors.get(motor.name)
    return motor.rest_deg if mr is None else float(mr.command_deg)


# ---------------------------------------------------------------------------------------
class _ScheduledController(Controller):
    """Shared machinery of the open-loop and event-based controllers: the staggered cubics,
    torque sensing with inrush rejection, completion and command output."""

    two_stage = False
    tare = False
    """Zero each sensed motor's torque on its readings at rest, before its cubic starts (the
    current sensor's zero drifts; the source removed a no-load bias the same way)."""

    def __init__(
        self,
        profile: HandProfile,
        plan: GraspPlan,
        *,
        thresholds_nm: Mapping[str, float] | None = None,
    ) -> None:
        super().__init__()
        if plan.hand != profile.name:
            raise CommandError(f"grasp plan is for hand {plan.hand}, not {profile.name}")
        self.profile = profile
        self.plan = plan
        self.thresholds_nm = _checked_thresholds(profile, thresholds_nm)
        """Per-motor threshold overrides (N*m), e.g. from a calibration; else the profile's."""
        self._states: list[_MotorState] = []
        self._t0 = 0.0
        self._stage = 1
        self._last_change_t = 0.0
        self._done = False
        self._ignore_s = profile.control.inrush_ignore_s
        self._settle_s = profile.control.settle_s

    # -- API ---------------------------------------------------------------------------
    @property
    def done(self) -> bool:
        return self._done

    @property
    def stage(self) -> int:
        """1 during the kinematic stage, 2 once every cubic has ended."""
        return self._stage

    def threshold_nm(self, motor: Motor) -> float | None:
        """The torque (N*m) at which ``motor`` counts as gripping; None if it has none."""
        return self.thresholds_nm.get(motor.name, motor.threshold_nm)

    @property
    def expected_duration_s(self) -> float:
        """Stage 1 plus settling; for the two-stage controller also the longest torque stage
        (an active sensed finger closing from its target all the way to its limit)."""
        control = self.profile.control
        total = self.plan.stage1_end_s + control.settle_s
        if self.two_stage:
            period = 1.0 / control.rate_hz
            worst = 0.0
            for m in self.profile.motors:
                if m.name in self.plan.active and self.threshold_nm(m) is not None:
                    ticks = (m.max_deg - self.plan.targets.get(m.name, m.rest_deg)) / (
                        control.stage2_step_deg
                    )
                    worst = max(
                        worst, ticks * period + (m.max_deg - m.rest_deg) / _speed(self.profile, m)
                    )
            total += worst
        return total

    def reset(self, reading: HandReading) -> None:
        self.events = []
        self._t0 = reading.t_s
        self._stage = 1
        self._last_change_t = 0.0
        self._done = False
        self._states = []
        for motor in self.profile.motors:
            open_deg = _open_angle(reading, motor)
            target = float(self.plan.targets.get(motor.name, open_deg))
            st = _MotorState(
                motor.name, open_deg, target, motor.max_deg, _speed(self.profile, motor)
            )
            st.cubic = Cubic(
                open_deg, target, float(self.plan.start_s.get(motor.name, 0.0)), self.plan.t_f_s
            )
            st.active = motor.name in self.plan.active
            mr = reading.motors.get(motor.name)
            threshold = self.threshold_nm(motor)
            # A motor is sensed when the hand reports its torque, and it needs a threshold to
            # compare against (the thumbs of the source have neither).
            if threshold is not None and mr is not None and mr.torque_nm is not None:
                st.detector = _detector_for(self.profile, motor, threshold)
            self._states.append(st)

    def update(
        self, reading: HandReading, truth: Mapping[str, float] | None = None
    ) -> dict[str, float]:
        t = reading.t_s - self._t0
        motors = reading.motors
        released = reading.released
        for st in self._states:
            mr = motors.get(st.name)
            if mr is None:
                continue
            if released and st.name in released and st.stopped_by != "stall":
                # The safety layer holds a stalled motor open; stop driving it, and never
                # regrip with it (it cannot close), whatever had stopped it before.
                st.phase = _Phase.STOPPED
                st.stopped_by = "stall"
                st.cmd = st.open_deg
                st.dirty = True
                self._last_change_t = t
                continue
            confirmed = self._sense(st, mr, t)
            self._advance(st, mr, t, confirmed)
        if self._stage == 1:
            if all(
                st.phase is not _Phase.WAIT and st.phase is not _Phase.CUBIC for st in self._states
            ):
                self._stage = 2
                self._last_change_t = t
                self._begin_stage2(t)
        elif not self._done:
            self._stage2_watch(t)
        if (
            not self._done
            and self._stage == 2
            and t + _EPS_T >= self._last_change_t + self._settle_s
            and all(
                st.phase is not _Phase.STAGE2 and st.phase is not _Phase.REOPEN
                for st in self._states
            )
        ):
            self._done = True
            self._event(t, "*", "done")
        return _commands(self._states)

    def outcomes(self) -> dict[str, dict[str, Any]]:
        return {st.name: st.outcome() for st in self._states}

    # -- the pieces ----------------------------------------------------------------------
    def _sense(self, st: _MotorState, mr: MotorReading, t: float) -> bool:
        """Feed this tick's torque to the motor's detector; True if its threshold is confirmed.

        Readings within ``inrush_ignore_s`` of the motor starting to move are skipped (not fed
        to the filter, whose older samples stay as the spike gate's baseline).
        """
        det = st.detector
        if det is None or mr.torque_nm is None:
            return False
        value = mr.torque_nm
        if self.tare:
            if st.phase is _Phase.WAIT:
                st.bias_n += 1
                st.bias_nm += (value - st.bias_nm) / st.bias_n
            value -= st.bias_nm
        if st.move_t is not None and t - st.move_t < self._ignore_s - _EPS_T:
            return False
        return det.push(value)

    def _start_moving(self, st: _MotorState, t: float) -> None:
        st.move_t = t
        if st.detector is not None:
            st.detector.rearm()

    def _advance(self, st: _MotorState, mr: MotorReading, t: float, confirmed: bool) -> None:
        cubic = st.cubic
        assert cubic is not None
        if st.phase is _Phase.WAIT and t + _EPS_T >= cubic.start_s:
            st.phase = _Phase.CUBIC
            st.phase_t = t
            if st.moves:
                self._start_moving(st, t)
                self._event(t, st.name, "start", f"{st.open_deg:g} -> {st.target_deg:g} deg")
        if st.phase is _Phase.CUBIC:
            # The overgrasp stop is for a finger closing into its object: one whose cubic
            # opens (it starts pressed on something) must be let go, not frozen where it
            # presses.
            if self.two_stage and confirmed and st.target_deg >= st.open_deg - _EPS_DEG:
                self._stop_by_torque(st, mr, t)
            elif t + _EPS_T >= cubic.end_s:
                st.cmd = st.target_deg
                st.phase = _Phase.AT_TARGET
                st.phase_t = t
                st.stopped_by = "target"
                self._last_change_t = t
                if st.moves:
                    self._event(t, st.name, "target", f"{st.target_deg:g} deg")
            else:
                st.cmd = cubic.at(t)
        elif st.phase is _Phase.AT_TARGET:
            # Waiting at its target for the other cubics: a finger that presses its threshold
            # there already grips as intended and needs no torque stage.
            if self.two_stage and confirmed and self._goes_to_stage2(st):
                self._stop_by_torque(st, mr, t)
        elif st.phase is _Phase.STAGE2:
            self._stage2_tick(st, mr, t, confirmed)
        elif st.phase is _Phase.REOPEN and _reopened(st, mr, t):
            st.phase = _Phase.STOPPED
            self._last_change_t = t

    def _goes_to_stage2(self, st: _MotorState) -> bool:
        return st.detector is not None and st.active

    def _stop_by_torque(
        self, st: _MotorState, mr: MotorReading, t: float, *, held: bool = False
    ) -> None:
        """Stop ``st`` where it is (``torque``): its threshold confirmed, or (``held``) the
        safety layer holding it at the torque cut-off."""
        # Freeze where the servo was last told to be: its torque was measured heading there.
        st.cmd = float(mr.command_deg)
        st.dirty = True
        st.phase = _Phase.STOPPED
        st.stopped_by = "torque"
        self._last_change_t = t
        det = st.detector
        filtered = det.filtered_nm if det is not None else None
        detail = f"{st.cmd:.1f} deg" + ("" if filtered is None else f", {filtered:.4f} N*m")
        if held:
            detail += ", held at the safety cut-off below its threshold"
        self._event(t, st.name, "threshold", detail)

    def _begin_stage2(self, t: float) -> None:
        """Hook: every cubic has ended at time ``t``."""

    def _stage2_tick(self, st: _MotorState, mr: MotorReading, t: float, confirmed: bool) -> None:
        """Hook: one tick of a motor in stage 2."""

    def _stage2_watch(self, t: float) -> None:
        """Hook: once per tick in stage 2, until done."""


# ---------------------------------------------------------------------------------------
class OpenLoopController(_ScheduledController):
    """The kinematic-only grasp: each motor follows its cubic from its open angle (its command
    when the grasp starts, normally ``rest_deg``) to ``plan.targets[m]``, starting at
    ``plan.start_s[m]`` and lasting ``plan.t_f_s`` seconds. Torque is watched (for the
    outcome's peak) but never acted on. Done ``control.settle_s`` after the last cubic ends.

    Events: ``start`` and ``target`` per moving motor, ``done``.
    """

    name = "open-loop"


class EventBasedController(_ScheduledController):
    """The source's two-stage event-based grasp controller (its Figure 5.4).

    Stage 1 (kinematic): the open-loop cubics, but a sensed motor closing along its cubic
    whose torque is confirmed at its threshold (see :class:`TorqueDetector`) stops where it
    is (``stopped_by="torque"``, event ``threshold``): the finger already presses the object,
    going on would overgrasp. A cubic that opens a finger is followed whatever its torque.
    Readings in the first ``control.inrush_ignore_s`` after a motor starts moving are skipped.

    Stage 2 (torque; event ``stage`` for motor ``*`` once every cubic has ended): every active
    sensed motor that reached its target below threshold closes by ``control.stage2_step_deg``
    per tick until its torque is confirmed at the threshold (``torque``), the safety layer
    holds it at the torque cut-off short of its command (also ``torque``: it presses the
    object, though a raised or tared threshold could not confirm), or its command reaches
    ``max_deg`` and stays there a few ticks without torque (``limit``, event
    ``limit``, ``faulty_activation``: the network activated a finger that meets nothing; a
    finger that gripped and lost its object before is not flagged, see ``regrip``).
    With ``control.reopen_faulty`` such a motor is commanded back to its open angle (event
    ``reopen``) so it neither pushes the object nor blocks the others.

    Unsensed motors (the source's thumbs) follow stage 1 only; inactive motors stay at their
    target. Done ``control.settle_s`` after the last motor stopped.

    Beyond the source, with ``regrip`` (the default): during stage 2, a finger stopped by
    torque whose filtered torque has since fallen below :data:`REGRIP_FRACTION` of its
    threshold (the object moved as other fingers closed on it) has lost its grip and closes
    again as in stage 2 (event ``regrip``), up to :data:`REGRIP_LIMIT` times per grasp. The
    source's control law, applied to every sensed finger below threshold at every step,
    implies as much; the half-threshold trigger keeps noise from making a finger creep and
    the limit keeps a finger from chasing an object that slides away.

    ``thresholds_nm`` overrides the profile's per-motor thresholds (N*m).
    """

    name = "event"
    two_stage = True

    def __init__(
        self,
        profile: HandProfile,
        plan: GraspPlan,
        *,
        thresholds_nm: Mapping[str, float] | None = None,
        regrip: bool = True,
    ) -> None:
        super().__init__(profile, plan, thresholds_nm=thresholds_nm)
        self.regrip = regrip

    def _lost_grip(self, st: _MotorState) -> bool:
        det = st.detector
        return (
            self.regrip
            and st.regrips < REGRIP_LIMIT
            and st.phase is _Phase.STOPPED
            and st.stopped_by == "torque"
            and self._goes_to_stage2(st)
            and det is not None
            and det.filtered_nm is not None
            and det.filtered_nm < REGRIP_FRACTION * det.threshold_nm
        )

    def _begin_stage2(self, t: float) -> None:
        closing = [
            st for st in self._states if st.phase is _Phase.AT_TARGET and self._goes_to_stage2(st)
        ]
        for st in closing:
            self._close_in_stage2(st, t)
        names = ", ".join(st.name for st in closing) or "none"
        self._event(t, "*", "stage", f"torque stage: {names}")
        self._stage2_watch(t)

    def _close_in_stage2(self, st: _MotorState, t: float) -> None:
        st.phase = _Phase.STAGE2
        st.phase_t = t
        st.limit_ticks = 0
        self._last_change_t = t
        self._start_moving(st, t)

    def _stage2_watch(self, t: float) -> None:
        for st in self._states:
            if self._lost_grip(st):
                det = st.detector
                assert det is not None and det.filtered_nm is not None
                st.regrips += 1
                self._event(t, st.name, "regrip", f"torque fell to {det.filtered_nm:.4f} N*m")
                self._close_in_stage2(st, t)

    def _stage2_tick(self, st: _MotorState, mr: MotorReading, t: float, confirmed: bool) -> None:
        if confirmed:
            self._stop_by_torque(st, mr, t)
            return
        control = self.profile.control
        # The safety layer holds a finger short of its command only at the torque cut-off
        # (stage 2 asks one stage2_step_deg per tick, far inside the step limit, so the
        # command it applied is the one asked a tick before): the finger presses the object there
        # although its (tared, or raised) threshold was not confirmed, as with a drifted
        # sensor's zero under event-mass. Marching the command on would end at max_deg and
        # call a gripping finger faulty and open it; held for twice the confirmation window
        # (the detector confirms first whenever the torque passes its threshold), it is a grip.
        if st.cmd - float(mr.command_deg) > control.stage2_step_deg + _EPS_DEG:
            st.held_ticks += 1
            if st.held_ticks >= 2 * (control.filter_samples + control.confirm_samples):
                self._stop_by_torque(st, mr, t, held=True)
            return
        st.held_ticks = 0
        if st.cmd < st.max_deg - _EPS_DEG:
            st.cmd = min(st.cmd + self.profile.control.stage2_step_deg, st.max_deg)
            return
        # At the limit: give the servo time to get there and the filter time to see a late
        # contact before calling the finger empty.
        st.limit_ticks += 1
        if st.limit_ticks < control.filter_samples + control.confirm_samples:
            return
        st.stopped_by = "limit"
        # A finger that gripped (stopped at its threshold) and closed again after losing the
        # object was rightly active: an undergrasp at the end, not a faulty activation (the
        # network activating a finger that meets nothing). Either way it is reopened.
        st.faulty = st.regrips == 0
        self._last_change_t = t
        lost = ", after losing its grip" if st.regrips else ""
        self._event(t, st.name, "limit", f"{st.cmd:g} deg without reaching its threshold{lost}")
        if control.reopen_faulty:
            _begin_reopen(st, t)
            self._event(t, st.name, "reopen", f"{st.open_deg:g} deg")
        else:
            st.phase = _Phase.STOPPED


MASS_THRESHOLD_CAP = 0.8
"""The mass-aware controller never asks for more than this fraction of the safety layer's
torque cut-off: at the cut-off the guard stops the motor before the threshold confirms."""


def mass_scale(profile: HandProfile, mass_kg: float | None) -> float:
    """How much a load of ``mass_kg`` (kg) raises the grip torque the thresholds were set for.

    The source's thresholds are the mean torques of secure grasps of its light objects; the
    friction a grip needs grows with the weight it carries, and the normal force with the
    finger torque, so the factor is the load over the profile's default object mass, never
    below 1 (a lighter object keeps the source's thresholds). None: 1.
    """
    if mass_kg is None:
        return 1.0
    reference = profile.scene.default_mass_g / 1e3
    return max(1.0, float(mass_kg) / reference)


class MassAwareController(EventBasedController):
    """The two-stage controller with thresholds scaled to the object's weight (beyond the
    source, which named object weight as a limit), on current sensors zeroed at rest.

    Each sensed motor's threshold is multiplied by :func:`mass_scale` for ``mass_kg``, capped
    at :data:`MASS_THRESHOLD_CAP` of the safety cut-off (and never below the profile's own
    threshold). Each sensed motor's torque is tared on its readings while it waits for its
    cubic (``tare``): a sensor zero that drifted (50 mV on an ACS712 reads as the index
    threshold itself) no longer stops fingers before they touch.
    """

    name = "event-mass"
    tare = True

    def __init__(
        self,
        profile: HandProfile,
        plan: GraspPlan,
        *,
        thresholds_nm: Mapping[str, float] | None = None,
        regrip: bool = True,
        mass_kg: float | None = None,
    ) -> None:
        scaled = mass_thresholds_nm(profile, mass_kg, thresholds_nm)
        super().__init__(profile, plan, thresholds_nm=scaled, regrip=regrip)
        self.mass_kg = mass_kg
        self.mass_factor = mass_scale(profile, mass_kg)


def mass_thresholds_nm(
    profile: HandProfile,
    mass_kg: float | None,
    thresholds_nm: Mapping[str, float] | None = None,
) -> dict[str, float]:
    """The thresholds (N*m per sensed motor) the mass-aware controller uses for ``mass_kg``
    (kg): each base threshold (``thresholds_nm``, else the profile's) times
    :func:`mass_scale`, capped at :data:`MASS_THRESHOLD_CAP` of the safety cut-off and never
    below the base. One rule for the controller and for whatever draws its thresholds."""
    factor = mass_scale(profile, mass_kg)
    cap = MASS_THRESHOLD_CAP * lbin_to_nm(profile.safety.torque_cutoff_lbin)
    given = _checked_thresholds(profile, thresholds_nm)
    scaled: dict[str, float] = {}
    for m in profile.motors:
        base = given.get(m.name, m.threshold_nm)
        if base is not None:
            scaled[m.name] = max(base, min(base * factor, cap))
    return scaled


CONTROLLERS: dict[str, type[_ScheduledController]] = {
    OpenLoopController.name: OpenLoopController,
    EventBasedController.name: EventBasedController,
    MassAwareController.name: MassAwareController,
}
"""Controllers that execute a :class:`GraspPlan`, by name."""


def make_controller(
    kind: str,
    profile: HandProfile,
    plan: GraspPlan,
    *,
    thresholds_nm: Mapping[str, float] | None = None,
    mass_kg: float | None = None,
) -> Controller:
    """The plan-executing controller named ``kind`` ("open-loop", "event" or "event-mass").

    ``mass_kg`` (the object's mass, kg) is used by "event-mass" only; the others ignore it.
    """
    try:
        cls = CONTROLLERS[kind]
    except KeyError:
        raise CommandError(
            f"unknown controller {kind!r}; allowed: {', '.join(CONTROLLERS)}"
        ) from None
    if cls is MassAwareController:
        return MassAwareController(profile, plan, thresholds_nm=thresholds_nm, mass_kg=mass_kg)
    return cls(profile, plan, thresholds_nm=thresholds_nm)


# ---------------------------------------------------------------------------------------
class AutoTeachController(Controller):
    """The simulated operator of the source, who jogged the servos until the object was held.

    Motors close one at a time in schedule order (``schedule.start_s``; ties in profile motor
    order), each by ``step_deg`` per tick, until its load torque reaches its target: the
    threshold for a sensed motor, ``teach_torque_lbin`` for an unsensed one. Motors with
    neither (H2's T2 abduction) stay at their open angle. A motor that reaches ``max_deg``
    without its torque touched nothing: it is inactive and goes back to its open angle.

    The load torque is the true one (``truth``, N*m, from a simulator) when given, needing
    ``confirm_samples`` consecutive ticks at target (a simulated tendon rings for a moment at
    contact); otherwise the sensed torque through a :class:`TorqueDetector`, which an unsensed
    motor does not have (it then closes to its limit). Readings within
    ``control.inrush_ignore_s`` of a motor starting are ignored either way.

    After :attr:`done`: :meth:`pattern` (final angle per motor), :meth:`active` and
    :meth:`plan` (the taught pattern as a :class:`GraspPlan`).
    """

    name = "teach"

    APPROACH_FRACTION = 0.3
    """Once the load passes this fraction of its target, the operator jogs finely..."""
    FINE_FRACTION = 0.25
    """...by this fraction of ``step_deg`` per tick."""

    def __init__(
        self,
        profile: HandProfile,
        *,
        step_deg: float = 1.0,
        confirm_samples: int = 2,
        thresholds_nm: Mapping[str, float] | None = None,
    ) -> None:
        super().__init__()
        if not step_deg > 0:
            raise CommandError(f"teach step must be positive, got {step_deg!r} deg")
        self.profile = profile
        self.step_deg = float(step_deg)
        self.confirm_samples = max(1, int(confirm_samples))
        self.thresholds_nm = _checked_thresholds(profile, thresholds_nm)
        index = {m.name: i for i, m in enumerate(profile.motors)}
        self.order: list[str] = sorted(index, key=lambda n: (profile.schedule.start_s[n], index[n]))
        """Motor names in the order they are taught."""
        self._states: dict[str, _MotorState] = {}
        self._queue: list[_MotorState] = []
        self._next = 0
        self._t0 = 0.0
        self._last_change_t = 0.0
        self._done = False

    @property
    def expected_duration_s(self) -> float:
        """Every taught motor closing all the way, plus settling (an upper bound)."""
        period = 1.0 / self.profile.control.rate_hz
        total = self.profile.control.settle_s
        for m in self.profile.motors:
            if m.threshold_nm is not None or m.teach_torque_lbin is not None:
                total += (m.max_deg - m.rest_deg) / self.step_deg * period
        return total

    def _target_torque_nm(self, motor: Motor, sensed: bool) -> float | None:
        if sensed:
            return self.thresholds_nm.get(motor.name, motor.threshold_nm)
        if motor.teach_torque_lbin is not None:
            return lbin_to_nm(motor.teach_torque_lbin)
        return None

    def reset(self, reading: HandReading) -> None:
        self.events = []
        self._t0 = reading.t_s
        self._last_change_t = 0.0
        self._done = False
        self._next = 0
        self._states = {}
        for motor in self.profile.motors:
            open_deg = _open_angle(reading, motor)
            st = _MotorState(
                motor.name, open_deg, open_deg, motor.max_deg, _speed(self.profile, motor)
            )
            mr = reading.motors.get(motor.name)
            threshold = self.thresholds_nm.get(motor.name, motor.threshold_nm)
            sensed = threshold is not None and mr is not None and mr.torque_nm is not None
            if sensed:
                assert threshold is not None
                st.detector = _detector_for(self.profile, motor, threshold)
            st.target_torque_nm = self._target_torque_nm(motor, sensed)
            self._states[motor.name] = st
        self._queue = [self._states[n] for n in self.order]

    @property
    def done(self) -> bool:
        return self._done

    def update(
        self, reading: HandReading, truth: Mapping[str, float] | None = None
    ) -> dict[str, float]:
        t = reading.t_s - self._t0
        motors = reading.motors
        ignore_s = self.profile.control.inrush_ignore_s
        confirmed: dict[str, bool] = {}
        for st in self._queue:
            mr = motors.get(st.name)
            if mr is None:
                continue
            if reading.released and st.name in reading.released and st.phase is not _Phase.STOPPED:
                st.phase = _Phase.STOPPED
                st.cmd = st.open_deg
                st.dirty = True
                self._last_change_t = t
                continue
            if st.phase is _Phase.REOPEN and _reopened(st, mr, t):
                st.phase = _Phase.STOPPED
                self._last_change_t = t
            in_inrush = st.move_t is not None and t - st.move_t < ignore_s - _EPS_T
            det = st.detector
            if det is not None and mr.torque_nm is not None and not in_inrush:
                confirmed[st.name] = det.push(mr.torque_nm)
            if st.phase is _Phase.CLOSING and truth is not None and st.name in truth:
                target = st.target_torque_nm
                if not in_inrush and target is not None and truth[st.name] >= target:
                    st.truth_hits += 1
                else:
                    st.truth_hits = 0

        # The motor being taught; those with nothing to close to are skipped within the tick.
        while self._next < len(self._queue):
            st = self._queue[self._next]
            if st.phase is _Phase.WAIT:
                if st.target_torque_nm is None:
                    st.phase = _Phase.STOPPED
                    self._next += 1
                    continue
                st.phase = _Phase.CLOSING
                st.phase_t = t
                st.move_t = t
                st.truth_hits = 0
                if st.detector is not None:
                    st.detector.rearm()
                self._event(t, st.name, "start", "teaching")
                break
            if st.phase is not _Phase.CLOSING:  # released by the safety layer meanwhile
                self._next += 1
                continue
            mr = motors.get(st.name)
            uses_truth = truth is not None and st.name in truth
            reached = (
                st.truth_hits >= self.confirm_samples
                if uses_truth
                else confirmed.get(st.name, False)
            )
            if reached and mr is not None:
                st.cmd = float(mr.command_deg)
                st.dirty = True
                st.phase = _Phase.STOPPED
                st.stopped_by = "torque"
                st.active = True
                self._last_change_t = t
                self._event(t, st.name, "threshold", f"{st.cmd:.1f} deg")
                self._next += 1
                continue
            if st.cmd < st.max_deg - _EPS_DEG:
                # Like an operator: jog briskly through free travel, finely once it bites.
                load = truth.get(st.name) if uses_truth and truth is not None else None
                biting = (
                    load is not None
                    and st.target_torque_nm is not None
                    and load >= self.APPROACH_FRACTION * st.target_torque_nm
                )
                step = self.step_deg * (self.FINE_FRACTION if biting else 1.0)
                st.cmd = min(st.cmd + step, st.max_deg)
                break
            st.limit_ticks += 1
            control = self.profile.control
            if st.limit_ticks < control.filter_samples + control.confirm_samples:
                break
            # Closed all the way and felt nothing: this finger does not touch the object.
            st.stopped_by = "limit"
            _begin_reopen(st, t)
            self._last_change_t = t
            self._event(t, st.name, "limit", "touched nothing: inactive")
            self._event(t, st.name, "reopen", f"{st.open_deg:g} deg")
            self._next += 1

        if (
            not self._done
            and self._next >= len(self._queue)
            and all(st.phase is _Phase.STOPPED for st in self._queue)
            and t + _EPS_T >= self._last_change_t + self.profile.control.settle_s
        ):
            self._done = True
            self._event(t, "*", "done")
        return _commands(self._queue)

    def outcomes(self) -> dict[str, dict[str, Any]]:
        return {name: st.outcome() for name, st in self._states.items()}

    def pattern(self) -> dict[str, float]:
        """The taught angle per motor (servo degrees); open angle for motors that did not
        touch or were not taught."""
        return {name: st.cmd for name, st in self._states.items()}

    def active(self) -> list[str]:
        """Motors whose finger reached its torque on the object, in profile motor order."""
        return [name for name, st in self._states.items() if st.active]

    def plan(self, *, source: str = "taught") -> GraspPlan:
        """The taught pattern as a plan; its active set is the motors that touched (not the
        plan's angle-margin guess)."""
        plan = GraspPlan.from_targets(self.profile, self.pattern(), source=source)
        return dataclasses.replace(plan, active=frozenset(self.active()))
