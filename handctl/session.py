"""One grasp, or one taught pattern, on the simulated hand: the library calls behind the CLI.

The path of a grasp (see docs/architecture in DESIGN): object spec + height, checked against
the hand; targets from ``--angles`` or from the simulated operator's taught pattern; a
:class:`~handctl.control.plan.GraspPlan`; a controller stepping the backend; a
:class:`~handctl.control.plan.GraspResult`. Nothing here prints: callers render.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from handctl.control.plan import GraspPlan, GraspResult
from handctl.errors import HandctlError
from handctl.objects import ObjectSpec, check_graspable
from handctl.profile import HandProfile
from handctl.units import in_to_m

if TYPE_CHECKING:  # pybullet stays out of the import path until a grasp runs
    from handctl.hardware.base import HandBackend, HandReading
    from handctl.hardware.sim.backend import SimHand
    from handctl.plugins import BackendOptions


@dataclass
class TeachResult:
    """A taught grasp pattern: the angle per motor (servo degrees) that holds the object."""

    hand: str
    object: str
    height_in: float
    pattern: dict[str, float]
    active: list[str]
    torques_nm: dict[str, float | None]
    held: bool | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {
            "hand": self.hand,
            "object": self.object,
            "height_in": round(self.height_in, 4),
            "pattern": {k: round(v, 2) for k, v in self.pattern.items()},
            "active": self.active,
            "torques_nm": {
                k: None if v is None else round(v, 4) for k, v in self.torques_nm.items()
            },
            "held": self.held,
        }


def places_objects(hand: HandBackend) -> bool:
    """Whether ``hand`` can hang an object itself (``load_object``): the simulated hand, or
    the emulator behind a serial hand; a real serial hand says no (``places_objects``)."""
    return hasattr(hand, "load_object") and bool(getattr(hand, "places_objects", True))


SNAPSHOT_PX = (800, 600)
"""Width and height (px) of a ``grasp --snapshot``: docs/plugins.md's defaults, passed
explicitly so that a backend's snapshot() need not default them."""


def snapshot_method(hand: Any) -> Callable[..., object] | None:
    """``hand``'s optional ``snapshot(path, *, width, height, framing)`` (pixels; framing
    ``"auto"`` or ``"fixed"``; docs/plugins.md), or None when it has none.

    Checked before a grasp moves anything, so that a plugin backend whose ``snapshot`` takes
    other arguments is one line naming it, not a traceback after the grasp has run.
    """
    shoot = getattr(hand, "snapshot", None)
    if shoot is None:
        return None
    import inspect

    try:
        width, height = SNAPSHOT_PX
        inspect.signature(shoot).bind(Path("x.png"), width=width, height=height, framing="fixed")
    except (TypeError, ValueError) as exc:
        # ValueError: no signature to read (a C function); TypeError: it does not bind.
        from handctl.plugins import describe

        raise HandctlError(
            f"{describe('backend', name=getattr(hand, 'name', '?'))} has a snapshot() that "
            f"cannot be called as snapshot(path, *, width, height, framing) ({exc}); "
            "see docs/plugins.md"
        ) from None
    return shoot  # type: ignore[no-any-return]


def _needs_snapshot(hand: Any) -> Callable[..., object]:
    """``hand``'s snapshot method; one line naming it when it has none."""
    shoot = snapshot_method(hand)
    if shoot is None:
        from handctl.plugins import describe

        raise HandctlError(
            f"{describe('backend', name=getattr(hand, 'name', '?'))} cannot take snapshots "
            "(--snapshot needs a backend with snapshot(), as the simulated hand has)"
        )
    return shoot


def _check_teachable(hand: HandBackend, obj: ObjectSpec, height_in: float) -> None:
    """One line unless ``hand`` can hang the object and aim the thumb itself."""
    if places_objects(hand) and hasattr(hand, "aim_angle"):
        return
    if hasattr(hand, "load_object"):
        # A serial hand's own refusal says why (a real device; the Maestro's channel).
        hand.load_object(obj, in_to_m(height_in))  # type: ignore[attr-defined]
    from handctl.plugins import describe

    raise HandctlError(
        f"{describe('backend', name=hand.name)} cannot teach by itself (it places no "
        "object); teach on the "
        "simulated hand or with --modality, or give --angles, --model or --pattern taught"
    )


