"""Hand profiles: a hand described as data.

A profile (``profiles/H1.toml``, ``profiles/H2.toml`` or any file a user writes) says which
motors the hand has, how each motor drives its joints (a tendon through several joints, or
one joint directly), the servo and sensor models, the close schedule and the torque
thresholds. The simulated hand is built from it, the controllers read their limits and
thresholds from it, and the safety layer clamps every command to it. A new hand is a new
file, never new code.

Units are in the key names: ``_mm``, ``_deg``, ``_s``, ``_nm`` (N*m), ``_lbin`` (lb-in),
``_g``, ``_hz``. Motor angles are servo degrees, as in the source work.

Frames (the hand frame, used by the simulated hand and the object placement): the origin is
the index finger's metacarpal joint; +x points along the extended fingers, +y out of the
palm (the side objects are held on), +z up, towards the index side of the hand. Object
height H, as in the source, is measured from the index metacarpal, positive downwards: an
object at height H has its lowest point at z = -H.

Values are not converted between types (as in batch plans): ``"1.43"`` is not a number,
``"yes"`` not a boolean, ``10.0`` not a whole number; an integer does fill a number key.

A profile that loads can run: besides types and ranges, loading refuses (one line naming the
key, the value and what is allowed) a profile whose schedule and control rates let a grasp or
a teach run outlast the grasp runner's time limit (``run_grasp``'s ``max_time_s``, 60 s),
motor limits outside a hobby servo's 0..180 degrees, and a sensed motor the safety layer
could not protect: a sensor calibration whose gain is far from the part's datasheet, whose
ADC range ends below a stall, or which reads a stalled servo below ``torque_cutoff_lbin``
(so a cut-off above what the servos can exert is refused: it would never act;
:meth:`HandProfile.sensing_blind_spot`).

A profile may extend another, to change a few values of a hand rather than copy it::

    extends = "H2"          # a built-in name, or a profile .toml relative to this file
    name = "lab-h2"         # required: it is another hand
    description = "H2 with a stiffer index"   # else H2's is kept
    [schedule]
    start_s = { P = 6.5 }   # tables merge key by key
    [[motor]]
    name = "I"              # [[finger]] and [[motor]] entries merge by name (new names
    threshold_lbin = 1.6    # are appended); any other value replaces the base's

One file lists a name once per table (a second entry would merge over the first). The base
may itself extend another; a cycle is refused. A key cannot be removed, and the
digest is that of the merged profile. A base's ``[urdf] path`` stays relative to the base.
"""

from __future__ import annotations

import difflib
import hashlib
import json
import math
import os
import tomllib
from functools import cached_property
from pathlib import Path
from typing import Annotated, Any, Protocol, get_args, get_origin

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from handctl.errors import ProfileError
from handctl.units import in_to_m, lbin_to_nm

Vec3 = tuple[float, float, float]
Positive = Annotated[float, Field(gt=0)]
NonNegative = Annotated[float, Field(ge=0)]

SERVO_TRAVEL_DEG = (0.0, 180.0)
"""Where a hobby position servo can be commanded (servo degrees): a motor's limits lie inside."""

STALL_FRACTION = 0.9
"""A sensed motor whose current reads above this fraction of its servos' stall current is
stalling: the safety layer's stall release counts from then."""

STALL_CURRENT_TOLERANCE = 0.1
"""How far (fraction) a servo's stall_current_a may be from what its torque line draws at its
stall torque before ``profile validate`` warns (H1 and H2: 0.3 %)."""

SENSOR_GAIN_RATIO = (0.7, 1.4)
"""A current calibration's sensitivity (V/A) must be within these factors of its sensor's
datasheet ``sensitivity_v_per_a``: what ``calibrate current --known-current`` accepts when it
fits one, and what a profile's or calibration file's calibration must keep to. A gain off by
more reads every current that far off, and with it the torque the cut-off and the stall
release act on."""


class CurrentGains(Protocol):
    """How a current reading becomes torque: a profile's :class:`CurrentCalibration` or a
    calibration file's measured ``CurrentCal`` (volts, V/A, A, lb-in/A)."""

    @property
    def zero_v(self) -> float: ...
    @property
    def sensitivity_v_per_a(self) -> float: ...
    @property
    def no_load_current_a(self) -> float: ...
    @property
    def torque_lbin_per_a(self) -> float: ...


