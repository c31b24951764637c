"""The input-modality plugin interface, and the host loop that runs one.

A modality is a way for a person to command the hand: keys, voice, a data glove. It is a
:class:`Modality` subclass registered in the ``handctl.modalities`` entry-point group
(see docs/plugins.md). The host owns the hand; the modality never touches it:

* it **receives** a :class:`ModalityContext` once (the hand profile, the open backend to read
  from, the grasp store, an event sink and its options) and then every control period the
  latest :class:`~handctl.hardware.base.HandReading`;
* it **yields** actions: :class:`MotorCommand`, :class:`OpenHand`, :class:`Stop`,
  :class:`GraspRequest`, :class:`SaveGrasp`, :class:`UndoSave`, :class:`Say`, :class:`Quit`.

The host carries every action out through the backend's ``command``, which passes the
profile's safety guard (limits, step ramp, torque cut-off), so a plugin cannot move a motor
past what the profile allows however it is written. Time comes from the backend's readings;
the host paces the loop to wall-clock time when a person is in it (``realtime``).

A modality may declare the ``--option`` keys it takes (:attr:`Modality.option_specs`, a
mapping of key to :class:`ModalityOption`); the host then refuses any other key and parses
the values before the hand opens. One that declares nothing gets every option unchecked.

An exception a plugin's own code raises during a session (anything but a ``HandctlError``)
ends it with one ``HandctlError`` naming the culprit: the modality when its ``start``,
``poll``, ``notify`` or ``stop`` raised (or it yielded something that is not an action), the
backend when the traceback runs through a plugin backend's code.
"""

from __future__ import annotations

import contextlib
import math
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar

from handctl.errors import HandctlError

if TYPE_CHECKING:
    import typer

    from handctl.control.plan import GraspResult
    from handctl.hardware.base import HandBackend, HandReading
    from handctl.learn.store import GraspStore
    from handctl.objects import ObjectSpec
    from handctl.profile import HandProfile


# -- actions a modality yields ---------------------------------------------------------------
@dataclass(frozen=True)
class MotorCommand:
    """Move motors to ``targets`` (servo degrees); unlisted motors keep their command."""

    targets: Mapping[str, float]


@dataclass(frozen=True)
class OpenHand:
    """Every motor back to its rest angle."""


@dataclass(frozen=True)
class Stop:
    """Hold every motor where it is now (cancels motion still ramping)."""


@dataclass(frozen=True)
class GraspRequest:
    """Run a whole grasp: ``object`` (catalog id or an ObjectSpec) at ``height_in`` inches.

    ``angles`` None asks the context's predictor (see :attr:`ModalityContext.predict`);
    ``controller`` is "event" (two-stage) or "open-loop". ``active`` names the motors
    expected to touch (``()``: none); None takes those whose target lies past open by the
    plan's margin (a predictor's own choice when ``angles`` is None).
    """

    object: str | ObjectSpec
    height_in: float
    angles: Mapping[str, float] | None = None
    controller: str = "event"
    active: tuple[str, ...] | None = None
    source: str = "modality"


@dataclass(frozen=True)
class SaveGrasp:
    """Store the current pose as a taught grasp of ``object`` at ``height_in`` inches.

    ``angles`` None takes the motors' current commands; ``active`` None takes the motors
    whose torque is at least half their threshold.
    """

    object: str | ObjectSpec
    height_in: float
    angles: Mapping[str, float] | None = None
    active: tuple[str, ...] | None = None
    note: str = ""
    taught_by: str | None = None
    """How it was taught (keyboard, voice, glove; the store's ``taught_by``); None takes the
    context's ``options["taught_by"]``, else "operator"."""


@dataclass(frozen=True)
class UndoSave:
    """Delete the grasp this session saved last."""


@dataclass(frozen=True)
class Say:
    """Tell the person something (shown on stderr, or one JSON line with ``--json``)."""

    text: str
    data: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Quit:
    """End the session."""


Action = MotorCommand | OpenHand | Stop | GraspRequest | SaveGrasp | UndoSave | Say | Quit
EventSink = Callable[[str, Mapping[str, Any]], None]


SAVE_WAIT_S = 0.25
"""Longest a save waits for the grasp store's lock held by another process (s); then the
save fails with a ``save-failed`` event and the session goes on."""


