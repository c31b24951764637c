"""The three calibration procedures, as library calls (``handctl calibrate`` is thin over them).

* :func:`measure_current`: with every servo unpowered (pulses off: the one command that moves
  nothing, so it needs no guard) the sensors read their zero; powered and holding the open
  hand, with nothing to push against, they read the no-load current (refused when above what
  the profile's servo idles at, as a finger pushing on something would read). The gain is the
  datasheet's, or comes from a known current (measured with a meter on the idle servo).
* :func:`thresholds_from_store`: mean and spread of the final torque of each sensed motor over
  the taught grasps in a grasp store where it was active (as the source's Table 5.1 was made
  from 112 grasps), leaving out grasps the simulated hand taught unless asked
  (:func:`threshold_summary` also says how many grasps it took and left out).
* :func:`servo_ranges`: the pulse width at each motor's open and closed limits, from what the
  operator found jogging the servo to them (default: the standard 180 degree map).

Before all three, :func:`check_hand` looks at a newly wired hand without moving it: what
answers on the port, and whether each current sensor and pad reads as a live, idle one.
"""

from __future__ import annotations

import contextlib
import math
import re
import statistics
from collections import Counter
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from handctl.calibration.model import (
    MIN_SPAN_US,
    PULSE_LIMITS_US,
    CalibrationError,
    CurrentCal,
    ServoRange,
    ThresholdStat,
    in_pulse_limits,
)
from handctl.profile import SENSOR_GAIN_RATIO, HandProfile
from handctl.units import decimal_comma_hint, nm_to_lbin

if TYPE_CHECKING:
    from handctl.hardware.serial.backend import SerialHand


PULSE_DECIMALS = 2
"""Servo-map pulse widths are written to 0.01 us: finer than any servo takes (the firmware
sends whole microseconds, a Maestro quarter-microseconds, which 0.01 us holds exactly), and
short enough to read and edit in the file (the standard map's 1666.6666666666667 us at 105
deg is written 1666.67)."""

GAIN_FIT_RATIO = SENSOR_GAIN_RATIO
"""A fitted sensor gain (``--known-current``) must be within these factors of the profile's
sensor datasheet gain. A Hall part keeps its datasheet gain to a few percent (the ACS712 5 A
part 180..190 mV/A, ratiometric to a 5 V +-5 % supply), so this leaves room for an idle
current that wandered between the meter and the measurement, while a current off by a
factor of two (one servo's given for a ganged pair, or a pair's for one servo) is refused."""


SETTLE_MARGIN_S = 0.25
"""Time (s) :func:`settle_s` allows past the slowest servo's travel, for it to come to rest
inside its deadband."""


REST_CURRENT_LIMIT_A = 0.5
"""Current (A) a sensor may read with every servo unpowered before ``check_hand`` calls its
zero off: an ACS712's zero is within about 40 mV (0.2 A on the 5 A part) of half its supply,
so 0.5 A at rest is a wiring or supply fault, or a sensor model that is not the part's."""


@dataclass(frozen=True)
class SensorCheck:
    """One current sensor at rest (servos unpowered): mean and spread of its ADC volts, the
    mean current (A) they give through the hand's current model, and ``status``: ``ok``,
    ``dead`` (beyond what its servos can draw: unpowered, unplugged or shorted) or
    ``offset`` (more than :data:`REST_CURRENT_LIMIT_A` with nothing drawing current);
    ``problem`` says it in a line ('' when ok).

    A stuck input is not told from a live one here: the firmware sends the mean of the ADC
    samples since its last reply, which at rest rounds to the same count every time on a
    live sensor too. ``calibrate current`` tells them apart, by powering the servos."""

    motor: str
    volts: float
    sd_v: float
    amps: float
    status: str
    problem: str = ""

    def to_json(self) -> dict[str, object]:
        return {
            "volts": round(self.volts, 4),
            "sd_v": round(self.sd_v, 4),
            "amps": round(self.amps, 3),
            "status": self.status,
            "problem": self.problem,
        }