def _reset_and_hang(
    hand: HandBackend,
    obj: ObjectSpec,
    height_in: float,
    *,
    mass_kg: float | None,
    friction: float | None,
) -> None:
    """Reset ``hand`` and hang ``obj`` at ``height_in`` (in) if it can place objects (mass in
    kg, None = the object's own); on real hardware the operator has placed it."""
    hand.reset()
    if places_objects(hand):
        hand.load_object(obj, in_to_m(height_in), mass_kg=mass_kg, friction=friction)  # type: ignore[attr-defined]


def _open_sim(profile: HandProfile, seed: int, gui: bool) -> SimHand:
    from handctl.hardware.sim.backend import SimHand

    hand = SimHand(profile, seed=seed, gui=gui)
    hand.open()
    return hand


def _teach_on(
    hand: HandBackend,
    profile: HandProfile,
    obj: ObjectSpec,
    height_in: float,
    *,
    hold_s: float,
    mass_kg: float | None,
    friction: float | None,
    progress: Callable[[float], None] | None,
) -> TeachResult:
    """The simulated operator's teaching on an open ``hand``; one line first (nothing moved)
    unless the hand can hang the object and aim the thumb itself."""
    from handctl.control.controllers import AutoTeachController
    from handctl.control.runner import run_grasp

    _check_teachable(hand, obj, height_in)
    try:
        _reset_and_hang(hand, obj, height_in, mass_kg=mass_kg, friction=friction)
        _aim(hand, profile, obj, height_in)
    except OSError as exc:  # a serial hand's link lost while aiming (HandLinkError)
        raise HandctlError(
            f"teaching {obj.id} at {height_in:g} in failed: lost the hand: {exc}"
        ) from exc
    ctrl = AutoTeachController(profile)
    plan = GraspPlan.from_targets(profile, {}, source="teach")
    # The simulated operator feels the true load of each finger (as the source's operator
    # watched the hand); a serial hand asks its emulator for it only while teaching.
    truth_before = getattr(hand, "ground_truth", None)
    if truth_before is False:
        hand.ground_truth = True  # type: ignore[attr-defined]
    try:
        result = run_grasp(
            hand,
            ctrl,
            plan,
            object_name=obj.id,
            height_in=height_in,
            hold_s=hold_s,
            on_tick=progress,
        )
    finally:
        if truth_before is False:
            hand.ground_truth = False  # type: ignore[attr-defined]
    if result.error is not None:
        # A lost link (or a run out of time) leaves a pattern of whatever the fingers had
        # reached, all 0 at worst: printed, or used by a grasp, it would pass for a taught one.
        raise HandctlError(f"teaching {obj.id} at {height_in:g} in failed: {result.error}")
    pattern = ctrl.pattern()
    return TeachResult(
        hand=profile.name,
        object=obj.id,
        height_in=height_in,
        pattern=pattern,
        active=ctrl.active(),
        torques_nm={n: m.load_torque_nm for n, m in result.motors.items()},
        # A taught pattern must hold firmly: one the object shifted in before it came to rest
        # is not what an operator would save.
        held=result.firm,
    )


def _aim(hand: HandBackend, profile: HandProfile, obj: ObjectSpec, height_in: float) -> None:
    """Point the profile's aimed motors (abduction) to oppose the fingers that reach the object.

    The operator aims the thumb at the mean height of the other fingers whose span overlaps
    the object's (at 1 in the index and middle, at 3.5 in a short object's ring and pinky),
    so it presses against them rather than past them; then lets the motors settle.
    """
    aimed = [m for m in profile.motors if m.teach_aim]
    if not aimed:
        return
    bottom = -in_to_m(height_in)
    top = bottom + obj.length_m
    commands = {}
    for motor in aimed:
        heights = []
        for f in profile.fingers:
            if f.name == motor.finger:
                continue
            z, half = f.base_mm[2] / 1000, f.links[0].width_mm / 2000
            if z + half >= bottom and z - half <= top:
                heights.append(z)
        target = sum(heights) / len(heights) if heights else (bottom + top) / 2
        commands[motor.name] = hand.aim_angle(motor.name, target)  # type: ignore[attr-defined]
    hand.command(commands)
    for _ in range(round(1.0 / hand.control_period_s)):
        hand.step()