class BackendView:
    """What a modality sees of the open hand while it runs (``ctx.backend`` in ``start``,
    ``poll``, ``notify``, ``stop``): its name, control period and readings, read only.

    The host commands the hand itself; a modality given the backend object could reach its
    safety guard (``backend.safety``) and replace it with one of wider ranges or no torque
    cut-off for every command after (the guard's own limits are read only). This view
    offers no way to the guard or to ``command``: a modality moves the hand by yielding
    actions.
    """

    __slots__ = ("__hand",)

    def __init__(self, hand: HandBackend) -> None:
        object.__setattr__(self, "_BackendView__hand", hand)

    def __setattr__(self, key: str, value: object) -> None:
        raise AttributeError(f"the hand is read-only to a modality (cannot set {key!r})")

    def __getattr__(self, key: str) -> Any:
        # Only for names the view does not have: say what it does offer, and why.
        raise AttributeError(
            f"a modality reads the hand (name, control_period_s, last_reading, profile, "
            f"has_object, contacts(), load_torques_nm()) and commands it by yielding "
            f"actions; it has no {key!r}"
        )

    @property
    def name(self) -> str:
        """The backend class's name (``ctx.backend_name`` is the one it was opened by)."""
        return self.__hand.name

    @property
    def control_period_s(self) -> float:
        """Length of one control period (s)."""
        return self.__hand.control_period_s

    @property
    def last_reading(self) -> HandReading:
        """The newest reading (backend time in s, per motor command, current, torque)."""
        return self.__hand.last_reading

    @property
    def profile(self) -> HandProfile:
        return self.__hand.profile

    @property
    def has_object(self) -> bool:
        """True when an object hangs in the hand (the simulated hand's string)."""
        return self.__hand.has_object

    @property
    def emulated(self) -> bool:
        """True for a serial hand that is ``handctl emulate`` (its torques are simulated)."""
        return bool(getattr(self.__hand, "emulated", False))

    def contacts(self) -> Mapping[str, bool] | None:
        """Per motor: does its finger touch the object now? None if the backend cannot tell."""
        return self.__hand.contacts()

    def load_torques_nm(self) -> Mapping[str, float] | None:
        """Per motor: true load torque at the servo (N*m), if the backend knows it."""
        return self.__hand.load_torques_nm()


@dataclass
class ModalityContext:
    """What the host gives a modality when it starts.

    ``backend`` is open; while the modality runs it is a read-only :class:`BackendView` of
    it (``last_reading``, ``profile``), never commanded by the modality: it yields actions.
    ``store`` is opened on first use. ``emit(kind, data)`` reports an event (the host prints
    it). ``predict(obj, height_in)`` returns target angles for a grasp
    request without angles (a trained network, or None when no predictor was configured).
    ``backend_name`` is the name ``backend`` was opened by (``open_backend(name, ...)``:
    ``sim``, ``serial``, a plugin's); every grasp saved records it, so the simulated hand's
    torques are not taken for a real hand's. Left empty, the backend class's ``name`` stands
    in (the built-in backends' is their registered name).
    """

    profile: HandProfile
    backend: HandBackend | BackendView
    emit: EventSink
    store_path: str | None = None
    object: ObjectSpec | None = None
    height_in: float | None = None
    options: dict[str, Any] = field(default_factory=dict)
    predict: Callable[[ObjectSpec, float], tuple[dict[str, float], list[str] | None]] | None = None
    backend_name: str = ""
    _store: GraspStore | None = field(default=None, repr=False)

    @property
    def store(self) -> GraspStore:
        if self._store is None:
            from handctl.learn.store import GraspStore

            # Saves run inside the control loop: waiting SQLite's usual 10 s for another
            # process's lock would stall the loop (and the guard's torque checks) that long.
            self._store = GraspStore(self.store_path, busy_wait_s=SAVE_WAIT_S)
        return self._store

    @property
    def taught_on(self) -> str:
        """The backend a grasp saved now is taught on, as the store keeps it ('' unknown)."""
        from handctl.hardware.base import HandBackend
        from handctl.learn.records import EMULATED_SUFFIX

        name = self.backend_name or getattr(self.backend, "name", "")
        # The base class's placeholder names no backend anyone registered.
        name = "" if name == HandBackend.name else str(name).strip().lower()
        # A serial hand that answered the emulator's extension is handctl emulate: simulated
        # torques, which must not pass for a physical hand's.
        if name and getattr(self.backend, "emulated", False):
            name += EMULATED_SUFFIX
        return name

    def close(self) -> None:
        if self._store is not None:
            self._store.close()
            self._store = None