def check_hand(hand: SerialHand, *, samples: int = 25) -> tuple[list[SensorCheck], list[str]]:
    """Read ``samples`` cycles of a connected hand with every servo unpowered (see
    :meth:`SerialHand.unpowered`): each current sensor's :class:`SensorCheck`, and one line
    per fingertip pad that reads pressed in most of them (a short, or something touching it).
    Moves nothing."""
    from handctl.hardware.serial.layout import pads_from_bits

    if samples < 5:
        raise CalibrationError(f"--samples {samples}: at least 5 readings are needed")
    taken = [hand.relaxed_sample() for _ in range(samples)]
    checks: list[SensorCheck] = []
    for j, name in enumerate(hand.layout.sensors):
        currents = [hand.sensor_currents(s)[j] for s in taken]
        volts = [c.volts for c in currents]
        mean_v, sd_v = statistics.fmean(volts), statistics.pstdev(volts)
        amps = statistics.fmean(c.amps for c in currents)
        limit = currents[0].limit_a
        where = f"motor {name}'s current sensor reads {mean_v:.3f} V ({amps:+.2f} A)"
        if not all(c.plausible for c in currents):
            status = "dead"
            problem = (
                f"{where}, beyond the +-{limit:g} A its servos can draw: it is unpowered, "
                "unplugged or shorted; check its supply, ground and output wires"
            )
        elif abs(amps) > REST_CURRENT_LIMIT_A:
            status = "offset"
            problem = (
                f"{where} with every servo unpowered (more than {REST_CURRENT_LIMIT_A:g} A): "
                "a servo powered from elsewhere, a wrong sensor model in the profile, or a "
                "supply far from 5 V"
            )
        else:
            status, problem = "ok", ""
        checks.append(SensorCheck(name, mean_v, sd_v, amps, status, problem))
    pressed: Counter[tuple[str, int]] = Counter()
    for s in taken:
        for motor, flags in pads_from_bits(hand.layout, s.pad_bits).items():
            pressed.update((motor, i) for i, on in enumerate(flags) if on)
    pads = [
        f"motor {motor}'s pad {i + 1} reads pressed with nothing in the hand "
        f"({n} of {samples} readings): a short, or something touching it"
        for (motor, i), n in sorted(pressed.items())
        if n > samples // 2
    ]
    return checks, pads


def settle_s(profile: HandProfile) -> float:
    """How long (s) :func:`measure_current` holds the hand powered and open before it reads
    the no-load currents: at least 0.5 s, and long enough for the slowest servo to cross its
    whole range (an unpowered servo may have been left anywhere in it) and its start-up
    inrush to pass. A servo still moving draws more than an idle one."""
    travel = max(
        (m.max_deg - m.min_deg) / profile.servos[m.servo].max_speed_deg_s
        + profile.servos[m.servo].inrush_s
        for m in profile.motors
    )
    return max(0.5, travel + SETTLE_MARGIN_S)


_CURRENT_UNITS_A = {"": 1.0, "a": 1.0, "ma": 1e-3}
"""Units a known current may be given in (a meter shows A or mA); a bare number is A."""


def _motor_named(profile: HandProfile, by_lower: Mapping[str, str], name: str, where: str) -> str:
    """The profile's motor ``name`` names, in any case (``by_lower``: lower-case name to
    name); an unknown one is a CalibrationError that starts with ``where`` (the option and
    the value as typed), so the line says which option was wrong."""
    from handctl.errors import CommandError

    try:
        return profile.motor(by_lower.get(name.strip().lower(), name.strip())).name
    except CommandError as exc:
        raise CalibrationError(f"{where}: {exc}") from None


def _known_value(text: str, spec: str) -> float:
    """A current (A) from ``0.7``, ``0.7A`` or ``700mA``; CalibrationError naming ``spec``."""
    number = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
    match = re.fullmatch(rf"\s*({number})\s*([a-zA-Z]*)\s*", text)
    value = math.nan
    if match and match.group(2).lower() in _CURRENT_UNITS_A:
        with contextlib.suppress(ValueError):
            # to a nanoampere: 700mA is 0.7 A, not 0.7000000000000001
            value = round(float(match.group(1)) * _CURRENT_UNITS_A[match.group(2).lower()], 9)
    if not (math.isfinite(value) and value > 0):
        raise CalibrationError(
            f"--known-current {spec!r}: give a current above 0 A (one idle servo's, e.g. "
            "0.7, 0.7A or 700mA) or MOTOR=A (the current through that motor's sensor, e.g. "
            f"I=1.4){decimal_comma_hint(text)}"
        )
    return value