def auto_teach(
    profile: HandProfile,
    obj: ObjectSpec,
    height_in: float,
    *,
    seed: int = 0,
    gui: bool = False,
    hold_s: float = 2.0,
    mass_kg: float | None = None,
    friction: float | None = None,
    progress: Callable[[float], None] | None = None,
    backend: str = "sim",
    backend_options: BackendOptions | None = None,
) -> TeachResult:
    """Teach ``obj`` at ``height_in`` the way the source's operator did, on the simulated hand
    (default) or on ``backend`` (a ``handctl.backends`` name) opened with ``backend_options``.

    Motors close one at a time in schedule order, each until its torque reaches its threshold
    (a finger that reaches its limit first touched nothing and is inactive); the hold test
    then says whether the pattern holds. The backend must place the object itself and aim
    the thumb (``load_object``, ``aim_angle``): the simulated hand, or a serial hand with the
    emulator behind it; anything else gets one line before any motor moves.
    """
    check_graspable(profile, obj, height_in)
    if backend == "sim" and backend_options is None:
        hand: HandBackend = _open_sim(profile, seed, gui)
    else:
        from handctl.plugins import BackendOptions, open_backend

        hand = open_backend(backend, profile, backend_options or BackendOptions(seed=seed, gui=gui))
    from handctl.plugins import backend_failures

    try:
        # A plugin backend failing mid-teach is one line naming it, not a traceback.
        with backend_failures(backend, hand, "while teaching"):
            return _teach_on(
                hand,
                profile,
                obj,
                height_in,
                hold_s=hold_s,
                mass_kg=mass_kg,
                friction=friction,
                progress=progress,
            )
    finally:
        hand.close()


def grasp(
    profile: HandProfile,
    obj: ObjectSpec,
    height_in: float,
    *,
    targets: Mapping[str, float] | None,
    controller: str,
    seed: int = 0,
    hold_s: float = 2.0,
    shake: bool = False,
    gui: bool = False,
    snapshot: Path | None = None,
    snapshot_framing: str = "auto",
    friction: float | None = None,
    mass_kg: float | None = None,
    progress: Callable[[float], None] | None = None,
    source: str = "angles",
    active: Iterable[str] | None = None,
    backend: str = "sim",
    backend_options: BackendOptions | None = None,
) -> GraspResult:
    """Grasp ``obj`` at ``height_in`` on a backend (default: the simulated hand), hold-test it.

    ``targets`` are servo degrees per motor (unlisted motors stay open); ``None`` uses the
    simulated operator's taught pattern for this object and height. ``source`` names where
    the targets came from (a model's name, ``taught``); ``active`` overrides which motors are
    expected to touch (a network's activation head). ``snapshot_framing`` is the simulated
    hand's ``auto`` (zoomed to this grasp) or ``fixed`` (one scale for the hand) framing of
    ``snapshot``. ``backend`` is a name registered in the
    ``handctl.backends`` entry-point group. Everything is validated before the hand opens.
    """
    from handctl.control.controllers import CONTROLLERS
    from handctl.plugins import BackendOptions, backend_factory, backend_failures, open_backend

    check_graspable(profile, obj, height_in)
    if controller not in CONTROLLERS:
        raise HandctlError(f"unknown controller {controller!r}; allowed: {', '.join(CONTROLLERS)}")
    backend_factory(backend)  # an unknown backend is one line before anything else is checked
    options = backend_options or BackendOptions(seed=seed, gui=gui)
    if targets is not None:
        GraspPlan.from_targets(profile, targets, source=source, active=active)  # validate early
    # open_backend: a plugin backend that fails to open is one line naming it, and whatever
    # it opened is closed.
    # A backend that cannot take the snapshot is refused before it opens (nothing written).
    hand = open_backend(
        backend,
        profile,
        options,
        before_open=None if snapshot is None else _needs_snapshot,
    )
    try:
        # A plugin backend failing mid-grasp is one line naming it (and its distribution);
        # an OSError from handctl's own backends is the link lost; anything else is a bug.
        with backend_failures(backend, hand, "during the grasp"):
            return grasp_on(
                hand,
                profile,
                obj,
                height_in,
                targets=targets,
                controller=controller,
                hold_s=hold_s,
                shake=shake,
                snapshot=snapshot,
                snapshot_framing=snapshot_framing,
                friction=friction,
                mass_kg=mass_kg,
                progress=progress,
                source=source,
                active=active,
            )
    finally:
        hand.close()