# -- options a modality declares ------------------------------------------------------------
@dataclass(frozen=True)
class ModalityOption:
    """One ``--option KEY=VALUE`` a modality takes (see :attr:`Modality.option_specs`).

    ``type`` turns the string a user typed into the value the modality reads from
    ``ctx.options``: ``str`` (as typed), ``float`` (a finite number), ``int``, ``bool``
    (true/false, yes/no, on/off, 1/0), or any callable that raises ``ValueError`` with the
    words "allowed ..." for a bad value. ``help`` says what it is, with its unit. ``default``
    (None: none) is put in ``ctx.options`` when the key is not given; ``required`` refuses a
    session without it.
    """

    help: str
    type: Callable[[str], Any] = str
    default: Any = None
    required: bool = False


_BOOLEANS = {"true": True, "yes": True, "on": True, "1": True}
_BOOLEANS |= {"false": False, "no": False, "off": False, "0": False}


def _parse_option(label: str, key: str, text: str, spec: ModalityOption) -> Any:
    """The value of option ``key`` from the string a user gave; HandctlError naming it."""
    kind = spec.type
    try:
        if kind is bool:
            # bool("false") is True: read the words instead.
            if text.strip().lower() not in _BOOLEANS:
                raise ValueError("allowed true or false (yes/no, on/off, 1/0)")
            return _BOOLEANS[text.strip().lower()]
        if kind is float:
            value = float(text)
            if not math.isfinite(value):
                raise ValueError("not finite")
            return value
        return kind(text)
    except ValueError as exc:
        builtins: dict[object, str] = {float: "a number", int: "a whole number", str: "text"}
        builtin = builtins.get(kind)
        if builtin is not None:
            reason = f"allowed {builtin} ({spec.help})"
        elif kind is bool or str(exc).strip():
            reason = " ".join(str(exc).split())
        else:
            reason = f"allowed: {spec.help}"
        raise HandctlError(f"{label}: option {key}={text!r}: {reason}") from None


def resolve_options(
    modality: type[Modality] | Modality, options: Mapping[str, Any]
) -> dict[str, Any]:
    """``options`` checked against what ``modality`` declares (:attr:`Modality.option_specs`).

    A key it does not declare, a value its type refuses, or a required key left out is a
    HandctlError naming it and what is allowed; string values are parsed with the option's
    type (values a program passes already typed are kept) and defaults filled in. A
    modality that declares nothing (``option_specs`` None) gets ``options`` unchecked.
    Safe to call twice: the host calls it before opening the hand and again in
    :func:`run_modality`.
    """
    specs = modality.option_specs
    if specs is None:
        return dict(options)
    from handctl.plugins import describe

    # Named as every message about a plugin names it: modality 'x' (from DIST VERSION).
    label = describe("modality", modality if isinstance(modality, type) else type(modality))
    unknown = sorted(k for k in options if k not in specs)
    if unknown:
        allowed = ", ".join(specs) or "none (it takes no options)"
        raise HandctlError(f"{label}: unknown option {unknown[0]!r}; allowed: {allowed}")
    resolved: dict[str, Any] = {}
    for key, spec in specs.items():
        if key in options:
            value = options[key]
            resolved[key] = (
                _parse_option(label, key, value, spec) if isinstance(value, str) else value
            )
        elif spec.required:
            raise HandctlError(f"{label} needs --option {key}=VALUE: {spec.help}")
        elif spec.default is not None:
            resolved[key] = spec.default
    return resolved