def parse_known_currents(
    specs: list[str], profile: HandProfile
) -> tuple[float | None, dict[str, float]]:
    """``--known-current`` values: ``A`` (what one idle servo draws, A; a motor of ``n``
    ganged servos draws ``n`` times it through its sensor) at most once, and ``MOTOR=A``
    (what flows through that motor's sensor, A: a gang's total) per sensed motor."""
    every: float | None = None
    per_motor: dict[str, float] = {}
    by_lower = {n.lower(): n for n in profile.motor_names}
    sensed = [m.name for m in profile.motors if m.sensor is not None]
    for spec in specs:
        name, sep, value = spec.partition("=")
        if not sep:
            if every is not None:
                raise CalibrationError(
                    f"--known-current {spec!r}: one servo's current given twice (also "
                    f"{every:g}); give it once, and MOTOR=A for a motor that differs"
                )
            every = _known_value(spec, spec)
            continue
        motor = _motor_named(profile, by_lower, name, f"--known-current {spec!r}")
        if motor not in sensed:
            raise CalibrationError(
                f"--known-current {spec!r}: motor {motor} has no current sensor in profile "
                f"{profile.name}; sensed motors: {', '.join(sensed) or 'none'}"
            )
        if motor in per_motor:
            raise CalibrationError(
                f"--known-current {spec!r}: motor {motor} given twice; give each motor once"
            )
        per_motor[motor] = _known_value(value, spec)
    return every, per_motor