class _Strict(BaseModel):
    """Base for every profile table: unknown keys are errors, models are immutable.

    Numbers must be finite: TOML allows ``inf`` and ``nan``, and an infinite limit would pass
    every range check while making the safety layer's clamp meaningless.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class ServoModel(_Strict):
    """A hobby position servo (defaults: TowerPro MG996R as used in H1 and H2)."""

    stall_torque_lbin: Positive = 9.5
    stall_current_a: Positive = 2.5
    no_load_current_a: NonNegative = 0.7
    speed_s_per_60deg: Positive = 0.17
    deadband_deg: NonNegative = 4.0
    frame_hz: Positive = 50.0
    inrush_current_a: NonNegative = 1.5
    """Extra current drawn for a moment when the servo starts to move (A)."""
    inrush_s: NonNegative = 0.03
    torque_lbin_per_a: Positive = 5.3
    """Motor torque per ampere above the no-load current (the source's fit, lb-in/A)."""

    @property
    def stall_torque_nm(self) -> float:
        return lbin_to_nm(self.stall_torque_lbin)

    @property
    def max_speed_deg_s(self) -> float:
        return 60.0 / self.speed_s_per_60deg


class CurrentSensorModel(_Strict):
    """A Hall current sensor read by a 10-bit ADC (defaults: Allegro ACS712 5 A part).

    ``sensitivity_v_per_a``/``zero_v`` describe the physical part (what the simulated hand
    produces); ``calibration`` is what the controller believes and uses to turn ADC counts
    back into current and torque. They start equal; ``handctl calibrate current`` measures the
    latter on a real hand.
    """

    model: str = "ACS712ELCTR-05B"
    sensitivity_v_per_a: Positive = 0.185
    zero_v: float = 2.5
    noise_vpp_v: NonNegative = 0.021
    adc_bits: Annotated[int, Field(ge=6, le=16)] = 10
    adc_vref_v: Positive = 5.0
    calibration: CurrentCalibration = Field(default_factory=lambda: CurrentCalibration())

    @model_validator(mode="after")
    def _zero_inside_adc(self) -> CurrentSensorModel:
        # The part's output at 0 A is what the simulated hand produces: below 0 V every
        # reading clipped to 0 counts (the cut-off and the stall release never acted), at or
        # above the reference every reading was full scale (a stall at rest).
        if not 0.0 <= self.zero_v < self.adc_vref_v:
            raise ValueError(
                f"zero_v {self.zero_v:g} V is outside the ADC's range; allowed 0 <= zero_v < "
                f"adc_vref_v {self.adc_vref_v:g} V (an ACS712 on 5 V rests at 2.5 V)"
            )
        return self


class CurrentCalibration(_Strict):
    """ADC volts to motor torque: tau = k_tau * ((v - zero_v) / sensitivity - no_load_a).

    ``no_load_current_a`` and ``torque_lbin_per_a`` are one servo's: on a motor of ganged
    servos (``servos = 2``) the sensor carries every servo's supply current, so the no-load
    current is taken off once per servo (:meth:`HandProfile.current_calibration`).
    """

    zero_v: float = 2.5
    sensitivity_v_per_a: Positive = 0.185
    no_load_current_a: NonNegative = 0.7
    """One servo's running current with no load (A)."""
    torque_lbin_per_a: Positive = 5.3
    """One servo's torque per ampere above its no-load current (lb-in/A)."""


CurrentSensorModel.model_rebuild()


class PadModel(_Strict):
    """A QTC force pad: a binary flag that fires only for firm, near-normal contact."""

    force_threshold_n: Positive = 2.0
    max_angle_deg: Annotated[float, Field(gt=0, le=90)] = 25.0
    size_mm: tuple[Positive, Positive] = (10.0, 10.0)


class Link(_Strict):
    """One revolute joint and the phalanx that follows it (a box along the joint's +x)."""

    joint: str
    axis: Vec3 = (0.0, 0.0, 1.0)
    rpy_deg: Vec3 = (0.0, 0.0, 0.0)
    """Rotation of this joint's frame relative to the end of the previous link (deg)."""
    lower_deg: float = 0.0
    upper_deg: float = 90.0
    length_mm: Positive
    width_mm: Positive = 18.0
    thickness_mm: Positive = 16.0
    mass_g: Positive = 10.0
    armature_kgm2: NonNegative = 0.0
    """Extra rotational inertia about the joint: reflected servo, tendon and pulley inertia."""
    damping_nms_per_rad: NonNegative = 0.002
    friction_nm: NonNegative = 0.0
    pads: Annotated[int, Field(ge=0, le=2)] = 0
    """QTC pads on the palmar face of this phalanx."""
    pad_at: Annotated[float, Field(gt=0, lt=1)] = 0.5
    """Where along the phalanx its pads are centred, as a fraction of its length (several
    pads share the span evenly around it)."""

    @model_validator(mode="after")
    def _limits(self) -> Link:
        if self.upper_deg <= self.lower_deg:
            raise ValueError(f"upper_deg {self.upper_deg} must exceed lower_deg {self.lower_deg}")
        # A zero axis loads in PyBullet as a joint that turns about nothing.
        if not any(self.axis):
            raise ValueError(
                f"joint {self.joint}: axis ({', '.join(f'{v:g}' for v in self.axis)}) has no "
                "direction; give the joint's turning axis, such as [0.0, 0.0, 1.0]"
            )
        return self


class Finger(_Strict):
    """A serial chain of links rooted on the palm."""

    name: str
    base_mm: Vec3
    base_rpy_deg: Vec3 = (0.0, 0.0, 0.0)
    links: list[Link] = Field(min_length=1)


class Palm(_Strict):
    """The palm: a box whose palmar face is the plane y = 0 of the hand frame."""

    size_mm: tuple[Positive, Positive, Positive] = (95.0, 20.0, 100.0)
    """Extent along x (wrist to knuckles), y (thickness), z (index side to pinky side)."""
    center_mm: Vec3 = (-45.0, -10.0, -35.0)
    mass_g: Positive = 200.0

    @model_validator(mode="after")
    def _face_at_zero(self) -> Palm:
        # Objects hang scene.palm_gap_mm out from y = 0: a face beyond it put every object
        # inside the palm ("too large for this hand"), one behind it widened every gap.
        face = self.center_mm[1] + self.size_mm[1] / 2
        if abs(face) > 1e-6:
            raise ValueError(
                f"its palmar face is at y = {face:g} mm (center_mm y {self.center_mm[1]:g} + "
                f"half of size_mm y {self.size_mm[1]:g}); allowed: y = 0, the hand frame's "
                f"palm plane (center_mm y = {-self.size_mm[1] / 2:g})"
            )
        return self


class TendonDrive(_Strict):
    """A servo horn pulling one tendon over the pulleys of several joints in series.

    Tension T = k * max(0, r_m * theta_m - sum r_j * theta_j); joint torque r_j * T minus its
    return spring k_s * theta_j + preload; the horn carries r_m * T. Distal springs stiffer
    than proximal ones make the finger close proximal joint first, then wrap.
    """

    joints: list[str] = Field(min_length=1)
    horn_mm: Positive
    pulleys_mm: list[Positive]
    stiffness_n_per_m: Positive = 6000.0
    damping_ns_per_m: NonNegative = 4.0
    spring_nm_per_rad: list[NonNegative]
    preload_nm: list[NonNegative]

    @model_validator(mode="after")
    def _lengths(self) -> TendonDrive:
        n = len(self.joints)
        for key in ("pulleys_mm", "spring_nm_per_rad", "preload_nm"):
            if len(getattr(self, key)) != n:
                raise ValueError(f"{key} needs one value per joint ({n}: {self.joints})")
        return self


class DirectDrive(_Strict):
    """A servo that sets one or more joints directly: joint_deg = ratio * (servo - zero_deg).

    Several joints with ratios describe rigidly coupled joints (exported as URDF ``<mimic>``).
    """

    joints: list[str] = Field(min_length=1)
    ratios: list[float]
    zero_deg: float = 0.0
    kp: Positive = 0.6
    """Position gain of the simulated joint's motor (PyBullet's ``positionGain``,
    dimensionless, not N*m per rad as this once said): the fraction of the position error it
    asks to remove per physics step, within its stall-torque cap. The simulated hand caps it
    at 1 (more overshoots every step), so H2's T1 ``kp = 2.0`` acts as 1.0. Only the
    simulator reads it."""

    @model_validator(mode="after")
    def _lengths(self) -> DirectDrive:
        if len(self.ratios) != len(self.joints):
            raise ValueError(f"ratios needs one value per joint ({len(self.joints)})")
        # A zero ratio never moves its joint, and the servo's torque on it (stall / ratio)
        # is infinite: the simulator held such a joint with a million N*m.
        if any(r == 0 for r in self.ratios):
            raise ValueError(
                f"ratios {self.ratios}: a ratio must not be 0 (joint degrees per servo "
                "degree; negative turns the joint the other way)"
            )
        return self


class Motor(_Strict):
    """One actuator as the operator sees it: a name, a servo, limits, sensing, threshold."""

    name: str
    finger: str
    servo: str = "MG996R"
    servos: Annotated[int, Field(ge=1, le=4)] = 1
    """Servos ganged on this motor (H2's T1 uses two, doubling its torque)."""
    min_deg: float = 0.0
    """Open-side limit (servo degrees, inside :data:`SERVO_TRAVEL_DEG`)."""
    max_deg: float = 180.0
    """Closed-side limit (servo degrees, inside :data:`SERVO_TRAVEL_DEG`)."""
    open_deg: float | None = None
    """Angle the hand opens to; defaults to min_deg."""
    sensor: str | None = None
    """Key into [sensors]; None for a motor with no current sensor (the source's thumbs)."""
    threshold_lbin: Positive | None = None
    teach_torque_lbin: Positive | None = None
    """Torque the simulated operator closes an unsensed motor to while teaching; an unsensed
    motor with none that is not ``teach_aim`` stays open (``teach --auto`` warns)."""
    teach_aim: bool = False
    """The simulated operator first points this motor's finger at the object's height (an
    abduction joint, such as H2's T2), then leaves it there while the others close."""
    tendon: TendonDrive | None = None
    direct: DirectDrive | None = None

    @model_validator(mode="after")
    def _checks(self) -> Motor:
        # Motor names are typed in --angles 'I=40,M=60' (split on ',' and '='), stored as
        # one word by the grasp store, and printed in rich tables ('[' starts markup).
        bad = [c for c in self.name if c.isspace() or c in ",=[]"]
        if not self.name or bad:
            raise ValueError(
                f"motor name {self.name!r} must be one word, without spaces or any of , = [ ] "
                "(it is typed as NAME=DEGREES in --angles)"
            )
        if (self.tendon is None) == (self.direct is None):
            raise ValueError("needs exactly one of [motor.tendon] or [motor.direct]")
        if self.max_deg <= self.min_deg:
            raise ValueError(f"max_deg {self.max_deg} must exceed min_deg {self.min_deg}")
        # A hobby servo turns through 0..180 degrees; a limit outside would let the safety
        # layer pass commands the servo cannot follow (and the pulse map extrapolate past
        # the 500..2500 us a servo accepts).
        lo, hi = SERVO_TRAVEL_DEG
        for key in ("min_deg", "max_deg"):
            value = getattr(self, key)
            if not lo <= value <= hi:
                raise ValueError(
                    f"motor {self.name}: {key} {value:g} is outside the servo's travel; "
                    f"allowed {lo:g}..{hi:g} servo degrees"
                )
        if not self.min_deg <= self.rest_deg <= self.max_deg:
            raise ValueError(f"open_deg {self.open_deg} outside [{self.min_deg}, {self.max_deg}]")
        if self.sensor is not None and self.threshold_lbin is None:
            raise ValueError("a sensed motor needs threshold_lbin")
        # The simulated operator aims by setting the joints a direct drive fixes; a tendon
        # finger's shape depends on its springs, and teach --auto refused it every time.
        if self.teach_aim and self.direct is None:
            raise ValueError(
                f"motor {self.name}: teach_aim needs a direct drive ([motor.direct], an "
                "abduction joint such as H2's T2); a tendon motor cannot be aimed"
            )
        return self

    @property
    def rest_deg(self) -> float:
        return self.min_deg if self.open_deg is None else self.open_deg

    @property
    def joints(self) -> list[str]:
        drive = self.tendon if self.tendon is not None else self.direct
        assert drive is not None
        return list(drive.joints)

    @property
    def threshold_nm(self) -> float | None:
        return None if self.threshold_lbin is None else lbin_to_nm(self.threshold_lbin)


class Schedule(_Strict):
    """When each motor starts its cubic, and how long the cubic lasts (s)."""

    t_f_s: Positive = 5.0
    start_s: dict[str, NonNegative]


class Control(_Strict):
    """Control-loop settings shared by every controller and backend."""

    rate_hz: Positive = 50.0
    physics_hz: Positive = 250.0
    """Simulator step rate; a whole multiple of rate_hz."""
    solver_iterations: Annotated[int, Field(ge=1, le=500)] = 100
    """Simulator contact-solver iterations per step, every step (Bullet's early exit on a small
    residual is not used: where it stops depends on the last digits of the state, so a grasp
    over the serial emulator's 1 us pulses no longer matched the same grasp in-process).
    Fewer leave a squeezed object's contacts unconverged: at 20 a grasped C22 had fingers
    1.2 mm inside it and a 10 g ball was pushed out of the hand (docs/simulation.md)."""
    stage2_step_deg: Positive = 0.5
    filter_samples: Annotated[int, Field(ge=1, le=50)] = 3
    confirm_samples: Annotated[int, Field(ge=1, le=50)] = 3
    inrush_ignore_s: NonNegative = 0.06
    settle_s: NonNegative = 0.3
    reopen_faulty: bool = True

    @model_validator(mode="after")
    def _whole_substeps(self) -> Control:
        # The simulator advances round(physics_hz / rate_hz) steps of 1 / physics_hz per
        # control period: any other ratio makes simulated time drift from the controller's.
        ratio = self.physics_hz / self.rate_hz
        if ratio < 1 or abs(ratio - round(ratio)) > 1e-9 * ratio:
            raise ValueError(
                f"physics_hz {self.physics_hz:g} must be a whole multiple of rate_hz "
                f"{self.rate_hz:g} (e.g. {5 * self.rate_hz:g})"
            )
        return self


class Safety(_Strict):
    """Limits the safety layer enforces on every command, whatever sent it."""

    torque_cutoff_lbin: Positive = 6.0
    """Estimated torque above which a motor may not close further."""
    stall_release_s: Positive = 0.25
    """A motor drawing stall-level current this long is released (opened)."""
    max_step_deg: Positive = 30.0
    """Largest change of one motor's command in one control period."""


class Dimensions(_Strict):
    """The hand's graspable range, used for normalisation (source: D_h, L_h)."""

    D_h_in: Positive = 3.70
    L_h_in: Positive = 3.75
    min_diameter_mm: Positive = 28.5
    max_height_in: Positive = 5.0
    """Largest object height H the hand can be asked to grasp at (from the index, downwards)."""

    @model_validator(mode="after")
    def _graspable_range(self) -> Dimensions:
        # Objects are refused below min_diameter_mm and above D_h: with the two crossed,
        # every object was refused at grasp time, one way or the other.
        d_h_mm = in_to_m(self.D_h_in) * 1e3
        if self.min_diameter_mm >= d_h_mm:
            raise ValueError(
                f"min_diameter_mm {self.min_diameter_mm:g} must be below D_h_in "
                f"{self.D_h_in:g} ({d_h_mm:.1f} mm), the largest graspable diameter"
            )
        return self


class Scene(_Strict):
    """Where the simulated operator hangs an object relative to the hand frame."""

    object_x_mm: float = -30.0
    """x of the object's axis; y is set so the object just clears the palm."""
    palm_gap_mm: NonNegative = 3.0
    default_mass_g: Positive = 80.0
    default_friction: Positive = 0.8

    def mass_kg(self, *given: float | None) -> float:
        """The mass an object is hung with (kg): the first of ``given`` that is set (a
        command's --mass, then the object's own), else the scene's default."""
        return next((m for m in given if m is not None), self.default_mass_g / 1000.0)


class UrdfSource(_Strict):
    """Drive a hand we did not design: an existing URDF whose joints the motors map onto."""

    path: str
    base_link: str | None = None


class HandProfile(_Strict):
    """A complete hand. Load with :func:`load_profile`."""

    name: str
    description: str = ""
    dimensions: Dimensions = Field(default_factory=Dimensions)
    schedule: Schedule
    control: Control = Field(default_factory=Control)
    safety: Safety = Field(default_factory=Safety)
    scene: Scene = Field(default_factory=Scene)
    servos: dict[str, ServoModel] = Field(default_factory=lambda: {"MG996R": ServoModel()})
    sensors: dict[str, CurrentSensorModel] = Field(default_factory=dict)
    pads: PadModel = Field(default_factory=PadModel)
    palm: Palm = Field(default_factory=Palm)
    fingers: list[Finger] = Field(default_factory=list, alias="finger")
    motors: list[Motor] = Field(min_length=1, alias="motor")
    urdf: UrdfSource | None = None

    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)

    @model_validator(mode="after")
    def _cross_checks(self) -> HandProfile:
        # The name is printed in one-line reports and rich tables ('[' starts markup there).
        if not self.name.strip() or any(c in "[]" or not c.isprintable() for c in self.name):
            raise ValueError(
                f"name {self.name!r} must be non-empty printable text without '[' or ']'"
            )
        names = [m.name for m in self.motors]
        # --angles matches motor names case-insensitively, so 'T' and 't' would be one motor.
        if len({n.casefold() for n in names}) != len(names):
            raise ValueError(f"motor names repeat (ignoring case): {names}")
        cutoff = self.safety.torque_cutoff_lbin
        # Joint names become URDF joint and link names, which must be unique in the robot.
        all_joints = [link.joint for f in self.fingers for link in f.links]
        twice = sorted({j for j in all_joints if all_joints.count(j) > 1})
        if twice:
            raise ValueError(f"joint names {twice} appear more than once in [[finger]] links")
        finger_names = [f.name for f in self.fingers]
        if len(set(finger_names)) != len(finger_names):
            raise ValueError(f"finger names repeat: {finger_names}")
        joints = set(all_joints)
        fingers = set(finger_names)
        if self.urdf is None and not self.fingers:
            raise ValueError("a profile needs [[fingers]] geometry or a [urdf] source")
        aimed = [m.name for m in self.motors if m.teach_aim]
        if aimed and self.urdf is not None:
            # The operator aims on the profile's [[finger]] links; a [urdf] hand has none.
            raise ValueError(
                f"motors {aimed}: teach_aim needs the profile's [[finger]] geometry, and a "
                "[urdf] hand has none; give them teach_torque_lbin instead"
            )
        used: set[str] = set()
        for m in self.motors:
            if m.servo not in self.servos:
                raise ValueError(
                    f"motor {m.name}: servo {m.servo!r} not in [servos]; allowed: "
                    f"{', '.join(self.servos) or 'none (add a [servos.NAME] table)'}"
                )
            if m.sensor is not None and m.sensor not in self.sensors:
                raise ValueError(
                    f"motor {m.name}: sensor {m.sensor!r} not in [sensors]; allowed: "
                    f"{', '.join(self.sensors) or 'none (add a [sensors.NAME] table)'}"
                )
            if m.sensor is not None:
                cal = self.current_calibration(m.name)
                assert cal is not None  # a sensed motor
                blind = self.sensing_blind_spot(m.name, cal)
                if blind is not None:
                    raise ValueError(f"motor {m.name}: sensor {m.sensor}'s calibration: {blind}")
            # A torque the motor cannot reach: the safety layer stops it at the cut-off, and
            # its servos stall below their stall torque, so the controller would close it to
            # its limit every time and report a faulty activation.
            stall = self.servos[m.servo].stall_torque_lbin * m.servos
            for key in ("threshold_lbin", "teach_torque_lbin"):
                value = getattr(m, key)
                if value is None:
                    continue
                if value >= cutoff:
                    raise ValueError(
                        f"motor {m.name}: {key} {value:g} must be below "
                        f"safety.torque_cutoff_lbin {cutoff:g}"
                    )
                if value >= stall:
                    raise ValueError(
                        f"motor {m.name}: {key} {value:g} must be below the stall torque of "
                        f"its servo{'s' if m.servos > 1 else ''} ({m.servos} x {m.servo} "
                        f"stall_torque_lbin = {stall:g})"
                    )
            if self.urdf is None:
                if m.finger not in fingers:
                    raise ValueError(
                        f"motor {m.name}: finger {m.finger!r} not in {sorted(fingers)}"
                    )
                missing = [j for j in m.joints if j not in joints]
                if missing:
                    # The motor's own finger's joints: what it most likely meant.
                    has = [lk.joint for f in self.fingers if f.name == m.finger for lk in f.links]
                    raise ValueError(
                        f"motor {m.name}: joints {missing} not in the fingers; finger "
                        f"{m.finger} has {', '.join(has)}"
                    )
                # A finger's motors share its contacts and the operator aims a motor's
                # finger: a motor naming another finger than its joints' took that one's.
                own = {lk.joint for f in self.fingers if f.name == m.finger for lk in f.links}
                if not own.intersection(m.joints):
                    on = sorted(
                        {f.name for f in self.fingers for lk in f.links if lk.joint in m.joints}
                    )
                    raise ValueError(
                        f"motor {m.name}: none of its joints {m.joints} is on its finger "
                        f"{m.finger!r} (they are on {', '.join(on)}); allowed: the finger "
                        "whose links hold its joints"
                    )
                if m.direct is not None:
                    self._check_direct_range(m, m.direct)
            clash = used.intersection(m.joints)
            if clash:
                raise ValueError(f"motor {m.name}: joints {sorted(clash)} driven twice")
            used.update(m.joints)
        unknown = set(self.schedule.start_s) - set(names)
        if unknown:
            raise ValueError(
                f"schedule.start_s names unknown motors {sorted(unknown)}; motors: "
                f"{', '.join(names)} (names match in their case)"
            )
        missing_start = [n for n in names if n not in self.schedule.start_s]
        if missing_start:
            raise ValueError(f"schedule.start_s misses motors {missing_start}")
        return self

    def _check_direct_range(self, m: Motor, drive: DirectDrive) -> None:
        """Refuse a direct drive whose servo range turns a joint past the joint's limits.

        A rigid drive cannot turn a joint further than its stop: the servo would stall
        against it at full current, and the thumbs' servos have no sensor the safety layer
        could release them by. Degrees; a hair of slack for limits typed in another unit.
        """
        links = {lk.joint: lk for f in self.fingers for lk in f.links}
        for joint, ratio in zip(drive.joints, drive.ratios, strict=True):
            ends = sorted(ratio * (a - drive.zero_deg) for a in (m.min_deg, m.max_deg))
            link = links[joint]
            slack = 1e-6 * max(1.0, link.upper_deg - link.lower_deg)
            if ends[0] < link.lower_deg - slack or ends[1] > link.upper_deg + slack:
                raise ValueError(
                    f"motor {m.name}: servo {m.min_deg:g}..{m.max_deg:g} deg turns joint "
                    f"{joint} over {ends[0]:g}..{ends[1]:g} deg (ratio {ratio:g}, zero_deg "
                    f"{drive.zero_deg:g}), past its limits {link.lower_deg:g}..{link.upper_deg:g}"
                    " deg; allowed: min_deg, max_deg, zero_deg and ratios that keep the joint "
                    "inside lower_deg..upper_deg (joint = ratio x (servo - zero_deg))"
                )

    # -- convenience -------------------------------------------------------------------
    @cached_property
    def motor_map(self) -> dict[str, Motor]:
        return {m.name: m for m in self.motors}

    @property
    def motor_names(self) -> list[str]:
        return [m.name for m in self.motors]

    def motor(self, name: str) -> Motor:
        from handctl.errors import CommandError

        try:
            return self.motor_map[name]
        except KeyError:
            allowed = ", ".join(self.motor_names)
            raise CommandError(
                f"unknown motor {name!r} for hand {self.name}; motors: {allowed}"
            ) from None

    @property
    def untaught_motors(self) -> list[str]:
        """Motors the simulated operator (``teach --auto``) leaves open: no current sensor
        to close them to a threshold, no ``teach_torque_lbin`` and not ``teach_aim``."""
        return [
            m.name
            for m in self.motors
            if m.sensor is None and m.teach_torque_lbin is None and not m.teach_aim
        ]

    def untaught_warning(self) -> str | None:
        """One line saying which motors ``teach --auto`` leaves open and how to teach them,
        or None when it closes or aims every motor."""
        names = self.untaught_motors
        if not names:
            return None
        many = len(names) > 1
        it = "them" if many else "it"
        return (
            f"hand {self.name}: motor{'s' if many else ''} {', '.join(names)} "
            f"{'have' if many else 'has'} no current sensor, teach_torque_lbin or teach_aim, "
            f"so the simulated operator leaves {it} open in every taught pattern; give "
            f"teach_torque_lbin (the torque to close {it} to) in the profile to teach {it}"
        )

    def _idle_safety_warnings(self) -> list[str]:
        """Safety settings that load but never act: a stall release slower than the longest
        grasp the runner allows, a step limit wider than every motor's range; and a step
        limit so narrow that it slows the schedule itself."""
        import inspect

        from handctl.control.runner import run_grasp

        out = []
        # The runner's own default, as _over_time_limit reads it.
        limit_s = float(inspect.signature(run_grasp).parameters["max_time_s"].default)
        release = self.safety.stall_release_s
        if release >= limit_s:
            out.append(
                f"safety: stall_release_s {release:g} is at least the {limit_s:g} s a grasp "
                "may last: a stalled servo would stay powered for the whole grasp (H1 and H2 "
                "use 0.25 s)"
            )
        widest = max(m.max_deg - m.min_deg for m in self.motors)
        step = self.safety.max_step_deg
        if step >= widest:
            out.append(
                f"safety: max_step_deg {step:g} is at least the widest motor range "
                f"({widest:g} deg): one command can swing any motor end to end (H1 and H2 use 30)"
            )
        # The cubic theta0 + 3 d t^2/t_f^2 - 2 d t^3/t_f^3 moves fastest mid-way, at
        # 1.5 d / t_f deg/s: a step limit below what it (or stage 2) asks per period makes
        # the safety layer trail every close, so motors reach their targets after the
        # schedule says (the thumb no longer first) and the grasp's time bound no longer holds.
        period = 1.0 / self.control.rate_hz
        cubic = 1.5 * widest / self.schedule.t_f_s * period
        asked = max(cubic, self.control.stage2_step_deg)
        if step < asked:
            out.append(
                f"safety: max_step_deg {step:g} is below the {asked:.3g} deg per period the "
                f"controllers ask (the cubic over {widest:g} deg in t_f_s "
                f"{self.schedule.t_f_s:g} at rate_hz {self.control.rate_hz:g}: {cubic:.3g}; "
                f"control.stage2_step_deg {self.control.stage2_step_deg:g}): every close "
                "trails its schedule (H1 and H2 use 30)"
            )
        return out

    def warnings(self) -> list[str]:
        """What loads but is likely a mistake in a profile (``profile validate`` says it):
        motors ``teach --auto`` leaves open; a sensed motor whose sensor's default
        calibration assumes another servo than it has (its torque reads wrong until
        ``calibrate current``); a threshold on a motor without a current sensor (used only
        if a backend reports that motor's torque itself, as a smart servo may); a file that
        extends another and keeps its description (``profile list`` and ``show`` would call
        the changed hand by its base's words, "source hand H2"); a safety table whose stall
        release or step limit can never act, or a step limit below what the schedule asks per
        period (a user's own choice, so not refused: the torque cut-off, which they back up,
        is checked at load); a servo whose stall current its own torque line does not draw
        (:meth:`_stall_current_warnings`)."""
        out = [w] if (w := self.untaught_warning()) is not None else []
        out += self._idle_safety_warnings()
        if self.source_path is not None and self.source_path.is_file():
            own = _read_toml(self.source_path)
            if "extends" in own and "description" not in own:
                out.append(
                    f"description {self.description!r} is the one of extends "
                    f'{own["extends"]!r}; give this hand its own (description = "...")'
                )
        for m in self.motors:
            if m.sensor is None:
                if m.threshold_lbin is not None:
                    out.append(
                        f"motor {m.name}: threshold_lbin {m.threshold_lbin:g} with no sensor is "
                        "used only by a backend that reports this motor's torque itself"
                    )
                continue
            servo, cal = self.servos[m.servo], self.sensors[m.sensor].calibration
            if not (
                math.isclose(servo.no_load_current_a, cal.no_load_current_a, rel_tol=0.02)
                and math.isclose(servo.torque_lbin_per_a, cal.torque_lbin_per_a, rel_tol=0.02)
            ):
                out.append(
                    f"motor {m.name}: sensor {m.sensor}'s calibration assumes "
                    f"{cal.no_load_current_a:g} A no-load and {cal.torque_lbin_per_a:g} lb-in/A, "
                    f"its servo {m.servo} has {servo.no_load_current_a:g} A and "
                    f"{servo.torque_lbin_per_a:g} lb-in/A: its torque reads "
                    f"{cal.torque_lbin_per_a / servo.torque_lbin_per_a:.0%} of the load until "
                    "`handctl calibrate current` (or give the sensor a matching calibration)"
                )
        out += self._stall_current_warnings()
        return out

    def _stall_current_warnings(self) -> list[str]:
        """Servos of sensed motors whose ``stall_current_a`` disagrees with their torque line.

        The simulated servo (and the emulator's) draws ``no_load + load / torque_lbin_per_a``
        with the load capped at its stall torque; it never reads ``stall_current_a``, which
        only the safety layer's stall release does (at :data:`STALL_FRACTION` of it). Above
        the torque line's top the release never acts in simulation; well below it, it
        releases a servo far short of stalling."""
        out = []
        used = sorted({m.servo for m in self.motors if m.sensor is not None})
        for name in used:
            servo = self.servos[name]
            top_a = servo.no_load_current_a + servo.stall_torque_lbin / servo.torque_lbin_per_a
            rated = servo.stall_current_a
            if abs(top_a - rated) <= STALL_CURRENT_TOLERANCE * rated:
                continue
            mark = STALL_FRACTION * rated
            if mark >= top_a:
                effect = "never acts there"
            else:
                at_lbin = (mark - servo.no_load_current_a) * servo.torque_lbin_per_a
                effect = (
                    f"acts at {max(at_lbin, 0.0):.3g} lb-in, "
                    f"{max(at_lbin, 0.0) / servo.stall_torque_lbin:.0%} of the stall torque"
                )
            out.append(
                f"servo {name}: stall_current_a {rated:g} A, but its torque line draws "
                f"{top_a:.3g} A at its stall torque (no_load_current_a "
                f"{servo.no_load_current_a:g} + stall_torque_lbin {servo.stall_torque_lbin:g} "
                f"/ torque_lbin_per_a {servo.torque_lbin_per_a:g}), as the simulated hand "
                f"does: the stall release, at {STALL_FRACTION:.0%} of stall_current_a "
                f"({mark:.3g} A), {effect}; make the three agree"
            )
        return out

    def current_calibration(self, name: str) -> CurrentCalibration | None:
        """How motor ``name``'s current reading becomes torque when nothing was measured on
        the hand: its sensor's ``calibration``, with the no-load current once per servo of
        the motor. None for a motor with no current sensor.

        A sensor on ganged servos reads their summed supply current: n * no-load plus the
        shared load over one servo's torque constant. Taking one servo's no-load current off
        read two idle MG996Rs as 3.7 lb-in, above any threshold, so the finger never closed.
        """
        m = self.motor(name)
        if m.sensor is None:
            return None
        cal = self.sensors[m.sensor].calibration
        if m.servos == 1:
            return cal
        return cal.model_copy(update={"no_load_current_a": cal.no_load_current_a * m.servos})

    def sensing_blind_spot(self, name: str, cal: CurrentGains) -> str | None:
        """Why, with current calibration ``cal``, the torque cut-off or the stall release
        could never act on sensed motor ``name``; None when both can.

        The safety layer sees a motor only through this calibration: it reads the sensor's
        volts as amps (``(v - zero_v) / sensitivity_v_per_a``, the stall release compares
        those with :data:`STALL_FRACTION` of the servos' stall current) and amps as torque
        (``(amps - no_load_current_a) * torque_lbin_per_a``, the cut-off compares that with
        ``safety.torque_cutoff_lbin``). A calibration whose gain is far from the datasheet's,
        whose ADC range ends below a stall, or which reads a stalled servo below the cut-off
        leaves a finger squeezing at full servo force with nothing to stop it.
        """
        m = self.motor(name)
        assert m.sensor is not None
        part = self.sensors[m.sensor]
        ratio = cal.sensitivity_v_per_a / part.sensitivity_v_per_a
        lo, hi = SENSOR_GAIN_RATIO
        if not lo <= ratio <= hi:
            return (
                f"sensitivity_v_per_a {cal.sensitivity_v_per_a:g} is {ratio:.3g} times the "
                f"{part.model}'s {part.sensitivity_v_per_a:g} V/A; allowed {lo:g} to {hi:g} "
                "times (it would read every current, and the torque cut-off and stall "
                "release with it, that far off)"
            )
        stall_a = self.servos[m.servo].stall_current_a * m.servos
        detect_a = STALL_FRACTION * stall_a
        top_a = (part.adc_vref_v - cal.zero_v) / cal.sensitivity_v_per_a
        if top_a < detect_a:
            return (
                f"zero_v {cal.zero_v:g} reads at most {top_a:.2f} A at the ADC's "
                f"{part.adc_vref_v:g} V, below the {detect_a:.3g} A that marks a stall of its "
                f"servo{'s' if m.servos > 1 else ''}, so the stall release could never act; "
                f"allowed zero_v up to {part.adc_vref_v - detect_a * cal.sensitivity_v_per_a:.3g} V"
            )
        cutoff = self.safety.torque_cutoff_lbin
        stalled_lbin = (min(top_a, stall_a) - cal.no_load_current_a) * cal.torque_lbin_per_a
        if stalled_lbin < cutoff:
            return (
                f"no_load_current_a {cal.no_load_current_a:g} and torque_lbin_per_a "
                f"{cal.torque_lbin_per_a:g} read its servo{'s' if m.servos > 1 else ''} at "
                f"stall ({min(top_a, stall_a):.3g} A) as {stalled_lbin:.3g} lb-in, below "
                f"safety.torque_cutoff_lbin {cutoff:g}, so the cut-off could never act; "
                "allowed: (stall current - no_load_current_a) x torque_lbin_per_a at least "
                "the cut-off"
            )
        return None

    @property
    def D_h_m(self) -> float:
        return in_to_m(self.dimensions.D_h_in)

    @property
    def L_h_m(self) -> float:
        return in_to_m(self.dimensions.L_h_in)

    @cached_property
    def digest(self) -> str:
        """SHA-256 of the canonical profile content (ties models, grasps, results and the
        simulator's data to it)."""
        blob = json.dumps(self.model_dump(mode="json", by_alias=True), sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()

    @cached_property
    def hardware_digest(self) -> str:
        """SHA-256 of the profile without its simulator-only settings
        (:data:`SIMULATOR_ONLY`): what ties a real hand's calibration file to the profile.
        Tuning the simulator (its step rate, its contact solver) does not change the
        servos, sensors or thresholds a calibration measured."""
        data = self.model_dump(mode="json", by_alias=True)
        for table, key in SIMULATOR_ONLY:
            data.get(table, {}).pop(key, None)
        blob = json.dumps(data, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()

    source_path: Path | None = Field(default=None, exclude=True)
    """The file this profile was loaded from (not part of the digest)."""


SIMULATOR_ONLY: tuple[tuple[str, str], ...] = (
    ("control", "physics_hz"),
    ("control", "solver_iterations"),
)
"""Profile settings only the simulated hand reads ((table, key)): left out of
:attr:`HandProfile.hardware_digest`."""


# ---------------------------------------------------------------------------------------
PROFILE_DIR = Path(__file__).resolve().parent / "data" / "profiles"


def builtin_profiles() -> dict[str, Path]:
    """Profiles shipped with handctl, by name."""
    if not PROFILE_DIR.is_dir():
        return {}
    return {p.stem: p for p in sorted(PROFILE_DIR.glob("*.toml"))}


def _model_at(loc: tuple[int | str, ...]) -> type[BaseModel] | None:
    """The profile table (model class) that holds the key at ``loc``, or None."""
    model: type[BaseModel] = HandProfile
    parts = iter(loc[:-1])
    for part in parts:
        if isinstance(part, int):
            continue  # a list index: the same model's items
        fields = {f.alias or n: f for n, f in model.model_fields.items()}
        field = fields.get(part) or model.model_fields.get(part)
        found = None if field is None else _model_in(field.annotation)
        if field is None or found is None:
            return None
        if get_origin(field.annotation) is dict:
            next(parts, None)  # the table's own name, such as servos.MG996R
        model = found
    return model


def _model_in(annotation: Any) -> type[BaseModel] | None:
    """The model class inside ``annotation`` (``list[Link]``, ``Motor | None``, ...)."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in get_args(annotation):
        found = _model_in(arg)
        if found is not None:
            return found
    return None


def _allowed_keys(loc: tuple[int | str, ...]) -> str:
    """' (did you mean 'x'?); allowed: a, b' for an unknown key at ``loc`` (as batch plans)."""
    model = _model_at(loc)
    if model is None:
        return ""
    keys = [f.alias or n for n, f in model.model_fields.items() if n != "source_path"]
    close = difflib.get_close_matches(str(loc[-1]), keys, n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    return f"{hint}; allowed: {', '.join(keys)}"


def _entry_name(data: dict[str, Any], table: str, index: int) -> str | None:
    """The ``name`` of ``data[table][index]`` (a [[motor]] or [[finger]] entry), if it has one."""
    entries = data.get(table)
    if isinstance(entries, list) and 0 <= index < len(entries):
        entry = entries[index]
        if isinstance(entry, dict) and isinstance(entry.get("name"), str):
            return entry["name"]
    return None


def _format_validation(path: Path, err: ValidationError, data: dict[str, Any]) -> str:
    # An unknown key first: a typo'd key also leaves its real key missing, and "field
    # required" for the real one would hide the typo.
    errors = sorted(err.errors(), key=lambda e: e["type"] != "extra_forbidden")
    first = errors[0]
    msg = first["msg"].removeprefix("Value error, ")
    parts = [str(p) for p in first["loc"]]
    loc = ".".join(parts) or "(top level)"
    if len(parts) >= 2 and parts[0] in ("motor", "finger") and parts[1].isdigit():
        # "motor.8.finger" counts entries of the merged profile (an extending file's own
        # [[motor]] entries are not numbered so); the name says which entry it is (not where
        # the message names it already: "motor I: ...", "motor name 'I=1' ...").
        name = _entry_name(data, parts[0], int(parts[1]))
        if name is not None and f"{parts[0]} {name}:" not in msg and repr(name) not in msg:
            loc += f" ({parts[0]} {name})"
    if first["type"] == "extra_forbidden":
        msg = "unknown key" + _allowed_keys(first["loc"])
    elif first["type"] not in ("missing", "value_error") and not isinstance(
        first.get("input"), dict | list
    ):
        msg += f", got {first.get('input')!r}"
    more = f" (and {err.error_count() - 1} more)" if err.error_count() > 1 else ""
    return f"{path}: {loc}: {msg}{more}"


def _over_time_limit(profile: HandProfile) -> str | None:
    """Why a grasp or a teach run on ``profile`` could outlast the grasp runner's limit.

    The durations are the controllers' own upper bounds (what their progress bars use): an
    open-loop grasp (every grasp lasts at least that long), an event-based grasp whose
    active fingers all meet nothing (stage 2 then closes them to their limits) and an
    automatic teach run (every motor jogged closed in turn). None when all fit.
    """
    # Imported here: the controllers import this module.
    import inspect

    from handctl.control.controllers import (
        AutoTeachController,
        EventBasedController,
        OpenLoopController,
    )
    from handctl.control.plan import GraspPlan
    from handctl.control.runner import run_grasp

    # The runner's own default, so the check cannot drift from the limit grasps run under.
    limit = float(inspect.signature(run_grasp).parameters["max_time_s"].default)
    plan = GraspPlan.from_targets(profile, {}, active=profile.motor_names, source="check")
    schedule, control = profile.schedule, profile.control
    last = max(schedule.start_s.values())
    every = OpenLoopController(profile, plan).expected_duration_s
    if every > limit:
        return (
            f"schedule: every grasp takes {every:.1f} s (the last motor starts at {last:g} s, "
            f"its cubic lasts t_f_s {schedule.t_f_s:g} s, then control.settle_s "
            f"{control.settle_s:g} s), more than the grasp runner's limit of {limit:g} s"
        )
    worst = EventBasedController(profile, plan).expected_duration_s
    if worst > limit:
        return (
            f"an event-based grasp takes up to {worst:.1f} s: {every:.1f} s of schedule and "
            f"settling (schedule.start_s, t_f_s, control.settle_s), then {worst - every:.1f} s "
            "for stage 2 to close a finger that meets nothing to its max_deg "
            f"(control.stage2_step_deg {control.stage2_step_deg:g} deg per period at rate_hz "
            f"{control.rate_hz:g}); the grasp runner's limit is {limit:g} s"
        )
    teach = AutoTeachController(profile)
    if teach.expected_duration_s > limit:
        return (
            f"control.rate_hz {control.rate_hz:g}: teaching takes up to "
            f"{teach.expected_duration_s:.1f} s (each taught motor is jogged "
            f"{teach.step_deg:g} deg per period from open to max_deg, one after another), "
            f"more than the grasp runner's limit of {limit:g} s"
        )
    return None


def _read_toml(path: Path) -> dict[str, Any]:
    """The parsed TOML of one profile file; ProfileError (one line) if it cannot be read."""
    try:
        # TOML is UTF-8 whatever the platform's locale; a byte-order mark (Windows editors
        # write one) was read as an invalid statement at line 1.
        return tomllib.loads(path.read_text(encoding="utf-8-sig"))
    except FileNotFoundError:
        raise ProfileError(f"profile file {path} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise ProfileError(f"{path}: not valid TOML: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ProfileError(f"{path}: cannot read: {exc}") from None


def _merge(base: Any, over: Any) -> Any:
    """``over`` deep-merged onto ``base``: tables key by key, and arrays of named tables
    (``[[finger]]``, ``[[motor]]``) item by ``name`` (a new name is appended); any other
    value of ``over`` replaces the base's."""
    if isinstance(base, dict) and isinstance(over, dict):
        out = dict(base)
        for key, value in over.items():
            out[key] = _merge(base[key], value) if key in base else value
        return out
    named = (
        isinstance(base, list)
        and isinstance(over, list)
        and all(isinstance(i, dict) and isinstance(i.get("name"), str) for i in base + over)
    )
    if named:
        merged = list(base)
        index = {item["name"]: i for i, item in enumerate(base)}
        for item in over:
            if item["name"] in index:
                merged[index[item["name"]]] = _merge(base[index[item["name"]]], item)
            else:
                merged.append(item)
        return merged
    return over


def _base_path(ref: object, path: Path) -> Path:
    """The file ``extends = ref`` in ``path`` names: a built-in, or a path relative to it."""
    builtins = builtin_profiles()
    if not isinstance(ref, str) or not ref.strip():
        raise ProfileError(
            f"{path}: extends: give a built-in profile name ({', '.join(builtins)}) or the "
            f"path of a profile .toml, got {ref!r}"
        )
    if ref in builtins:
        return builtins[ref]
    base = Path(ref).expanduser()
    base = base if base.is_absolute() else path.parent / base
    if base.suffix == ".toml" or "/" in ref or base.exists():
        return base
    raise ProfileError(
        f"{path}: extends {ref!r}: unknown hand; built-in profiles: {', '.join(builtins)} "
        "(or the path of a profile .toml, relative to this file)"
    )


def _resolve_extends(path: Path, chain: tuple[Path, ...] = ()) -> dict[str, Any]:
    """The parsed profile at ``path`` with its ``extends`` chain merged under it."""
    resolved = path.resolve()
    if resolved in chain:
        names = " -> ".join(str(p) for p in (*chain, resolved))
        raise ProfileError(f"{chain[0]}: extends makes a cycle: {names}")
    data = _read_toml(path)
    if "extends" not in data:
        return data
    ref = data.pop("extends")
    base_file = _base_path(ref, path)
    # A profile that extends another is another hand: it must say which (reports, grasp
    # stores and models name hands), or it would pass for its base under the base's name.
    if "name" not in data:
        raise ProfileError(f"{path}: extends {ref!r} needs a name of its own (name = ...)")
    base = _resolve_extends(base_file, (*chain, resolved))
    # In any case: grasp stores and networks match hand names case-insensitively.
    if (
        isinstance(data["name"], str)
        and data["name"].casefold() == str(base.get("name")).casefold()
    ):
        raise ProfileError(
            f"{path}: name {data['name']!r} is its base's (extends {ref!r}); a changed hand "
            "needs a name of its own"
        )
    urdf = base.get("urdf")
    if isinstance(urdf, dict) and isinstance(urdf.get("path"), str):
        # The base's URDF path is relative to the base file; keep it pointing there.
        target = Path(urdf["path"])
        if not target.is_absolute():
            rel = os.path.relpath(base_file.parent.resolve() / target, path.parent.resolve())
            base = {**base, "urdf": {**urdf, "path": rel}}
    for table in ("motor", "finger"):
        # Entries merge onto the base's by name, each onto the base's own entry: a second
        # entry of one name silently replaced the first's values.
        entries = data.get(table)
        given: list[object] = (
            [e.get("name") for e in entries if isinstance(e, dict)]
            if isinstance(entries, list)
            else []
        )
        twice = next(
            (n for i, n in enumerate(given) if isinstance(n, str) and n in given[:i]), None
        )
        if twice is not None:
            raise ProfileError(
                f"{path}: [[{table}]] name {twice!r} is listed twice; allowed: one entry per "
                f"{table}, holding every value to change"
            )
    merged = _merge(base, data)
    assert isinstance(merged, dict)
    return merged


def load_profile_file(path: Path) -> HandProfile:
    """Load and validate one profile file; errors name the file and the key.

    A file with ``extends = "H2"`` (a built-in name, or a profile path relative to the file)
    is that profile with the file's own values merged over it (see :func:`_merge`).
    """
    data = _resolve_extends(path)
    data.pop("source_path", None)
    try:
        # Strict, from JSON: TOML arrays still fill the tuples (as JSON arrays do), but a
        # string is not a number nor "yes" a boolean (threshold_lbin = "1.43" and
        # reopen_faulty = "yes" loaded as 1.43 and True), as a batch plan's values are not
        # converted either. default=str: a TOML date reads as its text (a number key
        # refuses it).
        profile = HandProfile.model_validate_json(json.dumps(data, default=str), strict=True)
    except ValidationError as exc:
        raise ProfileError(_format_validation(path, exc, data)) from None
    too_long = _over_time_limit(profile)
    if too_long is not None:
        raise ProfileError(f"{path}: {too_long}")
    object.__setattr__(profile, "source_path", path.resolve())
    return profile


def load_profile(name_or_path: str | Path) -> HandProfile:
    """Load a built-in profile by name (``H2``, in any case) or any profile file by path."""
    text = str(name_or_path)
    builtins = builtin_profiles()
    if not text.strip():
        # Path("") is the working directory: an empty --hand read as "." is a directory.
        raise ProfileError(
            f"hand {text!r} is empty; built-in profiles: {', '.join(builtins) or 'none'} "
            "(or give the path of a profile .toml)"
        )
    if text in builtins:
        return load_profile_file(builtins[text])
    path = Path(text)
    if path.suffix == ".toml" or path.exists() or "/" in text:
        return load_profile_file(path)
    # In any case, as stores and networks match hand names (and --object takes ids): 'h2'
    # was "unknown hand". A file of that name (above) is still read as the file.
    folded = {name.lower(): name for name in builtins}
    if text.strip().lower() in folded:
        return load_profile_file(builtins[folded[text.strip().lower()]])
    raise ProfileError(
        f"unknown hand {text!r}; built-in profiles: {', '.join(builtins) or 'none'} "
        "(or give the path of a profile .toml)"
    )