class Modality(ABC):
    """Base class of an input-modality plugin.

    Subclasses set :attr:`name` and :attr:`summary`, implement :meth:`poll`, and may override
    :meth:`start`, :meth:`notify`, :meth:`stop` and :meth:`commands`. :meth:`poll` must not
    block: it is called once per control period (20 ms at 50 Hz) with the newest reading.
    """

    name: ClassVar[str] = "modality"
    summary: ClassVar[str] = ""
    realtime: ClassVar[bool] = True
    """Pace the host loop to wall-clock time (a person is in the loop)."""
    owns_terminal: ClassVar[bool] = False
    """The modality draws the whole terminal (a full-screen UI): the host holds its own
    messages until the session ends instead of printing over the screen."""
    option_specs: ClassVar[Mapping[str, ModalityOption] | None] = None
    """The ``--option`` keys this modality takes, each with its type and help (see
    :class:`ModalityOption`); the host refuses any other key. None (the default) declares
    nothing: every option is passed on unchecked, as strings, for the modality to check."""

    def __init__(self) -> None:
        self.ctx: ModalityContext | None = None

    @classmethod
    def commands(cls) -> typer.Typer | None:
        """Extra CLI commands, mounted as ``handctl <name> ...``; None for none."""
        return None

    def start(self, ctx: ModalityContext) -> None:
        """Called once, with the hand open and at rest."""
        self.ctx = ctx

    @abstractmethod
    def poll(self, reading: HandReading) -> Iterable[Action]:
        """Actions for this control period (may be empty); never blocks."""

    def interrupt(self, reading: HandReading) -> bool:
        """While the host runs a grasp this modality asked for (:class:`GraspRequest`), called
        after every control tick with the newest reading: True stops the grasp there (every
        motor holds where it has got to, no hold test; the result's ``error`` says it was
        stopped). :meth:`poll` is not called during a grasp, so this is how a person's
        "stop" reaches one. Must not block. The default never interrupts."""
        return False

    def notify(self, kind: str, data: Mapping[str, Any]) -> None:  # noqa: B027  # optional
        """Called for every event the host reports while this modality runs (``saved`` with
        the new grasp's id, ``undo``, ``grasp`` results, ...), so a UI can show them."""

    def stop(self) -> None:  # noqa: B027  # optional hook: most modalities hold nothing
        """Called once when the session ends, however it ends."""


@dataclass
class SessionReport:
    """What a modality session did: counts, saved grasp ids, grasp results."""

    periods: int = 0
    commands: int = 0
    saved: list[int] = field(default_factory=list)
    grasps: list[GraspResult] = field(default_factory=list)
    said: list[str] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        return {
            "periods": self.periods,
            "commands": self.commands,
            "saved": list(self.saved),
            "grasps": [g.to_json() for g in self.grasps],
        }


def run_modality(
    modality: Modality,
    ctx: ModalityContext,
    *,
    max_periods: int | None = None,
    realtime: bool | None = None,
) -> SessionReport:
    """Run ``modality`` on ``ctx.backend`` until it yields :class:`Quit` (or ``max_periods``).

    Every motor command goes through ``backend.command`` and so the safety guard. The
    backend is left open; the caller closes it. ``ctx.options`` are first checked against
    what the modality declares (:func:`resolve_options`). An exception from the modality's
    code, or from a plugin backend's, is one HandctlError naming that plugin; a broken link
    to the hand (an OSError from handctl's own backends) is one saying so.
    """
    ctx.options = resolve_options(modality, ctx.options)
    hand = ctx.backend
    if isinstance(hand, BackendView):
        raise TypeError("run_modality needs the open backend itself, not a BackendView")
    report = SessionReport()
    pace = modality.realtime if realtime is None else realtime
    period = hand.control_period_s
    host_emit = ctx.emit

    def emit(kind: str, data: Mapping[str, Any]) -> None:
        host_emit(kind, data)
        with _blame_modality(modality):
            modality.notify(kind, data)

    # Events the host reports (a save's new id, an undo) reach the modality too.
    ctx.emit = emit
    # The modality reads the hand through a view with no way to its safety guard; the host
    # commands ``hand`` itself, so a modality that swaps ctx.backend moves nothing either.
    ctx.backend = BackendView(hand)
    failed = False
    try:
        with _blame_modality(modality):
            modality.start(ctx)
        reading = hand.last_reading
        next_t = time.monotonic()
        while max_periods is None or report.periods < max_periods:
            quit_now = False
            # The motor actions of one period go to the hand as one command, so the safety
            # guard's per-period step limit holds however many a plugin yields (a jog key held
            # down, 30 small MotorCommands, is one step of at most max_step_deg).
            pending: dict[str, float] = {}
            with _blame_modality(modality):
                actions = iter(modality.poll(reading) or ())  # None: nothing this period
            while True:
                # Taken one at a time (poll may be a generator: its code runs in next()), so
                # what the modality's own code raises is told from what carrying it out does.
                with _blame_modality(modality):
                    action: Any = next(actions, _END)
                    if action is _END:
                        break
                    if isinstance(action, Quit):
                        quit_now = True
                        break
                    targets = _targets(action, ctx, hand)
                if targets is not None:
                    pending.update(targets)
                    continue
                with _blame_backend(ctx, hand):
                    _flush(pending, hand, report)  # keep order: moves before a save or a grasp
                    _carry_out(action, ctx, hand, report, modality)
            with _blame_backend(ctx, hand):
                _flush(pending, hand, report)
            if quit_now:
                break
            with _blame_backend(ctx, hand):
                reading = hand.step()
            report.periods += 1
            if pace:
                next_t += period
                delay = next_t - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                else:
                    next_t = time.monotonic()  # fell behind (a grasp ran): do not race
    except BaseException:
        failed = True
        raise
    finally:
        ctx.emit = host_emit
        try:
            with _blame_modality(modality):
                modality.stop()
        except HandctlError:
            # A stop() that trips over what a failed start() or session left half-made (an
            # attribute never set) must not hide that failure, which is the one to report.
            if not failed:
                raise
        finally:
            ctx.backend = hand
    return report