def measure_current(
    hand: SerialHand,
    *,
    samples: int = 50,
    known_current_a: float | None = None,
    known_motor_a: Mapping[str, float] | None = None,
    warn: Callable[[str], None] | None = None,
) -> dict[str, CurrentCal]:
    """Zero (V), sensitivity (V/A) and no-load current (A) of every current sensor.

    ``hand`` is an opened serial hand at rest. ``samples`` control cycles are averaged for
    each of the two states. With a known current the sensitivity is fitted from the idle
    servos drawing it instead of taken from the datasheet: ``known_motor_a`` the current
    through a motor's sensor (A; a gang's total), else ``known_current_a`` what one idle
    servo draws (A), times the motor's ganged servos (its sensor carries their sum).

    A motor that draws more than an idle servo should is refused, and one far above its
    fellows gets a ``warn`` line (see :func:`_check_unloaded`).
    """
    if samples < 5:
        raise CalibrationError(f"--samples {samples}: at least 5 readings are needed")
    if known_current_a is not None and not (math.isfinite(known_current_a) and known_current_a > 0):
        raise CalibrationError(
            f"--known-current {known_current_a:g}: must be a finite current above 0 A"
        )
    known_motor_a = dict(known_motor_a or {})
    profile = hand.profile
    names = hand.layout.sensors
    if not names:
        raise CalibrationError(f"hand {profile.name} has no current sensors to calibrate")
    lsb = [
        profile.sensors[s].adc_vref_v / (2 ** profile.sensors[s].adc_bits - 1)
        for s in (profile.motor(n).sensor for n in names)
        if s is not None
    ]
    relaxed = [hand.relaxed_sample().counts for _ in range(samples)]
    hand.reset()
    for _ in range(math.ceil(settle_s(profile) / hand.control_period_s)):
        hand.step()
    powered = []
    for _ in range(samples):
        hand.step()
        assert hand.last_sample is not None
        powered.append(hand.last_sample.counts)
    out: dict[str, CurrentCal] = {}
    datasheet_a: dict[str, float] = {}  # each idle current read at the datasheet gain
    shared_fit: set[str] = set()  # gains fitted from the one --known-current of every servo
    for j, name in enumerate(names):
        # A live Hall sensor's noise (ACS712: about 21 mV peak to peak, several ADC steps)
        # moves its readings, and powering the servos moves them further; one value in every
        # reading of both states is a stuck or disconnected channel, not a zero.
        readings = {s[j] for s in relaxed} | {s[j] for s in powered}
        if len(readings) == 1:
            raise CalibrationError(
                f"motor {name}: its current sensor read {readings.pop()} counts in every "
                f"one of {2 * samples} readings, servos unpowered and powered: a stuck or "
                "disconnected sensor (check its wiring and ADC pin); nothing written"
            )
        zero_v = statistics.fmean(s[j] for s in relaxed) * lsb[j]
        idle_v = statistics.fmean(s[j] for s in powered) * lsb[j]
        motor = profile.motor(name)
        assert motor.sensor is not None
        base = profile.sensors[motor.sensor]
        known, given = None, ""
        if name in known_motor_a:
            known = known_motor_a[name]
            given = f"--known-current {name}={known:g}"
        elif known_current_a is not None:
            # A gang's servos each draw their idle current through the one sensor.
            known = known_current_a * motor.servos
            shared_fit.add(name)
            given = f"--known-current {known_current_a:g} A"
            if motor.servos > 1:
                given += f" per servo ({known:g} A for its {motor.servos} ganged servos)"
        if known is not None:
            sens = (idle_v - zero_v) / known
            if sens <= 0:
                raise CalibrationError(
                    f"motor {name}: the idle servo reads {idle_v:.3f} V, not above its zero "
                    f"{zero_v:.3f} V; is it powered?"
                )
            # Hall parts keep their datasheet gain to a few percent; a fit far from it says
            # the current given is not what flows through this sensor (mA for A, a whole
            # hand's, one servo's for a gang's).
            ratio = sens / base.sensitivity_v_per_a
            if not GAIN_FIT_RATIO[0] <= ratio <= GAIN_FIT_RATIO[1]:
                raise CalibrationError(
                    f"motor {name}: {given} gives a gain of "
                    f"{sens:.4g} V/A, {ratio:.3g} times the {base.model}'s "
                    f"{base.sensitivity_v_per_a:g} V/A (allowed {GAIN_FIT_RATIO[0]:g} to "
                    f"{GAIN_FIT_RATIO[1]:g} times): give what one idle servo draws, in A (a "
                    "motor of ganged servos takes that times their number), or MOTOR=A with "
                    "the current through that motor's sensor (or its finger is pushing on "
                    "something: open the hand clear of everything); nothing written"
                )
        else:
            sens = base.sensitivity_v_per_a
        out[name] = CurrentCal(
            zero_v=round(zero_v, 5),
            sensitivity_v_per_a=round(sens, 5),
            no_load_current_a=round((idle_v - zero_v) / sens, 4),
            torque_lbin_per_a=base.calibration.torque_lbin_per_a,
        )
        datasheet_a[name] = (idle_v - zero_v) / base.sensitivity_v_per_a
    # A load first: a finger pushing hard on something (a servo driven to its stop) reads a
    # no-load current near stall, which the blind-spot check below calls a cut-off that
    # could never act, when what is wrong is the finger, not the sensor.
    _check_unloaded(profile, out, datasheet_a, warn, shared_fit)
    for name, gains in out.items():
        # What load_calibration refuses is not written: a file every command then refused.
        if (blind := profile.sensing_blind_spot(name, gains)) is not None:
            raise CalibrationError(f"motor {name}: measured {blind}; nothing written")
    return out


IDLE_MARGIN_OF_THRESHOLD = 0.5
"""How far above its expected idle current a motor may read, as a fraction of its grasp
threshold torque (in amperes at its servo's lb-in/A): a no-load current recorded that much
too high hides that torque from every grasp, which then closes that much harder."""

IDLE_MARGIN_OF_STALL = 0.1
"""The same for a sensed motor with no threshold: a fraction of its servos' stall torque."""


def idle_margin_a(profile: HandProfile, name: str) -> float:
    """Current (A) above its expected idle current that :func:`measure_current` takes for a
    load on motor ``name`` (see :data:`IDLE_MARGIN_OF_THRESHOLD`)."""
    m = profile.motor(name)
    servo = profile.servos[m.servo]
    if m.threshold_lbin is not None:
        lbin = IDLE_MARGIN_OF_THRESHOLD * m.threshold_lbin
    else:
        lbin = IDLE_MARGIN_OF_STALL * servo.stall_torque_lbin * m.servos
    # A gang shares its load, and its summed current rises by load / (one servo's kt).
    return lbin / servo.torque_lbin_per_a


