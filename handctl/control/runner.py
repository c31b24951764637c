"""Run one grasp: a controller stepping a backend, then the source's hold test.

The loop is deliberately thin: the controller decides, the backend (through its safety
guard) acts, and the runner only moves data between them, records the trace and the events,
and runs the hold test. It is the hot path of every simulated experiment (50 control ticks
per simulated second, with the simulator expected to run well faster than real time), so
each tick does a handful of small dict operations and nothing more.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Mapping
from typing import Any

from handctl.control.controllers import Controller
from handctl.control.plan import (
    Event,
    EventKind,
    GraspPlan,
    GraspResult,
    HoldResult,
    MotorOutcome,
    Trace,
)
from handctl.hardware.base import HandBackend, HandReading
from handctl.units import in_to_m

SHAKE_DIRECTIONS: tuple[tuple[float, float, float], ...] = (
    (1.0, 0.0, 0.0),
    (-1.0, 0.0, 0.0),
    (0.0, 1.0, 0.0),
    (0.0, -1.0, 0.0),
    (0.0, 0.0, 1.0),
)
"""Gravity directions (hand frame) of the shake test, after the plain hold along -z."""
SHAKE_STEP_S = 0.5
"""How long gravity points each way during the shake test (s)."""
REST_WINDOW_S = 0.5
REST_MM = 2.0
"""An object is at rest in the hand when its displacement varied by at most ``REST_MM`` (mm)
over the last ``REST_WINDOW_S`` (s) of the hold. On the simulated H2, objects that shifted and
stayed over a 6 s hold moved at most 1.6 mm in its last 0.5 s; a falling one moves metres.
An object rocking in the grip can look at rest at the wrong moment (docs/RESULTS.md)."""
GRAVITY_DOWN = (0.0, 0.0, -1.0)


class _Filters:
    """The runner's own moving average per sensed motor, for controllers that do not report
    the torques they saw (a plugin's, say). N*m."""

    __slots__ = ("last", "n", "peak", "windows")

    def __init__(self, names: list[str], n: int) -> None:
        self.n = n
        self.windows: dict[str, deque[float]] = {name: deque(maxlen=n) for name in names}
        self.last: dict[str, float | None] = dict.fromkeys(names)
        self.peak: dict[str, float | None] = dict.fromkeys(names)

    def push(self, reading: HandReading) -> None:
        for name, mr in reading.motors.items():
            value = mr.torque_nm
            if value is None:
                continue
            window = self.windows.get(name)
            if window is None:
                continue
            window.append(value)
            filtered = sum(window) / len(window)
            self.last[name] = filtered
            peak = self.peak[name]
            if peak is None or filtered > peak:
                self.peak[name] = filtered


def run_grasp(
    backend: HandBackend,
    controller: Controller,
    plan: GraspPlan,
    *,
    object_name: str,
    height_in: float,
    hold_s: float = 2.0,
    tolerance_mm: float = 10.0,
    shake: bool = False,
    max_time_s: float = 60.0,
    on_tick: Callable[[float], None] | None = None,
    stop_requested: Callable[[HandReading], bool] | None = None,
) -> GraspResult:
    """Grasp with ``controller`` on an opened ``backend``, then run the hold test.

    The controller runs from the backend's current reading until it is done or
    ``max_time_s`` (s of backend time) has passed; a controller that does not finish in time
    makes the result an error. If the backend holds an object on a string, the string is then
    released and the hand holds it for ``hold_s`` seconds, commands unchanged: the source's
    success test, where a drop is a failure. The object is held *firmly* when it never moves
    more than ``tolerance_mm`` from where it was; it is *held* when it is held firmly, or
    when it shifted further but is still in the hand (never more than the profile's D_h
    away) and at rest when the hold ends (:data:`REST_MM` over the last
    :data:`REST_WINDOW_S`). With ``shake``, gravity then points along each of
    :data:`SHAKE_DIRECTIONS` for 0.5 s in turn, and the object must stay in the hand in each.
    The hold stops when the object leaves the hand. Without an object, or with ``hold_s``
    0, there is no hold test (``hold`` is None and the grasp does not count as a success):
    a hold of no time would score an open hand, whose object had no time to fall, as held.

    Times in the result (events, trace) are seconds since the grasp began. ``on_tick`` is
    called after every control tick with the fraction of the work done, 0 to 1 (estimated
    from the controller's :attr:`~Controller.expected_duration_s` and the hold test's length;
    exactly 1.0 once at the end), for progress bars.

    A backend that loses its connection (``OSError``, which pyserial's errors are) ends the
    grasp early with ``error`` set rather than raising.

    ``stop_requested`` (a modality's :meth:`~handctl.modality.Modality.interrupt`, a person
    saying "stop") is asked after every control tick of the controller with the newest
    reading; True ends the grasp there: every motor holds the angle it has reached (what
    the safety guard was still ramping is cancelled, as the ``Stop`` action does), the hold
    test does not run and ``error`` says the grasp was stopped.
    """
    profile = backend.profile
    names = profile.motor_names
    reading = backend.last_reading
    t0 = reading.t_s
    controller.reset(reading)
    trace = Trace()
    runner_events: list[Event] = []
    filters = _Filters(
        [m.name for m in profile.motors if m.sensor is not None], profile.control.filter_samples
    )
    error: str | None = None
    seen_released: frozenset[str] = reading.released

    # Progress: the controller's share of the bar is its expected duration, the rest the hold.
    ctrl_s = max(controller.expected_duration_s or max_time_s, 1e-6)
    test_s = 0.0
    if backend.has_object and hold_s > 0:
        test_s = hold_s + (len(SHAKE_DIRECTIONS) * SHAKE_STEP_S if shake else 0.0)
    ctrl_share = ctrl_s / (ctrl_s + test_s)
    hold_t0: float | None = None

    def record(reading: HandReading, loads: Mapping[str, float] | None) -> float:
        nonlocal seen_released
        t = reading.t_s - t0
        if reading.released != seen_released:
            for name in sorted(reading.released - seen_released):
                runner_events.append(Event(t, name, "stall", "stall current: released open"))
            seen_released = reading.released
        torques = {name: mr.torque_nm for name, mr in reading.motors.items()}
        trace.append(t, backend.safety.commands, torques, loads)
        if on_tick is not None:
            if hold_t0 is None or test_s <= 0:
                fraction = ctrl_share * min(t / ctrl_s, 0.99)
            else:
                fraction = ctrl_share + (1 - ctrl_share) * min((t - hold_t0) / test_s, 0.99)
            on_tick(fraction)
        return t

    def event(t: float, motor: str, kind: EventKind, detail: str = "") -> None:
        runner_events.append(Event(t, motor, kind, detail))

    # -- the controller ------------------------------------------------------------------
    truth: Mapping[str, float] | None = None
    try:
        # Inside the try: a serial hand asks its emulator for this, and a link lost at that
        # moment is the grasp's error like any other, not a traceback.
        truth = backend.load_torques_nm()
        while not controller.done and reading.t_s - t0 < max_time_s:
            commands = controller.update(reading, truth)
            if commands:
                backend.command(commands)
            reading = backend.step()
            truth = backend.load_torques_nm()
            filters.push(reading)
            record(reading, truth)
            if stop_requested is not None and stop_requested(reading):
                # Asking each motor for the angle it has reached clears what was ramping.
                backend.command({n: r.command_deg for n, r in reading.motors.items()})
                error = f"stopped at {reading.t_s - t0:.2f} s, before the controller finished"
                event(reading.t_s - t0, "*", "stop", "stop requested")
                break
        if error is None and not controller.done:
            error = f"controller {controller.name} did not finish within {max_time_s:g} s"
    except OSError as exc:
        error = f"lost the hand during the grasp: {exc}"

    # The grasp as the controller left it, before anything lets go of the object.
    final_commands = dict(backend.safety.commands)
    contacts_now = backend.contacts()
    contacts = None if contacts_now is None else dict(contacts_now)
    truth_end = None if truth is None else dict(truth)
    t_controller_end = reading.t_s - t0

    # -- the hold test -------------------------------------------------------------------
    hold: HoldResult | None = None
    if error is None and backend.has_object and hold_s > 0:
        hold_t0 = t_controller_end
        try:
            hold = _hold_test(
                backend, t0, event, record, hold_s=hold_s, tolerance_mm=tolerance_mm, shake=shake
            )
        except OSError as exc:
            error = f"lost the hand during the hold test: {exc}"
    reading = backend.last_reading

    # -- outcomes ------------------------------------------------------------------------
    reported = controller.outcomes()
    motors: dict[str, MotorOutcome] = {}
    for name in names:
        out: Mapping[str, Any] = reported.get(name, {})
        torque = out.get("torque_nm", filters.last.get(name))
        peak = out.get("peak_torque_nm", filters.peak.get(name))
        motors[name] = MotorOutcome(
            target_deg=float(plan.targets.get(name, final_commands.get(name, 0.0))),
            final_deg=float(final_commands.get(name, 0.0)),
            torque_nm=torque,
            peak_torque_nm=peak,
            contact=None if contacts is None else contacts.get(name),
            active=name in plan.active,
            stopped_by=out.get("stopped_by"),
            faulty_activation=bool(out.get("faulty_activation", False)),
            load_torque_nm=None if truth_end is None else truth_end.get(name),
        )

    if on_tick is not None:
        on_tick(1.0)
    events = sorted([*controller.events, *runner_events], key=lambda e: e.t)
    return GraspResult(
        controller=controller.name,
        hand=profile.name,
        object=object_name,
        height_in=height_in,
        plan=plan,
        motors=motors,
        events=events,
        hold=hold,
        trace=trace,
        duration_s=reading.t_s - t0,
        backend=backend.name,
        error=error,
    )


def _hold_test(
    backend: HandBackend,
    t0: float,
    event: Callable[[float, str, EventKind, str], None],
    record: Callable[[HandReading, Mapping[str, float] | None], float],
    *,
    hold_s: float,
    tolerance_mm: float,
    shake: bool,
) -> HoldResult:
    """Release the string, hold, optionally shake; see :func:`run_grasp`."""
    period = backend.control_period_s
    event(backend.last_reading.t_s - t0, "*", "release", "")
    backend.release_object()
    lost_mm = in_to_m(backend.profile.dimensions.D_h_in) * 1000.0
    rest_n = max(2, round(REST_WINDOW_S / period))
    worst = 0.0

    def watch(duration_s: float) -> tuple[float, float | None, deque[float]]:
        """Step for ``duration_s``: the largest displacement (mm), the time the object left
        the hand (None if it did not) and the displacements of the last ``rest_n`` periods."""
        nonlocal worst
        moved = 0.0
        recent: deque[float] = deque(maxlen=rest_n)
        for _ in range(max(1, round(duration_s / period))):
            reading = backend.step()
            t = record(reading, backend.load_torques_nm())
            displacement = backend.object_displacement_mm()
            recent.append(displacement)
            moved = max(moved, displacement)
            worst = max(worst, displacement)
            if displacement > lost_mm:
                return moved, t, recent
        return moved, None, recent

    _, lost_at, recent = watch(hold_s)
    final = recent[-1]
    # Held: it never left the tolerance (the firm grasp a taught pattern must be), or it
    # shifted in the hand and came to rest there. One still sliding when the hold ends, past
    # the tolerance, is on its way out: a slow drop.
    at_rest = max(recent) - min(recent) <= REST_MM
    if lost_at is not None or (worst > tolerance_mm and not at_rest):
        t = lost_at if lost_at is not None else backend.last_reading.t_s - t0
        how = "left the hand" if lost_at is not None else "still slipping at the end"
        event(t, "*", "drop", f"{worst:.1f} mm during the hold ({how})")
        return HoldResult(False, hold_s, worst, tolerance_mm, final_displacement_mm=final)

    shakes: list[dict[str, Any]] = []
    held = True
    if shake:
        try:
            for direction in SHAKE_DIRECTIONS:
                backend.set_gravity(direction)
                moved, lost_at, _ = watch(SHAKE_STEP_S)
                ok = lost_at is None
                shakes.append(
                    {"gravity": list(direction), "displacement_mm": round(moved, 2), "held": ok}
                )
                if not ok:
                    assert lost_at is not None
                    event(lost_at, "*", "drop", f"{moved:.1f} mm with gravity {direction}")
                    held = False
                    break
        finally:
            backend.set_gravity(GRAVITY_DOWN)
    final = backend.object_displacement_mm()
    return HoldResult(held, hold_s, worst, tolerance_mm, shakes, final_displacement_mm=final)