@contextlib.contextmanager
def _blame_modality(modality: Modality) -> Iterator[None]:
    """Within: an exception (not a HandctlError, which is the plugin's own message for the
    user) is the modality's bug: one line naming it and its distribution."""
    try:
        yield
    except HandctlError:
        raise
    except Exception as exc:
        from handctl.plugins import describe, one_line

        raise HandctlError(
            f"{describe('modality', type(modality))} failed: {one_line(exc)}"
        ) from exc


def _blame_backend(
    ctx: ModalityContext, hand: HandBackend
) -> contextlib.AbstractContextManager[None]:
    """Within (the host sending, stepping, grasping): a plugin backend's exception names the
    backend (see :func:`handctl.plugins.backend_failures`)."""
    from handctl.plugins import backend_failures

    name = ctx.backend_name or getattr(hand, "name", "")
    return backend_failures(name, hand, "during the session")


ACTIONS = (MotorCommand, OpenHand, Stop, GraspRequest, SaveGrasp, UndoSave, Say, Quit)
_END = object()  # the end of a poll's actions (None would pass for one yielded by mistake)


def _targets(action: Action, ctx: ModalityContext, hand: HandBackend) -> dict[str, float] | None:
    """The motor targets (servo deg) a motor action asks for; None for other actions."""
    profile = ctx.profile
    if not isinstance(action, ACTIONS):
        # Silently skipped, a plugin yielding the class (MotorCommand, not MotorCommand(...))
        # or a dict of angles did nothing, and its author could not tell why.
        names = ", ".join(a.__name__ for a in ACTIONS)
        raise TypeError(f"poll yielded {action!r}, which is not an action ({names})")
    if isinstance(action, MotorCommand):
        unknown = [m for m in action.targets if m not in profile.motor_names]
        if unknown:
            raise HandctlError(
                f"unknown motor {unknown[0]!r}; allowed: {', '.join(profile.motor_names)}"
            )
        targets = {n: float(v) for n, v in action.targets.items()}
        bad = [n for n, v in targets.items() if not math.isfinite(v)]
        if bad:
            # NaN compares false with every limit: the guard could not clamp it.
            raise ValueError(f"MotorCommand asks motor {bad[0]} for {targets[bad[0]]} degrees")
        return targets
    if isinstance(action, OpenHand):
        return {m.name: m.rest_deg for m in profile.motors}
    if isinstance(action, Stop):
        # Asking each motor for the angle it has reached clears what was still ramping.
        return {n: r.command_deg for n, r in hand.last_reading.motors.items()}
    return None


def _flush(pending: dict[str, float], hand: HandBackend, report: SessionReport) -> None:
    if pending:
        hand.command(dict(pending))
        report.commands += 1
        pending.clear()