def _check_unloaded(
    profile: HandProfile,
    measured: Mapping[str, CurrentCal],
    datasheet_a: Mapping[str, float],
    warn: Callable[[str], None] | None,
    shared_fit: Collection[str] = (),
) -> None:
    """Refuse a no-load current that a finger pushing on something (or a servo still moving)
    explains better than an idle servo; warn of one far above its fellows' (refuse it, for
    a motor in ``shared_fit``, whose gain was fitted from the one known current).

    A hobby servo reports no position, so whether a finger is really open and free cannot be
    read; what can is the current: an idle servo draws its no-load current, and a load adds
    load / kt. Two comparisons, each with :func:`idle_margin_a` of slack:

    * against the profile's servo model (``no_load_current_a``, once per ganged servo):
      above it, the reading is refused (nothing written). A servo that really idles higher
      is another servo than the profile says, and the message says to correct the profile.
    * against the other sensed motors on the same servo model (their median, per servo,
      when there are at least two others): above it, a warning, since servos of one model
      idle a little differently and the reading may be true. These are ``datasheet_a``, the
      idle currents read at the datasheet gain (A): a gain fitted from one known current
      gives every motor that current as its no-load, and puts a finger's load in its gain.
      There the load is not recorded as measured but hidden: every current that motor
      reads comes out low in proportion (a finger pushing 0.6 A over a 1.7 A idle made it
      read 26 % low, a true stall at 2.5 A as 1.84 A, under the 2.25 A of the stall
      release), so the cut-off and the stall release would act late or never; refused.
    """
    for name, c in measured.items():
        m = profile.motor(name)
        servo = profile.servos[m.servo]
        expected = servo.no_load_current_a * m.servos
        excess = c.no_load_current_a - expected
        if excess > idle_margin_a(profile, name):
            servos = f"its {m.servos} ganged {m.servo}s" if m.servos > 1 else f"its {m.servo}"
            raise CalibrationError(
                f"motor {name}: draws {c.no_load_current_a:.3f} A holding the open hand, "
                f"{excess:.3f} A more than {servos} idle at ({expected:g} A, the profile's "
                f"no_load_current_a): a load of about {excess * servo.torque_lbin_per_a:.2g} "
                "lb-in, as of a finger pushing on something; open the hand clear of "
                "everything and run again (if it idles so high unloaded, correct "
                f"[servos.{m.servo}] no_load_current_a in the profile); nothing written"
            )
    per_servo = {n: a / profile.motor(n).servos for n, a in datasheet_a.items()}
    for name, idle in per_servo.items():
        m = profile.motor(name)
        others = [
            v for n, v in per_servo.items() if n != name and profile.motor(n).servo == m.servo
        ]
        if len(others) < 2:
            continue
        fellows = statistics.median(others)
        excess = (idle - fellows) * m.servos
        if excess > idle_margin_a(profile, name):
            kt = profile.servos[m.servo].torque_lbin_per_a
            seen = (
                f"motor {name}: idles at {idle:.3f} A per servo, {excess:.3f} A above the "
                f"other {m.servo} motors' {fellows:.3f} A (a load of about "
                f"{excess * kt:.2g} lb-in)"
            )
            if name in shared_fit:
                low = 100 * (1 - fellows / idle)
                raise CalibrationError(
                    f"{seen}, at the datasheet gain: fitted to --known-current, that load "
                    f"would go into its gain and every current it reads come out about "
                    f"{low:.0f} % low, so its cut-off and stall release acted late; open the "
                    f"hand clear of everything and run again, or give {name}=A with the "
                    "current measured through its sensor; nothing written"
                )
            if warn is not None:
                warn(
                    f"{seen}: if its finger was touching something, run again with the hand "
                    "clear; recorded as measured"
                )


@dataclass(frozen=True)
class ThresholdSummary:
    """What :func:`threshold_summary` measured and from which grasps.

    ``grasps`` counts the grasps of this profile version the statistics were taken over;
    ``unknown_backend`` how many of those do not say which backend taught them (stored before
    handctl recorded it, or imported without it); ``simulated`` how many of this profile
    version's grasps the simulated hand taught, left out unless ``include_simulated``;
    ``min_grasps`` the fewest grasps a motor needed to get statistics.
    """

    stats: dict[str, ThresholdStat]
    grasps: int
    unknown_backend: int
    simulated: int
    include_simulated: bool
    min_grasps: int = 2

    def to_json(self) -> dict[str, int | bool]:
        return {
            "used": self.grasps,
            "unknown_backend": self.unknown_backend,
            "simulated": self.simulated,
            "include_simulated": self.include_simulated,
        }


