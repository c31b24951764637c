"""What a grasp is asked to do, and what came of it.

:class:`GraspPlan` is the controller's input: a target angle per motor, which motors are
active, and when each starts its cubic. :class:`GraspResult` is what a grasp reports: the
per-motor outcome, the timestamped events, the hold-test verdict and the traces. Its
:meth:`GraspResult.to_json` keys are a stable interface for scripts.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

from handctl.errors import CommandError
from handctl.profile import HandProfile

StopReason = Literal["target", "torque", "limit", "stall"]
"""Why a motor stopped: at its target, at its torque threshold, at its limit with no torque
(a faulty activation), or held open by the safety layer after a stall."""
EventKind = Literal[
    "start",  # a motor begins its cubic
    "threshold",  # filtered torque reached the motor's threshold
    "target",  # a motor reached its stage-1 target
    "stage",  # the controller changed stage (motor is "*")
    "limit",  # a motor reached its joint limit in stage 2 (faulty activation)
    "reopen",  # a faulty motor was opened again
    "regrip",  # a motor stopped by torque lost its grip and closes again (stage 2)
    "release",  # the string holding the object was released
    "drop",  # the object left the hand during the hold test
    "stall",  # the safety layer released a stalled motor
    "done",  # the controller finished
    "stop",  # the grasp was stopped before the controller finished (motor is "*")
]

ACTIVE_MARGIN_DEG = 2.0
"""A motor whose target lies this far past its open angle counts as active (its finger is
expected to touch). Half the servo's 4 degree resolution: a smaller move is not a grasp."""


@dataclass(frozen=True, slots=True)
class Event:
    t: float
    motor: str
    kind: EventKind
    detail: str = ""

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"t": round(self.t, 4), "motor": self.motor, "kind": self.kind}
        if self.detail:
            out["detail"] = self.detail
        return out


@dataclass(frozen=True)
class GraspPlan:
    """Targets (servo degrees) for every motor of ``hand``, with the profile's schedule."""

    hand: str
    targets: Mapping[str, float]
    start_s: Mapping[str, float]
    t_f_s: float
    active: frozenset[str]
    source: str = "angles"
    """Where the targets came from: angles, taught, model name, ..."""

    @classmethod
    def from_targets(
        cls,
        profile: HandProfile,
        targets: Mapping[str, float],
        *,
        source: str = "angles",
        active: Iterable[str] | None = None,
    ) -> GraspPlan:
        """Build a plan; unlisted motors stay at their open angle; out-of-range is an error.

        ``active`` names the motors expected to touch (a network's activation head); by
        default a motor is active when its target lies ``ACTIVE_MARGIN_DEG`` past open.
        """
        full: dict[str, float] = {}
        for name in targets:
            profile.motor(name)  # unknown motor -> CommandError naming the allowed ones
        for m in profile.motors:
            value = float(targets.get(m.name, m.rest_deg))
            if not m.min_deg <= value <= m.max_deg:
                raise CommandError(
                    f"angle {value:g} deg for motor {m.name} is outside its limits "
                    f"{m.min_deg:g}..{m.max_deg:g} deg"
                )
            full[m.name] = value
        if active is None:
            chosen = frozenset(
                m.name for m in profile.motors if full[m.name] - m.rest_deg >= ACTIVE_MARGIN_DEG
            )
        else:
            chosen = frozenset(active)
            for name in chosen:
                profile.motor(name)
        return cls(
            hand=profile.name,
            targets=full,
            start_s=dict(profile.schedule.start_s),
            t_f_s=profile.schedule.t_f_s,
            active=chosen,
            source=source,
        )

    @property
    def stage1_end_s(self) -> float:
        """Time at which every cubic has finished (s after the grasp starts)."""
        return max(self.start_s.values()) + self.t_f_s