def _carry_out(
    action: Action,
    ctx: ModalityContext,
    hand: HandBackend,
    report: SessionReport,
    modality: Modality,
) -> None:
    targets = _targets(action, ctx, hand)
    if targets is not None:
        _flush(targets, hand, report)
    elif isinstance(action, GraspRequest):
        report.grasps.append(_grasp(action, ctx, hand, modality))
    elif isinstance(action, SaveGrasp):
        try:
            report.saved.append(_save(action, ctx, hand))
        except HandctlError as exc:
            # The session outlives a save the store refused (locked by another process, the
            # object stored with other sizes): the pose is still on the hand, and the person
            # can retry or quit. Nothing was stored (one transaction); the event says why.
            ctx.emit(
                "save-failed",
                {"object": _object_id(action.object), "height_in": action.height_in,
                 "reason": str(exc)},
            )  # fmt: skip
    elif isinstance(action, UndoSave):
        if not report.saved:
            ctx.emit("undo", {"deleted": None, "message": "nothing saved in this session"})
        else:
            gid = report.saved[-1]
            try:
                ctx.store.delete(ids=[gid])
            except HandctlError as exc:
                # As a refused save: another process holding the store's lock ended the
                # session, and the grasp still stored was dropped from its saves (the next
                # undo skipped it). It stays the one to undo; the event says why not now.
                ctx.emit("undo-failed", {"id": gid, "reason": str(exc)})
            else:
                report.saved.pop()
                ctx.emit("undo", {"deleted": gid})
    elif isinstance(action, Say):
        report.said.append(action.text)
        ctx.emit("say", {"text": action.text, **dict(action.data)})


def _object(spec: str | ObjectSpec) -> ObjectSpec:
    from handctl.objects import ObjectSpec, resolve_object

    return spec if isinstance(spec, ObjectSpec) else resolve_object(spec)


def _grasp(
    action: GraspRequest, ctx: ModalityContext, hand: HandBackend, modality: Modality
) -> GraspResult:
    from handctl.session import grasp_on

    def stop_requested(reading: HandReading) -> bool:
        # The modality's code, run inside the grasp: its exception names the modality.
        with _blame_modality(modality):
            return bool(modality.interrupt(reading))

    obj = _object(action.object)
    angles, active = (
        (dict(action.angles), None if action.active is None else list(action.active))
        if action.angles is not None
        else (None, None)
    )
    if angles is None and ctx.predict is not None:
        angles, active = ctx.predict(obj, action.height_in)
    ctx.emit("grasp-start", {"object": obj.id, "height_in": action.height_in})
    result = grasp_on(
        hand,
        ctx.profile,
        obj,
        action.height_in,
        targets=angles,
        controller=action.controller,
        source=action.source,
        active=active,
        stop_requested=stop_requested,
    )
    ctx.emit(
        "grasp",
        {
            "object": obj.id,
            "height_in": action.height_in,
            "success": result.success,
            "undergrasps": result.undergrasps,
            "error": result.error,  # "stopped at ..." for one interrupt() stopped
        },
    )
    return result


def _object_id(spec: str | ObjectSpec) -> str:
    return spec if isinstance(spec, str) else spec.id


def _save(action: SaveGrasp, ctx: ModalityContext, hand: HandBackend) -> int:
    from handctl.learn.records import GraspRecord

    profile = ctx.profile
    reading = hand.last_reading
    obj = _object(action.object)
    angles = (
        dict(action.angles)
        if action.angles is not None
        else {n: r.command_deg for n, r in reading.motors.items()}
    )
    torques = {n: r.torque_nm for n, r in reading.motors.items() if r.torque_nm is not None}
    if action.active is not None:
        active: Iterable[str] = action.active
    else:
        active = [
            m.name
            for m in profile.motors
            if (t := torques.get(m.name)) is not None
            and m.threshold_nm is not None
            and t >= 0.5 * m.threshold_nm
        ]
    record = GraspRecord.of(
        profile,
        obj,
        action.height_in,
        angles,
        active,
        torques_nm=torques,
        # The mass the session hangs (the object's, else the scene's default), as dataset
        # generate records it: a store keeps one mass per object id, and a taught save with
        # none was refused in a store of generated grasps of the same object (and after it,
        # they were). A hand that holds no hung object (a real one) holds what the operator
        # put in it: only the object's own mass is known; the scene's would be made up.
        mass_kg=profile.scene.mass_kg(obj.mass_kg) if hand.has_object else obj.mass_kg,
        taught_by=action.taught_by or ctx.options.get("taught_by", "operator"),
        note=action.note,
        backend=ctx.taught_on,
    )
    gid = ctx.store.add(record)
    ctx.emit("saved", {"id": gid, "object": obj.id, "height_in": action.height_in})
    return gid