def thresholds_from_store(
    profile: HandProfile,
    db: str | Path | None = None,
    *,
    min_grasps: int = 2,
    include_simulated: bool = False,
) -> dict[str, ThresholdStat]:
    """Per sensed motor: mean and sample spread (lb-in) of its final torque over the stored
    grasps of this profile where it was active; see :func:`threshold_summary`."""
    return threshold_summary(
        profile, db, min_grasps=min_grasps, include_simulated=include_simulated
    ).stats


def threshold_summary(
    profile: HandProfile,
    db: str | Path | None = None,
    *,
    min_grasps: int = 2,
    include_simulated: bool = False,
) -> ThresholdSummary:
    """Per sensed motor: mean and sample spread (lb-in) of its final torque over the stored
    grasps of this profile where it was active, with how many grasps were taken.

    A calibration measures one physical hand, so grasps taught on the simulated hand
    (backend ``sim``: ``dataset generate``, ``teach`` on ``--backend sim``) or through an
    emulator (``serial-emulated``) are left out unless ``include_simulated``: their torques
    are the model's, not the hand's. A grasp whose
    backend is unknown ('': stored before handctl recorded it, or imported without it) is
    taken: most such grasps in a store kept for a physical hand are that hand's, and leaving
    them out would throw away every measurement made before the upgrade; the summary counts
    them, so the operator sees how many and can delete or re-import them. Fewer than
    ``min_grasps`` for every sensed motor raises CalibrationError saying what the store holds,
    and how many simulated grasps were left out.
    """
    from handctl.learn.records import is_simulated
    from handctl.learn.store import GraspStore, default_db_path

    path = Path(db) if db is not None else default_db_path()
    teach = (
        f"teach grasps on the hand first: handctl teach --modality keyboard --hand "
        f"{profile.name} --backend serial --port PORT --object ID --height H"
        + ("" if db is None else f" --db {path}")
    )
    if not path.exists():
        # GraspStore's own line points at `dataset generate`, whose grasps are the simulated
        # hand's and are left out here: a physical hand's store comes from teaching it.
        raise CalibrationError(f"no grasp store at {path}; {teach}")
    with GraspStore(db, create=False) as store:
        # A physical hand's grasps hold the hardware digest: tuning the simulator keeps them.
        version = store.grasps_of(profile)
        where = store.path
        # What else is there, for the message when these are too few: a store taught on
        # another hand, or before this profile changed, otherwise looks simply empty.
        held = Counter(r.hand for r in store.grasps())
        older = store.count(hand=profile.name) - len(version)
    simulated = sum(1 for r in version if is_simulated(r.backend))
    records = [r for r in version if include_simulated or not is_simulated(r.backend)]
    out: dict[str, ThresholdStat] = {}
    for m in profile.motors:
        if m.sensor is None:
            continue
        values = [
            nm_to_lbin(t)
            for r in records
            if m.name in r.active and (t := r.torques_nm.get(m.name)) is not None
        ]
        if len(values) >= min_grasps:
            out[m.name] = ThresholdStat(
                mean_lbin=round(statistics.fmean(values), 4),
                sd_lbin=round(statistics.stdev(values), 4),
                n=len(values),
            )
    if not out:
        found = f"the store holds {sum(held.values())} grasps"
        if held:
            found += ": " + ", ".join(f"{hand} {n}" for hand, n in sorted(held.items()))
        if older:
            found += (
                f"; {older} of hand {profile.name} taught on an earlier version of its profile "
                "(their digest differs)"
            )
        if simulated and not include_simulated:
            found += (
                f"; {simulated} of this profile version taught on the simulated hand or an "
                "emulator left out: --include-simulated takes them"
            )
        raise CalibrationError(
            f"{where}: fewer than {min_grasps} taught grasps with a sensed active motor of hand "
            f"{profile.name} (this profile version"
            + ("" if include_simulated else ", not simulated")
            + f"); {found}; {teach}, or give the --hand they were taught on"
        )
    return ThresholdSummary(
        stats=out,
        grasps=len(records),
        unknown_backend=sum(1 for r in records if not r.backend),
        simulated=simulated,
        include_simulated=include_simulated,
        min_grasps=min_grasps,
    )