@dataclass
class MotorOutcome:
    """One motor's result. Angles in servo degrees, torques in N*m."""

    target_deg: float
    final_deg: float
    torque_nm: float | None
    peak_torque_nm: float | None
    contact: bool | None
    active: bool
    stopped_by: StopReason | None
    faulty_activation: bool = False
    load_torque_nm: float | None = None
    """True load torque at the servo at the end (simulation only)."""

    @property
    def undergrasp(self) -> bool:
        """An active motor whose finger touches nothing at the end, having stopped short: a
        faulty activation (closed to its limit on nothing, opened again) is reported as that
        and not also as an undergrasp (docs/RESULTS.md)."""
        return bool(self.active and self.contact is False and not self.faulty_activation)

    def to_json(self) -> dict[str, Any]:
        def r(x: float | None, nd: int = 4) -> float | None:
            return None if x is None else round(float(x), nd)

        return {
            "target_deg": r(self.target_deg, 2),
            "final_deg": r(self.final_deg, 2),
            "torque_nm": r(self.torque_nm),
            "peak_torque_nm": r(self.peak_torque_nm),
            "load_torque_nm": r(self.load_torque_nm),
            "contact": self.contact,
            "active": self.active,
            "undergrasp": self.undergrasp,
            "faulty_activation": self.faulty_activation,
            "stopped_by": self.stopped_by,
        }


@dataclass
class Trace:
    """Per control tick: time (s), command (deg) and estimated torque (N*m) per motor."""

    t: list[float] = field(default_factory=list)
    command_deg: dict[str, list[float]] = field(default_factory=dict)
    torque_nm: dict[str, list[float | None]] = field(default_factory=dict)
    load_torque_nm: dict[str, list[float]] = field(default_factory=dict)

    def append(
        self,
        t: float,
        commands: Mapping[str, float],
        torques: Mapping[str, float | None],
        loads: Mapping[str, float] | None = None,
    ) -> None:
        self.t.append(t)
        for name, value in commands.items():
            self.command_deg.setdefault(name, []).append(value)
        for name, torque in torques.items():
            self.torque_nm.setdefault(name, []).append(torque)
        if loads:
            for name, value in loads.items():
                self.load_torque_nm.setdefault(name, []).append(value)


@dataclass
class HoldResult:
    """The hold test after the string is released."""

    held: bool
    """The source's test: the object did not fall (it stayed within the tolerance, or came to
    rest in the hand)."""
    hold_s: float
    displacement_mm: float
    """Largest displacement of the object relative to the hand during the hold (mm)."""
    tolerance_mm: float
    shake: list[dict[str, Any]] = field(default_factory=list)
    final_displacement_mm: float | None = None
    """Displacement when the hold ended (mm); None when not measured."""

    @property
    def firm(self) -> bool:
        """Held without ever moving more than ``tolerance_mm``: what a taught grasp must do."""
        return self.held and self.displacement_mm <= self.tolerance_mm

    def to_json(self) -> dict[str, Any]:
        final = self.final_displacement_mm
        return {
            "held": self.held,
            "firm": self.firm,
            "hold_s": self.hold_s,
            "displacement_mm": round(self.displacement_mm, 2),
            "final_displacement_mm": None if final is None else round(final, 2),
            "tolerance_mm": self.tolerance_mm,
            "shake": self.shake,
        }


@dataclass
class GraspResult:
    """Everything one grasp produced."""

    controller: str
    hand: str
    object: str
    height_in: float
    plan: GraspPlan
    motors: dict[str, MotorOutcome]
    events: list[Event]
    hold: HoldResult | None
    trace: Trace
    duration_s: float
    backend: str = "sim"
    error: str | None = None
    """Set when the grasp was cut short (lost connection, ...)."""

    @property
    def success(self) -> bool:
        """The object stayed in the hand after the string was released (the source's test)."""
        return self.error is None and self.hold is not None and self.hold.held

    @property
    def firm(self) -> bool:
        """A success in which the object never moved more than the hold's tolerance."""
        return self.success and self.hold is not None and self.hold.firm

    @property
    def undergrasps(self) -> list[str]:
        return [n for n, m in self.motors.items() if m.undergrasp]

    @property
    def faulty_activations(self) -> list[str]:
        return [n for n, m in self.motors.items() if m.faulty_activation]

    def to_json(self) -> dict[str, Any]:
        return {
            "success": self.success,
            "firm": self.firm,
            "controller": self.controller,
            "hand": self.hand,
            "backend": self.backend,
            "object": self.object,
            "height_in": round(self.height_in, 4),
            "source": self.plan.source,
            "duration_s": round(self.duration_s, 3),
            "motors": {n: m.to_json() for n, m in self.motors.items()},
            "undergrasps": self.undergrasps,
            "faulty_activations": self.faulty_activations,
            "hold": None if self.hold is None else self.hold.to_json(),
            "events": [e.to_json() for e in self.events],
            "error": self.error,
        }