def grasp_on(
    hand: HandBackend,
    profile: HandProfile,
    obj: ObjectSpec,
    height_in: float,
    *,
    targets: Mapping[str, float] | None,
    controller: str,
    hold_s: float = 2.0,
    shake: bool = False,
    snapshot: Path | None = None,
    snapshot_framing: str = "auto",
    friction: float | None = None,
    mass_kg: float | None = None,
    progress: Callable[[float], None] | None = None,
    source: str = "angles",
    active: Iterable[str] | None = None,
    stop_requested: Callable[[HandReading], bool] | None = None,
) -> GraspResult:
    """:func:`grasp` on a backend that is already open (a modality's session, a batch worker).

    A backend that can place objects (the simulated hand's ``load_object``) gets ``obj`` hung
    at ``height_in``; on real hardware the operator has placed it, and the hold test runs only
    if the backend can release the object. ``stop_requested``: see
    :func:`handctl.control.runner.run_grasp` (asked during the grasp, not while teaching).
    """
    from handctl.control.controllers import make_controller
    from handctl.control.runner import run_grasp
    from handctl.plugins import check_guarded

    # A script may hand over any open backend: one guarded by another profile (a calibrate
    # jog hand, a hand made from a widened copy) would grasp with limits not ``profile``'s.
    check_guarded(getattr(hand, "name", type(hand).__name__), hand, profile)
    check_graspable(profile, obj, height_in)
    shoot = _needs_snapshot(hand) if snapshot is not None else None
    plan = (
        GraspPlan.from_targets(profile, targets, source=source, active=active)
        if targets is not None
        else None
    )
    rest = progress
    if plan is None:
        # Teaching takes about as long as the grasp: give it the first half of the bar.
        half = (lambda f: progress(0.5 * f)) if progress else None
        taught = _teach_on(
            hand,
            profile,
            obj,
            height_in,
            hold_s=hold_s,
            mass_kg=mass_kg,
            friction=friction,
            progress=half,
        )
        plan = GraspPlan.from_targets(profile, taught.pattern, source="operator")
        rest = (lambda f: progress(0.5 + 0.5 * f)) if progress else None
    _reset_and_hang(hand, obj, height_in, mass_kg=mass_kg, friction=friction)
    # The object's mass (kg) as the hand will meet it: event-mass scales its thresholds by it.
    mass = profile.scene.mass_kg(mass_kg, obj.mass_kg)
    ctrl = make_controller(controller, profile, plan, mass_kg=mass)
    result = run_grasp(
        hand,
        ctrl,
        plan,
        object_name=obj.id,
        height_in=height_in,
        hold_s=hold_s,
        shake=shake,
        on_tick=rest,
        stop_requested=stop_requested,
    )
    if shoot is not None:  # set exactly when a snapshot was asked for
        assert snapshot is not None
        # Every argument the check bound: a snapshot() without defaults is called as checked.
        width, height = SNAPSHOT_PX
        shoot(Path(snapshot), width=width, height=height, framing=snapshot_framing)
    return result