def parse_ranges(specs: list[str], profile: HandProfile) -> dict[str, tuple[float, float]]:
    """``--range I=600:2400`` (us at the motor's min and max angle) per motor; a mirrored
    servo gives the larger pulse first (``I=2400:600``)."""
    by_lower = {n.lower(): n for n in profile.motor_names}
    out: dict[str, tuple[float, float]] = {}
    given: dict[str, str] = {}
    for spec in specs:
        name, sep, value = spec.partition("=")
        lo_s, colon, hi_s = value.partition(":")
        try:
            lo, hi = float(lo_s), float(hi_s)
        except ValueError:
            lo = hi = float("nan")
        if not sep or not colon or not (math.isfinite(lo) and math.isfinite(hi)) or lo == hi:
            raise CalibrationError(
                f"--range {spec!r}: give MOTOR=US_AT_MIN:US_AT_MAX, e.g. I=600:2400 "
                f"(pulse widths in us, {PULSE_LIMITS_US[0]:g}..{PULSE_LIMITS_US[1]:g}, different)"
            )
        if abs(hi - lo) < MIN_SPAN_US:
            # Two pulses a rounding apart made one point twice (a ValueError traceback),
            # and a few us apart a map that sends any angle far off.
            raise CalibrationError(
                f"--range {spec!r}: the pulses at the motor's min and max angles must be at "
                f"least {MIN_SPAN_US:g} us apart (a finger's travel is hundreds of us)"
            )
        for pulse in (lo, hi):
            if not in_pulse_limits(pulse):
                raise CalibrationError(
                    f"--range {spec!r}: pulse {pulse:g} us is outside "
                    f"{PULSE_LIMITS_US[0]:g}..{PULSE_LIMITS_US[1]:g} us (a hobby servo's "
                    "travel; the firmware refuses such a range, a Maestro clamps it)"
                )
        motor = _motor_named(profile, by_lower, name, f"--range {spec!r}")
        if motor in out:
            raise CalibrationError(
                f"--range {spec!r}: motor {motor} given twice (also as {given[motor]!r}); "
                "give each motor once"
            )
        out[motor] = (lo, hi)
        given[motor] = spec
    return out


def servo_ranges(
    profile: HandProfile,
    measured: Mapping[str, tuple[float, float]],
    kept: Mapping[str, ServoRange] | None = None,
) -> dict[str, ServoRange]:
    """A pulse map per motor: measured ``(us at min_deg, us at max_deg)`` where given, else
    the range ``kept`` from the file (a servo recorded by an earlier run, as servos are
    jogged one at a time), else the standard 180 degree map (written out, so the file says
    what is used). Measured and standard pulses are rounded to :data:`PULSE_DECIMALS`; the
    degrees are the profile's limits as written, and a kept range is left as the file has it
    (it may have been edited by hand)."""
    out: dict[str, ServoRange] = {}
    default = ServoRange()
    kept = kept or {}
    for m in profile.motors:
        if m.name in measured:
            lo, hi = measured[m.name]
            out[m.name] = _rounded_range(m.min_deg, lo, m.max_deg, hi)
        elif m.name in kept:
            out[m.name] = kept[m.name]
        else:
            lo, hi = default.angle_to_us(m.min_deg), default.angle_to_us(m.max_deg)
            out[m.name] = _rounded_range(m.min_deg, lo, m.max_deg, hi)
    return out


def _rounded_range(deg_lo: float, us_lo: float, deg_hi: float, us_hi: float) -> ServoRange:
    """A servo map through (deg_lo, us_lo) and (deg_hi, us_hi) (deg, us), its pulses rounded
    to :data:`PULSE_DECIMALS`. The points stay at the limits themselves, so the rounding
    moves no pulse between them by more than 0.005 us, and a pulse at a limit inside
    :data:`PULSE_LIMITS_US` stays inside."""
    return ServoRange(deg_lo, round(us_lo, PULSE_DECIMALS), deg_hi, round(us_hi, PULSE_DECIMALS))
